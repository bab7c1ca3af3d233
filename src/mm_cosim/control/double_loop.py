"""Robust double-loop control of the JR2 (thesis 4.2.4, eq. 4.60-4.63), torque-mode plant.

Coordinates as :mod:`mm_cosim.dynamics`: ``η`` (9), ``ξ = [u, v, r, θ̇]`` (9), dynamics
``M(η) ξ̇ + n(η, ξ) + g(η) = σ + d`` with ``σ = [Bᵀ τ_w; τ_j]`` the generalized force of the
wheel and joint torques and ``d`` everything the nominal model misses (parameter error,
payload, friction, process noise).

Outer loop (task-space kinematics, virtual velocity)::

    e1 = [p_d - p; log(R_d Rᵀ)],   ξ_vc = J⁺ (ρ̇_d + K1 e1)

with the geometric Jacobian ``J`` (6x9, EE twist = J ξ, world frame), so the 3 redundant
velocities of ``ξ_vc`` are zero (minimum norm) and the inner loop damps them.

Inner loop (configuration-space dynamics, 4.60)::

    e2   = ξ_vc - ξ
    ξ̇_vc = J⁺ (ρ̈_d + K1 ė1) + (d/dt J⁺)(ρ̇_d + K1 e1),   ė1 ≈ ρ̇_d - J ξ
    σ    = M̂ (ξ̇_vc + K2 e2 + Jᵀ e1) + n̂ + ĝ - d̂

The thesis prints the second line with ``J⁺`` where the product rule gives ``d/dt J⁺``
(computed from ``J̇`` by :func:`~mm_cosim.control.dynctrl.pinv_dot`); ``J̇`` is the exact
directional derivative of ``J`` along ``η̇ = J1 ξ`` (central difference in η of the smooth map
``J(η)``, not a difference of signals over time). With ``d̂ = d``:
``ė1 = -K1 e1 + J e2``, ``ė2 = -K2 e2 - Jᵀ e1``, so ``V = ½(e1ᵀe1 + e2ᵀe2)`` has
``V̇ = -e1ᵀK1e1 - e2ᵀK2e2`` (the ``Jᵀe1`` term cancels the cross term; 4.66-4.72).

Disturbance observer (4.61, sign-consistent form)::

    d̂ = z + K3 M̂ ξ,   ż = K3 (n̂ + ĝ - σ - d̂) - K3 (dM̂/dt) ξ   ⇒   d̂̇ = K3 (d - d̂)

The thesis adds ``e2`` inside ``ẋ3``; we leave it out, so the estimation error decays on
its own (``ė3 = -K3 e3`` for slowly varying ``d``, eq. 4.63) and the loop is a cascade.
Friction-dominated wrists: the AUBO wrist links have ~1e-4 kg m² about their axes (the plant
has no rotor inertia), so ``M̂ K2 e2`` stays below their Coulomb friction and they stick;
``inertia_floor`` raises the diagonal joint inertias of ``M̂`` to at least that value (the
reflected drive inertia a real joint has), which keeps the inner-loop gain useful.

Discrete time: ``z`` is integrated with the applied (saturated) σ, and ``∫(dM̂/dt) ξ dt`` as
``(M̂_{k+1} - M̂_k) ξ_k``. Torques: ``τ_w = (Bᵀ)⁺ σ_b``, ``τ_j = σ_j``, saturated.
"""
from __future__ import annotations

import numpy as np

from ..blocks import (POSE_UNITS, TWIST_RATE_UNITS, TWIST_UNITS, Block, Param, Port, config_units,
                      generalized_force_units, rate_units)
from ..errors import ConfigError
from .dynctrl import MecanumAllocation, nominal_model, pinv_dot
from .jplus import jr2_kinematics, rpy_matrix, so3_error


