"""S5 on the rolling-disc FTC platform (plant_models/ftc_platform_hifi.py, block ftc_platform_plant_hifi).

The plant, its free-rolling directions against the kinematic B, its drives, and one S5 case with
its claim bound; the whole claim set is tools/fid_s5_hifi.py (numbers in docs/results_s5.md).
"""
import numpy as np
import pytest

from mm_cosim.faults.study import run_case
from mm_cosim.kinematics.mecanum import CONFIGS
from plant_models.ftc_platform import FTCPlatformDynamic
from plant_models.ftc_platform_hifi import FTCPlatformHifi
from plant_models.hifi import HIFI_PARAMS


def _run(b, n, h=0.01):
    for k in range(n):
        b.do_step(k * h, h)


def test_ports_and_params_are_the_ftc_plants_plus_the_contact():
    assert [(p.name, p.size, p.unit) for p in FTCPlatformHifi.INPUTS] == \
        [(p.name, p.size, p.unit) for p in FTCPlatformDynamic.INPUTS]
    assert [(p.name, p.size) for p in FTCPlatformHifi.OUTPUTS] == [(p.name, p.size) for p in FTCPlatformDynamic.OUTPUTS]
    names = {p.name for p in FTCPlatformHifi.PARAMETERS}
    assert names == {p.name for p in FTCPlatformDynamic.PARAMETERS} | {p.name for p in HIFI_PARAMS}
    for cfg in (1, 2, 3, 4):
        b = FTCPlatformHifi(config=cfg)
        b.initialize(0.0)
        np.testing.assert_array_equal(b.spec.roller_angles, np.deg2rad(CONFIGS[cfg]))


@pytest.mark.parametrize("cfg", [1, 2, 3, 4])
def test_low_speed_twist_is_b_plus_w_in_every_configuration(cfg):
    """Slip-free traction (low speed, no body friction): the twist approaches B⁺ w = xi for
    wheel speeds w = B xi, so the rollers' free directions are those of the kinematic model.
    Tolerance 1 % of |xi|_inf after 3 s; configuration 3 (the O layout) 10 %: its yaw authority
    comes from lx - ly = 12.5 mm, so its yaw mode is slow (1.2 kg.m2 of platform yaw inertia per
    wheel against Kp_drive = 0.2 N.m.s/rad) and still settling at 3 s (8 %, yaw 0.108 for 0.1 rad/s)."""
    b = FTCPlatformHifi(config=cfg, friction=0.0)
    b.initialize(0.0)
    xi = np.array([0.03, -0.02, 0.1])
    w = b.B @ xi
    np.testing.assert_allclose(b.Bp @ w, xi, atol=1e-12)
    b.u["wheel_cmd"][:] = w
    _run(b, 300)
    err = np.abs(b.y["xi"] - xi).max() / np.abs(xi).max()
    assert err <= (0.10 if cfg == 3 else 0.01), (b.y["xi"], xi, err)
    # a wrong roller angle (configuration 1 <-> 3 swap the signs) would not track: the plant moved
    assert np.linalg.norm(b.y["eta"][:2]) > 0.08


def test_dead_wheel_is_held_by_its_drive_and_torque_mode_at_rest():
    b = FTCPlatformHifi(config=3)
    b.initialize(0.0)
    xi = np.array([0.15, 0.0, 0.0])
    b.u["wheel_cmd"][:] = b.B @ xi
    b.u["wheel_cmd"][0] = 0.0  # the injector's "dead" on wheel_cmd[1]
    _run(b, 200)
    # held: at rest after the start transient (it creeps 0.16 rad while the drive's integral builds up)
    assert abs(b.y["wheel_speed"][0]) < 0.05, b.y["wheel_speed"]
    assert abs(b.y["wheel_angle"][0]) < 0.3, b.y["wheel_angle"]
    assert b.y["eta"][0] > 0.05  # the three live wheels still drive it
    t = FTCPlatformHifi(actuator_mode="torque")
    t.initialize(0.0)
    _run(t, 50)
    assert np.abs(t.y["xi"]).max() < 1e-6 and np.abs(t.y["wheel_speed"]).max() < 1e-5


def test_aspect_ratio_one_in_configuration_3_is_a_clear_error():
    from mm_cosim.errors import ConfigError

    b = FTCPlatformHifi(config=3, ly=FTCPlatformHifi(config=3).p["lx"])
    with pytest.raises(ConfigError, match="aspect ratio ly/lx = 1 is singular"):
        b.initialize(0.0)


