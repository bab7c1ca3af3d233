"""The stepping core: one co-simulation step of a set of units, as a strategy.

An :class:`Algorithm` gets a *plan* for one master step: ``(unit, h_u, publish)`` per
unit in its order, ``h_u`` the unit's step (None: the unit does not step now) and
``publish`` whether its outputs become visible after this step. ``io`` moves values
(``io.write(unit, overrides)`` sets a unit's inputs from the signal vector,
``io.read(unit)`` publishes its outputs into it).

* :class:`Jacobi` - every stepping unit gets its inputs from the values at ``t``, then
  all step, then the publishing ones publish.
* :class:`GaussSeidel` - units step one after the other in the plan's order, each
  reading the newest values.

Multi-rate and step rejection are wrappers around either (:class:`MultiRate`,
:class:`StepRejection`), not copies. To add an algorithm, subclass :class:`Algorithm`,
implement :meth:`Algorithm.step` and register it in :data:`ALGORITHMS`.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

from ..errors import ConfigError, FMUCallError, MMCosimError

Plan = Sequence[tuple[object, float | None, bool]]


class Algorithm:
    """Strategy for one master step (see module docstring)."""

    name = "?"
    #: whether the units should step in the Gauss-Seidel (topological) order
    ordered = False

    def step(self, io, t: float, plan: Plan, ov) -> None:
        raise NotImplementedError


class Jacobi(Algorithm):
    """Units with ``start_step``/``finish_step`` (isolated units) step concurrently."""

    name = "jacobi"

    def step(self, io, t, plan, ov) -> None:
        write, read = io.write, io.read
        for u, hu, _ in plan:
            if hu is not None:
                write(u, ov)
        started = None
        for u, hu, _ in plan:
            if hu is not None:
                start = getattr(u.participant, "start_step", None)
                if start is None:
                    u.participant.do_step(t, hu)
                else:
                    start(t, hu)
                    started = started or []
                    started.append(u.participant)
        if started:
            for p in started:
                p.finish_step()
        for u, _, pub in plan:
            if pub:
                read(u)


class GaussSeidel(Algorithm):
    name = "gauss-seidel"
    ordered = True

    def step(self, io, t, plan, ov) -> None:
        write, read = io.write, io.read
        for u, hu, pub in plan:
            if hu is not None:
                write(u, ov)
                u.participant.do_step(t, hu)
            if pub:
                read(u)


ALGORITHMS: dict[str, type[Algorithm]] = {"jacobi": Jacobi, "gauss-seidel": GaussSeidel}


def normalise_algorithm(name: str) -> str:
    a = str(name).strip().lower().replace("_", "-")
    if a in ("gs", "gauss-seidel", "gaussseidel", "seidel"):
        return "gauss-seidel"
    if a in ALGORITHMS:
        return a
    raise ConfigError(f"unknown algorithm {name!r}; valid: {', '.join(ALGORITHMS)}", element="algorithm")


def make_algorithm(name: str) -> Algorithm:
    return ALGORITHMS[normalise_algorithm(name)]()


# -- steppers: ``stepper(n, t, ov)`` advances every unit by one master step ----------------
def plain(alg: Algorithm, io, seq: Sequence, h: float) -> Callable:
    """Every unit steps every master step (no allocation per step)."""
    plan = tuple((u, h, True) for u in seq)
    step = alg.step

    def stepper(n: int, t: float, ov) -> None:
        step(io, t, plan, ov)
    return stepper


class MultiRate:
    """Units with step multiple ``k`` step at ``n % k == 0`` with ``k*h`` and publish
    after master step ``n + k - 1``; plans are cached per phase."""

    def __init__(self, alg: Algorithm, io, seq: Sequence, h: float):
        self.alg, self.io, self.seq, self.h = alg, io, list(seq), h
        self.period = math.lcm(*[u.step_multiple for u in self.seq]) if self.seq else 1
        self._plans: dict[int, tuple] = {}

    def plan(self, n: int) -> tuple:
        k = n % self.period
        p = self._plans.get(k)
        if p is None:
            p = self._plans[k] = tuple(
                (u, self.h * u.step_multiple if n % u.step_multiple == 0 else None,
                 (n + 1) % u.step_multiple == 0) for u in self.seq)
        return p

    def __call__(self, n: int, t: float, ov) -> None:
        self.alg.step(self.io, t, self.plan(n), ov)


class StepRejection:
    """On ``fmi2Discard`` restore every unit's state and redo the step as 2, 4, ...
    substeps (times ``t + j*h/m``) up to ``max_split``; counts the rejections."""

    def __init__(self, alg: Algorithm, io, seq: Sequence, h: float, max_split: int = 16):
        bad = [u.name for u in seq if not u.participant.can_get_set_state]
        if bad:
            raise ConfigError(f"step rejection needs get/setFMUstate; not supported by: {', '.join(bad)}",
                              element="step_rejection")
        if any(u.step_multiple > 1 for u in seq):
            raise ConfigError("step rejection and step multiples cannot be combined", element="step_rejection")
        self.alg, self.io, self.seq, self.h, self.max_split = alg, io, list(seq), h, max_split
        self.rejected = 0

    def __call__(self, n: int, t: float, ov) -> None:
        seq, io, h = self.seq, self.io, self.h
        states = [u.participant.get_state() for u in seq]
        sig0 = io.signals.copy()
        m = 1
        try:
            while True:
                try:
                    plan = tuple((u, h / m, True) for u in seq)
                    for j in range(m):
                        self.alg.step(io, t + j * (h / m), plan, ov)
                    return
                except FMUCallError as e:
                    if not e.recoverable or m >= self.max_split:
                        raise
                    self.rejected += 1
                    for u, s in zip(seq, states):
                        u.participant.set_state(s)
                    io.signals[:] = sig0
                    m *= 2
        finally:
            for u, s in zip(seq, states):
                if hasattr(u.participant, "free_state"):
                    try:
                        u.participant.free_state(s)
                    except MMCosimError:
                        pass
