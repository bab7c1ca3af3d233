"""S5: fault-tolerant control of the four-mecanum platform (thesis 4.2.5, 5.5) on our plants.

One set of gains for every case (Kp = 2, K_psi = 4, tau_h = 0.3 s). Claims of the thesis
as tests; the numbers beside Tables 5.5-5.7 are in docs/results_s5.md.
"""
import numpy as np
import pytest

from mm_cosim.control.ftc import (CONFIGS, PAIRS, FTCController, allocate_pi, allocate_wpi, config_matrix,
                                  diff_drive_reduction)
from mm_cosim.errors import ConfigError
from mm_cosim.faults.study import case_names, run_case

from mm_cosim.control.ftc import R0 as R, LX0 as LX, LY0 as LY  # noqa: E402  robots/data/ftc_platform.toml


def _rms(m):
    return float(np.hypot(m["rms_x"], m["rms_y"]))


# --------------------------------------------------------------------------- allocation algebra
def test_four_configurations_full_rank_and_square_o_layout_singular():
    for k in CONFIGS:
        assert np.linalg.matrix_rank(config_matrix(k, R, LX, LY)) == 3
    with pytest.raises(ConfigError, match="configuration 3 with aspect ratio ly/lx = 1 is singular"):
        config_matrix(3, R, LX, LX)
    for k in (1, 2, 4):  # only the O layout loses the yaw column at aspect ratio 1
        assert np.linalg.matrix_rank(config_matrix(k, R, LX, LX)) == 3
    blk = FTCController(config=3, lx=0.2, ly=0.2)
    with pytest.raises(ConfigError, match="singular"):
        blk.initialize(0.0)


def test_plant_takes_b_from_the_kinematics_not_from_the_controller():
    """A wrong B in the controller must not also be the plant's: both import it from
    mm_cosim.kinematics.mecanum (control.ftc re-exports the old names)."""
    import ast
    import pathlib

    from mm_cosim.kinematics import mecanum

    assert CONFIGS is mecanum.CONFIGS and config_matrix is mecanum.config_matrix
    src = pathlib.Path(__file__).resolve().parents[1] / "plant_models" / "ftc_platform.py"
    mods = {n.module for n in ast.walk(ast.parse(src.read_text())) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name for n in ast.walk(ast.parse(src.read_text())) if isinstance(n, ast.Import) for a in n.names}
    assert "mm_cosim.kinematics.mecanum" in mods
    assert not any(m and m.startswith("mm_cosim.control") for m in mods), mods
    # configuration 1 is the standard "X" layout of the module docstring
    k = LX + LY
    np.testing.assert_allclose(config_matrix(1, R, LX, LY),
                               np.array([[1, -1, -k], [1, 1, k], [1, 1, -k], [1, -1, k]]) / R, atol=1e-12)


def test_weighted_inverse_is_exact_on_a_stopped_wheel_and_reduced_b_is_not():
    rng = np.random.default_rng(0)
    for k in CONFIGS:
        B = config_matrix(k, R, LX, LY)
        Bth = np.linalg.pinv(B)  # the plant's wheel -> twist map (least squares over 4 wheels)
        for f in range(4):
            xi = rng.normal(size=3)
            h = np.ones(4)
            h[f] = 0
            live = [i for i in range(4) if i != f]
            w = allocate_wpi(B, xi, h)
            assert w[f] == 0 and np.allclose(Bth @ w, xi)
            # the other reading of "inverse of the reduced B" is the same numbers
            np.testing.assert_allclose(np.linalg.solve(Bth[:, live], xi), w[live], atol=1e-12)
            wp = allocate_pi(B, xi, h < 0.5)
            assert wp[f] == 0 and np.linalg.norm(Bth @ wp - xi) > 1e-3 * np.linalg.norm(xi)


