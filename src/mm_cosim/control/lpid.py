"""S1 baseline: linear PID in task space on the computed-torque structure (LPID).

With ``mu_tilde = mu_d - mu`` and the PID variable ``chi`` of :mod:`.npid`::

    a = mu_d_dd + 2 Gamma mu_tilde_dot + Gamma^2 mu_tilde + Kc chi
      = mu_d_dd + (2 Gamma + Kc) mu_tilde_dot + (Gamma^2 + 2 Gamma Kc) mu_tilde
        + Kc Gamma^2 int(mu_tilde) dt

i.e. the NPID law with ``gamma = 1`` and no estimator, so the comparison uses the same
Gamma and Kc (one set of gains). Error dynamics for ``mu_dd = a + delta``:
``chi_dot = -Kc chi - delta``: a constant ``delta`` is rejected only through the single
integral inside ``chi``; a ramp-like ``delta`` along a path leaves a tracking error.
"""
from __future__ import annotations

from .dynctrl import COMMON_PARAMS
from .npid import S1_GAINS, NPIDLaw, ReferenceNPIDLaw, _S1Block


class LPIDLaw(NPIDLaw):
    """Linear PID: :class:`NPIDLaw` with gamma = 1 and Ko = 0."""

    def __init__(self, model, Gamma=3.0, Kc=20.0, k_null=5.0):
        super().__init__(model, Gamma, Kc, 1.0, 0.0, k_null)


class ReferenceLPIDLaw(ReferenceNPIDLaw):
    """:class:`LPIDLaw` in plain matrix form (the tests' reference)."""

    def __init__(self, model, Gamma=3.0, Kc=20.0, k_null=5.0):
        super().__init__(model, Gamma, Kc, 1.0, 0.0, k_null)


class LPIDController(_S1Block):
    """Linear task-space PID on the nominal computed-torque structure (S1 baseline).

    Ports as :class:`mm_cosim.control.npid.NPIDEstimatorController`; ``gamma`` is fixed at 1.
    """

    PARAMETERS = COMMON_PARAMS + tuple(p for p in S1_GAINS if p.name != "gamma")

    def make_law(self, model):
        p = self.p
        return LPIDLaw(model, p["Gamma"], p["Kc"], p["k_null"])
