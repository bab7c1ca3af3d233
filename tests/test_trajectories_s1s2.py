"""S1/S2 trajectory block: derivatives consistent (finite differences), C² (no jumps in
acceleration), start/end at home at rest, eq. 5.1 circle, payload/disturbance schedules."""
import numpy as np
import pytest

from mm_cosim.blocks import run_block
from mm_cosim.errors import ConfigError
from mm_cosim.trajectories.s1s2 import S1S2Trajectory

HOME = (0.55, -0.2, 1.05, 0.0, 0.3, 0.1)
CASES = {
    "pickplace": dict(path="pickplace"),
    "circle": dict(path="circle", omega=0.8, laps=1.0, ramp_time=1.5, approach_time=2.0),
    "eight": dict(path="eight", duration=20.0, size=(0.5, 0.4, 0.1)),
}


def _block(**kw):
    b = S1S2Trajectory(home=HOME, t_start=0.5, **kw)
    b.initialize(0.0)
    return b


def _t_end(b):
    return b.path.t_end


@pytest.mark.parametrize("case", CASES)
def test_derivatives_match_finite_differences(case):
    b = _block(**CASES[case])
    T = _t_end(b)
    eps = 1e-5
    rng = np.random.default_rng(4)
    worst_v = worst_a = 0.0
    scale_v = scale_a = 0.0
    for t in rng.uniform(0.0, T + 1.0, 300):
        p_m, v_m, _ = b.sample(t - eps)
        p_p, v_p, _ = b.sample(t + eps)
        _, v, a = b.sample(t)
        worst_v = max(worst_v, np.abs((p_p - p_m)[:3] / (2 * eps) - v[:3]).max())
        worst_a = max(worst_a, np.abs((v_p - v_m)[:3] / (2 * eps) - a[:3]).max())
        scale_v, scale_a = max(scale_v, np.abs(v).max()), max(scale_a, np.abs(a).max())
    assert scale_v > 0.05 and scale_a > 0.01  # the path really moves
    assert worst_v < 1e-6 and worst_a < 1e-5


@pytest.mark.parametrize("case", CASES)
def test_c2_starts_and_ends_at_home_at_rest(case):
    b = _block(**CASES[case])
    T = _t_end(b)
    for t in (0.0, 0.5, T, T + 3.0):
        p, v, a = b.sample(t)
        np.testing.assert_allclose(p, HOME, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    # C²: on a fine grid the acceleration never jumps (bounded jerk)
    ts = np.arange(0.0, T + 0.5, 1e-3)
    acc = np.array([b.sample(t)[2][:3] for t in ts])
    jerk = np.abs(np.diff(acc, axis=0)).max() / 1e-3
    assert jerk < 10.0, jerk


def test_circle_is_eq_5_1_at_full_speed():
    b = _block(path="circle", omega=0.8, laps=2.0, ramp_time=1.5, approach_time=2.0)
    circle = b.path.segs[1]
    t_seg0 = b.path.t0[1]
    for tl in np.linspace(circle.Tr + 0.1, circle.T - circle.Tr - 0.1, 20):
        ph = circle.phase(tl)[0]
        mu = b.sample(t_seg0 + tl)[0][:3]
        want = [0.6 + 0.3 * np.sin(ph), 0.3 - 0.3 * np.cos(ph), 0.95 + 0.3 * np.sin(ph)]
        np.testing.assert_allclose(mu, want, atol=1e-12)
        assert circle.phase(tl)[1] == pytest.approx(0.8)
    assert circle.total == pytest.approx(4 * np.pi)


def test_payload_and_disturbance_schedules():
    b = S1S2Trajectory(path="pickplace", home=HOME, payload_mass=2.0, dist_amp=5.0, dist_omega=0.7)
    out = run_block(b, 0.0, 0.01, 3000)
    t, m = out["time"], out["payload"][:, 0]
    picked = t[m > 0]
    # picked at the end of the 2 s descent, dropped at the end of the upward ramp
    assert picked[0] == pytest.approx(2.0, abs=0.011)
    assert picked[-1] == pytest.approx(b.path.t0[5], abs=0.011)
    assert set(np.unique(m)) == {0.0, 2.0}
    w = out["wrench"]
    np.testing.assert_allclose(w[:, 0], 5 * np.cos(0.7 * t), atol=1e-12)
    np.testing.assert_allclose(w[:, 1], 5 * np.sin(0.7 * t), atol=1e-12)
    np.testing.assert_allclose(w[:, 2], 5 * np.cos(0.7 * t), atol=1e-12)
    np.testing.assert_allclose(w[:, 3:], 0.0)


def test_eight_equals_the_s3_shape_module():
    """Same lemniscate as mm_cosim.trajectories.shapes (position part)."""
    from mm_cosim.trajectories.shapes import ShapePath

    b = _block(**CASES["eight"])
    ref = ShapePath("eight", duration=20.0, t_start=0.5, size=(0.5, 0.4, 0.1), rot_amp=(0, 0, 0), home=HOME)
    for t in np.linspace(0.0, 21.0, 57):
        for mine, theirs in zip(b.sample(t), ref.sample(t)):
            np.testing.assert_allclose(mine[:3], theirs[:3], atol=1e-12)


def test_bad_path_is_config_error():
    with pytest.raises(ConfigError, match="unknown path 'square'"):
        S1S2Trajectory(path="square").initialize(0.0)


@pytest.mark.parametrize("ssv", ["s1_npid_estimator/pickplace.ssv", "s1_ctc/circle.ssv",
                                 "s2_backstepping/ideal.ssv", "s2_adaptive_backstepping/uncertain.ssv"])
def test_parameter_sets_start_the_path_where_the_plant_starts(ssv):
    """traj.home of every parameter set = the jr2_3r plant's initial EE pose (at the set's eta0)."""
    from pathlib import Path

    from mm_cosim.cosim.ssp import load_ssv
    from plant_models.jr2_3r import JR23RPlant

    ps = load_ssv(Path(__file__).resolve().parents[1] / "ssp" / ssv)
    val = {p.name: p.value for p in ps.parameters}
    home = [val[f"traj.home[{i}]"] for i in range(1, 7)]
    plant = JR23RPlant(eta0=[val[f"plant.eta0[{i}]"] for i in range(1, 7)])
    plant.initialize(0.0)
    np.testing.assert_allclose(home, plant.y["ee_pose"], atol=1e-8)
