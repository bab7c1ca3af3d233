"""Mass-spring-damper reference plant (the demo system; exact discretisation)."""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from mm_cosim.blocks import Block, Param, Port


class MassSpringDamper(Block):
    """``m x'' + c x' + k x = F``; input ``F`` held over a step (zero-order hold), so the
    step is the exact matrix exponential of the augmented system.

    Input: ``F`` (N). Outputs: ``x`` (m), ``v`` (m/s).
    """

    INPUTS = (Port("F", unit="N", description="applied force"),)
    OUTPUTS = (Port("x", unit="m", description="position"), Port("v", unit="m/s", description="velocity"))
    PARAMETERS = (Param("m", 1.0, "kg", "mass"), Param("c", 0.5, "N.s/m", "damping"),
                  Param("k", 10.0, "N/m", "stiffness"), Param("x0", 0.0, "m", "initial position"),
                  Param("v0", 0.0, "m/s", "initial velocity"))

    def initialize(self, t0: float) -> None:
        self.state = np.array([self.p["x0"], self.p["v0"]], dtype=float)
        self._h = None
        self.y["x"][0], self.y["v"][0] = self.state

    def _discretise(self, h: float) -> None:
        m, c, k = self.p["m"], self.p["c"], self.p["k"]
        a = np.zeros((3, 3))
        a[0, 1] = 1.0
        a[1, :] = [-k / m, -c / m, 1.0 / m]
        self._phi = expm(a * h)
        self._h = h

    def do_step(self, t: float, h: float) -> None:
        if self._h is None or abs(self._h - h) > 1e-9 * h:  # FMPy passes t_next - t
            self._discretise(h)
        z = self._phi @ np.array([self.state[0], self.state[1], self.u["F"][0]])
        self.state = z[:2]
        self.y["x"][0], self.y["v"][0] = self.state
