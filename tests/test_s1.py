"""S1 claims (thesis 4.2.1, 5.1) on our JR2-3R Exudyn plant, through the master with the
real FMUs (trajectory, controller, plant).

Runs at h = 2 ms instead of the SSD's 1 ms to halve the cost: the steady errors below
equal the 1 ms ones within 2 % (docs/results_s1_s2.md). One set of gains per law for every
comparison: the shipped ``pickplace``/``circle`` sets (gains tuned as the thesis tuned them,
ssp/sweeps/tune_s1_*.toml; the thesis' Ko = 20, Kc = 20, gamma = 1.2, Gamma = 3 stay in
``*_thesis``).
"""
import numpy as np
import pytest
from fmpy import read_model_description

from mm_cosim.cosim import run_ssp
from mm_cosim.metrics import signal_matrix

H = 0.002
REC = ["traj.pose_d*", "plant.ee_pose*", "ctrl.wheel_cmd*"]
LAWS = ("s1_npid_estimator", "s1_npid", "s1_lpid", "s1_ctc")


def _err(res):
    d = signal_matrix(res.columns, "traj.pose_d")[:, :3]
    a = signal_matrix(res.columns, "plant.ee_pose")[:, :3]
    return res.columns["time"], np.linalg.norm(d - a, axis=1)


def _hold_errors(ssv: str, t_hold: float) -> dict:
    """Per law: mean |position error| (m) in the final hold from ``t_hold``, and the max."""
    out = {}
    for name in LAWS:
        res = run_ssp(f"ssp/{name}", ssv=ssv, step=H, record=REC)
        assert res.status == "complete"
        t, e = _err(res)
        out[name] = (float(e[t >= t_hold].mean()), float(e.max()))
    return out


@pytest.fixture(scope="module")
def pickplace(build):
    """Mean |position error| (m) in the final hold at home [25, 30) s, and the max."""
    return _hold_errors("pickplace", 25.0)


@pytest.fixture(scope="module")
def circle(build):
    """Task B: mean |position error| (m) in the final hold at home [22, 30) s, and the max."""
    return _hold_errors("circle", 22.0)


@pytest.fixture(scope="module")
def gamma_runs(build):
    """RMS |position error| (m) after the approach on the eq. 5.1 circle (w = 1 rad/s)
    for Gamma = 1, 3, 10 with NPID + estimator."""
    out = {}
    for G in (1.0, 3.0, 10.0):
        res = run_ssp("ssp/s1_npid_estimator", ssv="circle", step=H, stop_time=16.0,
                      params={"traj.omega": 1.0, "ctrl.Gamma": G}, record=REC)
        t, e = _err(res)
        out[G] = float(np.sqrt(np.mean(e[t >= 3.0] ** 2)))
    return out


@pytest.mark.slow
def test_estimator_has_the_smallest_steady_error(pickplace):
    steady = {k: v[0] for k, v in pickplace.items()}
    # measured (tuned gains): estimator 0.46 mm, NPID 0.84 mm, LPID 1.22 mm, CTC 57.9 mm
    # (thesis gains: 2.2, 5.6, 4.6, 176 mm)
    assert pickplace["s1_npid_estimator"][1] < 0.05  # it tracks the whole path
    others = [steady[k] for k in LAWS[1:]]
    assert steady["s1_npid_estimator"] < 0.6 * min(others), steady
    # a visible steady error remains without the estimator (NPID, LPID) and with CTC
    assert steady["s1_ctc"] > 20 * steady["s1_npid_estimator"], steady


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (circle.ssv, h = 2 ms, tuned gains): mean |position error| in the hold at home "
    "22-30 s: NPID + estimator 0.189 mm, NPID 0.117 mm, LPID 0.844 mm, CTC 15.8 mm (thesis gains: "
    "4.66, 3.30, 1.82, 61.3 mm): with the eq. 5.2 disturbance rotating at 1 rad/s, about the "
    "estimator's Ko/Kc pole, the estimator lags it; NPID without it is smallest"))
