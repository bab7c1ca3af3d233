"""Small blocks for testing and benchmarking the master (exported like any block).

* :class:`FirstOrder` ``x' = a*x + b*u``, ``y = x``: exact zero-order-hold step, so two
  coupled instances have an analytic solution (``expm``) to test the algorithms against.
* :class:`RingBlock`: 12 inputs, 12 outputs ``x' = (u - x)/tau`` per element (the
  benchmark ring of bench/bench_master.py).
* :class:`WideBlock`: 100 inputs, 100 outputs (connection scaling of the benchmark).
* :class:`Faulty`: ``y = amp*sin(2*pi*f*t)``; its ``do_step`` raises from ``fail_at`` and
  its output becomes NaN from ``nan_at`` (s; negative: never) to test error reporting.
"""
from __future__ import annotations

import math

import numpy as np

from ..blocks import Block, Param, Port


class FirstOrder(Block):
    """``x' = a*x + b*u``, ``y = x`` (unit "1"); input held over the step (exact ZOH)."""

    INPUTS = (Port("u", description="input"),)
    OUTPUTS = (Port("y", description="state x"),)
    PARAMETERS = (Param("a", -1.0, "1/s", "pole"), Param("b", 1.0, "1/s", "input gain"),
                  Param("x0", 0.0, "1", "initial state"))

    def initialize(self, t0: float) -> None:
        self.x = float(self.p["x0"])
        self.y["y"][0] = self.x

    def do_step(self, t: float, h: float) -> None:
        a, b = self.p["a"], self.p["b"]
        e = math.exp(a * h)
        gain = (e - 1.0) / a if a != 0 else h
        self.x = e * self.x + gain * b * float(self.u["u"][0])
        self.y["y"][0] = self.x


class RingBlock(Block):
    """12 first-order lags ``x' = (u - x)/tau`` (unit "1"), ``y = x + bias``."""

    INPUTS = (Port("u", size=12, description="inputs"),)
    OUTPUTS = (Port("y", size=12, description="lagged inputs"),)
    PARAMETERS = (Param("tau", 0.05, "s", "time constant"), Param("bias", 0.1, "1", "output offset"))

    def initialize(self, t0: float) -> None:
        self.x = np.zeros(12)
        self.y["y"][:] = self.x + self.p["bias"]

    def do_step(self, t: float, h: float) -> None:
        e = math.exp(-h / self.p["tau"])
        self.x = e * self.x + (1.0 - e) * self.u["u"]
        self.y["y"][:] = self.x + self.p["bias"]


class Faulty(Block):
    """``y = amp*sin(2*pi*f*t)``; ``do_step`` raises at ``t >= fail_at``, ``y`` is NaN at
    ``t + h >= nan_at`` (negative: never). Input ``u`` is passed to ``y_u``."""

    INPUTS = (Port("u", description="passed through"),)
    OUTPUTS = (Port("y", description="sine"), Port("y_u", description="copy of u"))
    PARAMETERS = (Param("amp", 1.0, "1", "amplitude"), Param("f", 1.0, "Hz", "frequency"),
                  Param("fail_at", -1.0, "s", "doStep fails from this time on"),
                  Param("nan_at", -1.0, "s", "output NaN from this time on"))

    def initialize(self, t0: float) -> None:
        self.y["y"][0] = self.p["amp"] * math.sin(2 * math.pi * self.p["f"] * t0)

    def do_step(self, t: float, h: float) -> None:
        if 0 <= self.p["fail_at"] <= t + 1e-12:
            raise RuntimeError(f"injected failure at t={t}")
        t1 = t + h
        nan = 0 <= self.p["nan_at"] <= t1 + 1e-12
        self.y["y"][0] = math.nan if nan else self.p["amp"] * math.sin(2 * math.pi * self.p["f"] * t1)
        self.y["y_u"][0] = self.u["u"][0]


class WideBlock(Block):
    """100 inputs, 100 outputs ``y = gain*u + bias`` (connection-scaling benchmark)."""

    INPUTS = (Port("u", size=100, description="inputs"),)
    OUTPUTS = (Port("y", size=100, description="gain*u + bias"),)
    PARAMETERS = (Param("gain", 0.5, "1", "gain"), Param("bias", 0.1, "1", "offset"))

    def initialize(self, t0: float) -> None:
        self.y["y"][:] = self.p["bias"]

    def do_step(self, t: float, h: float) -> None:
        self.y["y"][:] = self.p["gain"] * self.u["u"] + self.p["bias"]