class ReferenceDoubleLoopLaw:
    """σ (9) from the desired EE motion and the measured (η, ξ); see the module docstring.

    Plain form on ``kin`` (FK, Jacobian, central-difference ``J̇``) and the model's
    per-quantity methods: the reference :class:`DoubleLoopLaw` is tested against.
    """

    def __init__(self, kin, model, K1: float = 3.0, K2: float = 10.0, K3: float = 10.0,
                 inertia_floor: float = 0.0):
        for n, v in (("K1", K1), ("K2", K2), ("K3", K3)):
            if not v > 0:
                raise ConfigError(f"gain {n} must be > 0, got {v}", element=n)
        self.kin, self.model = kin, model
        self.K1, self.K2, self.K3 = float(K1), float(K2), float(K3)
        self.inertia_floor = float(inertia_floor)
        self.reset()

    def reset(self) -> None:
        self.z = None
        self.M_prev = None
        self.xi_prev = None
        self.d_hat = np.zeros(self.kin.n)

    def jacobian_dot(self, eta, xi, eps: float = 1e-6) -> np.ndarray:
        ed = self.kin.J1(eta) @ xi
        return (self.kin.jacobian(eta + eps * ed) - self.kin.jacobian(eta - eps * ed)) / (2 * eps)

    def terms(self, eta, xi):
        """(p, R, J, J̇, M̂, n̂ + ĝ) at (η, ξ)."""
        kin, m = self.kin, self.model
        p, R = kin.fk(eta)
        J = kin.jacobian(eta)
        return p, R, J, self.jacobian_dot(eta, xi), m.M(eta), m.n(eta, xi) + m.g(eta)

    def sigma(self, pose_d, vel_d, acc_d, eta, xi) -> np.ndarray:
        eta, xi = np.asarray(eta, dtype=float), np.asarray(xi, dtype=float)
        p, R, J, Jd, M, ng = self.terms(eta, xi)
        e1 = np.concatenate([pose_d[:3] - p, so3_error(rpy_matrix(pose_d[3:6]), R)])
        Jp, Jpd = pinv_dot(J, Jd)
        r1 = vel_d + self.K1 * e1
        xi_vc = Jp @ r1
        e1_dot = vel_d - J @ xi
        xi_vc_dot = Jp @ (acc_d + self.K1 * e1_dot) + Jpd @ r1
        e2 = xi_vc - xi
        M[3:, 3:] += np.diag(np.maximum(self.inertia_floor - np.diag(M)[3:], 0.0))
        # observer state: d̂ = z + K3 M̂ ξ (z starts so that d̂(0) = 0)
        if self.z is None:
            self.z = -self.K3 * M @ xi
        else:
            self.z -= self.K3 * (M - self.M_prev) @ self.xi_prev
        self.d_hat = self.z + self.K3 * M @ xi
        self.M_prev, self.xi_prev, self._ng = M, xi.copy(), ng
        self.e1, self.e2 = e1, e2
        return M @ (xi_vc_dot + self.K2 * e2 + J.T @ e1) + ng - self.d_hat

    def observe(self, sigma_applied: np.ndarray, h: float) -> None:
        """Advance the observer over the step with the σ really applied."""
        self.z += h * self.K3 * (self._ng - sigma_applied - self.d_hat)


