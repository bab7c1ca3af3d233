"""S3 control laws in-process (no FMI): J⁺ (4.39) and resolved motion (4.40-4.44) on the JR2
kinematics with an ideal velocity loop (η̇ = J1 ξ), checking the Lyapunov claims of 4.2.3.1."""
import numpy as np
import pytest

from mm_cosim.control.jplus import (JPlusController, JPlusLaw, damped_pinv, jr2_kinematics, rpy_matrix,
                                    so3_error)
from mm_cosim.control.resolved_motion import ResolvedMotionLaw, dexterous_r_min
from mm_cosim.errors import ConfigError
from mm_cosim.trajectories.shapes import ShapePath

H = 0.01


@pytest.fixture(scope="module")
def jr2():
    kin, B, rd = jr2_kinematics("jr2")
    eta0 = np.r_[0.0, 0.0, 0.0, rd.arm.home]
    return kin, B, rd, eta0


def test_whole_body_jacobian_matches_fk_differences(jr2):
    kin, _, _, eta0 = jr2
    rng = np.random.default_rng(1)
    for _ in range(3):
        eta = eta0 + rng.normal(scale=0.3, size=9)
        xi = rng.normal(size=9)
        dt = 1e-6
        p1, R1 = kin.fk(eta)
        p2, R2 = kin.fk(eta + dt * kin.J1(eta) @ xi)
        tw = kin.jacobian(eta) @ xi
        np.testing.assert_allclose((p2 - p1) / dt, tw[:3], atol=2e-5)
        np.testing.assert_allclose(so3_error(R2, R1) / dt, tw[3:], atol=2e-5)


def test_damped_pinv_exact_when_regular_damped_near_singular():
    J = np.diag([1.0, 0.5, 0.2])
    Jp, lam = damped_pinv(J, eps=0.04, lam_max=0.04)
    assert lam == 0.0 and np.allclose(Jp, np.linalg.pinv(J))
    Js = np.diag([1.0, 0.5, 1e-6])
    Jp, lam = damped_pinv(Js, eps=0.04, lam_max=0.04)
    assert lam == pytest.approx(0.04, rel=1e-6)
    assert np.abs(Jp).max() < 1 / 0.04  # undamped it would be 1e6


def simulate(law, path, eta0, kin, n, resolved):
    """Ideal velocity loop: ξ applied exactly, η integrated exactly for one step (ZOH)."""
    eta = eta0.copy()
    out = {"e": [], "eta": [], "eta_d": [], "eta_d_dot": [], "dist": []}
    for k in range(n):
        t = k * H
        pd, vd, _ = path.sample(t)
        if resolved:
            eta_d, eta_d_dot = law.desired(pd, vd, eta, H)
            e = eta_d - eta
            xi = kin.J1_inv(eta) @ (eta_d_dot + law.lam * e)
            out["eta_d"].append(eta_d)
            out["eta_d_dot"].append(eta_d_dot)
        else:
            xi = law(pd, vd, eta)
        eta = eta + H * kin.J1(eta) @ xi
        p, R = kin.fk(eta)
        pd1, _, _ = path.sample(t + H)
        out["e"].append(np.r_[pd1[:3] - p, so3_error(rpy_matrix(pd1[3:]), R)])
        out["eta"].append(eta)
        out["dist"].append(np.hypot(p[0] - eta[0], p[1] - eta[1]))
    return {k: np.array(v) for k, v in out.items()}


def test_jplus_error_decays_at_rate_k(jr2):
    kin, _, _, eta0 = jr2
    home = kin.pose(eta0)
    target = home + np.r_[0.05, -0.04, 0.03, 0.05, -0.04, 0.08]
    path = ShapePath("cubic", duration=1e9, home=target, size=(0, 0, 0), rot_amp=(0, 0, 0))
    res = simulate(JPlusLaw(kin, k=5.0), path, eta0, kin, 100, resolved=False)
    en = np.linalg.norm(res["e"], axis=1)
    assert np.all(np.diff(en) < 0)  # V = ½|ρ̃|² strictly decreasing
    # discrete rate: |e_n| ≈ (1 - k h)^n |e_0| for small errors
    ratio = en[-1] / en[0]
    assert ratio == pytest.approx((1 - 5.0 * H) ** 99, rel=0.1)


@pytest.fixture(scope="module")
def resolved_eight(jr2):
    kin, _, rd, eta0 = jr2
    r_min = dexterous_r_min(rd, kin)
    home = kin.pose(eta0)
    path = ShapePath("eight", duration=20.0, t_start=0.5, size=(1.5, 1.0, 0.1), rot_amp=(0.05, 0.05, 0.1),
                     home=home)
    law = ResolvedMotionLaw(kin, lam=3.0, R_min=r_min)
    return simulate(law, path, eta0, kin, 2100, resolved=True), law, r_min, path


