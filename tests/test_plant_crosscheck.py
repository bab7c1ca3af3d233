"""Exudyn vs Pinocchio for the robots S1/S2 (JR2-3R) and the prototype run on: M(q), g(q),
C(q, qd) qd of the Exudyn tree against Pinocchio's CRBA/RNEA on the URDF generated from the
same description (tests/test_plants.py does JR2), and the end-effector position against
Pinocchio's forward kinematics of the tool frame, at random seeded states."""
from __future__ import annotations

import numpy as np
import pytest

from plant_models.spec import load_spec
from plant_models.tree import TreeModel

pin = pytest.importorskip("pinocchio")


def _exudyn(robot, gravity):
    s = load_spec(robot)
    m = TreeModel(s, gravity=gravity)
    m.build(np.concatenate([np.zeros(3), s.home]))
    return m


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("robot", ["jr2_3r", "prototype"])
def test_dynamics_and_tool_position_match_pinocchio(robot):
    from mm_cosim.robots.urdf import robot_urdf

    model = pin.buildModelFromXML(robot_urdf(robot))
    data = model.createData()
    spec = load_spec(robot)
    n = 3 + spec.n
    assert model.nq == model.nv == n
    mg, m0 = _exudyn(robot, 9.81), _exudyn(robot, 0.0)
    rng = np.random.default_rng(16)
    tool = model.getFrameId("tool0")
    worst = {"M": 0.0, "g": 0.0, "C": 0.0, "tool": 0.0}
    for _ in range(8):
        q = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi, 1),
                            rng.uniform(spec.joint_lower, spec.joint_upper)])
        v = rng.uniform(-1.0, 1.0, n)
        M_pin = pin.crba(model, data, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        g_pin = pin.computeGeneralizedGravity(model, data, q)
        c_pin = pin.rnea(model, data, q, v, np.zeros(n)) - g_pin
        pin.framesForwardKinematics(model, data, q)
        p_pin = data.oMf[tool].translation.copy()
        mg.set_state(q, np.zeros(n))
        worst["M"] = max(worst["M"], _rel(mg.mass_matrix(), M_pin))
        worst["g"] = max(worst["g"], _rel(-mg.rhs(), g_pin))
        pose = np.zeros(6)
        mg.tip_pose_rpy(pose)
        worst["tool"] = max(worst["tool"], float(np.linalg.norm(pose[:3] - p_pin)))
        m0.set_state(q, v)
        worst["C"] = max(worst["C"], _rel(-m0.rhs(), c_pin))
    assert max(worst["M"], worst["g"], worst["C"]) < 1e-6, worst
    assert worst["tool"] < 1e-9, worst
