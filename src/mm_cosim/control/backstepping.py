"""S2: conventional (thesis 4.17) and adaptive (4.18) backstepping with the nonlinear
disturbance observer (4.33-4.34), end-effector position tracking of JR2-3R.

Subsystems (thesis 4.21): ``x1 = mu`` (EE position, m), ``x2 = qd`` (body twist and
joint rates); ``x1_dot = J x2``, ``M x2_dot = sigma - eta(x1, x2) + tau_dis``.
Errors (4.22): ``e1 = x1d - x1``, ``e2 = x2_vc - x2``, ``e3 = tau_dis - tau_hat`` with
the virtual control (4.27) ``x2_vc = J^+ (x1d_dot + K1 e1)``. Law (4.17/4.18)::

    sigma = M_hat (x2_vc_dot + K2 e2 + J^T e1) + eta_hat - tau_hat
    x2_vc_dot = J^+ (x1d_dd + K1 e1_dot) + J^+_dot (x1d_dot + K1 e1)

(``tau_hat = 0`` for the conventional law). With ``J J^+ = I`` and an exact model,
``e1_dot = -K1 e1 + J e2``, ``e2_dot = -J^T e1 - K2 e2 - M^-1 e3`` (the thesis' 4.31
drops the ``M^-1``), and with the observer of :mod:`.disturbance_observer`
``V = (e1^T e1 + e2^T e2 + e3^T K3^-1 e3) / 2`` has
``V_dot = -e1^T K1 e1 - e2^T K2 e2 - e3^T e3`` for slowly varying ``tau_dis``.
``e2`` includes the self-motion velocities (``x2_vc`` has none), so ``K2`` damps them.
"""
from __future__ import annotations

import numpy as np

from ..blocks import Param
from .disturbance_observer import FastDisturbanceObserver, NonlinearDisturbanceObserver
from .dynctrl import COMMON_PARAMS, DynamicControllerBlock, TaskSpaceLaw, inv3, pinv_dot