def test_differential_drive_reduction_every_pair_and_configuration():
    for k in CONFIGS:
        B = config_matrix(k, R, LX, LY)
        for pair in PAIRS:
            live = tuple(i - 1 for i in pair)
            dd = diff_drive_reduction(B, live)
            C, d, Q, e = dd["C"], dd["d"], dd["Q"], dd["e"]
            # translation along d and rotation about Q are realisable by the two live wheels
            for xi in (np.array([d[0], d[1], 0.0]), np.array([Q[1], -Q[0], 1.0])):
                np.testing.assert_allclose(C @ dd["Cpinv"] @ xi, xi, atol=1e-9)
            np.testing.assert_allclose(Q + e * d, 0.0, atol=1e-12)  # origin = Q + e d
            if k in (1, 3) and pair in ((1, 4), (2, 3)):
                assert abs(e) < 1e-12  # X and O layouts, diagonal pairs: the unicycle point is the centre


# --------------------------------------------------------------------------- closed loop
def test_kinematic_law_error_decays_like_exp_minus_kp_t():
    r = run_case("nofault", stop_time=3.0, **{"plant.x0": 0.3, "plant.y0": -0.2, "plant.psi0": 0.2})
    e = r["traj.eta_d"] - r["plant.eta"]
    n = np.linalg.norm(e, axis=1)
    assert np.all(np.diff(n[5:]) < 0)  # Lyapunov V = |e|^2/2 decreases (after the loop latency)
    ratio = n[100] / n[0]  # 1 s, Kp = 2: exp(-2) = 0.135, plus the 3-step Jacobi latency
    assert 0.12 < ratio < 0.17, ratio


@pytest.fixture(scope="module")
def one_fault():
    return {n: run_case(n)["metrics"] for n in case_names() if n.startswith("onefault")}


@pytest.mark.parametrize("act", [1, 2, 3, 4])
def test_table_5_5_wpi_small_and_smaller_than_reduced_inverse(one_fault, act):
    wpi, pi = one_fault[f"onefault_wpi_a{act}"], one_fault[f"onefault_pi_a{act}"]
    assert wpi["rms_x"] <= 0.02 and wpi["rms_y"] <= 0.02, wpi
    # thesis: the plain inverse is 2-20x larger (0.011..0.135 m vs 0.006/0.008 m)
    assert _rms(pi) > 2.0 * _rms(wpi), (pi, wpi)


def test_wpi_moves_the_load_without_a_jump(one_fault):
    """Bounded live-wheel rate at the fault: rim acceleration <= 2.5 m/s² and at most a tenth of
    what the same allocation does with an unfiltered health switch (tau_h = 0)."""
    switched = run_case("onefault_wpi_a1", stop_time=22.0, **{"ctrl.tau_h": 0.0})["metrics"]
    for act in range(1, 5):
        m = one_fault[f"onefault_wpi_a{act}"]
        assert m["peak_rate_at_fault"] * R <= 2.5
        assert m["peak_rate_at_fault"] <= 0.1 * switched["peak_rate_at_fault"], (m, switched)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (kinematic plant, h = 10 ms, fault at 20 s): peak live-wheel command rate in [19, 23] s "
    "with the reduced-B inverse (PI) 11.0/11.9/22.4/24.0 rad/s^2 for actuators 1-4, with the WPI "
    "13.6/14.4/23.8/25.7 rad/s^2 (0.7 before the fault for both): the PI's live wheels keep their "
    "commands at the fault (the dead wheel is simply dropped) and only the feedback reacts, so it "
    "is no more abrupt than the WPI"))
def test_pi_gives_an_abrupt_jump_in_wheel_speeds(one_fault):
    """Thesis 5.5: with the plain inverse the remaining wheel speeds jump at the fault (the
    WPI moves the load smoothly): PI peak rate at least twice the WPI's, for every actuator."""
    ratio = {a: one_fault[f"onefault_pi_a{a}"]["peak_rate_at_fault"] / one_fault[f"onefault_wpi_a{a}"][
        "peak_rate_at_fault"] for a in range(1, 5)}
    assert all(r >= 2.0 for r in ratio.values()), ratio


def test_no_jump_metric_takes_the_fault_time_from_the_scenario():
    """A fault at 8 s (not the one-fault cases' 20 s): the metric's window follows it."""
    from mm_cosim.faults.study import _scenario, case, fault_time

    c = case("onefault_wpi_a2", **{"inj.scenario": _scenario([2], 8.0)})
    assert fault_time(c) == 8.0 and fault_time(case("nofault")) is None
    m = run_case(c, stop_time=12.0, **{"ctrl.tau_h": 0.0})["metrics"]
    # the unfiltered health switch jumps at 8 s: the window [7, 11] s sees it, "before" ends at 7 s
    assert m["peak_rate_at_fault"] > 20 * m["peak_rate_before"], m


