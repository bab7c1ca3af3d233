"""Timing replay: re-apply a HIL session's recorded per-step latencies to a simulation.

``mm-cosim run SSP --replay-timing hil_timing.jsonl`` adds a :class:`TimingReplay`
manipulator. In a HIL session the command computed for step ``n`` reaches the drives
``d_n = lateness_n + bus_n`` seconds after the step's nominal time (start lateness from
the pacer, NaN -> 0, plus the bus exchange); until then the drives still apply the
previous command. Over a step of length ``h`` that is, for ``d_n = (k + f) h``
(``k`` whole steps, ``0 <= f < 1``), the held input::

    u_eff(n) = f * u(n-k-1) + (1 - f) * u(n-k)

(the zero-order-hold average over the step; exact for the plant's step-averaged input,
first order for its state). The replay overrides the replaced component's command
inputs (default ``plant.wheel_cmd[*]`` and ``plant.joint_cmd[*]``) with ``u_eff``.
Steps past the end of the log wrap around (``wrap=True``) or get no delay.
"""
from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..cosim.pacing import TimingLog


class TimingReplay:
    """Manipulator ``before_step(n, t, overrides)`` applying a timing log's delays."""

    def __init__(self, log_path, *, component: str = "plant",
                 inputs: tuple[str, ...] = ("wheel_cmd", "joint_cmd"), wrap: bool = True):
        self.path = Path(log_path)
        self.log = TimingLog.load(self.path)
        a = self.log.arrays()
        late = np.nan_to_num(a["lateness_s"], nan=0.0)
        bus = np.nan_to_num(a["bus_s"], nan=0.0)
        self.delay = np.maximum(late + bus, 0.0)
        if self.delay.size == 0:
            raise ConfigError("timing log has no steps", source=str(self.path))
        self.component, self.inputs, self.wrap = component, inputs, wrap
        self._targets = None
        self._hist: deque | None = None
        self.applied: list[float] = []      # delay applied per step (s)
        self.values: list[np.ndarray] = []  # overridden input values per step

    def delay_at(self, n: int) -> float:
        if n < self.delay.size:
            return float(self.delay[n])
        return float(self.delay[n % self.delay.size]) if self.wrap else 0.0

    def attach(self, execution) -> None:
        """Resolve the source signal of every delayed input (the master calls this once
        before the first step; uses only the execution's public routes and signals)."""
        self.ex = execution
        units = [u.name for u in execution.units]
        if self.component not in units:
            raise ConfigError(f"timing replay: no component '{self.component}'; components: "
                              + ", ".join(units), source=str(self.path), element="component")
        targets = []
        for r in execution.routes:
            if r.dst_unit == self.component and r.type == "Real" and r.dst_var.split("[", 1)[0] in self.inputs:
                targets.append((f"{self.component}.{r.dst_var}",
                                execution.signal_index(f"{r.src_unit}.{r.src_var}"), r.factor, r.offset))
        if not targets:
            raise ConfigError(f"timing replay: '{self.component}' has no connected input among "
                              f"{self.inputs}", source=str(self.path), element="inputs")
        self._targets = targets
        self.h = float(execution.h)
        kmax = int(math.ceil(self.delay.max() / self.h)) + 2
        self._hist = deque(maxlen=kmax + 1)

    def before_step(self, n: int, t: float, overrides) -> None:
        if self._targets is None:
            raise ConfigError("timing replay needs the master's execution (call attach())",
                              source=str(self.path))
        sig = self.ex.signals
        cur = np.array([sig[s] * f + o for _, s, f, o in self._targets])
        self._hist.appendleft(cur)
        d = self.delay_at(n) / self.h
        k = int(math.floor(d))
        f = d - k
        hist = self._hist

        def past(j):
            return hist[min(j, len(hist) - 1)]

        u = f * past(k + 1) + (1.0 - f) * past(k)
        self.applied.append(d * self.h)
        self.values.append(u)
        for (name, _, _, _), v in zip(self._targets, u):
            overrides.set(name, float(v))
