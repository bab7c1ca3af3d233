"""The scalar-math closed-form IK (ArmIK.solve_fast) equals the numpy reference (ArmIK.solve)
at 1000 random reachable targets per arm, from random nearby joint references; both raise
the same error where no branch lies within the joint limits."""
import numpy as np
import pytest

from mm_cosim.kinematics.ik import UnreachableError, arm_ik
from mm_cosim.robots import load_robot


@pytest.mark.parametrize("robot", ["jr2", "jr2_3r", "prototype"])
def test_scalar_closed_form_equals_reference(robot):
    rd = load_robot(robot)
    ik = arm_ik(rd)
    rng = np.random.default_rng(17)
    lo = np.maximum(np.asarray(rd.arm.lower, float), -2 * np.pi)
    hi = np.minimum(np.asarray(rd.arm.upper, float), 2 * np.pi)
    solved = 0
    for k in range(1000):
        q = rng.uniform(lo, hi)
        if k % 20 == 0 and rd.arm.n == 6:
            q[4] = rng.uniform(-1e-10, 1e-10)  # wrist singular: θ6 taken from the reference
        q_near = q + rng.normal(scale=0.3, size=q.size)
        T = ik.fk(q)
        try:
            ref = ik.solve(T, q_near)
        except UnreachableError:
            with pytest.raises(UnreachableError):
                ik.solve_fast(T, q_near)
            continue
        got = ik.solve_fast(T, q_near)
        np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)
        solved += 1
    assert solved > 900
