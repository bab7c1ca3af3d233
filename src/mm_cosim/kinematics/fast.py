"""Compiled kinematics for the controllers' hot path (Pinocchio), allocated once.

:class:`PinKinematics` is a kinematic-only Pinocchio model of a robot description built
directly from its modified-DH data (no URDF text, so no rounding of the placements):

* ``base=True``: a planar joint (``JointModelPlanar``, configuration ``[x, y, cos ψ, sin ψ]``,
  velocity ``[u, v, r]`` in the *vehicle* frame) ``d_v`` above the ground, the arm mount
  ``(L_v, 0, d_1)`` turned by ``mount_yaw``, then the arm. Its velocity is exactly the
  controllers' ``ξ = [u, v, r, θ̇]`` (:mod:`mm_cosim.kinematics.robot`), so the frame Jacobian
  in ``LOCAL_WORLD_ALIGNED`` is the whole-body ``J`` (6 x dof, world ``[v; ω]`` of the tool
  point per ξ) without a ``J1`` product.
* ``base=False``: the arm alone, its base frame = the model's world (the IK's frame).

Joint ``i`` sits at ``Tz(d_{i-1}) Rx(α_i) Tx(a_i) Rz(offset_i)`` after joint ``i - 1`` and turns
about its z; ``Tz(d_n) tool`` is the tool frame. Every call writes into the one ``data`` of the
instance (not thread-safe; one instance per controller).

Reference: :class:`~mm_cosim.kinematics.robot.RobotKinematics` (plain numpy); the two agree to
1e-9 (tests/test_fastpath_s3.py).
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..robots.description import RobotDescription
from .frames import rotx, rotz

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _se3(R, p) -> pin.SE3:
    return pin.SE3(np.asarray(R, dtype=float), np.asarray(p, dtype=float))


class PinKinematics:
    """FK, frame Jacobian and ``J̇ ξ`` of a planar base + serial arm (or the arm alone).

    ``q_of(eta)`` fills the preallocated Pinocchio configuration from ``η = [x, y, ψ, θ]``
    (``base=True``) or ``θ`` (``base=False``); :meth:`fk_jacobian` returns the tool frame
    position (3,), rotation (3x3) and ``J`` (6 x nv, rows ``[v; ω]`` world, columns ξ).
    """

    def __init__(self, desc: RobotDescription, *, base: bool = True, L_v: float | None = None,
                 d_1: float | None = None, d_v: float | None = None, mount_yaw: float | None = None):
        arm = desc.arm
        if arm is None:
            raise ValueError(f"robot '{desc.name}' has no arm")
        self.base = bool(base)
        self.n = arm.n
        L_v = arm.L_v if L_v is None else float(L_v)
        d_1 = arm.d_1 if d_1 is None else float(d_1)
        d_v = desc.d_v if d_v is None else float(d_v)
        mount_yaw = arm.mount_yaw if mount_yaw is None else float(mount_yaw)
        m = pin.Model()
        m.name = f"{desc.name}_kin"
        parent = 0
        prev = np.eye(4)                                   # placement before the next joint
        if self.base:
            parent = m.addJoint(0, pin.JointModelPlanar(), _se3(np.eye(3), [0.0, 0.0, d_v]), "base")
            prev = np.eye(4)
            prev[:3, :3] = rotz(mount_yaw)
            prev[:3, 3] = [L_v, 0.0, d_1]
        for i, j in enumerate(arm.joints):
            T = np.eye(4)
            T[:3, :3] = rotx(j.alpha) @ rotz(j.offset)
            T[:3, 3] = [j.a, 0.0, 0.0]
            T = prev @ T
            parent = m.addJoint(parent, pin.JointModelRZ(), _se3(T[:3, :3], T[:3, 3]), f"joint_{i + 1}")
            prev = np.eye(4)
            prev[2, 3] = j.d
        Tt = prev @ arm.tool
        self.fid = m.addFrame(pin.Frame("tool0", parent, 0, _se3(Tt[:3, :3], Tt[:3, 3]),
                                        pin.FrameType.OP_FRAME))
        self.model = m
        self.data = m.createData()
        self.nq, self.nv = m.nq, m.nv
        self.q = pin.neutral(m)
        self.v = np.zeros(self.nv)
        self._zero_a = np.zeros(self.nv)

    # ------------------------------------------------------------------ configuration
    def q_of(self, eta) -> np.ndarray:
        """The (preallocated) Pinocchio configuration of η (world pose + joints) or θ."""
        q = self.q
        if self.base:
            psi = float(eta[2])
            q[0] = eta[0]
            q[1] = eta[1]
            q[2] = math.cos(psi)
            q[3] = math.sin(psi)
            q[4:] = eta[3:]
        else:
            q[:] = eta
        return q

    # ------------------------------------------------------------------ evaluation
    def fk(self, eta) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (3,) and rotation (3x3), world (or arm base) frame."""
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, self.q_of(eta))
        M = pin.updateFramePlacement(m, d, self.fid)
        return M.translation, M.rotation

    def fk_jacobian(self, eta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, R, J): tool frame and J (6 x nv, world ``[v; ω]`` per ξ) from one pass."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, self.q_of(eta))
        M = pin.updateFramePlacement(m, d, self.fid)
        return M.translation, M.rotation, pin.getFrameJacobian(m, d, self.fid, _LWA)

    def jacobian(self, eta) -> np.ndarray:
        return self.fk_jacobian(eta)[2]

    def jdot_xi(self, eta, xi) -> np.ndarray:
        """``J̇ ξ`` (6,): the tool point's classical acceleration [a; α] at ξ̇ = 0 (world)."""
        m, d = self.model, self.data
        self.v[:] = xi
        pin.forwardKinematics(m, d, self.q_of(eta), self.v, self._zero_a)
        return pin.getFrameClassicalAcceleration(m, d, self.fid, _LWA).vector
