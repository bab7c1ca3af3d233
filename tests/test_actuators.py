"""Actuator options of the mobile-manipulator plants (plant_models/actuators.py): every stage
off by default, each stage doing what its docstring says on the real JR2-3R Exudyn plant,
the values recorded in the manifest of a master run."""
import math

import numpy as np
import pytest

from plant_models.actuators import ActuatorModel
from plant_models.jr2_3r import JR23RPlant

H = 0.002


def _plant(**p):
    b = JR23RPlant(gravity=0.0, friction_factor=0.0, **p)  # only the commanded torques act
    b.initialize(0.0)
    return b


def _drive(b, joint_torque, steps, wheel=(0.0,) * 4):
    qs, rates = [], []
    for k in range(steps):
        b.u["joint_cmd"][:] = joint_torque
        b.u["wheel_cmd"][:] = wheel
        b.do_step(k * H, H)
        qs.append(b.y["eta"][3:].copy())
        rates.append(b.y["xi"][3:].copy())
    return np.array(qs), np.array(rates)


def test_all_stages_off_by_default():
    b = _plant()
    assert b._act is None
    assert all(not v or (isinstance(v, (int, float)) and v <= 0)
               for k, v in b.p.items() if k.startswith("act_") and k not in ("act_kt_wheel", "act_kt_joint",
                                                                               "act_limit_stiffness",
                                                                               "act_limit_damping"))


def test_joint_position_limit_stops_the_joint():
    upper = float(JR23RPlant.spec().joint_upper[0])  # AUBO-i5: +175 deg
    free, _ = _drive(_plant(), [30.0, 0.0, 0.0], 2500)
    assert free[-1, 0] > upper + 0.5  # without limits the base joint spins past 175 deg
    k = 2000.0
    held, _ = _drive(_plant(act_joint_limits=True, act_limit_stiffness=k), [30.0, 0.0, 0.0], 2500)
    # the stop absorbs the kinetic energy gathered over 175 deg (at most 30 N m * upper):
    # penetration <= sqrt(2 E / k) + 30 / k; then the joint rests where k (q - q_lim) = 30 N m
    assert held[:, 0].max() < upper + math.sqrt(2 * 30.0 * upper / k) + 30.0 / k
    assert held[-1, 0] == pytest.approx(upper + 30.0 / k, abs=2e-3)


def test_speed_derating_is_the_torque_speed_line():
    a = _model(act_speed_derating=True)  # tmax 100 N m, w_max 10 rad/s (see _model)
    y = _y()
    y["wheel_speed"][:] = [5.0, 5.0, -5.0, 12.0]
    y["xi"][3:] = [2.5, -7.5, 0.0]
    cmd = np.array([80.0, -80.0, 80.0, 80.0, 80.0, -80.0, 80.0])
    a.command(cmd, y, H)
    # pushing in the direction of motion: limited to 100 (1 - |w| / 10); braking: unchanged
    np.testing.assert_allclose(cmd, [50.0, -80.0, 80.0, 0.0, 75.0, -25.0, 80.0])


def test_current_saturation():
    _, free = _drive(_plant(), [30.0, 0.0, 0.0], 5)
    _, sat = _drive(_plant(act_kt_joint=2.0, act_current_max_joint=5.0), [30.0, 0.0, 0.0], 5)
    # 10 N m instead of 30 N m: one third of the start acceleration (no gravity, no friction)
    np.testing.assert_allclose(sat[-1, 0] / free[-1, 0], 1.0 / 3.0, rtol=0.02)


def _y(n=3):
    return {"eta": np.zeros(3 + n), "xi": np.zeros(3 + n), "wheel_speed": np.zeros(4),
            "eta_meas": np.zeros(3 + n), "xi_meas": np.zeros(3 + n)}