def test_payload_and_state_roundtrip():
    b = FTCPlatformHifi(config=1)
    b.initialize(0.0)
    b.u["wheel_cmd"][:] = b.B @ np.array([0.1, 0.05, 0.2])
    _run(b, 20)
    z0 = b.model.q()[2]
    b.u["payload_mass"][:] = 5.0
    _run(b, 20)
    # the payload sits on the chassis (not on a wheel): the four contacts sink together
    assert b.model.q()[2] < z0 - 0.5 * 5.0 * 9.81 / (4 * b.p["contact_stiffness"])
    st = b.get_state()
    _run(b, 10)
    y1 = {k: v.copy() for k, v in b.y.items()}
    b.set_state(st)
    np.testing.assert_array_equal(b.model.q(), st["q"])
    np.testing.assert_array_equal(b.model.qd(), st["qd"])
    assert b.integral == st["integral"] and b.y["xi"].tolist() == st["y"]["xi"]
    _run(b, 10)
    # the replay starts from the same coordinates, rates, contact data and integrals, but the
    # implicit solver's algorithmic accelerations and its kept Newton Jacobian are not part of the
    # state (as for the JR2 hifi plant): right after a payload step the replay's twist differs by
    # ~0.01 m/s, rad/s (measured 0.0115 yaw rate; the wheels, in a stick-slip transient after the
    # payload step, by up to 1 rad/s), not bit for bit
    np.testing.assert_allclose(b.y["xi"], y1["xi"], rtol=0, atol=0.03)
    np.testing.assert_allclose(b.y["eta"], y1["eta"], rtol=0, atol=1e-3)


def test_study_plant_names():
    from mm_cosim.errors import ConfigError
    from mm_cosim.faults.study import PLANT_BLOCKS, PLANTS, plant_class

    assert plant_class("hifi") is FTCPlatformHifi and set(PLANT_BLOCKS) == set(PLANTS)
    with pytest.raises(ConfigError, match="unknown S5 plant 'exact'; valid: kinematic, dynamic, hifi"):
        run_case("nofault", plant="exact", stop_time=0.1)


def test_faults_summary_cli_runs_on_the_hifi_plant(tmp_path):
    """``mm-cosim faults summary --plant hifi``: the CLI's choices are the study's plants."""
    import json

    from mm_cosim.cli.main import main
    from mm_cosim.cli.cmd_faults import PLANT_CHOICES
    from mm_cosim.faults.study import PLANTS

    assert PLANT_CHOICES == PLANTS
    rows = tmp_path / "rows.json"
    assert main(["faults", "summary", "--plant", "hifi", "--cases", "nofault", "-o", str(rows), "-q"]) == 0
    (row,) = json.loads(rows.read_text())
    assert row["case"] == "nofault" and row["rms_x"] <= 0.005, row


def test_one_fault_on_the_hifi_plant_tracks_before_the_fault():
    """nofault and the first 20 s of a one-fault case: the circle within the design limits
    (ours on the Exudyn dynamic plant: RMS 0.0009/0.0005 m; bound 0.02 m as Table 5.5's test)."""
    m = run_case("nofault", plant="hifi", stop_time=20.0)["metrics"]
    assert m["rms_x"] <= 0.005 and m["rms_y"] <= 0.005, m
    assert m["peak_wheel_speed"] <= 20.0, m


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (hifi plant, h = 10 ms, 1 ms implicit steps, FL dead from 20 s, configuration 3): WPI RMS "
    "0.0875/0.5496 m (thesis 0.006/0.008, bound 0.02), max error 1.29 m: the dead wheel is held by its drive, and "
    "a held mecanum wheel on a dry-friction contact slides along its roller axis at mu N (~23 N); only the other "
    "wheel of the same roller direction can push against it, with at most mu N, so the platform cannot follow the "
    "circle along that direction (after the fault 0.10 m/s along x, 0.0007 m/s along y); the live wheels run at "
    "12-20 rad/s and slip. The kinematic and the viscous-slip dynamic plant let a held wheel drag at little cost"))
def test_table_5_5_wpi_bound_on_the_hifi_plant():
    m = run_case("onefault_wpi_a1", plant="hifi")["metrics"]
    assert m["rms_x"] <= 0.02 and m["rms_y"] <= 0.02, m


def test_a_free_wheeling_failed_drive_rolls_with_the_platform_and_the_reduced_inverse_is_exact():
    """The what-if of tools/fid_s5_hifi.py --free-wheel: the failed drive gives no torque, the
    wheel rolls with the platform (speed B_1 xi, not 0), and the reduced-B inverse, which assumes
    exactly that, tracks the circle as without a fault (full run: RMS 0.0008/0.0006 m)."""
    from mm_cosim.faults.study import CONNECTIONS, RECORD, case, case_metrics, make_blocks, run_blocks

    b = FTCPlatformHifi(config=3)
    b.free_after = {0: 0.0}
    b.initialize(0.0)
    xi = np.array([0.15, 0.0, 0.0])
    b.u["wheel_cmd"][:] = b.B @ xi
    b.u["wheel_cmd"][0] = 0.0
    _run(b, 200)
    np.testing.assert_allclose(b.y["wheel_speed"], b.B @ xi, rtol=0.02)
    c = case("onefault_pi_a1")
    blocks = make_blocks(c, "hifi")
    blocks["plant"].free_after = {0: 20.0}
    r = run_blocks(blocks, CONNECTIONS, 0.0, 0.01, 2500, RECORD)
    m = case_metrics(r, c)
    assert m["rms_x"] <= 0.002 and m["rms_y"] <= 0.002, m
    assert abs(r["plant.wheel_speed"][-1, 0]) > 1.0  # the failed wheel rolls, it is not held