class BacksteppingLaw(TaskSpaceLaw):
    """Conventional backstepping; ``K3 > 0`` adds the observer (adaptive law).

    Fast form of the law above (``J^+ = J^T A^-1``, ``A = J J^T``,
    ``A_dot = J̇ J^T + J J̇^T``, ``y = A^-1 w``)::

        e2     = J^T y - qd
        sigma  = M_hat (J^T z + J̇^T y - K2 qd) + eta_hat - tau_hat,
        z      = A^-1 (x1d_dd + K1 e1_dot - A_dot y) + K2 y + e1

    (the same expression as ``x2_vc_dot + K2 e2 + J^T e1`` expanded), with the 3-vectors in
    scalar math and the dynamics from one Pinocchio pass; :class:`ReferenceBacksteppingLaw`
    is the plain matrix form.
    """

    def __init__(self, model, K1=3.0, K2=3.0, K3=0.0):
        super().__init__(model)
        self.K1, self.K2 = float(K1), float(K2)
        self.observer = FastDisturbanceObserver(K3) if K3 > 0 else None
        self._pending = None
        self._Z = np.zeros((3, 7))
        self._Z[2, 6] = 1.0
        self._Zf = self._Z.reshape(-1)  # flat view

        self._ctx = None
        self._c_state = False  # the observer state lives in the kernel's buffer (after native steps)

    def reset(self) -> None:
        if self.observer is not None:
            self.observer.reset()
        self._pending = None
        self._c_state = False

    def state(self) -> dict:
        self._pull()
        o = self.observer
        if o is None or o.x3 is None:
            return {}
        return {"x3": list(o.x3), "M_prev": o.M_prev.tolist()}

    def set_state(self, state: dict) -> None:
        self._c_state = False
        if self.observer is not None:
            self.observer.reset()
            if state:
                self.observer.x3 = [float(x) for x in state["x3"]]
                self.observer.M_prev = np.array(state["M_prev"], dtype=float)
        self._pending = None

    # -- the C kernel (mm_cosim.kinematics.native: mm_bs_step) -----------------------------
    def bind_native(self, alloc, native: bool | None = None) -> bool:
        """Set up the one-call step (:meth:`step_native`) for the allocation ``alloc`` (a
        :class:`~.dynctrl.MecanumAllocation`); False when the kernels are off (``native``
        False, or None and no compiler) or the model has no Pinocchio terms."""
        from ..dynamics import FastTerms
        from ..kinematics import native as nat

        self._ctx = None
        L = nat.lib() if native is not False else None
        if L is None or not isinstance(self.terms, FastTerms) or alloc.B.shape != (4, 3):
            if native:
                raise ValueError("native=True but the C kernels cannot be used here (no compiler, "
                                 "no Pinocchio terms or not 4 wheels)")
            return False
        nv = self.terms.dof
        c = self._ctx = nat.Ctx(14)
        self._alloc = alloc
        self._G, self._Mb, self._hb = np.zeros((7, nv)), np.zeros((nv, nv)), np.zeros(nv)
        self._prm = np.zeros(6)
        self._obs = np.zeros(1 + nv + nv * nv)
        c.set(0, self._G)
        c.set(1, self._Mb)
        c.set(2, self._hb)
        c.set(3, self._prm)
        c.set(8, self._obs)
        self.native_params()
        self._bs = L.mm_bs_step
        return True

    def native_params(self) -> None:
        """Re-read the gains and the allocation's limits into the kernel's parameters."""
        c, a = self._ctx, self._alloc
        if c is None:
            return
        o = self.observer
        self._prm[:] = (self.K1, self.K2, o.K3 if o is not None else 0.0, a.tau_wheel_max,
                        1.0 if (o is None or o.use_e2) else 0.0, self.terms.dof)
        c.bind(9, a.Bt_pinv)
        c.bind(10, a.B.T)
        self._lj = np.ascontiguousarray(a.tau_joint_max, dtype=float)
        c.set(11, self._lj)

    def _pull(self) -> None:
        """The observer state from the kernel's buffer into :attr:`observer`."""
        if self._c_state:
            o, b, nv = self.observer, self._obs, self.terms.dof
            if b[0]:
                o.x3, o.M_prev = b[1:1 + nv].tolist(), b[1 + nv:].reshape(nv, nv).copy()
            else:
                o.x3 = o.M_prev = None
            self._c_state = False

    def step_native(self, x_d, v_d, a_d, q, qd, mu, h: float, wheel, joint) -> bool:
        """One step (law, allocation, observer update with the applied force) in the C kernel,
        the torques written into ``wheel`` (4) and ``joint``. Inputs are float64 arrays (``mu``
        the EE position first). False (nothing done) when ``J Jᵀ`` or ``M̂`` is singular: call
        :meth:`sigma_list` then."""
        c = self._ctx
        o = self.observer
        if o is not None and not self._c_state:  # the Python observer state into the buffer
            b, nv = self._obs, self.terms.dof
            if o.x3 is None:
                b[0] = 0.0
            else:
                b[0] = 1.0
                b[1:1 + nv] = o.x3
                b[1 + nv:] = np.asarray(o.M_prev, dtype=float).ravel()
            self._c_state = True
        self._native_inputs(self._G, x_d, v_d, a_d, q, qd, mu, wheel, joint)
        return self._bs(c.addr, h) == 0

    def sigma_list(self, x_d, v_d, a_d, q, qd, mu, h) -> list:
        self._pull()
        K1, K2 = self.K1, self.K2
        G, P = self.stacked(q, qd)
        p0, p1, p2, p3, p4, p5 = P[0], P[1], P[2], P[3], P[4], P[5]
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = inv3(P)
        e10, e11, e12 = x_d[0] - mu[0], x_d[1] - mu[1], x_d[2] - mu[2]
        w0, w1, w2 = v_d[0] + K1 * e10, v_d[1] + K1 * e11, v_d[2] + K1 * e12
        y0 = i00 * w0 + i01 * w1 + i02 * w2
        y1 = i10 * w0 + i11 * w1 + i12 * w2
        y2 = i20 * w0 + i21 * w1 + i22 * w2
        # b = x1d_dd + K1 e1_dot - A_dot y,  A_dot[i][j] = Jd_i.J_j + J_i.Jd_j
        b0 = a_d[0] + K1 * (v_d[0] - p0[6]) - ((p3[0] + p0[3]) * y0 + (p3[1] + p0[4]) * y1 + (p3[2] + p0[5]) * y2)
        b1 = a_d[1] + K1 * (v_d[1] - p1[6]) - ((p4[0] + p1[3]) * y0 + (p4[1] + p1[4]) * y1 + (p4[2] + p1[5]) * y2)
        b2 = a_d[2] + K1 * (v_d[2] - p2[6]) - ((p5[0] + p2[3]) * y0 + (p5[1] + p2[4]) * y1 + (p5[2] + p2[5]) * y2)
        z0 = i00 * b0 + i01 * b1 + i02 * b2 + K2 * y0 + e10
        z1 = i10 * b0 + i11 * b1 + i12 * b2 + K2 * y1 + e11
        z2 = i20 * b0 + i21 * b1 + i22 * b2 + K2 * y2 + e12
        T = self.terms
        M = T.M
        obs = self.observer
        if obs is None:
            return (M @ ([z0, z1, z2, y0, y1, y2, -K2] @ G) + T.h).tolist()
        # Z G: rows s_in = Jᵀ z + J̇ᵀ y - K2 qd, e2 = Jᵀ y - qd, qd; then (Z G) M (M symmetric)
        self._Zf[:14] = (z0, z1, z2, y0, y1, y2, -K2, y0, y1, y2, 0.0, 0.0, 0.0, -1.0)
        X = self._Z @ G
        Ms, _, Mqd = (X @ M).tolist()
        Mprev_qd = Mqd if obs.M_prev is None else (obs.M_prev @ qd).tolist()
        tau_hat = obs.estimate_list(Mqd, M)
        eta_hat = T.h.tolist()
        self._pending = (eta_hat, tau_hat, X[1], Mqd, Mprev_qd, M, h)
        return [a + e - t for a, e, t in zip(Ms, eta_hat, tau_hat)]

    def applied_list(self, sigma_applied) -> None:
        """Advance the observer with the force really applied over the step (list)."""
        if self.observer is not None and self._pending is not None:
            eta_hat, tau_hat, e2, Mqd, Mprev_qd, M, h = self._pending
            Me2 = self.terms.solve_M(e2).tolist() if self.observer.use_e2 else None
            self.observer.update_list(sigma_applied, eta_hat, tau_hat, Me2, Mqd, Mprev_qd, M, h)
            self._pending = None

    def applied(self, sigma_applied) -> None:
        """:meth:`applied_list` for an array."""
        self.applied_list(np.asarray(sigma_applied, dtype=float).tolist())


