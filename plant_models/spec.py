"""Plant spec from a robot description (:func:`mm_cosim.robots.load_robot`).

No robot numbers live here: everything comes from the description files. The rigid base
is the chassis + the four (non-spinning) wheel bodies at ``(±lx, ±ly, R - d_v)`` + the
fixed arm base link at the mount, all in the vehicle frame; the same lumping as the
URDF of :mod:`mm_cosim.robots.urdf`, which the verification tests load into Pinocchio.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from mm_cosim.errors import ConfigError

from .tree import ArmLink, Inertial, MobileManipulatorSpec, combine, ht, mdh, rot_z


def _inertial(i) -> Inertial:
    return Inertial(float(i.mass), np.asarray(i.com, dtype=float), np.asarray(i.inertia, dtype=float))


def spec_from_description(desc) -> MobileManipulatorSpec:
    """:class:`MobileManipulatorSpec` of a :class:`mm_cosim.robots.RobotDescription`."""
    if desc.arm is None:
        raise ConfigError("this plant needs a robot with an arm", source=desc.source, element="arm")
    w, b, arm = desc.wheels, desc.base, desc.arm
    parts = [_inertial(b.inertial)]
    Iw = np.diag([w.inertia_transverse, w.inertia_spin, w.inertia_transverse])
    for x, y in w.positions():
        parts.append(Inertial(w.mass, np.array([x, y, w.radius - b.d_v]), Iw))
    mount = ht(rot_z(arm.mount_yaw), [arm.L_v, 0.0, arm.d_1])
    if arm.base_link is not None:
        parts.append(_inertial(arm.base_link).transformed(mount))
    links = []
    for i, j in enumerate(arm.joints):
        H = mdh(j.alpha, j.a, j.d, j.offset)
        if i == 0:
            H = mount @ H
        links.append(ArmLink(j.name, H, _inertial(j.link)))
    return MobileManipulatorSpec(
        name=desc.name, d_v=float(b.d_v), base=combine(parts), wheel_radius=float(w.radius),
        lx=float(w.lx), ly=float(w.ly), roller_angles=np.asarray(w.roller_angles, dtype=float),
        wheel_inertia_spin=float(w.inertia_spin), links=tuple(links), tool_ht=np.asarray(arm.tool, dtype=float),
        home=np.asarray(arm.home, dtype=float), joint_lower=arm.lower, joint_upper=arm.upper,
        joint_velocity=arm.velocity_limits, joint_effort=np.array([j.effort for j in arm.joints]),
        wheel_max_speed=float(w.max_speed), base_size=(b.length, b.width, b.height),
        extra={"wheel_mass": float(w.mass), "wheel_width": float(w.width),
               "wheel_inertia_transverse": float(w.inertia_transverse), "source": desc.source,
               "chassis": _inertial(b.inertial), "mount": mount,
               "arm_base": None if arm.base_link is None else _inertial(arm.base_link)})


@lru_cache(maxsize=None)
def load_spec(robot: str) -> MobileManipulatorSpec:
    """Spec of a robot by name or description-file path (cached)."""
    from mm_cosim.robots import load_robot

    return spec_from_description(load_robot(robot))
