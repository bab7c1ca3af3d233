"""A step reference: the demo system's set-point source."""
from __future__ import annotations

from ..blocks import Block, Param, Port


class StepSignal(Block):
    """``r(t) = initial`` for ``t < t_step``, ``final`` from ``t_step`` on (unit m).

    No inputs. Output ``r`` valid at the step's end time ``t + h`` (so a step at
    ``t_step`` shows in the sample at ``t_step``, with integer-step times).
    """

    OUTPUTS = (Port("r", unit="m", description="reference"),)
    PARAMETERS = (Param("initial", 0.0, "m", "value before t_step"),
                  Param("final", 1.0, "m", "value from t_step on"),
                  Param("t_step", 0.0, "s", "time of the step"))

    def _value(self, t: float) -> float:
        # a tolerance of 1e-9 s: t = t0 + n*h may land a rounding error below t_step
        return self.p["final"] if t >= self.p["t_step"] - 1e-9 else self.p["initial"]

    def initialize(self, t0: float) -> None:
        self.y["r"][0] = self._value(t0)

    def do_step(self, t: float, h: float) -> None:
        self.y["r"][0] = self._value(t + h)
