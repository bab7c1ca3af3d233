"""Kinematics: every analytic Jacobian against finite differences; FK against the thesis'
closed form (eq. 3.4); mecanum allocation against the published matrix."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mm_cosim.kinematics import mecanum
from mm_cosim.kinematics.frames import (matrix_to_rpy, rotz, rpy_rate_matrix, rpy_to_matrix,
                                        wrap_angle)
from mm_cosim.kinematics.robot import kinematics
from mm_cosim.robots import load_robot

ROBOTS = ["jr2", "jr2_3r", "prototype", "ftc_platform"]
H = 1e-6


def _states(dof, n=4, seed=0):
    rng = np.random.default_rng(seed)
    # pitch stays away from ±90° because rpy rates are singular there
    return [(rng.uniform(-1.4, 1.4, dof), rng.uniform(-1, 1, dof)) for _ in range(n)]


def _fd(f, x, h=H):
    cols = []
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        d = f(x + e) - f(x - e)
        cols.append(d)
    return np.column_stack(cols) / (2 * h)


@pytest.mark.parametrize("name", ROBOTS)
def test_jacobians_against_finite_differences(name):
    k = kinematics(name)
    for eta, xi in _states(k.dof):
        if k.task == "pose" and abs(math.cos(k.fk(eta)[4])) < 0.05:
            continue
        J2 = k.J2(eta)
        assert J2.shape == (k.m, k.dof)
        # angles: differences wrapped, so a yaw crossing ±π does not spoil the quotient
        J2n = _fd(k.mu, eta)
        if k.task == "pose":
            J2n[3:] = _fd(lambda e: wrap_angle(k.mu(e)[3:] - k.mu(eta)[3:]), eta)
        assert np.abs(J2 - J2n).max() < 1e-7
        # J = J2 J1 maps the body twist ξ to μ̇: compare with d/dt μ(η + t J1 ξ)
        ed = k.J1(eta) @ xi
        mudot = (k.mu(eta + H * ed) - k.mu(eta - H * ed)) / (2 * H)
        if k.task == "pose":
            mudot[3:] = wrap_angle(k.mu(eta + H * ed)[3:] - k.mu(eta - H * ed)[3:]) / (2 * H)
        assert np.abs(k.J(eta) @ xi - mudot).max() < 1e-7
        # J̇ = d/dt J(η(t)) along η̇ = J1 ξ
        Jd_n = (k.J(eta + H * ed) - k.J(eta - H * ed)) / (2 * H)
        assert np.abs(k.Jdot(eta, xi) - Jd_n).max() < 1e-6
        assert np.abs(k.J1dot(eta, xi) - (k.J1(eta + H * ed) - k.J1(eta - H * ed)) / (2 * H)).max() < 1e-8


@pytest.mark.parametrize("name", ["jr2", "jr2_3r"])
def test_geometric_jacobian_linear_and_angular(name):
    k = kinematics(name)
    for eta, ed in _states(k.dof, 3, seed=5):
        Jg = k.geometric_jacobian(eta)
        T0 = k.ee_transform(eta)
        Tp, Tm = k.ee_transform(eta + H * ed), k.ee_transform(eta - H * ed)
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * H)
        W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * H) @ T0[:3, :3].T     # skew(ω)
        w = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.abs(Jg @ ed - np.concatenate([v, w])).max() < 1e-7
        Jgd_n = (k.geometric_jacobian(eta + H * ed) - k.geometric_jacobian(eta - H * ed)) / (2 * H)
        assert np.abs(k.geometric_jacobian_dot(eta, ed) - Jgd_n).max() < 1e-6


def test_jr2_3r_fk_is_thesis_eq_3_4():
    """Eq. (3.4) in the vehicle frame, then rotated by θ_v, shifted by (x_v, y_v) and lifted by d_v."""
    r = load_robot("jr2_3r")
    k = kinematics(r)
    Lv, d1, dv = r.arm.L_v, r.arm.d_1, r.d_v
    L2, L3, d2, d4 = 0.308, 0.372, 0.15, 0.109
    for eta, _ in _states(6, 5, seed=3):
        xv, yv, th, t1, t2, t3 = eta
        reach = L3 * math.cos(t2 + t3) + L2 * math.cos(t2)
        mu = np.array([Lv - (d2 + d4) * math.sin(t1) + reach * math.cos(t1),
                       (d2 + d4) * math.cos(t1) + reach * math.sin(t1),
                       d1 - L3 * math.sin(t2 + t3) - L2 * math.sin(t2)])
        world = np.array([xv, yv, dv]) + rotz(th) @ mu
        assert np.allclose(k.mu(eta), world, atol=1e-12)


def test_jr2_fk_zero_pose_and_platform_pose():
    r = load_robot("jr2")
    k = kinematics(r)
    eta = np.zeros(9)
    eta[:3] = [1.0, 2.0, math.pi / 2]
    # AUBO zero pose flange (0, -0.2155, 1.0085) in its base frame (robot-data.md), base at
    # (L_v, 0, d_1) in the vehicle frame, vehicle turned by 90°
    p_vehicle = np.array([0.3, -0.2155, 0.258 + 1.0085])
    assert np.allclose(k.fk(eta)[:3], [1.0, 2.0, 0.32] + rotz(math.pi / 2) @ p_vehicle, atol=1e-12)
    f = kinematics("ftc_platform")
    assert np.allclose(f.fk([0.5, -0.2, 0.3]), [0.5, -0.2, load_robot("ftc_platform").d_v, 0, 0, 0.3])


def test_rpy_convention():
    rng = np.random.default_rng(4)
    for r, p, y in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], (10, 3)):
        R = rpy_to_matrix(r, p, y)
        assert np.allclose(matrix_to_rpy(R), [r, p, y])
        # E maps rpy rates to the world angular velocity
        rd = rng.normal(size=3)
        W = (rpy_to_matrix(*(np.array([r, p, y]) + H * rd)) -
             rpy_to_matrix(*(np.array([r, p, y]) - H * rd))) / (2 * H) @ R.T
        assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], rpy_rate_matrix([r, p, y]) @ rd, atol=1e-8)


def test_mecanum_allocation_matches_published_matrix():
    R, lx, ly = 0.127, 0.2225, 0.2045
    B = mecanum.allocation_matrix(R, lx, ly)
    s = lx + ly
    assert np.allclose(B, np.array([[1, -1, -s], [1, 1, s], [1, 1, -s], [1, -1, s]]) / R)
    k = 1 / s
    fwd = R / 4 * np.array([[1, 1, 1, 1], [-1, 1, 1, -1], [-k, k, -k, k]])
    assert np.allclose(mecanum.pinv(B), fwd)
    assert np.allclose(load_robot("jr2").wheels.allocation_matrix(), B)


def test_mecanum_any_arrangement_and_fault_inverses():
    rng = np.random.default_rng(6)
    # an "O" arrangement (rollers mirrored) still gives rank 3
    B_o = mecanum.allocation_matrix(0.05, 0.2, 0.15, np.deg2rad([45, -45, -45, 45]))
    assert np.linalg.matrix_rank(B_o) == 3
    # general formula, wheel by wheel: R w_i = (u - y_i r) + tan(γ_i)(v + x_i r)
    g = np.deg2rad([-30, 60, 10, -80])
    Bg = mecanum.allocation_matrix(0.05, 0.2, 0.15, g)
    u, v, r = rng.normal(size=3)
    pos = mecanum.wheel_positions(0.2, 0.15)
    expect = [((u - y * r) + math.tan(gi) * (v + x * r)) / 0.05 for (x, y), gi in zip(pos, g)]
    assert np.allclose(Bg @ [u, v, r], expect)
    B = mecanum.allocation_matrix(0.05, 0.2, 0.15)
    xi = rng.normal(size=3)
    for failed in range(4):
        h = np.ones(4)
        h[failed] = 0
        # (H B)⁺ recovers the twist from the live wheels whatever the failed wheel reads
        w_meas = B @ xi
        w_meas[failed] = 123.0
        assert np.allclose(mecanum.weighted_inverse(B, h) @ w_meas, xi)
        # weighted command: zero on the failed wheel, B⁺ w = ξ
        w = mecanum.wheel_speeds_for_twist(B, xi, h)
        assert w[failed] == 0 and np.allclose(mecanum.pinv(B) @ w, xi)
        # plain inverse of the reduced B
        Rinv = mecanum.reduced_inverse(B, h)
        assert np.allclose(Rinv @ w_meas, xi) and np.allclose(Rinv[:, failed], 0)
    with pytest.raises(np.linalg.LinAlgError):
        mecanum.weighted_inverse(B, [1, 0, 0, 1])
    with pytest.raises(np.linalg.LinAlgError):
        mecanum.reduced_inverse(B, [0, 1, 1, 0])
