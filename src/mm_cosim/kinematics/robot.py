"""Whole-robot kinematics: FK, J1, J2, J = J2·J1 and their time derivatives.

Coordinates (thesis ch. 3, one consistent form)
-----------------------------------------------
* ``η = [x_v, y_v, θ_v, θ_1..θ_n]``: vehicle position (m, world), heading (rad), arm joints.
* ``ξ = [u, v, r, θ̇_1..θ̇_n]``: body-frame vehicle twist (m/s forward, m/s left, rad/s) and
  joint rates — the commands/velocities the controllers use.
* ``η̇ = J1(η) ξ`` with ``J1 = blockdiag(Rz(θ_v) (3x3 planar), I_n)`` (eq. 3.1).
* Task ``μ``: the end-effector pose ``[x, y, z, roll, pitch, yaw]`` (``R = Rz(yaw) Ry(pitch)
  Rx(roll)``, world frame, z from the ground) for 6-dof arms and arm-less platforms (there the
  "end-effector" is the vehicle frame), the position ``[x, y, z]`` for 3R arms (eq. 3.4).
* ``μ̇ = J2(η) η̇`` (J2 = ∂μ/∂η, the *analytic* Jacobian: its orientation rows are rpy rates),
  ``μ̇ = J(η) ξ`` with ``J = J2 J1``, and ``μ̈ = J ξ̇ + J̇ ξ`` with
  ``J̇ = J̇2(η, J1 ξ) J1 + J2 J̇1`` and ``J̇1 = r · ∂J1/∂θ_v``. (The thesis' eq. 3.18/3.24
  write ``J̇1 η̇`` and ``J2 = J1``, index typos; this is the consistent form.)

The world frame has z up from the ground; the vehicle frame is ``d_v`` above it. The arm base
is at ``(L_v, 0, d_1)`` in the vehicle frame; arm links follow modified DH (see
:mod:`mm_cosim.robots.description`), the tool transform follows the last joint.
"""
from __future__ import annotations

import math

import numpy as np

from ..robots.description import RobotDescription
from .frames import (dh_modified, matrix_to_rpy, rotz, rpy_rate_matrix, rpy_rate_matrix_dot,
                     transform)