def _model(**over):
    p = dict(act_joint_limits=False, act_limit_stiffness=2000.0, act_limit_damping=100.0,
             act_speed_derating=False, act_kt_wheel=1.0, act_current_max_wheel=-1.0, act_kt_joint=1.0,
             act_current_max_joint=-1.0, act_torque_lag=0.0, act_sample_time=0.0, act_delay_samples=0,
             act_encoder_cpr=0)
    p.update(over)
    return ActuatorModel(p, JR23RPlant.spec(), 3, np.full(7, 100.0), np.full(7, 10.0), False)


def test_zero_order_hold_and_one_sample_delay():
    a = _model(act_sample_time=5 * H, act_delay_samples=1)
    out = []
    for k in range(20):
        cmd = np.full(7, float(k))
        a.command(cmd, _y(), H)
        out.append(cmd[0])
    # sampled at k = 0, 5, 10, 15, applied one sample (5 steps) later, held in between
    assert out == [0.0] * 10 + [5.0] * 5 + [10.0] * 5


def test_torque_lag_is_the_exact_first_order_response():
    T = 0.02
    a = _model(act_torque_lag=T)
    means = []
    for _ in range(50):
        cmd = np.full(7, 1.0)
        a.command(cmd, _y(), H)
        means.append(cmd[0])
    t = H * np.arange(51)
    step = 1.0 - np.exp(-t / T)
    exact_mean = (t[1:] - t[:-1] - T * (step[1:] - step[:-1])) / H  # mean of 1 - exp(-t/T) over each step
    np.testing.assert_allclose(means, exact_mean, rtol=1e-10)
    assert a.tau[0] == pytest.approx(step[-1], rel=1e-12)


def test_encoder_quantisation_and_differenced_rate():
    a = _model(act_encoder_cpr=4096)
    quantum = 2 * math.pi / 4096
    y = _y()
    y["eta_meas"][3:] = [0.1, -0.2, 1.0]
    a.measure(y, H)
    np.testing.assert_allclose(y["eta_meas"][3:] / quantum, np.round(y["eta_meas"][3:] / quantum), atol=1e-9)
    first = y["eta_meas"][3:].copy()
    y["eta_meas"][3:] = [0.1 + 3.4 * quantum, -0.2, 1.0]
    a.measure(y, H)
    assert y["xi_meas"][3] == pytest.approx((y["eta_meas"][3] - first[0]) / H)
    assert y["xi_meas"][3] == pytest.approx(round(3.4 + (0.1 / quantum - round(0.1 / quantum))) * quantum / H)


def test_state_round_trip_continues_identically():
    kw = dict(act_sample_time=4 * H, act_delay_samples=1, act_torque_lag=0.01, act_encoder_cpr=2048)
    a, b = _plant(**kw), _plant(**kw)
    _drive(a, [5.0, 1.0, -1.0], 7)
    b.set_state(a.get_state())
    qa, _ = _drive(a, [5.0, 1.0, -1.0], 9)
    qb, _ = _drive(b, [5.0, 1.0, -1.0], 9)
    np.testing.assert_array_equal(qa, qb)


def test_bad_value_is_a_config_error():
    from mm_cosim.errors import ConfigError

    with pytest.raises(ConfigError, match="act_torque_lag"):
        _plant(act_torque_lag=-1.0)


@pytest.mark.slow
def test_recorded_in_the_manifest(build, tmp_path):
    from mm_cosim.cosim import run_ssp

    res = run_ssp("ssp/s2_backstepping", ssv="ideal", step=H, stop_time=0.1, out=tmp_path / "r",
                  params={"plant.act_joint_limits": True, "plant.act_torque_lag": 0.005},
                  record=["plant.ee_pose*"])
    assert res.status == "complete"
    par = res.manifest["parameters"]
    assert par["plant.act_joint_limits"] in (True, "true", "1", 1)
    assert float(par["plant.act_torque_lag"]) == 0.005
    assert float(par["plant.act_sample_time"]) == 0.0  # the off stages are recorded too
