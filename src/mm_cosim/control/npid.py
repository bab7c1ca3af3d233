"""S1: nonlinear PID with uncertainty estimator (thesis eq. 4.1), and without it.

Consistent form (thesis 4.1 has sign typos; with ``mu_tilde = mu_d - mu``)::

    chi      = mu_tilde_dot + 2 Gamma mu_tilde + Gamma^2 int(mu_tilde) dt   (PID variable)
    mu_r_dd  = mu_d_dd + 2 Gamma mu_tilde_dot + Gamma^2 mu_tilde             (reference acc.)
    a        = mu_r_dd + Kc |chi|^gamma sign(chi) - delta_hat
    delta_hat = -Ko int(chi) dt                                             (estimator)

and ``a`` is mapped to torques by computed torque on the nominal model
(:class:`~mm_cosim.control.dynctrl.ComputedTorqueBase`). If the closed loop gives
``mu_dd = a + delta`` (``delta``: lumped task-space disturbance acceleration from model
error, payload, friction, wrench), then ``chi_dot = mu_r_dd - mu_dd =
-Kc sig(chi)^gamma - delta_tilde`` with ``delta_tilde = delta - delta_hat``, and
``V = chi^T chi / 2 + delta_tilde^T delta_tilde / (2 Ko)`` has
``V_dot = -Kc sum |chi_i|^(gamma+1) <= 0`` for a slowly varying ``delta``
(``delta_hat_dot = -Ko chi``). The thesis writes ``- delta`` with ``delta = Ko int chi``
and ``sign(chi)^gamma`` with a minus; both flip with its error sign.
"""
from __future__ import annotations

import numpy as np

from ..blocks import Param
from .dynctrl import (COMMON_PARAMS, ComputedTorqueBase, DynamicControllerBlock,
                      ReferenceComputedTorqueBase, sig_pow)


class NPIDLaw(ComputedTorqueBase):
    """NPID (+ estimator when ``Ko > 0``). Gains are scalars (``K = k I``).

    Fast path: scalar math on the 3-vectors, dynamics from one Pinocchio pass
    (:class:`~mm_cosim.control.dynctrl.ComputedTorqueBase`); :class:`ReferenceNPIDLaw` is
    the same law in plain matrix form.
    """

    def __init__(self, model, Gamma=3.0, Kc=20.0, gamma=1.2, Ko=20.0, k_null=5.0):
        super().__init__(model, k_null)
        self.Gamma, self.Kc, self.gamma, self.Ko = float(Gamma), float(Kc), float(gamma), float(Ko)
        self.reset()

    NATIVE_MODE = 0

    def reset(self) -> None:
        self.int_e = [0.0, 0.0, 0.0]     # int mu_tilde dt (m s)
        self.int_chi = [0.0, 0.0, 0.0]   # int chi dt (m)
        self._c_state = False

    def state(self) -> dict:
        if self._c_state:
            self._pull()
        return {"int_e": list(self.int_e), "int_chi": list(self.int_chi)}

    def set_state(self, state: dict) -> None:
        self._c_state = False
        self.int_e = [float(x) for x in state["int_e"]]
        self.int_chi = [float(x) for x in state["int_chi"]]

    def _push(self, buf) -> None:
        buf[:3] = self.int_e
        buf[3:] = self.int_chi

    def _pull(self) -> None:
        b = self._integ.tolist()
        self.int_e, self.int_chi = b[:3], b[3:]
        self._c_state = False

    def accel_list(self, x_d, v_d, a_d, mu, Jqd, h) -> list:
        G = self.Gamma
        G2, G_2 = G * G, 2 * G
        Kc, gam, Ko = self.Kc, self.gamma, self.Ko
        ie, ic = self.int_e, self.int_chi
        a = [0.0, 0.0, 0.0]
        for i in range(3):
            e = x_d[i] - mu[i]
            ed = v_d[i] - Jqd[i]
            chi = ed + G_2 * e + G2 * ie[i]
            sp = abs(chi) ** gam * (1.0 if chi > 0 else -1.0 if chi < 0 else 0.0)
            a[i] = a_d[i] + G_2 * ed + G2 * e + Kc * sp + Ko * ic[i]
            ie[i] += e * h
            ic[i] += chi * h
        return a