class DoubleLoopLaw(ReferenceDoubleLoopLaw):
    """The double-loop law on the nominal model's one-pass terms
    (:meth:`mm_cosim.dynamics.NominalModel.fast`, EE twist rows): FK, ``J`` and the exact
    ``J̇`` (Pinocchio's Jacobian time variation along ``η̇ = J1 ξ``) instead of three
    Jacobians and a central difference; ``J⁺`` and ``d/dt J⁺`` applied as products with
    ``(J Jᵀ)⁻¹`` (one 6x6 inverse). Same law as :class:`ReferenceDoubleLoopLaw`; a model
    without ``fast()`` falls back to it.
    """

    def __init__(self, kin, model, K1: float = 3.0, K2: float = 10.0, K3: float = 10.0,
                 inertia_floor: float = 0.0):
        self._ctx = None
        self._c_state = False  # the observer state lives in the kernel's buffer (after native steps)
        super().__init__(kin, model, K1, K2, K3, inertia_floor)
        fast = getattr(model, "fast", None)
        self._T = fast("twist") if fast is not None else None
        self._jidx = np.arange(3, kin.n)

    def reset(self) -> None:
        super().reset()
        self._c_state = False

    # -- the C kernel (mm_cosim.kinematics.native: mm_dl_step) -----------------------------
    def bind_native(self, alloc, native: bool | None = None) -> bool:
        """Set up the one-call step (:meth:`step_native`: law, allocation, observer update)
        for ``alloc``; False when the kernels are off or the model has no Pinocchio terms."""
        from ..kinematics import native as nat

        self._ctx = None
        L = nat.lib() if native is not False else None
        if L is None or self._T is None or alloc.B.shape != (4, 3):
            if native:
                raise ValueError("native=True but the C kernels cannot be used here")
            return False
        n = self.kin.n
        c = self._ctx = nat.Ctx(19)
        self._b = [np.zeros((6, n)), np.zeros((6, n)), np.zeros((n, n)), np.zeros(n), np.zeros(3), np.zeros((3, 3))]
        for i, a in enumerate(self._b):
            c.set(i, a)
        self._prm = np.zeros(6)
        self._st = np.zeros(1 + 4 * n + n * n + 6)
        c.set(6, self._prm)
        c.set(11, self._st)
        self._alloc = alloc
        self.native_params()
        self._dl = L.mm_dl_step
        return True

    def native_params(self) -> None:
        """Re-read the gains and the allocation's limits into the kernel's parameters."""
        c, a = self._ctx, getattr(self, "_alloc", None)
        if c is None:
            return
        self._prm[:] = (self.K1, self.K2, self.K3, self.inertia_floor, a.tau_wheel_max, self.kin.n)
        c.bind(12, a.Bt_pinv)
        c.bind(13, a.B.T)
        self._lj = np.ascontiguousarray(a.tau_joint_max, dtype=float)
        c.set(14, self._lj)

    def _pull(self) -> None:
        """The observer state (z, M_prev, xi_prev, d̂, e1, e2) from the kernel's buffer."""
        if self._c_state:
            n, b = self.kin.n, self._st
            if b[0]:
                self.z, self.M_prev = b[1:1 + n].copy(), b[1 + n:1 + n + n * n].reshape(n, n).copy()
                o = 1 + n + n * n
                self.xi_prev, self.d_hat = b[o:o + n].copy(), b[o + n:o + 2 * n].copy()
                self.e1, self.e2 = b[o + 2 * n:o + 2 * n + 6].copy(), b[o + 2 * n + 6:].copy()
            self._c_state = False

    def step_native(self, pose_d, vel_d, acc_d, eta, xi, h: float, wheel, joint, dist, e1_norm) -> bool:
        """One step (law, allocation, observer update with the applied force) in the C kernel,
        outputs written into ``wheel`` (4), ``joint``, ``dist`` (d̂) and ``e1_norm`` (1);
        float64 inputs. False (nothing done) when the SO(3) error is near π or ``J Jᵀ`` is not
        positive definite: :meth:`sigma` + :meth:`observe` then."""
        c = self._ctx
        if not self._c_state:  # the Python observer state into the buffer
            n, b = self.kin.n, self._st
            if self.z is None:
                b[0] = 0.0
            else:
                o = 1 + n + n * n
                b[0] = 1.0
                b[1:1 + n], b[1 + n:o] = self.z, np.asarray(self.M_prev, float).ravel()
                b[o:o + n] = self.xi_prev
            self._c_state = True
        T = self._T
        T.update(eta, xi, pose=True)
        bJ, bJd, bM, bh, bp, bR = self._b
        np.copyto(bJ, T.J)
        np.copyto(bJd, T.Jd)
        np.copyto(bM, T.M)
        np.copyto(bh, T.h)
        np.copyto(bp, T.p)
        np.copyto(bR, T.R)
        c.set(7, pose_d)
        c.set(8, vel_d)
        c.set(9, acc_d)
        c.set(10, xi)
        c.set(15, wheel)
        c.set(16, joint)
        c.set(17, dist)
        c.set(18, e1_norm)
        return self._dl(c.addr, h) == 0

    def observe(self, sigma_applied: np.ndarray, h: float) -> None:
        self._pull()
        super().observe(sigma_applied, h)

    def sigma(self, pose_d, vel_d, acc_d, eta, xi) -> np.ndarray:
        self._pull()
        T = self._T
        if T is None:
            return super().sigma(pose_d, vel_d, acc_d, eta, xi)
        eta, xi = np.asarray(eta, dtype=float), np.asarray(xi, dtype=float)
        T.update(eta, xi, pose=True)
        J, Jd, M, ng = T.J, T.Jd, T.M, T.h
        K1, K2, K3 = self.K1, self.K2, self.K3
        e1 = np.concatenate([pose_d[:3] - T.p, so3_error(rpy_matrix(pose_d[3:6]), T.R)])
        Ai = np.linalg.inv(J @ J.T)
        r1 = vel_d + K1 * e1
        y = Ai @ r1
        JTy = J.T @ y
        JdTy = Jd.T @ y
        # d/dt J⁺ r1 = J̇ᵀ y - Jᵀ A⁻¹ (J̇ Jᵀ y + J J̇ᵀ y)
        b = acc_d + K1 * (vel_d - J @ xi) - (Jd @ JTy + J @ JdTy)
        xi_vc_dot = J.T @ (Ai @ b) + JdTy
        e2 = JTy - xi
        i = self._jidx
        M[i, i] += np.maximum(self.inertia_floor - M[i, i], 0.0)
        if self.z is None:
            self.z = -K3 * M @ xi
        else:
            self.z -= K3 * (M - self.M_prev) @ self.xi_prev
        self.d_hat = self.z + K3 * M @ xi
        self.M_prev, self._ng = M, ng
        self.xi_prev = xi.copy()
        self.e1, self.e2 = e1, e2
        return M @ (xi_vc_dot + K2 * e2 + J.T @ e1) + ng - self.d_hat


