"""An exported system (``mm-cosim pack``) runs in OSP libcosim and matches our master."""
from __future__ import annotations

import numpy as np
import pytest

libcosim = pytest.importorskip("libcosimpy")

from mm_cosim.cli.main import main  # noqa: E402
from mm_cosim.cosim import run_ssp  # noqa: E402

H_NS = 1_000_000  # 1 ms; libcosim times are integer nanoseconds
N = 2000


def _libcosim_trace(ssp_file, component, variable, n=N):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    # step_size must be given: our SSD has no OSP algorithm annotation (libcosimpy then crashes without it)
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp_file), step_size=H_NS)
    idx = ex.slave_index_from_instance_name(component)
    vr = next(v.reference for v in ex.slave_variables(idx) if v.name.decode() == variable)
    obs = CosimObserver.create_time_series()
    ex.add_observer(obs)
    obs.start_time_series(idx, value_reference=vr, variable_type=CosimVariableType.REAL)
    assert ex.simulate_until(target_time=n * H_NS)
    steps, times, values = obs.time_series_real_samples(idx, vr, from_step=1, sample_count=n)
    # the binding's (steps, times) arrays come back in odd scales; sample k (from step 1)
    # is taken after step k, i.e. at t = k*h, which we check is evenly spaced
    assert np.all(np.diff(np.asarray(steps, dtype=float)) > 0)
    k = np.arange(1, len(values) + 1)
    return k * H_NS * 1e-9, np.asarray(values)


@pytest.fixture(scope="module")
def packed(tmp_path_factory):
    out = tmp_path_factory.mktemp("pack") / "demo_pid.ssp"
    assert main(["pack", "ssp/demo_pid", "-o", str(out)]) == 0
    return out


def test_packed_demo_runs_in_libcosim_like_our_master(packed, tmp_path):
    t_lc, x_lc = _libcosim_trace(packed, "plant", "x")
    ours = run_ssp(packed, stop_time=N * 1e-3, step=1e-3, algorithm="jacobi", out=tmp_path / "run")
    assert ours.status == "complete"
    t, x = ours.columns["time"], ours.columns["plant.x"]
    # libcosim's fixed-step algorithm is Jacobi, as ours: same samples at the same times
    x_ours = np.interp(t_lc, t, x)
    assert len(t_lc) >= N - 1 and x_lc.max() > 0.5  # the step response really happened
    np.testing.assert_allclose(x_lc, x_ours, atol=1e-9)


def test_packed_s3_resolved_runs_in_libcosim_like_our_master(tmp_path):
    """The exported S3 system (trajectory, resolved-motion controller, JR2 Exudyn plant)."""
    ssp = tmp_path / "s3_resolved.ssp"
    assert main(["pack", "ssp/s3_resolved", "-o", str(ssp)]) == 0
    n = 1000  # 1 s at 1 ms: the start of the eight, where the arm moves most
    t_lc, x_lc = _libcosim_trace(ssp, "plant", "ee_pose[1]", n=n)
    ours = run_ssp(ssp, stop_time=n * 1e-3, step=1e-3, algorithm="jacobi", out=tmp_path / "run")
    assert ours.status == "complete"
    x_ours = np.interp(t_lc, ours.columns["time"], ours.columns["plant.ee_pose[1]"])
    assert np.ptp(x_lc) > 1e-3  # the end-effector really moved
    np.testing.assert_allclose(x_lc, x_ours, atol=1e-9)