class ReferenceBacksteppingLaw(TaskSpaceLaw):
    """:class:`BacksteppingLaw` in plain matrix form (the tests' reference)."""

    def __init__(self, model, K1=3.0, K2=3.0, K3=0.0):
        super().__init__(model)
        self.K1, self.K2 = float(K1), float(K2)
        self.observer = NonlinearDisturbanceObserver(model, K3) if K3 > 0 else None
        self._pending = None

    def reset(self) -> None:
        if self.observer is not None:
            self.observer.reset()
        self._pending = None

    def state(self) -> dict:
        o = self.observer
        if o is None or o.x3 is None:
            return {}
        return {"x3": o.x3.tolist(), "M_prev": o.M_prev.tolist()}

    def set_state(self, state: dict) -> None:
        if self.observer is not None:
            self.observer.reset()
            if state:
                self.observer.x3 = np.array(state["x3"], dtype=float)
                self.observer.M_prev = np.array(state["M_prev"], dtype=float)
        self._pending = None

    def sigma(self, x_d, v_d, a_d, q, qd, mu, h):
        m = self.model
        J, Jd = self.task(q, qd)
        Jp, Jpd = pinv_dot(J, Jd)
        e1 = x_d - mu
        e1d = v_d - J @ qd
        w = v_d + self.K1 * e1
        e2 = Jp @ w - qd
        x2vc_dot = Jp @ (a_d + self.K1 * e1d) + Jpd @ w
        M = m.M(q)
        eta_hat = m.n(q, qd) + m.g(q)
        sigma = M @ (x2vc_dot + self.K2 * e2 + J.T @ e1) + eta_hat
        if self.observer is not None:
            tau_hat = self.observer.estimate(q, qd, M)
            sigma = sigma - tau_hat
            self._pending = (eta_hat, tau_hat, e2, qd.copy(), M, h)
        return sigma

    def applied(self, sigma_applied: np.ndarray) -> None:
        """Advance the observer with the force really applied over the step."""
        if self.observer is not None and self._pending is not None:
            eta_hat, tau_hat, e2, qd, M, h = self._pending
            self.observer.update(sigma_applied, eta_hat, tau_hat, e2, qd, M, h)
            self._pending = None


S2_GAINS = (
    Param("K1", 3.0, "1/s", "position error gain K1 = k1 I", tunable=True),
    Param("K2", 3.0, "1/s", "velocity error gain K2 = k2 I", tunable=True),
)


class _S2Block(DynamicControllerBlock):
    """The S2 blocks: one C-kernel call per step (:meth:`BacksteppingLaw.step_native`, via
    :class:`~.dynctrl.DynamicControllerBlock`) when the kernels are built, else the Python
    fast law (same outputs to 1e-9, tests/test_fastpath_dyn.py)."""

    def set_param(self, name, value):
        super().set_param(name, value)
        law = getattr(self, "law", None)
        if law is not None and name in ("K1", "K2"):
            setattr(law, name, float(self.p[name]))
        if law is not None and name == "K3" and law.observer is not None:
            law.observer.K3 = float(self.p[name])
        self._native_params()


class BacksteppingController(_S2Block):
    """Conventional backstepping (thesis 4.17), JR2-3R EE position tracking.

    Inputs: ``pose_d/vel_d/acc_d`` (6; position used), ``eta``, ``xi`` (6), ``ee_pose`` (6).
    Outputs: ``wheel_cmd`` (4, N m), ``joint_cmd`` (3, N m). Signs: :mod:`.backstepping`.
    """

    PARAMETERS = COMMON_PARAMS + S2_GAINS

    def make_law(self, model):
        return BacksteppingLaw(model, self.p["K1"], self.p["K2"], 0.0)


class AdaptiveBacksteppingController(_S2Block):
    """Adaptive backstepping with nonlinear disturbance observer (thesis 4.18, 4.33-4.34).

    Ports as :class:`BacksteppingController`.
    """

    PARAMETERS = COMMON_PARAMS + S2_GAINS + (
        Param("K3", 3.0, "1/s", "observer gain K3 = k3 I", tunable=True),)

    def make_law(self, model):
        return BacksteppingLaw(model, self.p["K1"], self.p["K2"], self.p["K3"])
