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
from .disturbance_observer import NonlinearDisturbanceObserver
from .dynctrl import COMMON_PARAMS, DynamicControllerBlock, TaskSpaceLaw, pinv_dot


class BacksteppingLaw(TaskSpaceLaw):
    """Conventional backstepping; ``K3 > 0`` adds the observer (adaptive law)."""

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
    def set_param(self, name, value):
        super().set_param(name, value)
        law = getattr(self, "law", None)
        if law is not None and name in ("K1", "K2"):
            setattr(law, name, float(self.p[name]))
        if law is not None and name == "K3" and law.observer is not None:
            law.observer.K3 = float(self.p[name])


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
