"""Nominal rigid-body model for controllers: M, n, g, J, J̇ in the controllers' coordinates.

Coordinates: ``q = η = [x_v, y_v, θ_v, θ_1..θ_n]`` (m, rad) and ``qd = ξ = [u, v, r,
θ̇_1..θ̇_n]`` (body twist of the vehicle, joint rates; see :mod:`mm_cosim.kinematics.robot`).
The equations of motion (thesis eq. 3.17, consistent form) are::

    M(η) ξ̇ + n(η, ξ) + g(η) = σ,     σ = [F_u, F_v, τ_r, τ_1..τ_n]

with ``σ`` the generalized forces dual to ξ: body-frame force (N) along u and v, yaw torque
(N m), joint torques (N m). Wheel motor torques ``τ_w`` (FL, FR, RL, RR, N m) enter as
``σ_b = Bᵀ τ_w`` (:meth:`NominalModel.actuator_matrix`, thesis eq. 3.22). With
``η̇ = J1 ξ`` and the inertial-coordinate model ``M_η η̈ + c_η(η, η̇) + g_η = τ_η``::

    M = J1ᵀ M_η J1,   n = J1ᵀ (M_η J̇1 ξ + c_η(η, J1 ξ)),   g = J1ᵀ g_η,   σ = J1ᵀ τ_η

(the thesis' eq. 3.18 writes ``J̇1 η̇``; it is ``J̇1 ξ``). ``n`` holds Coriolis and centrifugal
terms only (no friction). The inertial-coordinate terms come from Pinocchio (CRBA, RNEA)
on the URDF of :func:`mm_cosim.robots.urdf.robot_urdf`, which lumps the wheel-spin inertia
into the base (exact for rolling without slip, rollers neglected).

Model error: ``param_error = e`` scales every body's inertial parameters (mass, first and
second moments) by ``1 + e``; with ``seed`` each body gets its own factor drawn uniformly
from ``[1 - |e|, 1 + |e|]`` (``self.factors`` records them). ``payload_mass`` (kg) is a point
mass at the tool frame.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .kinematics.robot import RobotKinematics
from .robots import RobotDescription, load_robot
from .robots.urdf import robot_urdf

GRAVITY = 9.81  # m/s², world -z


class NominalModel:
    """Rigid-body model of a robot description (or name) for model-based controllers."""

    def __init__(self, robot: RobotDescription | str, param_error: float = 0.0, *,
                 payload_mass: float = 0.0, seed: int | None = None, task: str | None = None):
        self.desc = load_robot(robot) if isinstance(robot, str) else robot
        self.kin = RobotKinematics(self.desc, task)
        self.dof = self.desc.dof
        self.model = pin.buildModelFromXML(robot_urdf(self.desc))
        self.model.gravity = pin.Motion(np.array([0, 0, -GRAVITY, 0, 0, 0]))
        if self.model.nq != self.dof or self.model.nv != self.dof:
            raise RuntimeError(f"URDF of {self.desc.name}: nq={self.model.nq}, expected {self.dof}")
        self.param_error = float(param_error)
        self.seed = seed
        nb = self.model.njoints - 1
        if seed is None:
            self.factors = np.full(nb, 1.0 + self.param_error)
        else:
            rng = np.random.default_rng(seed)
            e = abs(self.param_error)
            self.factors = rng.uniform(1.0 - e, 1.0 + e, nb)
        for i in range(1, self.model.njoints):
            Y = self.model.inertias[i]
            k = float(self.factors[i - 1])
            self.model.inertias[i] = pin.Inertia(Y.mass * k, Y.lever.copy(), Y.inertia * k)
        self._last = self.model.njoints - 1
        self._last_inertia = pin.Inertia(self.model.inertias[self._last])
        self._tool_in_last = np.zeros(3)
        if self.desc.arm is not None:
            fid = self.model.getFrameId("tool0")
            self._tool_in_last = self.model.frames[fid].placement.translation.copy()
        self._ee_frame = self.model.getFrameId("tool0" if self.desc.arm is not None else "base_link")
        self.payload_mass = 0.0
        self.set_payload(payload_mass)
        self.data = self.model.createData()

    # ------------------------------------------------------------------ setup
    def set_payload(self, mass: float) -> None:
        """Point mass (kg) at the tool frame (ignored for arm-less platforms)."""
        if mass < 0:
            raise ValueError(f"payload mass must be >= 0, got {mass}")
        self.payload_mass = float(mass)
        Y = pin.Inertia(self._last_inertia)
        if self.desc.arm is not None and mass > 0:
            Y = Y + pin.Inertia(float(mass), self._tool_in_last, np.zeros((3, 3)))
        self.model.inertias[self._last] = Y
        self.data = self.model.createData()

    # ------------------------------------------------------------------ inertial coordinates
    def _qv(self, q):
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof,):
            raise ValueError(f"{self.desc.name}: q needs {self.dof} elements, got shape {q.shape}")
        return q

    def M_inertial(self, q) -> np.ndarray:
        """M_η (dof x dof) for η̈."""
        M = pin.crba(self.model, self.data, self._qv(q))
        return np.triu(M) + np.triu(M, 1).T

    def g_inertial(self, q) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, self._qv(q)).copy()

    def c_inertial(self, q, eta_dot) -> np.ndarray:
        """Coriolis/centrifugal c_η(η, η̇)."""
        q = self._qv(q)
        return pin.rnea(self.model, self.data, q, np.asarray(eta_dot, float), np.zeros(self.dof)) \
            - self.g_inertial(q)

    # ------------------------------------------------------------------ controllers' coordinates
    def M(self, q) -> np.ndarray:
        """Mass matrix for ξ̇ (kg, kg m, kg m²)."""
        J1 = self.kin.J1(q)
        return J1.T @ self.M_inertial(q) @ J1

    def n(self, q, qd) -> np.ndarray:
        """Coriolis + centrifugal terms (N, N m) at body velocity ξ = qd."""
        q = self._qv(q)
        xi = np.asarray(qd, dtype=float)
        J1 = self.kin.J1(q)
        a = self.kin.J1dot(q, xi) @ xi
        h = pin.rnea(self.model, self.data, q, J1 @ xi, a) - self.g_inertial(q)
        return J1.T @ h

    def g(self, q) -> np.ndarray:
        """Gravity terms (N, N m); zero on the planar base coordinates."""
        return self.kin.J1(q).T @ self.g_inertial(q)

    def J(self, q) -> np.ndarray:
        """Task Jacobian μ̇ = J ξ (as :class:`~mm_cosim.kinematics.robot.RobotKinematics`,
        geometric part from Pinocchio: the same numbers, ~10x faster)."""
        q = self._qv(q)
        pin.computeJointJacobians(self.model, self.data, q)
        Jg = pin.getFrameJacobian(self.model, self.data, self._ee_frame, pin.LOCAL_WORLD_ALIGNED)
        R = pin.updateFramePlacement(self.model, self.data, self._ee_frame).rotation
        return self.kin.task_jacobians(Jg, R)[0] @ self.kin.J1(q)

    def Jdot(self, q, qd) -> np.ndarray:
        """dJ/dt along ξ = qd: μ̈ = J ξ̇ + J̇ ξ."""
        q = self._qv(q)
        xi = np.asarray(qd, dtype=float)
        ed = self.kin.J1(q) @ xi
        pin.computeJointJacobiansTimeVariation(self.model, self.data, q, ed)
        Jg = pin.getFrameJacobian(self.model, self.data, self._ee_frame, pin.LOCAL_WORLD_ALIGNED)
        Jgd = pin.getFrameJacobianTimeVariation(self.model, self.data, self._ee_frame,
                                                pin.LOCAL_WORLD_ALIGNED)
        R = pin.updateFramePlacement(self.model, self.data, self._ee_frame).rotation
        return self.kin.J_and_Jdot_from_geometric(q, xi, Jg, R, Jgd)[1]

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """σ = M ξ̇ + n + g."""
        return self.M(q) @ np.asarray(qdd, float) + self.n(q, qd) + self.g(q)

    def forward_dynamics(self, q, qd, sigma) -> np.ndarray:
        """ξ̇ = M⁻¹ (σ - n - g)."""
        return np.linalg.solve(self.M(q), np.asarray(sigma, float) - self.n(q, qd) - self.g(q))

    def actuator_matrix(self) -> np.ndarray:
        """dof x (4 + n): σ = A [τ_FL, τ_FR, τ_RL, τ_RR, τ_1..τ_n] with A = blockdiag(Bᵀ, I)."""
        B = self.desc.wheels.allocation_matrix()
        A = np.zeros((self.dof, 4 + self.desc.n_arm))
        A[:3, :4] = B.T
        A[3:, 4:] = np.eye(self.desc.n_arm)
        return A
