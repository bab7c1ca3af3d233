"""Observers (watch a run) and manipulators (change it), the master's side roles.

Observer protocol (every method optional)::

    on_start(execution)                 # after initialization, values at t0 available
    on_step(n, t, execution)            # after step n: values valid at t = t0 + (n+1)*h
    on_progress(done, t, execution)     # now and then: ``done`` steps finished, time t
    on_end(execution, status)           # status: complete | incomplete | failed

``on_progress`` is for observers that only need to know how far the run is (progress
bars, logs): it is called after every step on the Python loop and after every batch
(0.1-0.5 s of wall time) on the native loop, so it does not take the run off the
native loop as ``on_step`` does.

A plain callable in ``observers`` is wrapped as :class:`LiveCallback` (called as
``fn(t, values)`` with a dict of the recorded variables). ``execution.value(name)``
reads any output by ``component.variable`` name.

Manipulator protocol: ``before_step(n, t, overrides)`` is called before step n (time
``t``); ``overrides.set("comp.var", value)`` forces an input (or tunable parameter) for
that step only, ``overrides.get("comp.var")`` reads the value the connections would
give it. Manipulators run in the order given.

Both may define ``attach(execution)``: the master calls it once, after initialization
and before ``on_start``, handing over the loaded :class:`~.master.Execution` (public
attributes only: ``plan``, ``signals``, ``output_names``, ``signal_index``, ``value``,
``input_value``, ``t0``, ``h``, ``n_steps``, ``routes``).
"""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

from ..errors import ConfigError


@runtime_checkable
class Observer(Protocol):
    """Watches a run; every method is optional (see module docstring)."""

    def on_step(self, n: int, t: float, execution) -> None: ...


@runtime_checkable
class Manipulator(Protocol):
    """Changes inputs before each step (see module docstring)."""

    def before_step(self, n: int, t: float, overrides: "Overrides") -> None: ...


def attach_all(observers, manipulators, execution) -> None:
    """Call ``attach(execution)`` on every observer and manipulator that has it, then
    the observers' ``on_start``."""
    for o in [*manipulators, *observers]:
        if hasattr(o, "attach"):
            o.attach(execution)
    for o in observers:
        if hasattr(o, "on_start"):
            o.on_start(execution)


class LiveCallback:
    """Call ``fn(t, {name: value})`` every ``every`` steps (names: ``variables`` or all)."""

    def __init__(self, fn: Callable, every: int = 1, variables: list[str] | None = None):
        if every < 1:
            raise ConfigError(f"every={every} must be >= 1", element="LiveCallback")
        self.fn, self.every, self.variables = fn, every, variables

    def on_start(self, ex) -> None:
        names = self.variables or ex.output_names
        self._idx = [(n, ex.signal_index(n)) for n in names]
        self.fn(ex.t0, {n: float(ex.signals[i]) for n, i in self._idx})

    def on_step(self, n: int, t: float, ex) -> None:
        if (n + 1) % self.every == 0:
            s = ex.signals
            self.fn(t, {nm: float(s[i]) for nm, i in self._idx})


class ProgressBar:
    """A rich progress bar on stderr, updated about 200 times per run."""

    def __init__(self, description: str = "simulating"):
        self.description = description

    def on_start(self, ex) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self._p = Progress(TextColumn("{task.description}"), BarColumn(),
                           TextColumn("t={task.fields[t]:.3f} s"), TimeRemainingColumn(),
                           console=Console(stderr=True), transient=True)
        self._p.start()
        self._task = self._p.add_task(self.description, total=ex.n_steps, t=ex.t0)
        self._every = max(1, ex.n_steps // 200)

    def on_step(self, n: int, t: float, ex) -> None:
        if (n + 1) % self._every == 0:
            self._p.update(self._task, completed=n + 1, t=t)

    def on_end(self, ex, status) -> None:
        self._p.stop()


class Overrides:
    """Per-step input overrides handed to manipulators (see module docstring).

    ``set(name, value)`` forces an input for this step; ``get(name)`` reads what the
    connections would set the input to now (or an output's current value)."""

    def __init__(self, resolver: Callable[[str], object], getter: Callable[[str], float] | None = None):
        self._resolve = resolver
        self._getter = getter
        self._cache: dict[str, object] = {}
        self.pending: list[tuple[object, float]] = []

    def get(self, name: str) -> float:
        if self._getter is None:
            raise ConfigError("these overrides cannot read values", element=name)
        return float(self._getter(name))

    def set(self, name: str, value: float) -> None:
        tgt = self._cache.get(name)
        if tgt is None:
            tgt = self._cache[name] = self._resolve(name)
        self.pending.append((tgt, float(value)))

    def clear(self) -> None:
        self.pending.clear()


def as_observer(o):
    if callable(o) and not any(hasattr(o, m) for m in ("on_start", "on_step", "on_progress", "on_end")):
        return LiveCallback(o)
    return o