def test_resolved_desired_velocity_consistent_with_desired_configuration(resolved_eight):
    res, law, _, _ = resolved_eight
    eta_d, eta_d_dot = res["eta_d"], res["eta_d_dot"]
    fd = np.diff(eta_d, axis=0) / H
    mid = 0.5 * (eta_d_dot[1:] + eta_d_dot[:-1])
    scale = np.abs(eta_d_dot).max(axis=0)
    # analytic η̇_d ≈ d/dt η_d to 2 % of each component's peak (the rest is O(h) of the step)
    assert np.all(np.abs(fd[5:] - mid[5:]).max(axis=0) < 0.02 * scale + 1e-4)
    assert np.abs(np.diff(eta_d[1:], axis=0)).max() < 0.02  # no jump in η_d
    # this large eight turns the vehicle so far that the wrist passes its ±175° limit, where
    # the nearest closed-form branch wraps by 2π: those switches were refused, not followed
    assert law.kin.arm.switch_refused > 0


def test_resolved_vehicle_keeps_r_min_on_the_line_of_sight(resolved_eight):
    res, law, r_min, path = resolved_eight
    eta_d = res["eta_d"]
    pd = np.array([path.sample(k * H)[0][:2] for k in range(len(eta_d))])
    los = pd - eta_d[:, :2]
    np.testing.assert_allclose(np.linalg.norm(los, axis=1), r_min, atol=1e-9)
    heading = np.arctan2(los[:, 1], los[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (eta_d[:, 2] - heading))), 0, atol=1e-9)
    # the real EE (closed loop) stays at R_min within the tracking error; never inside
    assert res["dist"][50:].min() > r_min - 0.005


def test_resolved_configuration_error_decays_at_rate_lambda(resolved_eight):
    res, law, _, _ = resolved_eight
    # before motion (t < 0.5 s) the target is fixed: η̃ shrinks by (1 - Λh) each step
    en = np.linalg.norm(res["eta_d"][:40] - np.vstack([res["eta"][:1] * np.nan, res["eta"][:39]]), axis=1)[1:]
    np.testing.assert_allclose(en[1:] / en[:-1], 1 - 3.0 * H, rtol=1e-3)
    # larger initial transient in task space than J⁺ (which starts with zero error), then small
    en_task = np.linalg.norm(res["e"][:, :3], axis=1)
    assert en_task[:100].max() > 0.005
    assert en_task[500:].max() < 0.005


def test_r_min_lies_in_the_dexterous_workspace(jr2):
    """Every tool orientation within 60° of straight down is reachable at R_min."""
    kin, _, rd, eta0 = jr2
    r_min = dexterous_r_min(rd, kin)
    assert 0.5 * rd.base.length < r_min < kin.L_v + 0.784
    home = kin.fk(eta0)
    p_ab, R_ab = kin.arm_base(eta0)
    target = np.array([r_min, 0.0, home[0][2]])
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation
    for _ in range(12):
        R = Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix() @ home[1]
        T = np.eye(4)
        T[:3, :3] = R_ab.T @ R
        T[:3, 3] = R_ab.T @ (target - p_ab)
        q = kin.arm.solver.solve(T, rd.arm.home)  # closed form, within the joint limits
        assert np.abs(kin.arm.fk(q) - T).max() < 1e-7


def test_bad_gains_are_config_errors(jr2):
    kin = jr2[0]
    with pytest.raises(ConfigError, match="k must be > 0"):
        JPlusLaw(kin, k=0.0)
    with pytest.raises(ConfigError, match="R_min"):
        ResolvedMotionLaw(kin, R_min=0.1)
    with pytest.raises(ConfigError, match="robot"):
        JPlusController(robot="nope").initialize(0.0)


def test_controller_state_round_trip_continues_identically(jr2):
    """get_state/set_state (FMU state for step rejection) restore the resolved-motion law."""
    from mm_cosim.control.resolved_motion import ResolvedMotionController

    kin, _, _, eta0 = jr2
    path = ShapePath("circle", duration=5.0, size=(0.5, 0.5, 0.1), home=kin.pose(eta0))

    def step(c, k, eta):
        pd, vd, _ = path.sample(k * H)
        c.u["pose_d"][:], c.u["vel_d"][:], c.u["eta"][:] = pd, vd, eta
        c.do_step(k * H, H)
        return c.y["xi_cmd"].copy()

    a = ResolvedMotionController(R_min=0.705)
    a.initialize(0.0)
    eta = eta0.copy()
    for k in range(30):
        eta = eta + H * kin.J1(eta) @ step(a, k, eta)
    import json

    st = json.loads(json.dumps(a.get_state()))  # serialisable, as canSerializeFMUstate promises
    b = ResolvedMotionController(R_min=0.705)
    b.initialize(0.0)
    b.set_state(st)
    for k in range(30, 40):
        xa, xb = step(a, k, eta), step(b, k, eta)
        np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-12)
        eta = eta + H * kin.J1(eta) @ xa
