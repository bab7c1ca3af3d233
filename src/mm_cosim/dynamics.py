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

Hot path: :meth:`NominalModel.fast` returns a :class:`FastTerms` that computes everything a
dynamic control law needs at one sample (J, J̇ in ξ coordinates, M, n + g, EE pose, M⁻¹x)
in one Pinocchio pass on preallocated buffers; the per-quantity methods above stay as the
plain reference the tests compare it with.
"""
from __future__ import annotations

import math
import weakref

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
        self._fast: weakref.WeakSet = weakref.WeakSet()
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
        for f in self._fast:
            f.rebuild()

    def fast(self, rows: str = "position") -> "FastTerms":
        """A :class:`FastTerms` on this model (its own Pinocchio data; follows payload changes)."""
        f = FastTerms(self, rows)
        self._fast.add(f)
        return f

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


def planar_base_model(model: pin.Model, ee_frame: int) -> tuple[pin.Model, int]:
    """The model of :func:`robot_urdf` (base joints ``base_x``, ``base_y``, ``base_yaw``)
    with the three base joints replaced by one Pinocchio planar joint, and the id of
    ``ee_frame`` in it.

    Pinocchio's planar joint has ``q = [x, y, cos θ, sin θ]`` and velocity ``[u, v, r]`` in
    the *body* frame, i.e. ξ itself: its CRBA, RNEA and Jacobians are directly ``M``,
    ``n + g`` and ``J`` in ξ coordinates (no ``J1`` products). The lumped wheel-spin mass of
    ``base_y`` is a point mass on the yaw axis, so merging it into the yawing body is exact.
    """
    names = list(model.names)
    ix, iy, iw = (names.index(n) for n in ("base_x", "base_y", "base_yaw"))
    if (ix, iy, iw) != (1, 2, 3) or any(not model.jointPlacements[i].isIdentity() for i in (iy, iw)):
        raise RuntimeError("planar_base_model: unexpected base joints (expected robot_urdf's tree)")
    pm = pin.Model()
    pm.name = model.name
    pm.gravity = model.gravity
    jb = pm.addJoint(0, pin.JointModelPlanar(), model.jointPlacements[ix], "base")
    Yb = model.inertias[ix] + model.inertias[iy] + model.inertias[iw]
    pm.appendBodyToJoint(jb, Yb, pin.SE3.Identity())
    jmap = {0: 0, ix: jb, iy: jb, iw: jb}
    for i in range(iw + 1, model.njoints):
        j = pm.addJoint(jmap[model.parents[i]], model.joints[i], model.jointPlacements[i], names[i])
        pm.appendBodyToJoint(j, model.inertias[i], pin.SE3.Identity())
        jmap[i] = j
    fr = model.frames[ee_frame]
    if fr.parentJoint in (ix, iy):
        raise RuntimeError(f"planar_base_model: frame {fr.name} is not on a yawing body")
    fid = pm.addFrame(pin.Frame(fr.name, jmap[fr.parentJoint], 0, fr.placement, pin.FrameType.OP_FRAME))
    return pm, fid


class FastTerms:
    """One-pass per-sample terms of a :class:`NominalModel` for the control laws' hot path.

    ``rows``: ``"position"`` (3 task rows, EE linear velocity, m/s) or ``"twist"`` (6 rows
    ``[v; ω]``, world frame, geometric: the EE twist). After :meth:`update` ``(q, qd)``
    (``q = η``, ``qd = ξ``, as :class:`NominalModel`):

    * ``J`` (m x dof, ``μ̇ = J ξ``), ``Jd`` (``J̇`` along ξ: ``μ̈ = J ξ̇ + J̇ ξ``);
    * ``M`` (dof x dof, ξ coordinates), ``h = n + g`` (dof; N, N m);
    * with ``pose=True``: ``p`` (3, m), ``R`` (3x3): EE (tool0) position and rotation;
    * :meth:`solve_M` ``(x)`` = ``M⁻¹ x`` (Pinocchio's Cholesky of this sample's ``M``).

    The same numbers as :meth:`NominalModel.J`/``Jdot``/``M``/``n``/``g`` (tests: 1e-9),
    from one Jacobian-time-variation pass, one CRBA and one RNEA on the planar-base model
    of :func:`planar_base_model` (velocity = ξ). Buffers are allocated once; per step only
    the arrays Pinocchio returns are new.
    """

    def __init__(self, nm: NominalModel, rows: str = "position"):
        if rows not in ("position", "twist"):
            raise ValueError(f"rows must be 'position' or 'twist', got {rows!r}")
        self.nm, self.rows = nm, rows
        self.dof = nm.dof
        self.m = 3 if rows == "position" else 6
        self.qp = np.zeros(nm.dof + 1)   # planar configuration [x, y, cos θ, sin θ, θ_1..]
        self.zero = np.zeros(nm.dof)
        self._lwa = pin.LOCAL_WORLD_ALIGNED
        self.rebuild()

    def rebuild(self) -> None:
        """Re-read the inertial parameters of the nominal model (after a payload change)."""
        self.model, self.fid = planar_base_model(self.nm.model, self.nm._ee_frame)
        self.data = self.model.createData()
        self._chol = False

    def update(self, q: np.ndarray, qd: np.ndarray, pose: bool = False) -> None:
        """Evaluate the terms at ``(q, qd)`` (float arrays of dof elements)."""
        model, data, fid, qp = self.model, self.data, self.fid, self.qp
        x = q.tolist()
        th = x[2]
        x[2:3] = (math.cos(th), math.sin(th))
        qp[:] = x
        pin.computeJointJacobiansTimeVariation(model, data, qp, qd)
        m = self.m
        if m == 6:
            self.J = pin.getFrameJacobian(model, data, fid, self._lwa)
            self.Jd = pin.getFrameJacobianTimeVariation(model, data, fid, self._lwa)
        else:
            self.J = pin.getFrameJacobian(model, data, fid, self._lwa)[:3]
            self.Jd = pin.getFrameJacobianTimeVariation(model, data, fid, self._lwa)[:3]
        if pose:
            oMf = pin.updateFramePlacement(model, data, fid)
            self.p, self.R = oMf.translation, oMf.rotation
        self.M = pin.crba(model, data, qp)
        self.h = pin.rnea(model, data, qp, qd, self.zero)
        self._chol = False

    def solve_M(self, x: np.ndarray) -> np.ndarray:
        """``M⁻¹ x`` at the last :meth:`update`."""
        if not self._chol:  # data.M still holds this sample's CRBA (RNEA leaves it alone)
            pin.cholesky.decompose(self.model, self.data)
            self._chol = True
        return pin.cholesky.solve(self.model, self.data, x)