def test_detector_finds_the_dead_wheel_and_wpi_still_tracks():
    r = run_case("onefault_wpi_a1", **{"ctrl.health_source": "detector"})
    t, mode = r["time"], r["ctrl.mode"][:, 0]
    t_det = t[np.argmax(mode > 0)]
    assert np.all(mode[t < 20.0] == 0) and 20.0 < t_det <= 20.0 + 0.1 + 0.06  # det_time + latency
    assert np.all(mode[t >= t_det] == 1)
    assert r["metrics"]["rms_x"] <= 0.02 and r["metrics"]["rms_y"] <= 0.02


@pytest.mark.slow
def test_table_5_5_on_the_exudyn_dynamic_plant():
    pi = run_case("onefault_pi_a1", plant="dynamic", stop_time=30.0)["metrics"]
    wpi = run_case("onefault_wpi_a1", plant="dynamic", stop_time=30.0)["metrics"]
    assert wpi["rms_x"] <= 0.02 and wpi["rms_y"] <= 0.02, wpi
    assert _rms(pi) > 2.0 * _rms(wpi), (pi, wpi)


# --------------------------------------------------------------------------- two faults
@pytest.fixture(scope="module")
def two_fault():
    out = {}
    for n in case_names():
        if n.startswith("twofault_setpoint"):
            out[n] = run_case(n, h=0.05)["metrics"]  # slow set-point dynamics: a coarse step suffices
        elif n.startswith("twofault_circle"):
            out[n] = run_case(n, h=0.02)["metrics"]
    return out


def test_two_faults_set_point_within_7_percent_in_most_cases(two_fault):
    tol = {n: m["goal_tolerance_pct"] for n, m in two_fault.items() if "setpoint" in n}
    assert len(tol) == 24
    ok = [n for n, v in tol.items() if v <= 7.0]
    assert len(ok) >= 18, tol  # "most": at least three quarters


def test_two_faults_circle_a_few_cm_in_most_decimetres_in_a_few(two_fault):
    rms = {n: _rms(m) for n, m in two_fault.items() if "circle" in n}
    assert len(rms) == 24
    assert sum(v <= 0.05 for v in rms.values()) >= 18, rms
    assert max(rms.values()) < 1.0, rms  # the bad cases stay at decimetres


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured: configuration 3, diagonal failure FL+RR, circle, h = 0.02 s: radius drift over the second "
    "half -0.0000 m for ly/lx = 0.8 and -0.0000 m for 1.2 (RMS 0.0026/0.0031 m both) on the kinematic plant; "
    "Exudyn plant -0.0009 m for both (RMS 0.012/0.015 m), and +0.217 m at 0.95 (RMS 0.36 m, yaw authority "
    "nearly lost): the effect is symmetric in ly/lx - 1, the exact differential-drive reduction does not "
    "spiral in below 1 and out above 1"))
def test_fig_5_19_aspect_ratio_spirals_in_below_one_out_above():
    drift = {}
    for ar in (0.8, 1.2):
        ly = LX * ar
        drift[ar] = run_case("twofault_circle_c3_a14", h=0.02, **{"ctrl.ly": ly, "plant.ly": ly})["metrics"][
            "radius_drift"]
    assert drift[0.8] < -0.01 and drift[1.2] > 0.01, drift


def test_fig_5_19_aspect_ratio_one_is_a_clear_error():
    with pytest.raises(ConfigError, match="aspect ratio ly/lx = 1 is singular"):
        run_case("twofault_circle_c3_a14", stop_time=1.0, **{"ctrl.ly": LX, "plant.ly": LX})


def test_unknown_case_names_are_config_errors():
    with pytest.raises(ConfigError, match="unknown S5 case 'onefault_wpi_a5'"):
        run_case("onefault_wpi_a5")
    with pytest.raises(ConfigError, match="needs actuators i < j"):
        run_case("twofault_circle_c1_a21")
