"""S1 baseline: computed-torque control (CTC) in task space.

``a = mu_d_dd + 2 Gamma mu_tilde_dot + Gamma^2 mu_tilde`` (``mu_tilde = mu_d - mu``;
the first term of thesis 4.1, the feedback-linearising part alone), mapped to torques
on the nominal model. With an exact model the error obeys
``e_dd + 2 Gamma e_d + Gamma^2 e = 0`` (double pole at ``-Gamma``); under model error a
constant ``delta`` leaves the steady error ``delta / Gamma^2``.
"""
from __future__ import annotations


from ..blocks import Param
from .dynctrl import (COMMON_PARAMS, ComputedTorqueBase, DynamicControllerBlock,
                      ReferenceComputedTorqueBase)


class CTCLaw(ComputedTorqueBase):
    """Task-space CTC (fast path: scalar 3-vectors, one Pinocchio pass per sample)."""

    NATIVE_MODE = 1

    def __init__(self, model, Gamma=3.0, k_null=5.0):
        super().__init__(model, k_null)
        self.Gamma = float(Gamma)

    def accel_list(self, x_d, v_d, a_d, mu, Jqd, h) -> list:
        G = self.Gamma
        G_2, G2 = 2 * G, G ** 2
        return [a_d[i] + G_2 * (v_d[i] - Jqd[i]) + G2 * (x_d[i] - mu[i]) for i in range(3)]


class ReferenceCTCLaw(ReferenceComputedTorqueBase):
    """:class:`CTCLaw` in plain matrix form (the tests' reference)."""

    def __init__(self, model, Gamma=3.0, k_null=5.0):
        super().__init__(model, k_null)
        self.Gamma = float(Gamma)

    def sigma(self, x_d, v_d, a_d, q, qd, mu, h):
        J, Jd = self.task(q, qd)
        e, ed = x_d - mu, v_d - J @ qd
        a = a_d + 2 * self.Gamma * ed + self.Gamma ** 2 * e
        return self.torque_for(a, q, qd, J, Jd)


class CTCController(DynamicControllerBlock):
    """Task-space computed-torque controller (S1 baseline), JR2-3R.

    Ports as :class:`mm_cosim.control.npid.NPIDEstimatorController`.
    """

    PARAMETERS = COMMON_PARAMS + (
        Param("Gamma", 3.0, "1/s", "double closed-loop pole at -Gamma", tunable=True),
        Param("k_null", 5.0, "1/s", "self-motion (null-space) damping", tunable=True),
    )

    def make_law(self, model):
        return CTCLaw(model, self.p["Gamma"], self.p["k_null"])

    def set_param(self, name, value):
        super().set_param(name, value)
        if getattr(self, "law", None) is not None and name in ("Gamma", "k_null"):
            setattr(self.law, name, float(self.p[name]))
        self._native_params()
