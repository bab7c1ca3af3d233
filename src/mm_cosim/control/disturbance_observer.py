"""Nonlinear disturbance observer of the adaptive backstepping law (thesis 4.33-4.34).

Model: ``M_hat(q) qd_dot = sigma - eta_hat(q, qd) + tau_dis`` with ``eta_hat = n_hat + g_hat``
and ``tau_dis`` the lumped disturbance (external forces, friction, model error).
Observer (consistent form)::

    tau_hat = x3 + K3 M_hat(q) qd
    x3_dot  = -K3 (sigma - eta_hat + tau_hat + M_hat^-1 e2) - K3 M_hat_dot qd

so that ``tau_hat_dot = K3 (tau_dis - tau_hat) - K3 M_hat^-1 e2``, i.e. with
``e3 = tau_dis - tau_hat``: ``e3_dot = tau_dis_dot - K3 e3 + K3 M_hat^-1 e2``.
The ``M_hat^-1 e2`` term (the thesis writes ``e2``, dropping the inverse inertia that
multiplies ``e3`` in ``e2_dot``) cancels the cross term ``-e2^T M^-1 e3`` of the
backstepping Lyapunov function, see :mod:`.backstepping`. ``sigma`` is the generalized
force the actuators really apply (after saturation).
"""
from __future__ import annotations

import numpy as np


class NonlinearDisturbanceObserver:
    """Discrete (explicit Euler) form of the observer above; ``K3`` scalar (1/s)."""

    def __init__(self, model, K3: float = 3.0, use_e2: bool = True):
        self.model = model
        self.K3 = float(K3)
        self.use_e2 = use_e2
        self.x3 = None
        self.M_prev = None

    def reset(self) -> None:
        self.x3 = None
        self.M_prev = None

    def estimate(self, q: np.ndarray, qd: np.ndarray, M: np.ndarray) -> np.ndarray:
        """``tau_hat`` at the current sample (starts at 0: ``x3(0) = -K3 M qd(0)``)."""
        if self.x3 is None:
            self.x3 = -self.K3 * (M @ qd)
            self.M_prev = M.copy()
        return self.x3 + self.K3 * (M @ qd)

    def update(self, sigma: np.ndarray, eta_hat: np.ndarray, tau_hat: np.ndarray,
               e2: np.ndarray, qd: np.ndarray, M: np.ndarray, h: float) -> None:
        """Advance ``x3`` over ``h`` with the applied ``sigma`` held."""
        r = sigma - eta_hat + tau_hat
        if self.use_e2:
            r = r + np.linalg.solve(M, e2)
        dM = M - self.M_prev
        self.x3 = self.x3 - h * self.K3 * r - self.K3 * (dM @ qd)
        self.M_prev = M.copy()
