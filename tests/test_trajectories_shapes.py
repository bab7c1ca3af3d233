"""S3/S4 shape trajectories: start/end at home, derivatives consistent with the pose."""
import numpy as np
import pytest
from fmpy import simulate_fmu
from scipy.spatial.transform import Rotation

from mm_cosim.blocks import run_block
from mm_cosim.errors import ConfigError
from mm_cosim.metrics import rpy_to_matrix
from mm_cosim.trajectories.shapes import SHAPES, ShapePath, ShapeTrajectory

HOME = np.array([0.9, 0.05, 0.8, 0.3, 1.2, -0.4])
T = 20.0


def make(shape):
    return ShapePath(shape, duration=T, t_start=1.0, size=(1.2, 0.6, 0.1), rot_amp=(0.1, 0.08, 0.3),
                     home=HOME, corner_radius=0.25)


def smooth_times(shape):
    """Sample times away from points where the acceleration is allowed to jump."""
    ts = np.linspace(1.3, 1.0 + T - 0.3, 37)
    if shape == "cubic":
        ts = ts[np.abs(ts - (1.0 + T / 2)) > 0.05]
    return ts


def rotvec_between(rpy_a, rpy_b):
    Ra, Rb = rpy_to_matrix(np.array([rpy_a, rpy_b]))
    return Rotation.from_matrix(Rb @ Ra.T).as_rotvec()


@pytest.mark.parametrize("shape", SHAPES)
def test_starts_and_ends_at_home_at_rest(shape):
    P = make(shape)
    for t in (0.0, 1.0, 1.0 + T, 1.0 + T + 5):
        pose, vel, _ = P.sample(t)
        np.testing.assert_allclose(pose, HOME, atol=1e-12)
        np.testing.assert_allclose(vel, 0.0, atol=1e-12)
    mid, _, _ = P.sample(1.0 + T / 3)
    assert np.linalg.norm(mid[:3] - HOME[:3]) > 0.1  # it does move


@pytest.mark.parametrize("shape", SHAPES)
def test_velocity_and_acceleration_match_finite_differences(shape):
    P = make(shape)
    dt = 1e-5
    for t in smooth_times(shape):
        pose, vel, acc = P.sample(t)
        pp, vp, _ = P.sample(t + dt)
        pm, vm, _ = P.sample(t - dt)
        # linear part
        np.testing.assert_allclose(vel[:3], (pp[:3] - pm[:3]) / (2 * dt), atol=1e-6)
        # world angular velocity from the rotation increment (not Euler-angle differences)
        w_fd = rotvec_between(pm[3:], pp[3:]) / (2 * dt)
        np.testing.assert_allclose(vel[3:], w_fd, atol=1e-6)
        if shape == "square":
            continue  # curvature jumps at line/arc junctions: checked separately
        np.testing.assert_allclose(acc, (vp - vm) / (2 * dt), atol=1e-5)


def test_square_blended_corners_bound_curvature():
    P = make("square")
    ts = np.linspace(1.0, 1.0 + T, 4001)
    v = np.array([P.sample(t)[1][:2] for t in ts])
    a = np.array([P.sample(t)[2][:2] for t in ts])
    speed = np.linalg.norm(v, axis=1)
    # path length 4a - (8 - 2π) r, peak of the quintic time scaling 15/8
    L = 4 * 1.2 - (8 - 2 * np.pi) * 0.25
    assert speed.max() == pytest.approx(15 / 8 * L / T, rel=1e-3)
    # normal acceleration <= v²/r everywhere (bounded, no corner spikes)
    normal = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(speed, 1e-12)
    assert np.all(normal <= speed ** 2 / 0.25 + 1e-9)
    moving = speed > 1e-3
    assert np.max(normal[moving] * 0.25 / speed[moving] ** 2) > 0.99  # corners are arcs of radius r
    # a vertex with zero blend would be a velocity kink; here the direction turns smoothly
    heading = np.unwrap(np.arctan2(v[1:-1, 1], v[1:-1, 0]))
    assert np.max(np.abs(np.diff(heading))) < 0.05
    assert heading[-1] - heading[0] == pytest.approx(2 * np.pi, abs=0.05)


def test_bad_shape_and_duration_are_config_errors():
    with pytest.raises(ConfigError, match="unknown shape 'oval'.*eight"):
        ShapePath("oval", duration=1.0)
    with pytest.raises(ConfigError, match="duration"):
        ShapePath("eight", duration=0.0)
    with pytest.raises(ConfigError, match="corner_radius"):
        ShapePath("square", duration=1.0, size=(1, 1, 0), corner_radius=0.6)


def test_fmu_matches_block_in_process(build):
    params = {"shape": "infinity", "duration": 4.0, "t_start": 0.0}
    fmu = build("shape_trajectory", **params)
    res = simulate_fmu(str(fmu), stop_time=2.0, step_size=0.01, output_interval=0.01,
                       output=[f"pose_d[{i}]" for i in range(1, 7)] + ["vel_d[1]"])
    ref = run_block(ShapeTrajectory(**params), 0.0, 0.01, 200)
    np.testing.assert_allclose(res["pose_d[1]"], ref["pose_d"][:, 0], atol=1e-12)
    np.testing.assert_allclose(res["pose_d[6]"], ref["pose_d"][:, 5], atol=1e-12)
    np.testing.assert_allclose(res["vel_d[1]"], ref["vel_d"][:, 0], atol=1e-12)
    assert np.ptp(ref["pose_d"][:, 0]) > 0.1