class DoubleLoopController(Block):
    """Robust double-loop controller (thesis 4.60-4.63), torque-mode JR2 plant.

    Inputs: ``pose_d`` (m, rad), ``vel_d`` (m/s, rad/s world twist), ``acc_d`` (m/s², rad/s²),
    ``eta`` (measured configuration), ``xi`` (measured body twist). Outputs: ``wheel_cmd``
    (N m, FL FR RL RR), ``joint_cmd`` (N m), ``dist_est`` (N, N m: d̂ in σ coordinates),
    ``e1_norm`` (task error norm, mixed m/rad). Nominal model: ``NominalModel(robot,
    param_error)`` (the controller's belief, never the plant).
    """

    INPUTS = (Port("pose_d", 6, description="desired EE pose [m, rad]", units=POSE_UNITS),
              Port("vel_d", 6, description="desired EE twist [m/s, rad/s] world", units=TWIST_UNITS),
              Port("acc_d", 6, description="desired EE twist rate [m/s2, rad/s2] world", units=TWIST_RATE_UNITS),
              Port("eta", 9, description="measured configuration [x y m, psi rad, joints rad]", units=config_units(9)),
              Port("xi", 9, description="measured body twist [u v m/s, r rad/s, joint rates rad/s]", units=rate_units(9)))
    OUTPUTS = (Port("wheel_cmd", 4, "N.m", "wheel torques FL FR RL RR"),
               Port("joint_cmd", 6, "N.m", "joint torques"),
               Port("dist_est", 9, description="estimated disturbance [N N N.m, N.m x6]", units=generalized_force_units(9)),
               Port("e1_norm", 1, "1", "task error norm (m and rad mixed)"))
    PARAMETERS = (Param("K1", 3.0, "1/s", "outer (task) gain"),
                  Param("K2", 10.0, "1/s", "inner (velocity) gain"),
                  Param("K3", 10.0, "1/s", "disturbance observer gain"),
                  Param("param_error", 0.0, "1", "nominal model inertial error (1 + e scaling)"),
                  Param("inertia_floor", 2e-3, "kg.m2", "least joint inertia the inner loop assumes"),
                  Param("wheel_torque_max", 30.0, "N.m", "wheel torque saturation"),
                  Param("joint_torque_max", (133.0, 133.0, 133.0, 13.5, 13.5, 13.5), "N.m",
                        "joint torque saturation", size=6),
                  Param("robot", "jr2", description="robot description name"))

    def _build(self) -> None:
        kin, B, _ = jr2_kinematics(self.p["robot"])
        model = nominal_model(self.p["robot"], self.p["param_error"])
        self.law = DoubleLoopLaw(kin, model, self.p["K1"], self.p["K2"], self.p["K3"], self.p["inertia_floor"])
        self.alloc = MecanumAllocation(B, self.p["wheel_torque_max"], self.p["joint_torque_max"])
        self._nat = self.law.bind_native(self.alloc, self.native)

    #: the C kernel (:meth:`DoubleLoopLaw.step_native`) is used when built; False before
    #: ``initialize`` keeps the Python fast law (same outputs to 1e-9, tests/test_fastpath_dyn.py)
    native: bool | None = None

    def initialize(self, t0: float) -> None:
        self._build()
        for k in self.y:
            self.y[k][:] = 0.0

    def do_step(self, t: float, h: float) -> None:
        u = self.u
        if self._nat:
            y = self.y
            if self.law.step_native(u["pose_d"], u["vel_d"], u["acc_d"], u["eta"], u["xi"], h, y["wheel_cmd"],
                                    y["joint_cmd"], y["dist_est"], y["e1_norm"]):
                return
        s = self.law.sigma(u["pose_d"], u["vel_d"], u["acc_d"], u["eta"], u["xi"])
        tw, tj = self.alloc.wheel_joint(s)
        self.law.observe(self.alloc.applied(tw, tj), h)
        self.y["wheel_cmd"][:] = tw
        self.y["joint_cmd"][:] = tj
        self.y["dist_est"][:] = self.law.d_hat
        self.y["e1_norm"][0] = float(np.linalg.norm(self.law.e1))

    def get_state(self):
        st = super().get_state()
        L = self.law
        L._pull()
        st["_law"] = None if L.z is None else {"z": L.z.tolist(), "M_prev": L.M_prev.tolist(),
                                               "xi_prev": L.xi_prev.tolist()}
        return st

    def set_state(self, state) -> None:
        state = dict(state)
        law = state.pop("_law", None)
        super().set_state(state)
        self._build()
        if law:
            self.law.z, self.law.M_prev = np.array(law["z"]), np.array(law["M_prev"])
            self.law.xi_prev = np.array(law["xi_prev"])
