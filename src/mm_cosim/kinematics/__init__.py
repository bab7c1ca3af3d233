"""Kinematics: mecanum allocation, body/inertial Jacobians, arm FK/IK.

* :mod:`.frames` — rotations, rpy convention (R = Rz(yaw) Ry(pitch) Rx(roll)), modified DH.
* :mod:`.robot` — :class:`RobotKinematics` (FK, J1, J2, J = J2 J1, J̇) of any robot description.
* :mod:`.mecanum` — allocation B for any roller arrangement, B⁺, weighted/reduced inverses.
* :mod:`.ik` — closed-form IK of the AUBO-i5 family (8 branches) and of the 3R arms.
"""

# imported on first use: a submodule (e.g. .mecanum for a plant) does not load the IK solvers
_API = {"ArmIK": "ik", "UnreachableError": "ik", "arm_ik": "ik", "arm_target": "ik",
        "RobotKinematics": "robot", "kinematics": "robot"}
__all__ = ["ArmIK", "RobotKinematics", "UnreachableError", "arm_ik", "arm_target", "kinematics"]


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_API[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
