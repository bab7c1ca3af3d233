"""The demo system end to end through the master: results folder, metrics, parameters."""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.results import read_results
from plant_models.msd import MassSpringDamper

SSP = "ssp/demo_pid"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return run_ssp(SSP, stop_time=2.0, out=out)


def test_results_folder(demo):
    assert demo.status == "complete"
    t = pq.read_table(demo.out_dir / "timeseries.parquet")
    assert t.column_names == ["time", "ref.r", "pid.u", "plant.x", "plant.v"]
    time = t.column("time").to_numpy()
    assert len(time) == 2001 and time[-1] == 2.0
    # integer step count: t_n = t0 + n*h exactly (no accumulated float time)
    np.testing.assert_array_equal(time, np.arange(2001) * 0.001)
    man = json.loads((demo.out_dir / "manifest.json").read_text())
    assert man["status"] == "complete" and man["algorithm"] == "jacobi" and man["step"] == 0.001
    assert man["parameters_applied"]["pid.kp"]["value"] == 40.0
    assert man["parameters_applied"]["ref.t_step"]["value"] == 0.5
    assert len(man["ssp_sha256"]) == 64 and man["versions"]["fmpy"]
    mets = json.loads((demo.out_dir / "metrics.json").read_text())
    assert set(mets) >= {"rms_error", "itae", "final_position", "peak_force"}
    back = read_results(demo.out_dir)
    np.testing.assert_array_equal(back.columns["plant.x"], demo.columns["plant.x"])


def test_jacobi_matches_hand_coupled_blocks(demo):
    """The same blocks coupled by hand with Jacobi semantics (inputs from step n)."""
    from mm_cosim.control.pid import PID
    from mm_cosim.trajectories.step import StepSignal

    ref, pid, plant = StepSignal(final=1.0, t_step=0.5), PID(kp=40.0, ki=20.0, kd=8.0), MassSpringDamper()
    h = 0.001
    ref.initialize(0.0)
    plant.initialize(0.0)
    pid.u["r"][0], pid.u["y"][0] = ref.y["r"][0], plant.y["x"][0]
    pid.initialize(0.0)
    xs = [plant.y["x"][0]]
    for n in range(2000):
        t = n * h
        r, x, u = ref.y["r"][0], plant.y["x"][0], pid.y["u"][0]
        pid.u["r"][0], pid.u["y"][0], plant.u["F"][0] = r, x, u
        for b in (ref, pid, plant):
            b.do_step(t, h)
        xs.append(plant.y["x"][0])
    np.testing.assert_allclose(demo.columns["plant.x"], xs, rtol=0, atol=1e-12)


def test_ssv_and_param_precedence(tmp_path):
    r = run_ssp(SSP, stop_time=0.01, ssv="soft", params={"pid.kp": 33.0})
    ap = r.manifest["parameters_applied"]
    assert ap["pid.kp"]["value"] == 33.0 and ap["pid.kp"]["source"] == "--param"
    assert ap["pid.ki"]["value"] == 5.0 and ap["pid.ki"]["source"].endswith("soft.ssv")
    assert ap["plant.m"]["value"] == 2.0
    assert r.out_dir is None
