"""S4 robust double-loop control (thesis 4.60-4.63).

In-process: the law on a rigid-body plant that *is* the nominal model (Pinocchio) plus a
constant generalized disturbance d, integrated at 1 ms: the observer converges at rate K3
and the Lyapunov function of 4.66 decreases. Through the master: ssp/s4_double_loop ideal
and uncertain on the Exudyn JR2 plant in torque mode (thesis 5.4 claims).
"""
import numpy as np
import pytest

from mm_cosim.control.double_loop import DoubleLoopLaw
from mm_cosim.control.dynctrl import nominal_model
from mm_cosim.control.jplus import jr2_kinematics
from mm_cosim.cosim import run_ssp
from mm_cosim.errors import ConfigError

POS_LIMIT, ORI_LIMIT = 0.15, 0.1


def rigid_run(d, e0, n, h=1e-3, K=(3.0, 10.0, 30.0)):
    kin, _, rd = jr2_kinematics("jr2")
    model = nominal_model("jr2", 0.0)
    law = DoubleLoopLaw(kin, model, *K)
    eta = np.r_[0.0, 0.0, 0.0, rd.arm.home]
    xi = np.zeros(9)
    pose_d = kin.pose(eta) + e0
    zero = np.zeros(6)
    V, err = [], []
    for _ in range(n):
        s = law.sigma(pose_d, zero, zero, eta, xi)
        law.observe(s, h)
        V.append(0.5 * (law.e1 @ law.e1 + law.e2 @ law.e2))
        err.append(np.linalg.norm(law.d_hat - d))
        acc = np.linalg.solve(model.M(eta), s + d - model.n(eta, xi) - model.g(eta))
        xi = xi + h * acc
        eta = eta + h * kin.J1(eta) @ xi
    return np.array(V), np.array(err), law


def test_observer_converges_to_a_constant_disturbance_at_rate_k3():
    # wrist disturbances small: their links have ~1e-4 kg m² (0.1 N m would spin them at 500 rad/s²)
    d = np.array([20.0, -10.0, 5.0, 3.0, -4.0, 2.0, 0.02, 0.005, 0.002])
    _, err, law = rigid_run(d, np.zeros(6), 300)
    # d̂̇ = K3 (d - d̂): after 0.1 s the error is e^{-3} of the start, to the Euler step
    assert err[100] / err[0] == pytest.approx(np.exp(-30.0 * 0.1), rel=0.1)
    assert err[-1] < 0.01 * err[0]
    assert np.linalg.norm(law.e1) < 0.05  # the pose is held (converging at rate K1) despite d


def test_lyapunov_function_decreases_without_disturbance():
    V, _, law = rigid_run(np.zeros(9), np.r_[0.02, -0.02, 0.01, 0.02, -0.02, 0.03], 400)
    assert np.all(np.diff(V[5:]) < 1e-12)  # V̇ = -e1ᵀK1e1 - e2ᵀK2e2 (after the first steps)
    assert V[-1] < 0.02 * V[0]


def test_bad_gain_is_config_error():
    kin, _, _ = jr2_kinematics("jr2")
    with pytest.raises(ConfigError, match="K3 must be > 0"):
        DoubleLoopLaw(kin, None, K3=0.0)


@pytest.fixture(scope="module")
def s4():
    out = {}
    for cond in ("ideal", "uncertain"):
        r = run_ssp("ssp/s4_double_loop", ssv=cond)
        assert r.status == "complete"
        out[cond] = r
    return out


@pytest.mark.slow
@pytest.mark.parametrize("cond", ["ideal", "uncertain"])
def test_s4_within_the_s3_design_limits(s4, cond):
    at = s4[cond].metrics["tracking"]["after_transient"]
    assert at["position"]["max_norm"] <= POS_LIMIT
    assert at["orientation"]["max_norm"] <= ORI_LIMIT


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured (27 s eight, h = 10 ms): uncertain/ideal RMS ratios "
                   "x 1.03, y 2.42, z 1.76 and roll 1.48, pitch 0.89, yaw 7.5: on our plant y and yaw "
                   "grow most (sensor noise on the base heading and the random EE force), not z and pitch")
def test_s4_z_and_pitch_errors_grow_most_under_model_error(s4):
    """Thesis 5.4: under uncertainty z (position) and pitch (orientation) grow most."""
    def rms(cond, part):
        return np.array(s4[cond].metrics["tracking"]["after_transient"][part]["rms"])

    gp = rms("uncertain", "position") / rms("ideal", "position")
    go = rms("uncertain", "orientation") / rms("ideal", "orientation")
    assert np.argmax(gp) == 2, gp
    assert np.argmax(go) == 1, go


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured (27 s eight, h = 10 ms, uncertain, after 3 s): position "
                   "RMS x/y/z 1.00/1.21/0.67 mm (y largest), orientation RMS roll/pitch/yaw 13.8/11.5/7.5 mrad "
                   "(roll largest); "
                   "the issue's wording of thesis 5.4 (z and pitch the largest components) does not hold")
def test_s4_z_and_pitch_are_the_largest_error_components(s4):
    at = s4["uncertain"].metrics["tracking"]["after_transient"]
    assert np.argmax(at["position"]["rms"]) == 2, at["position"]["rms"]
    assert np.argmax(at["orientation"]["rms"]) == 1, at["orientation"]["rms"]


@pytest.fixture(scope="module")
def s4_hifi_short():
    """ssp/s4_double_loop_hifi (rolling-disc plant, same gains), first 8 s of each set; the
    full runs: tools/fid_claims.py --plant hifi (docs/results_s3_s4.md)."""
    out = {}
    for cond in ("ideal", "uncertain"):
        r = run_ssp("ssp/s4_double_loop_hifi", ssv=cond, stop_time=8.0)
        assert r.status == "complete"
        out[cond] = r
    return out


@pytest.mark.slow
@pytest.mark.parametrize("cond", ["ideal", "uncertain"])
def test_s4_hifi_within_the_s3_design_limits(s4_hifi_short, cond):
    # measured (full 27 s): ideal 5.9 mm / 0.044 rad, uncertain 7.3 mm / 0.041 rad after 3 s
    at = s4_hifi_short[cond].metrics["tracking"]["after_transient"]
    assert at["position"]["max_norm"] <= POS_LIMIT
    assert at["orientation"]["max_norm"] <= ORI_LIMIT


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured (27 s eight, h = 10 ms, realistic_actuators: "
                   "joint limits, derating, 2 ms torque lag, one-sample delay): ideal max after 3 s 61.4 mm / "
                   "0.58 rad, beyond 0.15 m / 0.1 rad (uncertain 13.2 mm / 0.077 rad within); each stage alone "
                   "keeps uncertain within 4.1 mm / 0.041 rad, delay + lag together give 17.2 mm / 0.081 rad "
                   "there: the 10 ms delay with the torque lag, not one stage, takes the double loop out")
def test_s4_ideal_within_the_s3_design_limits_with_realistic_actuators():
    from mm_cosim.cosim.ssp import load_ssv

    act = {p.name: p.value for p in load_ssv("ssp/s4_double_loop/realistic_actuators.ssv").parameters}
    r = run_ssp("ssp/s4_double_loop", ssv="ideal", params=act)
    assert r.status == "complete"
    at = r.metrics["tracking"]["after_transient"]
    assert at["position"]["max_norm"] <= POS_LIMIT
    assert at["orientation"]["max_norm"] <= ORI_LIMIT
