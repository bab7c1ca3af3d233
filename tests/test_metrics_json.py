"""metrics.json: the tracking family stored once (no top-level copies), with the documented
per-axis blocks, recomputed from the recorded columns."""
import json

import numpy as np

from mm_cosim.cosim import run_ssp
from mm_cosim.metrics import signal_matrix, tracking_metrics


def test_metrics_json_tracking_blocks_stored_once(tmp_path):
    r = run_ssp("ssp/s3_resolved", ssv="eight", stop_time=0.5, out=tmp_path / "run")
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "position" not in m and "orientation" not in m  # no duplicated families
    m = m["tracking"]
    for part in ("position", "orientation"):
        assert len(m[part]["rms"]) == 3 and len(m[part]["itae"]) == 3
        assert m[part]["max_norm"] >= max(m[part]["rms"])
    # recomputed from the recorded columns, not trusted
    ref = tracking_metrics(r.columns["time"], signal_matrix(r.columns, "traj.pose_d"),
                           signal_matrix(r.columns, "plant.ee_pose"))
    np.testing.assert_allclose(m["position"]["rms"], ref["position"]["rms"], rtol=1e-12)
    np.testing.assert_allclose(m["orientation"]["itae"], ref["orientation"]["itae"], rtol=1e-12)
    assert m["position"]["max_norm"] > 0


def test_orientation_error_matches_scipy_rotation():
    """The numpy quaternion path equals scipy's Rotation to round-off, from 1e-9 rad to
    angles near π (the sign flip of the short way round), and R = Rz Ry Rx."""
    from scipy.spatial.transform import Rotation

    from mm_cosim.metrics import orientation_error, rpy_to_matrix

    rng = np.random.default_rng(7)
    for scale in (1e-9, 1e-4, 1e-2, 1.0, 3.0):
        a = rng.uniform(-np.pi, np.pi, (2000, 3))
        b = a + rng.normal(0.0, scale, (2000, 3))
        ref = (Rotation.from_euler("ZYX", a[:, ::-1]) * Rotation.from_euler("ZYX", b[:, ::-1]).inv()).as_rotvec()
        got = orientation_error(a, b)
        assert np.abs(got - ref).max() < 1e-14
        assert np.abs(np.linalg.norm(got, axis=1)).max() <= np.pi + 1e-12
        assert np.abs(rpy_to_matrix(a) - Rotation.from_euler("ZYX", a[:, ::-1]).as_matrix()).max() < 1e-14
