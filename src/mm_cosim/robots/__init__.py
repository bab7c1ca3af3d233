"""Robot descriptions as data (TOML/URDF files under robots/data) and their loader.

``load_robot("jr2")`` (or a path to your own TOML file) returns a typed
:class:`RobotDescription`; :func:`mm_cosim.robots.urdf.jr2_urdf` turns it into a URDF with
the planar base as virtual joints (for Pinocchio). Schema: :mod:`.description`.
"""
from .description import (ArmSpec, BaseSpec, Inertial, JointSpec, RobotDescription, WheelSpec,
                          available_robots, load_robot, parse_robot)

__all__ = ["ArmSpec", "BaseSpec", "Inertial", "JointSpec", "RobotDescription", "WheelSpec",
           "available_robots", "load_robot", "parse_robot"]