class ReferenceNPIDLaw(ReferenceComputedTorqueBase):
    """:class:`NPIDLaw` in plain matrix form (the tests' reference)."""

    def __init__(self, model, Gamma=3.0, Kc=20.0, gamma=1.2, Ko=20.0, k_null=5.0):
        super().__init__(model, k_null)
        self.Gamma, self.Kc, self.gamma, self.Ko = float(Gamma), float(Kc), float(gamma), float(Ko)
        self.reset()

    def reset(self) -> None:
        self.int_e = np.zeros(3)     # int mu_tilde dt (m s)
        self.int_chi = np.zeros(3)   # int chi dt (m)

    def state(self) -> dict:
        return {"int_e": self.int_e.tolist(), "int_chi": self.int_chi.tolist()}

    def set_state(self, state: dict) -> None:
        self.int_e = np.array(state["int_e"], dtype=float)
        self.int_chi = np.array(state["int_chi"], dtype=float)

    def accel(self, x_d, v_d, a_d, mu, mu_dot, h):
        e, ed = x_d - mu, v_d - mu_dot
        G = self.Gamma
        chi = ed + 2 * G * e + G * G * self.int_e
        a = a_d + 2 * G * ed + G * G * e + self.Kc * sig_pow(chi, self.gamma) + self.Ko * self.int_chi
        self.int_e += e * h
        self.int_chi += chi * h
        return a

    def sigma(self, x_d, v_d, a_d, q, qd, mu, h):
        J, Jd = self.task(q, qd)
        a = self.accel(x_d, v_d, a_d, mu, J @ qd, h)
        return self.torque_for(a, q, qd, J, Jd)


S1_GAINS = (
    Param("Gamma", 3.0, "1/s", "PID shaping constant Gamma", tunable=True),
    Param("Kc", 20.0, "1", "nonlinear PID gain Kc", tunable=True),
    Param("gamma", 1.2, "1", "fractional power gamma (0.5 < gamma < 2)", tunable=True),
    Param("k_null", 5.0, "1/s", "self-motion (null-space) damping", tunable=True),
)


class _S1Block(DynamicControllerBlock):
    def set_param(self, name, value):
        super().set_param(name, value)
        law = getattr(self, "law", None)
        if law is not None and hasattr(law, name):
            setattr(law, name, float(self.p[name]))
        self._native_params()


class NPIDEstimatorController(_S1Block):
    """NPID with uncertainty estimator (thesis eq. 4.1), JR2-3R position tracking.

    Inputs: ``pose_d/vel_d/acc_d`` (desired EE pose, 6; position used), ``eta``, ``xi``
    (measured configuration and body velocities, 6), ``ee_pose`` (measured EE pose, 6).
    Outputs: ``wheel_cmd`` (4 wheel torques, N m), ``joint_cmd`` (3 joint torques, N m).
    Law and signs: :mod:`mm_cosim.control.npid`.
    """

    PARAMETERS = COMMON_PARAMS + S1_GAINS + (
        Param("Ko", 20.0, "1/s", "estimator gain Ko", tunable=True),)

    def make_law(self, model):
        p = self.p
        return NPIDLaw(model, p["Gamma"], p["Kc"], p["gamma"], p["Ko"], p["k_null"])


class NPIDController(_S1Block):
    """NPID without the uncertainty estimator (thesis eq. 4.1 with Ko = 0).

    Ports as :class:`NPIDEstimatorController`.
    """

    PARAMETERS = COMMON_PARAMS + S1_GAINS

    def make_law(self, model):
        p = self.p
        return NPIDLaw(model, p["Gamma"], p["Kc"], p["gamma"], 0.0, p["k_null"])
