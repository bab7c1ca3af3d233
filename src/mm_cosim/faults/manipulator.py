"""Master-side fault application: the same scenarios as the injector block, applied as input
overrides, for systems whose SSP has no injector (third-party FMUs).

Targets are ``component.variable`` names with a channel, e.g. ``plant.wheel_cmd[1]``;
conditions name any ``component.variable`` the master can read. Faults are evaluated at the
step's start time ``t`` (the forced input holds over ``[t, t+h)``), so a fault with
``start = 20`` acts from t = 20 s, exactly as with the injector block.

The master calls ``before_step(n, t, overrides)``; ``overrides.set(name, value)`` forces an
input for that step. Faults that modify the clean value (all but ``dead``) need the value
the connections would set: ``overrides.get(name)`` (the master's public read side:
``factor * source + offset`` of the route ending at that input). Condition signals are
outputs or connected inputs, read the same way.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .engine import FaultEngine
from .scenario import Scenario, load_scenario

_NEEDS_NO_VALUE = {"dead"}


class FaultManipulator:
    """Apply ``scenario`` (a :class:`Scenario`, a file path or inline text) to a running system.

    ``events`` lists ``(t, target, kind, "start"|"end")``; :meth:`manifest` gives the scenario
    and the seed used, for the run's manifest.
    """

    def __init__(self, scenario: Scenario | str | Path | list | dict, seed: int | None = None):
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        ports: dict[str, int] = {}
        for f in sc.faults:
            if "." not in f.port:
                raise ConfigError(f"master-side target must be 'component.variable[i]', got '{f.target}'",
                                  source=sc.source, element=f.target)
            if f.channel is None and f.kind not in ("payload_step",):
                raise ConfigError(f"master-side target needs a channel index: '{f.target}[i]'",
                                  source=sc.source, element=f.target)
            ports[f.port] = max(ports.get(f.port, 1), f.channel or 1)
        self.scenario = sc
        self.ports = ports
        self.engine = FaultEngine(sc, ports, seed=seed)
        self.events: list[tuple[float, str, str, str]] = []
        self._was_active = [False] * len(sc.faults)

    @property
    def seed(self) -> int:
        return self.engine.seed

    def manifest(self) -> dict[str, Any]:
        return {"fault_scenario": self.scenario.to_dict(), "fault_seed": self.seed}

    @staticmethod
    def _reader(overrides):
        return getattr(overrides, "get", None)  # the master's public Overrides.get

    def before_step(self, n: int, t: float, overrides) -> None:
        if not hasattr(self, "_get") or self._ov is not overrides:
            self._ov, self._get = overrides, self._reader(overrides)
        getter = self._get
        used = {f.port: set() for f in self.scenario.faults}
        for f in self.scenario.faults:
            used[f.port].add(f.channel)

        def read(name: str) -> float:
            if getter is None:
                raise ConfigError("this master's overrides cannot read values; only 'dead' faults "
                                  "and time-started faults work master-side", element=name)
            return float(getter(name))

        need_values = any(f.kind not in _NEEDS_NO_VALUE for f in self.scenario.faults)
        clean = {}
        for port, width in self.ports.items():
            v = np.zeros(width)
            for ch in used[port]:
                nm = port if ch is None else f"{port}[{ch}]"
                if need_values:
                    v[(ch or 1) - 1] = read(nm)
            clean[port] = v
        out, labels, _health = self.engine.apply(t, clean, read)
        for i, st in enumerate(self.engine.states):
            f = st.f
            active = st.started_at is not None and (f.end is None or t < f.end - 1e-9)
            if active != self._was_active[i]:
                self.events.append((t, f.target, f.kind, "start" if active else "end"))
                self._was_active[i] = active
        for port in self.ports:
            for ch in used[port]:
                idx = (ch or 1) - 1
                if labels[port][idx]:
                    overrides.set(port if ch is None else f"{port}[{ch}]", float(out[port][idx]))
