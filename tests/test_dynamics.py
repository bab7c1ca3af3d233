"""Nominal model: checked against quantities computed independently of Pinocchio —
kinetic energy from our own FK (finite-difference link velocities), gravity from the
potential energy, Coriolis terms from the Euler–Lagrange equations by finite differences."""
from __future__ import annotations

import numpy as np
import pytest

from mm_cosim.dynamics import GRAVITY, NominalModel
from mm_cosim.kinematics.frames import rotz, transform
from mm_cosim.kinematics.robot import RobotKinematics
from mm_cosim.robots import load_robot

H = 1e-6


def _bodies(desc, kin, eta):
    """(mass, world COM, world 3x3 rotation, inertia about COM in body axes) of every rigid body."""
    F = kin.frames(eta)
    Tv = F[0]
    out = [(desc.base.inertial, Tv)]
    w = desc.wheels
    Iw = np.diag([w.inertia_transverse, w.inertia_spin, w.inertia_transverse])
    for x, y in w.positions():
        from mm_cosim.robots.description import Inertial
        out.append((Inertial(w.mass, np.zeros(3), Iw), Tv @ transform(None, [x, y, w.radius - desc.d_v])))
    if desc.arm is not None:
        if desc.arm.base_link is not None:
            out.append((desc.arm.base_link, F[1]))
        for j, T in zip(desc.arm.joints, F[2:2 + desc.n_arm]):
            out.append((j.link, T))
    return out


def _kinetic_energy(desc, kin, eta, eta_dot):
    """½ Σ (m v_c² + ωᵀ I ω) with velocities from central differences of our FK, plus the
    wheel-spin energy ½ I_s |B ξ_b|² (no slip)."""
    plus = _bodies(desc, kin, eta + H * eta_dot)
    minus = _bodies(desc, kin, eta - H * eta_dot)
    now = _bodies(desc, kin, eta)
    E = 0.0
    for (I, T), (_, Tp), (_, Tm) in zip(now, plus, minus):
        c = lambda TT: TT[:3, :3] @ I.com + TT[:3, 3]  # noqa: E731
        v = (c(Tp) - c(Tm)) / (2 * H)
        W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * H) @ T[:3, :3].T
        w_world = np.array([W[2, 1], W[0, 2], W[1, 0]])
        wb = T[:3, :3].T @ w_world
        E += 0.5 * I.mass * v @ v + 0.5 * wb @ I.inertia @ wb
    xi_b = rotz(eta[2])[:2, :2].T @ eta_dot[:2]
    wheel = desc.wheels.allocation_matrix() @ np.array([xi_b[0], xi_b[1], eta_dot[2]])
    return E + 0.5 * desc.wheels.inertia_spin * wheel @ wheel


def _potential(desc, kin, eta, payload=0.0):
    V = sum(I.mass * GRAVITY * (T[:3, :3] @ I.com + T[:3, 3])[2] for I, T in _bodies(desc, kin, eta))
    return V + payload * GRAVITY * kin.ee_transform(eta)[2, 3]


@pytest.fixture(scope="module", params=["jr2", "jr2_3r"])
def setup(request):
    desc = load_robot(request.param)
    return desc, RobotKinematics(desc), NominalModel(desc)


def _states(dof, n=3, seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-2, 2, dof), rng.uniform(-1, 1, dof)) for _ in range(n)]


def test_mass_matrix_is_kinetic_energy(setup):
    desc, kin, nm = setup
    for eta, xi in _states(desc.dof):
        M = nm.M(eta)
        assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0
        ed = kin.J1(eta) @ xi
        E_ref = _kinetic_energy(desc, kin, eta, ed)
        assert 0.5 * xi @ M @ xi == pytest.approx(E_ref, rel=1e-7)
        assert 0.5 * ed @ nm.M_inertial(eta) @ ed == pytest.approx(E_ref, rel=1e-7)


def test_gravity_is_gradient_of_potential(setup):
    desc, kin, nm = setup
    for eta, _ in _states(desc.dof, seed=1):
        gi = np.array([(_potential(desc, kin, eta + H * e) - _potential(desc, kin, eta - H * e)) / (2 * H)
                       for e in np.eye(desc.dof)])
        assert np.abs(nm.g_inertial(eta) - gi).max() < 1e-6
        assert np.allclose(nm.g(eta), kin.J1(eta).T @ gi, atol=1e-6)
        assert np.allclose(nm.g(eta)[:3], 0.0, atol=1e-9)      # planar base: no gravity work