def test_estimator_has_the_smallest_steady_error_task_b(circle):
    """The same claim on task B (eq. 5.1 circle, 1 kg payload, disturbance at 1 rad/s)."""
    steady = {k: v[0] for k, v in circle.items()}
    assert steady["s1_npid_estimator"] < min(steady[k] for k in LAWS[1:]), steady


@pytest.mark.slow
def test_gamma_below_the_range_degrades(gamma_runs):
    assert gamma_runs[1.0] > 2.0 * gamma_runs[3.0], gamma_runs


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (h = 2 ms, the other gains tuned): RMS error 7.43 mm at Gamma = 3 but 1.01 mm at "
    "Gamma = 10 (thesis gains: 14.4 and 2.1 mm); on our plant "
    "(1 kHz-class sampling, no actuator dynamics) a larger Gamma keeps improving tracking; the "
    "thesis' 'above 6 destabilises' does not reproduce here (it does with the 20 ms embedded loop of "
    "realistic_actuators.ssv, the test below)"))
def test_gamma_above_the_range_degrades(gamma_runs):
    assert gamma_runs[10.0] > gamma_runs[3.0], gamma_runs


def _actuators(system):
    """The plant.act_* values of the system's realistic_actuators.ssv (an embedded 20 ms loop)."""
    from mm_cosim.cosim.ssp import load_ssv

    return {p.name: p.value for p in load_ssv(f"ssp/{system}/realistic_actuators.ssv").parameters}


@pytest.fixture(scope="module")
def gamma_runs_actuators(build):
    """As gamma_runs, Gamma = 3 and 10, with the realistic actuator set (20 ms zero-order hold,
    one-sample delay, 2 ms torque lag, derating, joint limits, 14-bit encoders)."""
    out = {}
    for G in (3.0, 10.0):
        res = run_ssp("ssp/s1_npid_estimator", ssv="circle", step=H, stop_time=16.0, record=REC,
                      params={**_actuators("s1_npid_estimator"), "traj.omega": 1.0, "ctrl.Gamma": G})
        assert res.status == "complete"
        t, e = _err(res)
        out[G] = float(np.sqrt(np.mean(e[t >= 3.0] ** 2)))
    return out


@pytest.mark.slow
def test_gamma_above_the_range_degrades_with_realistic_actuators(gamma_runs_actuators):
    """Thesis 5.1 'Gamma above ~6 degrades or destabilises', with the actuators on: measured RMS
    8.5 mm at Gamma = 3, 26.2 mm at Gamma = 10 (tools: Gamma = 6 and 20 in docs/results_s1_s2.md)."""
    assert gamma_runs_actuators[10.0] > 2.0 * gamma_runs_actuators[3.0], gamma_runs_actuators


@pytest.mark.parametrize("block,gains", [
    ("npid_estimator_controller", {"Ko", "Kc", "gamma", "Gamma"}),
    ("npid_controller", {"Kc", "gamma", "Gamma"}),
    ("lpid_controller", {"Kc", "Gamma"}),
    ("ctc_controller", {"Gamma"}),
])
def test_controller_fmus_expose_ports_and_tunable_gains(build, block, gains):
    md = read_model_description(str(build(block)))
    var = {v.name: v for v in md.modelVariables}
    for port, n in (("pose_d", 6), ("eta", 6), ("xi", 6), ("ee_pose", 6)):
        assert all(var[f"{port}[{i}]"].causality == "input" for i in range(1, n + 1))
    assert [o.variable.name for o in md.outputs] == [f"wheel_cmd[{i}]" for i in range(1, 5)] + [
        f"joint_cmd[{i}]" for i in range(1, 4)]
    for g in gains:
        assert var[g].variability == "tunable" and var[g].causality == "parameter"


@pytest.mark.parametrize("system", ["s1_npid_estimator", "s1_npid", "s1_lpid", "s1_ctc",
                                    "s2_backstepping", "s2_adaptive_backstepping"])
def test_systems_validate(build, system):
    """SSP schema, wiring (causality, sizes, units) and FMU checks of mm-cosim validate."""
    from mm_cosim.cli.main import main

    assert main(["validate", f"ssp/{system}"]) == 0