# The S5 claims below need all 24 two-fault cases (tools/fid_s5_hifi.py, docs/results_s5.md: set-point 7/24
# within 7 %, circle 3/24 below 5 cm on this plant); the suite checks one case of each that the kinematic
# plant passes, so the failure stays visible with its numbers.
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (hifi plant, h = 10 ms, configuration 3, rear wheels a3+a4 failed, set-point (0,0) -> (10,10) m, "
    "50 s): 91.3 % of the distance left at the end (kinematic plant 0.09 %); over all 24 cases 7/24 within 7 % "
    "(the claim needs most): two held wheels sliding on dry friction at mu N brake the platform"))
def test_two_fault_set_point_within_7_percent_on_the_hifi_plant():
    m = run_case("twofault_setpoint_c3_a34", plant="hifi")["metrics"]
    assert m["goal_tolerance_pct"] <= 7.0, m


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (hifi plant, h = 10 ms, configuration 3, rear wheels a3+a4 failed, circle): RMS 1.21/1.13 m, "
    "final error 1.05 m (kinematic plant: a few cm); over all 24 cases 3/24 below 5 cm, max 1.84 m"))
def test_two_fault_circle_a_few_cm_on_the_hifi_plant():
    m = run_case("twofault_circle_c3_a34", plant="hifi")["metrics"]
    assert float(np.hypot(m["rms_x"], m["rms_y"])) <= 0.05, m


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (hifi plant, FL dead from 20 s, health from the detector): every wheel declared failed at 0.22 s, "
    "in the start transient (the wheels lag their first command by up to 3.9 rad/s, threshold 0.5 rad/s for "
    "0.1 s; Kp_drive = 0.2 N.m.s/rad accelerates the platform through the contacts); RMS 0.71/1.22 m"))
def test_detector_finds_the_dead_wheel_on_the_hifi_plant():
    r = run_case("onefault_wpi_a1", plant="hifi", **{"ctrl.health_source": "detector"})
    t, mode = r["time"], r["ctrl.mode"][:, 0]
    assert np.all(mode[t < 20.0] == 0), f"detector switched at {t[np.argmax(mode > 0)]:.2f} s"
    t_det = t[np.argmax(mode > 0)]
    assert 20.0 < t_det <= 20.0 + 0.1 + 0.06 and r["metrics"]["rms_x"] <= 0.02 and r["metrics"]["rms_y"] <= 0.02


def test_wpi_moves_the_load_without_a_jump_on_the_hifi_plant():
    """As tests/test_ftc.py on the kinematic plant, actuator 1: the live-wheel rate at the fault stays
    at a rim acceleration <= 2.5 m/s² and at most a tenth of an unfiltered health switch's (tau_h = 0).
    Measured here: 4.9-7.2 rad/s² for actuators 1-4 (rim <= 0.36 m/s²), the unfiltered switch 316 rad/s²."""
    from plant_models.ftc_platform import ROBOT

    m = run_case("onefault_wpi_a1", plant="hifi", stop_time=22.0)["metrics"]
    switched = run_case("onefault_wpi_a1", plant="hifi", stop_time=22.0, **{"ctrl.tau_h": 0.0})["metrics"]
    assert m["peak_rate_at_fault"] * ROBOT.wheels.radius <= 2.5, m
    assert m["peak_rate_at_fault"] <= 0.1 * switched["peak_rate_at_fault"], (m, switched)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (hifi plant, h = 10 ms, configuration 3): the reduced-B inverse's peak live-wheel rate at the fault "
    "2.8/2.3/3.1/7.4 rad/s^2 for actuators 1-4, 0.45-1.03x the WPI's: no abrupt jump with the plain inverse either"))
def test_pi_gives_an_abrupt_jump_in_wheel_speeds_on_the_hifi_plant():
    pi = run_case("onefault_pi_a1", plant="hifi", stop_time=22.0)["metrics"]
    wpi = run_case("onefault_wpi_a1", plant="hifi", stop_time=22.0)["metrics"]
    assert pi["peak_rate_at_fault"] >= 2.0 * wpi["peak_rate_at_fault"], (pi, wpi)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (hifi plant, configuration 3, diagonal failure FL+RR, circle, h = 0.02 s): radius drift over the "
    "second half +0.0038 m for ly/lx = 0.8 and +0.0118 m for 1.2 (RMS 0.030 and 0.023 m): no spiral in below 1"))
def test_fig_5_19_aspect_ratio_spirals_in_below_one_out_above_on_the_hifi_plant():
    from plant_models.ftc_platform import ROBOT

    lx = ROBOT.wheels.lx
    drift = {}
    for ar in (0.8, 1.2):
        ly = lx * ar
        drift[ar] = run_case("twofault_circle_c3_a14", plant="hifi", h=0.02,
                             **{"ctrl.ly": ly, "plant.ly": ly})["metrics"]["radius_drift"]
    assert drift[0.8] < -0.01 and drift[1.2] > 0.01, drift