_Z = np.array([0.0, 0.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (np.cross costs ~10x more for these small arrays)."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


class RobotKinematics:
    """Kinematics of one :class:`RobotDescription` (no FMI, no dynamics).

    ``task`` = "pose" (6 rows) or "position" (3 rows); default "position" for arms with
    fewer than 6 joints, else "pose".
    """

    def __init__(self, desc: RobotDescription, task: str | None = None):
        self.desc = desc
        self.n = desc.n_arm
        self.dof = desc.dof
        if task is None:
            task = "position" if 0 < self.n < 6 else "pose"
        if task not in ("pose", "position"):
            raise ValueError(f"task must be 'pose' or 'position', got {task!r}")
        self.task = task
        self.m = 6 if task == "pose" else 3
        arm = desc.arm
        self._dh = [] if arm is None else [(j.alpha, j.a, j.offset, j.d) for j in arm.joints]
        self._mount = np.eye(4) if arm is None else arm.mount()
        self._tool = np.eye(4) if arm is None else arm.tool
        self._memo = None

    # ------------------------------------------------------------------ frames
    def _check(self, eta) -> np.ndarray:
        eta = np.asarray(eta, dtype=float)
        if eta.shape != (self.dof,):
            raise ValueError(f"{self.desc.name}: η needs {self.dof} elements, got shape {eta.shape}")
        return eta

    def vehicle_transform(self, eta) -> np.ndarray:
        eta = np.asarray(eta, dtype=float)
        return transform(rotz(eta[2]), [eta[0], eta[1], self.desc.d_v])

    def arm_frames(self, q) -> list[np.ndarray]:
        """DH frames 0 (arm base) .. n in the arm base frame, then the tool frame."""
        T = np.eye(4)
        out = [T]
        for (al, a, off, d), qi in zip(self._dh, q):
            T = T @ dh_modified(al, a, off + qi, d)
            out.append(T)
        out.append(T @ self._tool)
        return out

    def arm_fk(self, q) -> np.ndarray:
        """4x4 tool frame in the arm base frame."""
        return self.arm_frames(np.asarray(q, dtype=float))[-1]

    def frames(self, eta) -> list[np.ndarray]:
        """World frames: vehicle, arm base, DH frames 1..n, tool."""
        eta = self._check(eta)
        Tv = self.vehicle_transform(eta)
        Tb = Tv @ self._mount
        return [Tv] + [Tb @ T for T in self.arm_frames(eta[3:])]

    def ee_transform(self, eta) -> np.ndarray:
        """4x4 end-effector (tool) frame in the world; the vehicle frame if there is no arm."""
        return self.frames(eta)[-1] if self.n else self.vehicle_transform(self._check(eta))

    def fk(self, eta) -> np.ndarray:
        """End-effector pose [x, y, z, roll, pitch, yaw] (m, rad) for every robot."""
        T = self._geom(self._check(eta))[2]
        return np.concatenate([T[:3, 3], matrix_to_rpy(T[:3, :3])])

    def mu(self, eta) -> np.ndarray:
        """The task vector: pose (6) or position (3)."""
        p = self.fk(eta)
        return p if self.task == "pose" else p[:3]

    # ------------------------------------------------------------------ Jacobians
    def J1(self, eta) -> np.ndarray:
        """η̇ = J1(η) ξ (dof x dof)."""
        eta = self._check(eta)
        J = np.eye(self.dof)
        J[:2, :2] = rotz(eta[2])[:2, :2]
        return J

    def J1dot(self, eta, xi) -> np.ndarray:
        """dJ1/dt along ξ (θ̇_v = r = ξ[2])."""
        eta = self._check(eta)
        r = float(np.asarray(xi, dtype=float)[2])
        c, s = math.cos(eta[2]), math.sin(eta[2])
        Jd = np.zeros((self.dof, self.dof))
        Jd[:2, :2] = r * np.array([[-s, -c], [c, -s]])
        return Jd

    def _geom(self, eta):
        """(kinds, Z, O, T_ee): unit axis and a point on it per coordinate (world), the tool
        frame. Cached for the last η, since J, J̇ and FK of one control step share it."""
        key = eta.tobytes()
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        if self.n:
            F = self.frames(eta)
            Tv, Te = F[0], F[-1]
            Fj = F[2:2 + self.n]
        else:
            Tv = Te = self.vehicle_transform(eta)
            Fj = []
        Z = np.empty((self.dof, 3))
        O = np.empty((self.dof, 3))
        Z[0], Z[1], Z[2] = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), _Z
        O[:3] = Tv[:3, 3]
        for i, Ti in enumerate(Fj):           # joint i+1 rotates about z of DH frame i+1
            Z[3 + i] = Ti[:3, 2]
            O[3 + i] = Ti[:3, 3]
        out = (Z, O, Te)
        self._memo = (key, out)
        return out

    def geometric_jacobian(self, eta) -> np.ndarray:
        """6 x dof: [v_ee; ω] (world) = Jg η̇, v_ee the velocity of the tool point."""
        eta = self._check(eta)
        Z, O, Te = self._geom(eta)
        Jg = np.zeros((6, self.dof))
        Jg[:3, :2] = Z[:2].T
        Jg[:3, 2:] = _cross(Z[2:], Te[:3, 3] - O[2:]).T
        Jg[3:, 2:] = Z[2:].T
        return Jg

    def geometric_jacobian_dot(self, eta, eta_dot) -> np.ndarray:
        """dJg/dt along η̇ (6 x dof)."""
        eta = self._check(eta)
        ed = np.asarray(eta_dot, dtype=float)
        Z, O, Te = self._geom(eta)
        pe = Te[:3, 3]
        R = slice(2, self.dof)                       # revolute coordinates
        wz = Z[R] * ed[R, None]                      # ω contributions
        zxo = _cross(wz, O[R])
        # exclusive prefix sums: what the bodies *before* joint k contribute
        W = np.vstack([np.zeros(3), np.cumsum(wz, axis=0)[:-1]])      # ω of the body carrying axis k
        S = np.vstack([np.zeros(3), np.cumsum(zxo, axis=0)[:-1]])
        v_lin = np.array([ed[0], ed[1], 0.0])
        v_o = v_lin + _cross(W, O[R]) - S           # velocity of the point O_k
        w_all = wz.sum(axis=0)
        v_e = v_lin + _cross(w_all, pe) - zxo.sum(axis=0)
        zd = _cross(W, Z[R])
        Jd = np.zeros((6, self.dof))
        Jd[:3, R] = (_cross(zd, pe - O[R]) + _cross(Z[R], v_e - v_o)).T
        Jd[3:, R] = zd.T
        return Jd

    # analytic (task) Jacobians from geometric ones; shared with the Pinocchio fast path of
    # mm_cosim.dynamics.NominalModel, which supplies Jg, J̇g itself
    def task_jacobians(self, Jg: np.ndarray, R_ee: np.ndarray, Jgd: np.ndarray | None = None,
                       eta_dot=None) -> tuple[np.ndarray, np.ndarray | None]:
        """(J2, J̇2) from the geometric Jacobian ``Jg`` (and ``J̇g`` along ``eta_dot``)."""
        if self.task == "position":
            return Jg[:3], None if Jgd is None else Jgd[:3]
        rpy = matrix_to_rpy(R_ee)
        if abs(math.cos(rpy[1])) < 1e-9:
            raise ValueError("pitch = ±90°: rpy rates undefined (representation singularity)")
        E = rpy_rate_matrix(rpy)
        Jw = np.linalg.solve(E, Jg[3:])            # E⁻¹ Jω
        J2 = np.vstack([Jg[:3], Jw])
        if Jgd is None:
            return J2, None
        Ed = rpy_rate_matrix_dot(rpy, Jw @ np.asarray(eta_dot, dtype=float))
        return J2, np.vstack([Jgd[:3], np.linalg.solve(E, Jgd[3:] - Ed @ Jw)])

    def J_and_Jdot_from_geometric(self, eta, xi, Jg, R_ee, Jgd_of_J1xi):
        """(J, J̇) in ξ coordinates from ``Jg`` and ``J̇g`` (the latter along η̇ = J1 ξ)."""
        J1 = self.J1(eta)
        J2, J2d = self.task_jacobians(Jg, R_ee, Jgd_of_J1xi, J1 @ np.asarray(xi, float))
        return J2 @ J1, J2d @ J1 + J2 @ self.J1dot(eta, xi)

    def J2(self, eta) -> np.ndarray:
        """μ̇ = J2(η) η̇ (m x dof), analytic (rpy-rate) Jacobian for the pose task."""
        eta = self._check(eta)
        return self.task_jacobians(self.geometric_jacobian(eta), self._geom(eta)[2][:3, :3])[0]

    def J2dot(self, eta, eta_dot) -> np.ndarray:
        """dJ2/dt along η̇."""
        eta = self._check(eta)
        return self.task_jacobians(self.geometric_jacobian(eta), self._geom(eta)[2][:3, :3],
                                   self.geometric_jacobian_dot(eta, eta_dot), eta_dot)[1]

    def J(self, eta) -> np.ndarray:
        """μ̇ = J(η) ξ, J = J2 J1 (m x dof)."""
        return self.J2(eta) @ self.J1(eta)

    def Jdot(self, eta, xi) -> np.ndarray:
        """dJ/dt along ξ: μ̈ = J ξ̇ + J̇ ξ."""
        eta = self._check(eta)
        xi = np.asarray(xi, dtype=float)
        ed = self.J1(eta) @ xi
        return self.J_and_Jdot_from_geometric(eta, xi, self.geometric_jacobian(eta),
                                              self._geom(eta)[2][:3, :3],
                                              self.geometric_jacobian_dot(eta, ed))[1]


_CACHE: dict[str, RobotKinematics] = {}


def kinematics(robot: RobotDescription | str, task: str | None = None) -> RobotKinematics:
    """:class:`RobotKinematics` of a description or a robot name (named ones cached)."""
    if isinstance(robot, str):
        key = f"{robot}:{task}"
        if key not in _CACHE:
            from ..robots import load_robot
            _CACHE[key] = RobotKinematics(load_robot(robot), task)
        return _CACHE[key]
    return RobotKinematics(robot, task)
