"""S1 and S2 on the rolling-disc plant (``jr2_3r_plant_hifi``, systems ``ssp/s1_*_hifi`` and
``ssp/s2_*_hifi``: the JR2 base on four rolling-disc mecanum wheels, the gains and parameter sets
of the reduced systems), short: the full claim set on both plants is ``tools/fid_s1_s2_hifi.py``
(docs/results_s1_s2.md, "Rolling-disc plant"); here what the suite can afford.
"""
import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.metrics import signal_matrix

H = 0.002
REC = ["traj.pose_d*", "plant.ee_pose*"]


def _err(res):
    d = signal_matrix(res.columns, "traj.pose_d")[:, :3]
    a = signal_matrix(res.columns, "plant.ee_pose")[:, :3]
    return res.columns["time"], np.linalg.norm(d - a, axis=1)


@pytest.mark.slow
def test_s2_hifi_adaptive_beats_conventional_under_uncertainty(build):
    """Claim 8 on the hifi plant, the first 8 s of the uncertain eight (payload on at 6 s):
    measured in full (20 s eight) ratio conventional/adaptive ITAE 16.4 / 6.9 / 28.6."""
    itae = {}
    for law in ("backstepping", "adaptive_backstepping"):
        res = run_ssp(f"ssp/s2_{law}_hifi", ssv="uncertain", step=H, stop_time=8.0, record=REC,
                      params={"traj.duration": 20.0, "traj.payload_t_on": 6.0, "traj.payload_t_off": 16.0})
        assert res.status == "complete"
        itae[law] = np.array(res.metrics["tracking"]["position"]["itae"])
        assert np.all(np.isfinite(itae[law]))
    ratio = itae["backstepping"] / itae["adaptive_backstepping"]
    assert np.all(ratio > 1.5), ratio


@pytest.mark.slow
def test_s1_hifi_estimator_tracks_the_pick_and_place_path(build):
    """S1 task A on the hifi plant, first 10 s: the NPID + estimator law tracks within 5 cm
    (measured over the full 30 s: max 6.6 mm, steady 0.42 mm)."""
    res = run_ssp("ssp/s1_npid_estimator_hifi", ssv="pickplace", step=H, stop_time=10.0, record=REC)
    assert res.status == "complete"
    t, e = _err(res)
    assert np.all(np.isfinite(e)) and e.max() < 0.05, e.max()
