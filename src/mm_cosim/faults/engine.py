"""Fault application on named channels, shared by the injector block and the master-side
manipulator, so both give the same faulty values for the same scenario and seed.

Per step the engine takes the clean values of every target port and returns the faulty
values plus a label per channel: ``label = sum(2**LABEL_BIT[kind])`` over the faults active
on that channel (0 = healthy), and, for actuator ports, a health factor (0 dead/stuck,
``k`` partial loss, 1 healthy) that a fault-tolerant controller may take as "detected".
Faults on one channel compose in scenario order; ``delay`` reads the clean input history.
Noise: one ``numpy.random.Generator`` per fault, spawned from the scenario seed, so adding a
fault never changes another fault's noise.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np

from .scenario import LABEL_BIT, Fault, Scenario, target_class

_EPS = 1e-9


class _FaultState:
    def __init__(self, fault: Fault, rng: np.random.Generator):
        self.f = fault
        self.rng = rng
        self.started_at: float | None = None
        self.hold: np.ndarray | None = None

    def active(self, t: float, signal: Callable[[str], float]) -> bool:
        f = self.f
        if self.started_at is None:
            ok = f.start is None or t >= f.start - _EPS
            if ok and f.when is not None:
                ok = f.when.holds(float(signal(f.when.signal)))
            if ok:
                self.started_at = t
        if self.started_at is None:
            return False
        return f.end is None or t < f.end - _EPS


class FaultEngine:
    """Apply ``scenario`` to channel arrays. ``ports`` maps port name -> channel count.

    ``seed`` overrides the scenario's seed; the one used is :attr:`seed` (record it).
    """

    def __init__(self, scenario: Scenario, ports: dict[str, int], seed: int | None = None):
        self.scenario = scenario
        self.ports = dict(ports)
        self.seed = int(seed if seed is not None else (scenario.seed if scenario.seed is not None else 0))
        for f in scenario.faults:
            if f.port not in self.ports:
                from ..errors import ConfigError

                raise ConfigError(f"target '{f.port}' is not a port of this injector; valid: "
                                  f"{', '.join(sorted(self.ports))}", source=scenario.source, element=f.target)
        self.reset()

    def reset(self) -> None:
        seqs = np.random.SeedSequence(self.seed).spawn(max(1, len(self.scenario.faults)))
        self.states = [_FaultState(f, np.random.default_rng(s)) for f, s in zip(self.scenario.faults, seqs)]
        depth = max([f.steps for f in self.scenario.faults if f.kind == "delay"] + [0]) + 1
        self.history = {p: deque(maxlen=depth) for p in self.ports}
        self.prev: dict[str, np.ndarray] = {}

    def _channels(self, f: Fault) -> slice:
        return slice(None) if f.channel is None else slice(f.channel - 1, f.channel)

    def apply(self, t: float, clean: dict[str, np.ndarray], signal: Callable[[str], float] = lambda s: 0.0
              ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Faulty values, labels and actuator health at time ``t`` for the ``clean`` inputs."""
        out = {p: np.array(v, dtype=float) for p, v in clean.items()}
        labels = {p: np.zeros(len(v), dtype=np.int64) for p, v in clean.items()}
        health = {p: np.ones(len(v)) for p, v in clean.items() if target_class(p) == "actuator"}
        for p, v in clean.items():
            self.history[p].appendleft(np.array(v, dtype=float))
            self.prev.setdefault(p, np.array(v, dtype=float))
        for st in self.states:
            f = st.f
            if f.port not in out:
                continue
            sl = self._channels(f)
            just_started = st.started_at is None
            if not st.active(t, signal):
                continue
            if just_started:  # value before the fault, for stuck / dropout
                st.hold = self.prev[f.port][sl].copy()
            y = out[f.port]
            n = len(y[sl])
            if f.kind == "dead":
                y[sl] = 0.0
            elif f.kind in ("stuck", "dropout"):
                y[sl] = st.hold
            elif f.kind == "loss":
                y[sl] *= f.k
            elif f.kind in ("bias", "payload_step"):
                y[sl] += np.broadcast_to(f.value, (n,))
            elif f.kind == "noise":
                y[sl] += st.rng.standard_normal(n) * np.broadcast_to(f.sigma, (n,))
            elif f.kind == "delay":
                hist = self.history[f.port]
                y[sl] = hist[min(f.steps, len(hist) - 1)][sl]
            elif f.kind == "wrench":
                if f.mode == "constant":
                    y[sl] += np.broadcast_to(f.amplitude, (n,))
                elif f.mode == "sinusoid":
                    y[sl] += np.broadcast_to(f.amplitude, (n,)) * np.sin(f.omega * (t - st.started_at) + f.phase)
                else:
                    y[sl] += st.rng.standard_normal(n) * np.broadcast_to(f.sigma, (n,))
            labels[f.port][sl] |= 1 << LABEL_BIT[f.kind]
            if f.port in health:
                if f.kind in ("dead", "stuck"):
                    health[f.port][sl] = 0.0
                elif f.kind == "loss":
                    health[f.port][sl] *= f.k
        for p, v in clean.items():
            self.prev[p] = np.array(v, dtype=float)
        return out, labels, health

    def active_faults(self) -> list[Fault]:
        return [s.f for s in self.states if s.started_at is not None]
