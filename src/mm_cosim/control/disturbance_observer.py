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


class FastDisturbanceObserver:
    """The observer above on lists of floats (the fast backstepping law's per-step path).

    Same state as :class:`NonlinearDisturbanceObserver`: ``x3`` (list, or None before the
    first sample) and ``M_prev`` (the last sample's ``M_hat``). ``Mqd = M_hat qd`` and
    ``M_prev qd`` are passed in (the law has them from its products), ``M_hat^-1 e2`` too.
    """

    def __init__(self, K3: float = 3.0, use_e2: bool = True):
        self.K3 = float(K3)
        self.use_e2 = use_e2
        self.x3 = None
        self.M_prev = None

    def reset(self) -> None:
        self.x3 = None
        self.M_prev = None

    def estimate_list(self, Mqd: list, M: np.ndarray) -> list:
        """``tau_hat`` (list) at the current sample; ``Mqd = M qd``."""
        K3 = self.K3
        if self.x3 is None:
            self.x3 = [-K3 * x for x in Mqd]
            self.M_prev = M
        return [x + K3 * m for x, m in zip(self.x3, Mqd)]

    def update_list(self, sigma, eta_hat, tau_hat, Minv_e2, Mqd, Mprev_qd, M, h: float) -> None:
        """Advance ``x3`` over ``h``: ``(M - M_prev) qd = Mqd - Mprev_qd``; ``Minv_e2`` is
        ignored when ``use_e2`` is False."""
        K3 = self.K3
        hK3 = h * K3
        if self.use_e2:
            self.x3 = [x - hK3 * (s - e + t + w) - K3 * (a - b) for x, s, e, t, w, a, b in
                       zip(self.x3, sigma, eta_hat, tau_hat, Minv_e2, Mqd, Mprev_qd)]
        else:
            self.x3 = [x - hK3 * (s - e + t) - K3 * (a - b) for x, s, e, t, a, b in
                       zip(self.x3, sigma, eta_hat, tau_hat, Mqd, Mprev_qd)]
        self.M_prev = M