def test_coriolis_from_euler_lagrange(setup):
    """c_η = Ṁ η̇ - ∂(½ η̇ᵀ M η̇)/∂η (FD of M); n = J1ᵀ (M_η J̇1 ξ + c_η)."""
    desc, kin, nm = setup
    for eta, xi in _states(desc.dof, seed=2):
        ed = kin.J1(eta) @ xi
        Mdot = (nm.M_inertial(eta + H * ed) - nm.M_inertial(eta - H * ed)) / (2 * H)
        dT = np.array([(0.5 * ed @ nm.M_inertial(eta + H * e) @ ed -
                        0.5 * ed @ nm.M_inertial(eta - H * e) @ ed) / (2 * H) for e in np.eye(desc.dof)])
        c_ref = Mdot @ ed - dT
        assert np.abs(nm.c_inertial(eta, ed) - c_ref).max() < 1e-5
        n_ref = kin.J1(eta).T @ (nm.M_inertial(eta) @ kin.J1dot(eta, xi) @ xi + c_ref)
        assert np.abs(nm.n(eta, xi) - n_ref).max() < 1e-5
        # passivity in ξ coordinates: ξᵀ (½ Ṁ_ξ ξ - n) = 0
        Mx_dot = (nm.M(eta + H * ed) - nm.M(eta - H * ed)) / (2 * H)
        assert abs(xi @ (0.5 * Mx_dot @ xi - nm.n(eta, xi))) < 1e-5 * (1 + abs(xi @ nm.n(eta, xi)))


def test_forward_inverse_and_actuators(setup):
    desc, kin, nm = setup
    eta, xi = _states(desc.dof, 1, seed=3)[0]
    acc = np.linspace(-1, 1, desc.dof)
    sigma = nm.inverse_dynamics(eta, xi, acc)
    assert np.allclose(nm.forward_dynamics(eta, xi, sigma), acc)
    # wheel torques do the same work as the body forces they map to: τ_wᵀ (B ξ_b) = σ_bᵀ ξ_b
    A = nm.actuator_matrix()
    tau = np.arange(1.0, 5.0 + desc.n_arm)
    B = desc.wheels.allocation_matrix()
    assert (A @ tau)[:3] @ xi[:3] == pytest.approx(tau[:4] @ (B @ xi[:3]))
    assert nm.J(eta).shape == (kin.m, desc.dof) and np.allclose(nm.Jdot(eta, xi), kin.Jdot(eta, xi))


def test_param_error_and_payload():
    desc = load_robot("jr2")
    eta = np.concatenate([[0.1, 0.2, 0.3], desc.arm.home])
    xi = np.linspace(-0.5, 0.5, 9)
    m0, m1 = NominalModel(desc), NominalModel(desc, param_error=-0.2)
    assert np.allclose(m1.M(eta), 0.8 * m0.M(eta))
    assert np.allclose(m1.n(eta, xi), 0.8 * m0.n(eta, xi))
    assert np.allclose(m1.g(eta), 0.8 * m0.g(eta))
    a, b = NominalModel(desc, 0.3, seed=7), NominalModel(desc, 0.3, seed=7)
    assert np.array_equal(a.factors, b.factors) and np.all(np.abs(a.factors - 1) <= 0.3)
    assert np.allclose(a.M(eta), b.M(eta)) and not np.allclose(a.M(eta), m0.M(eta))
    # payload: extra gravity = m g ∂z_tool/∂η, extra translational mass = m
    kin = RobotKinematics(desc)
    mp = NominalModel(desc, payload_mass=2.0)
    gz = np.array([(kin.ee_transform(eta + H * e)[2, 3] - kin.ee_transform(eta - H * e)[2, 3]) / (2 * H)
                   for e in np.eye(9)])
    assert np.abs(mp.g_inertial(eta) - m0.g_inertial(eta) - 2.0 * GRAVITY * gz).max() < 1e-6
    assert mp.M(eta)[0, 0] - m0.M(eta)[0, 0] == pytest.approx(2.0)
    mp.set_payload(0.0)
    assert np.allclose(mp.M(eta), m0.M(eta))


@pytest.mark.parametrize("name", ["jr2", "jr2_3r", "prototype", "ftc_platform"])
def test_pinocchio_task_jacobians_equal_our_kinematics(name):
    """NominalModel.J/Jdot (Pinocchio geometric Jacobians) vs RobotKinematics (our own chain)."""
    nm = NominalModel(name)
    rng = np.random.default_rng(11)
    for _ in range(3):
        q, qd = rng.uniform(-1.4, 1.4, nm.dof), rng.uniform(-1, 1, nm.dof)
        assert np.abs(nm.J(q) - nm.kin.J(q)).max() < 1e-12
        assert np.abs(nm.Jdot(q, qd) - nm.kin.Jdot(q, qd)).max() < 1e-12
