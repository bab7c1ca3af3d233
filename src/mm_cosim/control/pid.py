"""Discrete PID on a scalar error, the demo controller."""
from __future__ import annotations

from ..blocks import Block, Param, Port


class PID(Block):
    """PID controller: ``u = kp*e + ki*∫e dt + kd*de/dt``, ``e = r - y``, saturated at ±u_max.

    Inputs: ``r`` reference, ``y`` measurement (same unit). Output: ``u`` (N for the
    demo plant). The derivative acts on the measurement (no kick on reference steps);
    the integrator stops while saturated (anti wind-up).
    """

    INPUTS = (Port("r", unit="m", description="reference"),
              Port("y", unit="m", description="measurement"))
    OUTPUTS = (Port("u", unit="N", description="actuator command"),)
    PARAMETERS = (Param("kp", 40.0, "N/m", "proportional gain", tunable=True),
                  Param("ki", 20.0, "N/(m.s)", "integral gain", tunable=True),
                  Param("kd", 8.0, "N.s/m", "derivative gain", tunable=True),
                  Param("u_max", 100.0, "N", "command saturation"))

    def initialize(self, t0: float) -> None:
        self.integral = 0.0
        self.y_prev = float(self.u["y"][0])
        self.y["u"][0] = 0.0

    def do_step(self, t: float, h: float) -> None:
        r, y = float(self.u["r"][0]), float(self.u["y"][0])
        p = self.p
        e = r - y
        dy = (y - self.y_prev) / h
        self.y_prev = y
        u = p["kp"] * e + p["ki"] * (self.integral + e * h) - p["kd"] * dy
        u_max = p["u_max"]
        if abs(u) < u_max:
            self.integral += e * h
        # scalar clamp (np.clip costs ~10 us on a float)
        self.y["u"][0] = u_max if u > u_max else -u_max if u < -u_max else u
