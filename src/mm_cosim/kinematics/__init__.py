"""Kinematics: mecanum allocation, body/inertial Jacobians, arm FK/IK.

* :mod:`.frames` — rotations, rpy convention (R = Rz(yaw) Ry(pitch) Rx(roll)), modified DH.
* :mod:`.robot` — :class:`RobotKinematics` (FK, J1, J2, J = J2 J1, J̇) of any robot description.
* :mod:`.mecanum` — allocation B for any roller arrangement, B⁺, weighted/reduced inverses.
* :mod:`.ik` — closed-form IK of the AUBO-i5 family (8 branches) and of the 3R arms.
"""
from .ik import ArmIK, UnreachableError, arm_ik, arm_target
from .robot import RobotKinematics, kinematics

__all__ = ["ArmIK", "RobotKinematics", "UnreachableError", "arm_ik", "arm_target", "kinematics"]
