"""S3 claims (thesis 5.3, Table 5.4) on our JR2 plant, through the master and real FMUs:
ssp/s3_jplus (k = 5) vs ssp/s3_resolved (Λ = 3), four shapes, one set of gains.

Budget: 8 runs of 27 s at h = 10 ms (plant 1 ms internal steps) + a 5-point Λ sweep of 3 s.
"""
import numpy as np
import pytest

from mm_cosim.cosim import run_ssp

SHAPES = ("eight", "infinity", "circle", "square")
R_MIN = 0.705  # ssp/s3_resolved ctrl.R_min (dexterous_r_min of the JR2, rounded)
POS_LIMIT, ORI_LIMIT = 0.15, 0.1  # design limits (m, rad), thesis 5.3

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs():
    out = {}
    for ctrl in ("jplus", "resolved"):
        for shape in SHAPES:
            r = run_ssp(f"ssp/s3_{ctrl}", ssv=shape)
            assert r.status == "complete"
            out[ctrl, shape] = r.metrics
    return out


def rms_norm(m, part="position"):
    return m["tracking"]["after_transient"][part]["rms_norm"]


@pytest.mark.parametrize("ctrl", ["jplus", "resolved"])
def test_both_stay_within_design_limits_after_the_transient(runs, ctrl):
    for shape in SHAPES:
        at = runs[ctrl, shape]["tracking"]["after_transient"]
        assert at["position"]["max_norm"] <= POS_LIMIT, (ctrl, shape)
        assert at["orientation"]["max_norm"] <= ORI_LIMIT, (ctrl, shape)


def test_position_rms_of_both_within_factor_2_5(runs):
    for shape in SHAPES:
        a, b = rms_norm(runs["jplus", shape]), rms_norm(runs["resolved", shape])
        assert max(a, b) / min(a, b) <= 2.5, (shape, a, b)


def test_resolved_motion_has_the_larger_initial_transient(runs):
    for shape in SHAPES:
        j = runs["jplus", shape]["tracking"]["position"]["max_norm"]
        r = runs["resolved", shape]["tracking"]["position"]["max_norm"]
        assert r > 3 * j, (shape, j, r)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured (27 s runs, h = 10 ms, after 3 s): resolved orientation "
                   "RMS-norm 3.28/2.57/1.67/2.00 mrad vs J+ 0.55/0.68/0.39/0.60 mrad (eight/infinity/circle/square); on our plant the resolved law "
                   "rotates the vehicle and the wrist compensates with its slower drive, while J+ "
                   "controls the EE orientation directly (Table 5.4 has resolved lower)")
def test_resolved_motion_orientation_rms_lower_than_jplus(runs):
    for shape in SHAPES:
        assert rms_norm(runs["resolved", shape], "orientation") < rms_norm(runs["jplus", shape], "orientation")


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured: minimum EE-vehicle distance 0.7049 m on all four "
                   "shapes vs R_min = 0.705 m, i.e. 0.1 mm inside, during the initial transient: the "
                   "vehicle is resolved exactly R_min behind the EE *target* and the real EE lags it")
def test_resolved_motion_never_brings_the_ee_inside_r_min(runs):
    for shape in SHAPES:
        assert runs["resolved", shape]["min_ee_vehicle_distance"] >= R_MIN, shape


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured: J+ minimum horizontal EE-vehicle distance 0.788 "
                   "(infinity) .. 0.836 m (circle), all above R_min = 0.705 m: the minimum-norm J+ "
                   "moves the base for almost all of the translation, so the arm stays near home "
                   "(0.839 m) on these shapes")
def test_jplus_brings_the_ee_inside_r_min_on_some_trajectory(runs):
    assert min(runs["jplus", s]["min_ee_vehicle_distance"] for s in SHAPES) < R_MIN


LAMS = (2.0, 4.0, 6.0, 8.0, 10.0)


@pytest.fixture(scope="module")
def sweep():
    """Λ = 2..10 on the cubic set, first 3 s (the resolved initial transient): time until the
    EE position error stays below 2 mm, peak wheel and joint speeds."""
    t_conv, peak_w, peak_q = [], [], []
    for lam in LAMS:
        r = run_ssp("ssp/s3_resolved", ssv="cubic", params={"ctrl.lam": lam}, stop_time=3.0)
        c = r.columns
        e = np.linalg.norm(np.stack([c[f"traj.pose_d[{i}]"] - c[f"plant.ee_pose[{i}]"] for i in (1, 2, 3)]),
                           axis=0)
        above = np.nonzero(e > 0.002)[0]
        t_conv.append(float(c["time"][above[-1]]) if len(above) else 0.0)
        peak_w.append(r.metrics["peak_wheel_speed"])
        peak_q.append(r.metrics["peak_joint_speed"])
    return np.array(t_conv), np.array(peak_w), np.array(peak_q)


