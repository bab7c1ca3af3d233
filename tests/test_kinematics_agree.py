"""The two JR2 whole-body kinematics agree.

:class:`mm_cosim.control.jplus.WholeBodyKinematics` (its own mount, J1 and one-pass
FK+Jacobian, used by the S3/S4 laws for speed) against
:class:`mm_cosim.kinematics.RobotKinematics` (checked against Exudyn and finite differences).

Like with like:

* EE position and rotation matrix (world).
* ``WholeBodyKinematics.jacobian`` / ``fk_jacobian`` is geometric, world twist ``[v; ω]``, in
  body coordinates ξ: it equals ``RobotKinematics.geometric_jacobian(η) @ J1(η)``.
* ``RobotKinematics.J`` is analytic (rpy rates) in ξ: it equals the geometric one with the
  orientation rows mapped by ``E(rpy)⁻¹`` (``ω = E rpẏ``).
* The J1 maps of both are the same matrix.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mm_cosim.control.jplus import ArmKinematics, WholeBodyKinematics, jr2_kinematics
from mm_cosim.kinematics import RobotKinematics
from mm_cosim.kinematics.frames import rpy_rate_matrix
from mm_cosim.robots import load_robot

TOL = 1e-9
N_STATES = 20


@pytest.fixture(scope="module")
def kins():
    wbk, _, rd = jr2_kinematics("jr2")
    return wbk, RobotKinematics(load_robot("jr2")), rd


def _states(rd, n=N_STATES, seed=20261213):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(rd.arm.lower, float), np.asarray(rd.arm.upper, float)
    for _ in range(n):
        base = [rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi)]
        yield np.concatenate([base, rng.uniform(lo, hi)])


def _ids():
    return [f"s{i}" for i in range(N_STATES)]


@pytest.mark.parametrize("i", range(N_STATES), ids=_ids())
def test_pose_and_jacobians_agree(kins, i):
    wbk, rk, rd = kins
    eta = list(_states(rd))[i]

    T = rk.ee_transform(eta)
    p, R = wbk.fk(eta)
    np.testing.assert_allclose(p, T[:3, 3], atol=TOL, rtol=0)
    np.testing.assert_allclose(R, T[:3, :3], atol=TOL, rtol=0)
    np.testing.assert_allclose(wbk.pose(eta), rk.fk(eta), atol=TOL, rtol=0)

    # one-pass FK+Jacobian (the S3/S4 fast path) = the separate calls
    p1, R1, Jw = wbk.fk_jacobian(eta)
    np.testing.assert_allclose(p1, T[:3, 3], atol=TOL, rtol=0)
    np.testing.assert_allclose(R1, T[:3, :3], atol=TOL, rtol=0)
    np.testing.assert_allclose(wbk.jacobian(eta), Jw, atol=TOL, rtol=0)

    # J1 maps
    np.testing.assert_allclose(wbk.J1(eta), rk.J1(eta), atol=TOL, rtol=0)
    np.testing.assert_allclose(wbk.J1_inv(eta) @ rk.J1(eta), np.eye(9), atol=TOL, rtol=0)

    # geometric, world twist, ξ coordinates
    assert Jw.shape == (6, 9)
    Jg_xi = rk.geometric_jacobian(eta) @ rk.J1(eta)
    np.testing.assert_allclose(Jw, Jg_xi, atol=TOL, rtol=0)

    # analytic (rpy rates), ξ coordinates: RobotKinematics.J = [Jv; E⁻¹ Jω] of ours
    Ja = np.vstack([Jw[:3], np.linalg.solve(rpy_rate_matrix(rk.fk(eta)[3:]), Jw[3:])])
    np.testing.assert_allclose(Ja, rk.J(eta), atol=TOL, rtol=0)


def test_yawed_mount_agrees(kins):
    """JR2 mounts the arm unturned; a turned mount (and a tool offset) must agree as well."""
    _, _, rd = kins
    tool = np.eye(4)
    tool[:3, 3] = [0.01, -0.02, 0.05]
    arm = dataclasses.replace(rd.arm, mount_yaw=0.7, tool=tool)
    rk = RobotKinematics(dataclasses.replace(rd, arm=arm))
    wbk = WholeBodyKinematics(ArmKinematics(rk), L_v=arm.L_v, d_1=arm.d_1, d_v=rd.d_v,
                              mount_yaw=arm.mount_yaw)
    for eta in list(_states(rd, n=5, seed=7)):
        T = rk.ee_transform(eta)
        p, R, J = wbk.fk_jacobian(eta)
        np.testing.assert_allclose(p, T[:3, 3], atol=TOL, rtol=0)
        np.testing.assert_allclose(R, T[:3, :3], atol=TOL, rtol=0)
        np.testing.assert_allclose(J, rk.geometric_jacobian(eta) @ rk.J1(eta), atol=TOL, rtol=0)


def test_states_cover_the_joint_range(kins):
    """The sample is not degenerate: every joint spans most of its range, headings all round."""
    _, _, rd = kins
    S = np.array(list(_states(rd)))
    span = S.max(axis=0) - S.min(axis=0)
    rng = np.asarray(rd.arm.upper) - np.asarray(rd.arm.lower)
    assert np.all(span[3:] > 0.5 * rng)
    assert span[2] > np.pi
