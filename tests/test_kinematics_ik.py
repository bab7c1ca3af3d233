"""Closed-form IK: every branch reproduces the target, the nearest branch is the original
joints, unreachable targets raise a clear error."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mm_cosim.kinematics.frames import wrap_angle
from mm_cosim.kinematics.ik import ArmIK, UnreachableError, arm_ik, arm_target
from mm_cosim.kinematics.robot import kinematics
from mm_cosim.robots import load_robot


@pytest.mark.parametrize("name", ["jr2", "jr2_3r", "prototype"])
def test_ik_round_trip_all_branches(name):
    arm = load_robot(name).arm
    ik = ArmIK(arm)
    rng = np.random.default_rng(10)
    counts = []
    for _ in range(60):
        q = rng.uniform(arm.lower, arm.upper)
        T = ik.fk(q)
        tgt = T if arm.n == 6 else T[:3, 3]
        sols = ik.solutions(tgt, q)
        counts.append(len(sols))
        for s in sols:           # every branch reaches the target
            F = ik.fk(s)
            assert np.abs((F if arm.n == 6 else F[:3, 3]) - tgt).max() < 1e-7
        # the original joints are one of the branches, and the nearest to themselves
        assert min(np.abs(wrap_angle(s - q)).max() for s in sols) < 1e-9
        assert np.abs(ik.solve(tgt, q) - q).max() < 1e-9
    assert max(counts) == (8 if arm.n == 6 else 4)


def test_aubo_ik_picks_nearest_branch_and_handles_wrist_singularity():
    arm = load_robot("jr2").arm
    ik = ArmIK(arm)
    q = np.deg2rad([10.0, -20.0, 100.0, 30.0, 70.0, -40.0])
    T = ik.fk(q)
    sols = ik.solutions(T)
    assert len(sols) == 8
    for s in sols:
        assert np.abs(ik.solve(T, s) - s).max() < 1e-9
    # wrist singular (q5 = 0): q4 and q6 trade off; the solver keeps q6 and still hits T
    qs = q.copy()
    qs[4] = 0.0
    Ts = ik.fk(qs)
    got = ik.solve(Ts, qs)
    assert np.abs(ik.fk(got) - Ts).max() < 1e-9


def test_unreachable_targets_raise():
    arm = load_robot("jr2").arm
    ik = ArmIK(arm)
    far = ik.fk(arm.home).copy()
    far[:3, 3] = [2.0, 0.0, 0.5]
    with pytest.raises(UnreachableError, match="workspace|reach"):
        ik.solve(far)
    ik3 = arm_ik(load_robot("jr2_3r"))
    with pytest.raises(UnreachableError, match="reach"):
        ik3.solve([1.5, 0.0, 0.0])
    with pytest.raises(UnreachableError, match="axis of joint 1"):
        ik3.solve([0.0, 0.0, 0.1])          # inside the lateral offset d_2 + d_4
    # reachable, but only outside (here deliberately narrow) joint limits
    a3 = load_robot("jr2_3r").arm
    narrow = replace(a3, joints=tuple(replace(j, lower=-0.1, upper=0.1) for j in a3.joints))
    ikn = ArmIK(narrow)
    p = ikn.fk([0.5, 0.5, 0.5])[:3, 3]
    assert len(ikn.solutions(p)) == 4
    with pytest.raises(UnreachableError, match="joint limits"):
        ikn.solve(p, q_near=np.zeros(3))


def test_world_target_through_vehicle_pose():
    """Resolved-motion use: vehicle pose chosen, arm joints from IK of the world target."""
    r = load_robot("jr2")
    k = kinematics(r)
    eta = np.concatenate([[0.4, -0.3, 0.7], np.deg2rad([5.0, -30.0, 95.0, 20.0, 80.0, 10.0])])
    Tw = k.ee_transform(eta)
    q = arm_ik(r).solve(arm_target(r, eta[:3], Tw), eta[3:])
    assert np.abs(q - eta[3:]).max() < 1e-9
    q_pose = arm_ik(r).solve(arm_target(r, eta[:3], k.fk(eta)), eta[3:])
    assert np.abs(q_pose - eta[3:]).max() < 1e-9
    r3 = load_robot("jr2_3r")
    k3 = kinematics(r3)
    eta3 = np.array([1.0, 2.0, -2.0, 0.3, -0.4, 1.2])
    q3 = arm_ik(r3).solve(arm_target(r3, eta3[:3], k3.mu(eta3)), eta3[3:])
    assert np.abs(q3 - eta3[3:]).max() < 1e-9


def test_aubo_ik_near_singularities():
    """Elbow straight (q3 ≈ 0) and wrist singular (q5 ≈ 0), alone and together: a solution is
    always found and reproduces the pose (the joints themselves are ill-conditioned there)."""
    arm = load_robot("jr2").arm
    ik = ArmIK(arm)
    rng = np.random.default_rng(12)
    for i in range(120):
        q = rng.uniform(arm.lower, arm.upper)
        if i % 3 != 1:
            q[2] = rng.choice([0.0, 1e-12, 1e-9, -1e-6])
        if i % 3 != 0:
            q[4] = rng.choice([0.0, 1e-12, 1e-9, -1e-6])
        T = ik.fk(q)
        assert np.abs(ik.fk(ik.solve(T, q)) - T).max() < 1e-7