def test_lambda_sweep_2_to_8_faster_convergence_higher_peak_speeds(sweep):
    t_conv, peak_w, peak_q = (x[:4] for x in sweep)
    assert np.all(np.diff(t_conv) < 0), t_conv
    assert np.all(np.diff(peak_w) > 0), peak_w
    assert np.all(np.diff(peak_q) > 0), peak_q


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured: 2 mm convergence times 1.45, 0.86, 0.63, 0.48, 0.62 s and "
                   "peak joint speeds 0.95, 2.98, 4.37, 4.484, 4.478 rad/s for Λ = 2, 4, 6, 8, 10: at Λ = 10 "
                   "the drives' speed limits and lag give an overshoot, so the trend stops at Λ = 8")
def test_lambda_sweep_2_to_10_monotone(sweep):
    t_conv, peak_w, peak_q = sweep
    assert np.all(np.diff(t_conv) < 0) and np.all(np.diff(peak_w) > 0) and np.all(np.diff(peak_q) > 0)


# --- the same laws and gains on the rolling-disc plant (ssp/*_hifi, written by ssp/hifi_generate.py)
# and with the realistic actuator set: the eight only, first 8 s (1 s hold, the initial transient,
# 4 s of the path), the claims such a run can check. The full set on both plants:
# tools/fid_claims.py (docs/results_s3_s4.md).
SHORT = 8.0


def _actuators(system):
    from mm_cosim.cosim.ssp import load_ssv

    return {p.name: p.value for p in load_ssv(f"ssp/{system}/realistic_actuators.ssv").parameters}


@pytest.fixture(scope="module")
def short_runs():
    out = {}
    for variant in ("hifi", "actuators"):
        for ctrl in ("jplus", "resolved"):
            system = f"s3_{ctrl}_hifi" if variant == "hifi" else f"s3_{ctrl}"
            params = _actuators(system) if variant == "actuators" else None
            r = run_ssp(f"ssp/{system}", ssv="eight", params=params, stop_time=SHORT)
            assert r.status == "complete"
            out[variant, ctrl] = r.metrics
    return out


@pytest.mark.parametrize("variant", ["hifi", "actuators"])
@pytest.mark.parametrize("ctrl", ["jplus", "resolved"])
def test_short_eight_within_design_limits_after_the_transient(short_runs, variant, ctrl):
    # measured (full 27 s, four shapes, tools/fid_claims.py): hifi worst 9.0 mm / 9.2 mrad
    at = short_runs[variant, ctrl]["tracking"]["after_transient"]
    assert at["position"]["max_norm"] <= POS_LIMIT
    assert at["orientation"]["max_norm"] <= ORI_LIMIT


@pytest.mark.parametrize("variant", ["hifi", "actuators"])
def test_short_eight_resolved_motion_has_the_larger_initial_transient(short_runs, variant):
    j = short_runs[variant, "jplus"]["tracking"]["position"]["max_norm"]
    r = short_runs[variant, "resolved"]["tracking"]["position"]["max_norm"]
    assert r > 3 * j, (j, r)


def test_hifi_resolved_motion_never_brings_the_ee_inside_r_min(short_runs):
    """Holds on the rolling-disc plant (minimum 0.7057-0.7058 m on the four full shapes), not on
    the reduced one (0.7049 m, the strict xfail above); the minimum falls in the first seconds."""
    assert short_runs["hifi", "resolved"]["min_ee_vehicle_distance"] >= R_MIN


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured (27 s, h = 10 ms, realistic_actuators): "
                   "resolved-motion orientation max after 3 s 0.63 rad on the circle (1.27 rad on the square; "
                   "eight 9.1, infinity 8.4 mrad): its IK turns wrist 3 to 211 deg (square 248 deg), past the "
                   "AUBO-i5's +-175 deg, and the drive's software limit stops it there; J+ stays within limits")
def test_resolved_motion_within_design_limits_with_joint_limits_on_the_circle():
    system = "s3_resolved"
    r = run_ssp(f"ssp/{system}", ssv="circle", params=_actuators(system))
    assert r.status == "complete"
    assert r.metrics["tracking"]["after_transient"]["orientation"]["max_norm"] <= ORI_LIMIT
