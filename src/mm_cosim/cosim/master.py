"""The fixed-step co-simulation master: :class:`Execution` owns time and the units.

Roles (one file each): the loader (:mod:`.loader`: flatten, check, route, lay out,
parameters) produces an immutable :class:`~.plan.Plan` (:mod:`.plan`); an
:class:`Execution` is built from a Plan and the participants the factory
(:mod:`.factory`, :mod:`.isolation`) made for it, and holds no load-time logic. The
stepping core is :mod:`.algorithm` (Jacobi / Gauss-Seidel, multi-rate and step rejection
wrappers) and :mod:`.native` (the loop in C, multi-rate included); the recorder is :mod:`.recorder`,
observers and manipulators :mod:`.observers`, pacing :mod:`.pacing`, stop requests
:mod:`.interrupt`. The master knows units, variables and connections, not robots.

Time is an integer step count: step ``n`` advances ``t = t0 + n*h`` to ``t0 + (n+1)*h``.
A unit with step multiple ``k`` steps at ``n % k == 0`` with step ``k*h``; its outputs
become visible to the others when its step ends (after master step ``n + k - 1``).
All outputs live in one float64 ``signals`` vector (Real, then Integer and Boolean);
per unit and type the plan gives the source indices of its inputs, and the execution
prepares one typed call per group.

Jacobi: every due unit gets its inputs from the outputs at ``t``, then all step.
Gauss-Seidel: units step one after the other, each reading the newest outputs. The
order is a topological sort of the unit graph (edge: output's unit -> input's unit);
among ready units, and to break a cycle, the earlier one in SSD declaration order goes
first (``Execution.order`` lists it; the manifest records it).

Initialization: parameters and start values are set in initialization mode; then, in
the Gauss-Seidel order, each unit gets its inputs from the outputs known so far (start
values, or the values at ``t0`` of units already initialised), ends initialization and
publishes its outputs at ``t0`` (row 0 of the results). A unit asking to terminate
(:class:`~mm_cosim.errors.UnitTerminated`) ends the run at the time reached.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from ..errors import ConfigError, FMUCallError, SimulationError, UnitTerminated
from .loader import (MAX_STEPS, Route, SystemLoader, Unit, max_step_count,  # noqa: F401 - re-exported
                     parse_param_args, split_unit_name)
from .observers import Overrides, as_observer
from .participant import Participant
from .plan import Plan, UnitPlan
from .ssp import SspPackage, load_ssp

ALGORITHMS = ("jacobi", "gauss-seidel")  # see .algorithm


def normalise_algorithm(name: str) -> str:
    from .algorithm import normalise_algorithm as _n

    return _n(name)


class RunUnit:
    """A unit while it runs: its :class:`~.plan.UnitPlan`, participant and the prepared
    typed calls (``writers``: per input group, ``readers``: per output group)."""

    __slots__ = ("name", "plan", "participant", "step_multiple", "in_names", "real_group", "writers",
                 "readers")

    def __init__(self, up: UnitPlan, participant: Participant):
        self.name, self.plan, self.participant = up.name, up, participant
        self.step_multiple = up.step_multiple
        g = up.input_group("Real")
        self.in_names = list(g.variables) if g is not None else []
        self.real_group = next((k for k, g in enumerate(up.inputs) if g.type == "Real"), None)
        self.writers: list = []
        self.readers: list = []

    def __repr__(self) -> str:
        return f"RunUnit({self.name!r}, {type(self.participant).__name__})"


class Execution:
    """A system ready to run, built from a :class:`~.plan.Plan` and its participants
    (``participants[name]`` for every unit of the plan; see the module docstring).
    ``factory`` (optional) is closed by :meth:`shutdown` after the units are freed."""

    def __init__(self, plan: Plan, participants: Mapping[str, Participant], factory=None):
        missing = [u.name for u in plan.units if u.name not in participants]
        if missing:
            raise ConfigError(f"no participant for unit(s) {', '.join(missing)}", element="participants")
        self.plan = plan
        e = plan.experiment
        self.t0, self.t_stop, self.h, self.n_steps, self.algorithm = e.start_time, e.stop_time, e.step, \
            e.n_steps, e.algorithm
        self.units = [RunUnit(up, participants[up.name]) for up in plan.units]
        self.by_name = {u.name: u for u in self.units}
        self.order = list(plan.init_order)
        self.routes = plan.routes
        self.output_names = list(plan.outputs)
        self.recorded = list(plan.recorded)
        self._sig_index = {n: i for i, n in enumerate(plan.outputs)}
        self._rec_idx = np.array(plan.record_index, dtype=np.intp)
        self._route_to = {f"{r.dst.unit}.{r.dst.variable}": r for r in plan.routes}
        self.factory = factory
        self.signals = np.zeros(len(plan.outputs))
        self.applied: dict[str, dict] = {}
        self.status = "created"
        self.rows = 0
        self.terminated_by = None
        self.t_end = self.t0
        self.stepper = None
        self.native_fallback: str | None = None
        self.rejected_steps = 0

    def signal_index(self, name: str) -> int:
        if name not in self._sig_index:
            raise ConfigError(f"no output '{name}'", element=name)
        return self._sig_index[name]

    def value(self, name: str) -> float:
        """The current value of output ``component.variable``."""
        return float(self.signals[self.signal_index(name)])

    def _split(self, name: str) -> tuple[RunUnit, str]:
        return split_unit_name(self.units, name, what="override")

    # -- running -------------------------------------------------------------------------------
    def instantiate(self) -> None:
        """Instantiate every unit (the factory shares extracted folders between instances)."""
        for u in self.units:
            u.participant.instantiate()

    def initialize(self) -> None:
        """Enter initialization, apply the plan's parameters, prepare the typed calls and
        initialise the units in the Gauss-Seidel order (see the module docstring)."""
        for u in self.units:
            u.participant.setup(self.t0, self.t_stop)
        for rec in self.plan.parameters:
            p = self.by_name[rec.unit].participant
            try:
                {"Real": p.set_real, "Integer": p.set_integer, "Boolean": p.set_boolean,
                 "String": p.set_string}[rec.type]([rec.value_reference], [rec.value])
            except FMUCallError as e:
                raise ConfigError(f"setting '{rec.name}' = {rec.value!r} failed: {e}", source=rec.source,
                                  element=rec.name) from e
            self.applied[rec.name] = {"value": rec.value, "source": rec.source}
        self.signals = np.zeros(len(self.output_names))
        for u in self.units:
            p = u.participant
            u.writers = [(p.typed_writer(g.type, list(g.value_references)), np.array(g.src, dtype=np.intp),
                          np.array(g.factor), np.array(g.offset), g.identity, np.zeros(len(g.src)))
                         for g in u.plan.inputs]
            u.readers = [(p.typed_reader(g.type, list(g.value_references)), slice(g.start, g.stop))
                         for g in u.plan.outputs]
        # outputs' start values first; then, in the Gauss-Seidel order, each unit gets its
        # inputs from the units initialised before it, ends initialization and publishes
        # its outputs at t0 (so a controller initialises from the plant's initial state)
        for u in self.units:
            self.read(u)
        for name in self.order:
            u = self.by_name[name]
            self.write(u, ())
            u.participant.exit_initialization()
            self.read(u)
        self._check_finite(self.t0)

    # the io role the algorithms use: write a unit's inputs, publish its outputs
    def write(self, u: RunUnit, ov) -> None:
        sig = self.signals
        for k, (write, src, f, o, ident, buf) in enumerate(u.writers):
            np.take(sig, src, out=buf)
            if not ident:
                buf *= f
                buf += o
            if ov and k == u.real_group:
                self._apply_overrides(u, buf, ov)
            write(buf)
        if ov:
            self._apply_vr_overrides(u, ov)

    def read(self, u: RunUnit) -> None:
        sig = self.signals
        for read, sl in u.readers:
            sig[sl] = read()

    def _apply_overrides(self, u: RunUnit, buf, ov) -> None:
        for (kind, ou, pos), val in ov:
            if ou is u and kind == "in":
                buf[pos] = val

    def _apply_vr_overrides(self, u: RunUnit, ov) -> None:
        vrs, vals = [], []
        for (kind, ou, pos), val in ov:
            if ou is u and kind == "vr":
                vrs.append(pos)
                vals.append(val)
        if vrs:
            u.participant.set_real(vrs, vals)

    def _check_finite(self, t: float) -> None:
        if not np.isfinite(self.signals).all():
            i = int(np.flatnonzero(~np.isfinite(self.signals))[0])
            name = self.output_names[i]
            unit = self.by_name[self.plan.output_units[i]]
            raise SimulationError(f"unit '{unit.name}': output '{name[len(unit.name) + 1:]}' became "
                                  f"{self.signals[i]} at t={t:.6g} s", unit=unit.name,
                                  variable=name[len(unit.name) + 1:], time=t)

    def _resolve_override(self, name: str):
        if "." not in name:
            raise ConfigError(f"override '{name}': expected component.variable", element=name)
        u, var = self._split(name)
        if var in u.in_names:
            return ("in", u, u.in_names.index(var))
        vi = u.participant.variables.get(var)
        if vi is None or vi.type != "Real" or not (vi.causality == "input" or vi.variability == "tunable"):
            raise ConfigError(f"override '{name}': not a Real input or tunable parameter of '{u.name}'",
                              element=name)
        return ("vr", u, vi.value_reference)

    def input_value(self, name: str) -> float:
        """What the connections set ``component.input`` to now (an output's value when
        ``name`` is an output): the read side of :class:`~.observers.Overrides`."""
        r = self._route_to.get(name)
        if r is not None:
            return r.factor * self.value(f"{r.src.unit}.{r.src.variable}") + r.offset
        return self.value(name)

    def make_stepper(self, step_rejection: bool = False):
        """The stepping core for this system: the algorithm, wrapped for multi-rate or
        step rejection only when needed."""
        from . import algorithm as A

        alg = A.make_algorithm(self.algorithm)
        seq = [self.by_name[n] for n in self.order] if alg.ordered else list(self.units)
        if step_rejection:
            return A.StepRejection(alg, self, seq, self.h)
        if any(u.step_multiple > 1 for u in seq):
            return A.MultiRate(alg, self, seq, self.h)
        return A.plain(alg, self, seq, self.h)

    def run(self, *, observers=(), manipulators=(), pacer=None, step_rejection: bool = False,
            recorder=None, stop=None):
        """Step from ``t0`` to ``t_stop`` (or until a unit asks to terminate: then
        :attr:`terminated_by` names it and :attr:`t_end` is the time reached).

        ``recorder`` (a :class:`~.recorder.Recorder`, default an in-memory one) receives
        the rows; ``stop`` (a :class:`~.interrupt.StopGuard`) is checked between steps.
        Returns the recorder."""
        from .observers import attach_all
        from .recorder import Recorder

        h, t0, n_steps = self.h, self.t0, self.n_steps
        rec = recorder if recorder is not None else Recorder(self.recorded, t0, h)
        self.recorder = rec
        sig, rec_idx = self.signals, self._rec_idx
        row = np.empty(len(rec_idx))
        rec.append(np.take(sig, rec_idx, out=row))
        self.rows = rec.rows
        self.terminated_by = None
        self.t_end = t0
        obs = [as_observer(o) for o in observers]
        attach_all(obs, manipulators, self)
        obs_step = [o.on_step for o in obs if hasattr(o, "on_step")]
        self._obs_progress = obs_prog = [o.on_progress for o in obs if hasattr(o, "on_progress")]
        overrides = Overrides(self._resolve_override, self.input_value)
        mans = [m.before_step for m in manipulators]
        self.rejected_steps = 0
        why = ("manipulators" if mans else "per-step observers (on_step)" if obs_step else
               "real-time pacing" if pacer is not None else "step rejection" if step_rejection else None)
        native, why = (None, why) if why else self._native_stepper()
        self.stepper = "native" if native is not None else "python"
        self.native_fallback = why
        if native is not None:
            return self._run_native(native, rec, stop)
        stepper = self.make_stepper(step_rejection)
        isfinite = math.isfinite
        for n in range(n_steps):
            t = t0 + n * h
            if stop is not None and stop.signum is not None:
                stop.check(t)
            if mans:
                overrides.clear()
                for m in mans:
                    m(n, t, overrides)
                ov = overrides.pending
            else:
                ov = ()
            if pacer is not None:
                pacer.wait(n)
            try:
                stepper(n, t, ov)
            except UnitTerminated as e:
                self.terminated_by = {"unit": e.unit, "time": t, "message": str(e)}
                break
            finally:
                self.rejected_steps = getattr(stepper, "rejected", 0)
            t1 = t0 + (n + 1) * h
            if not isfinite(sig.sum()):
                self._check_finite(t1)
            rec.append(np.take(sig, rec_idx, out=row))
            self.rows = rec.rows
            self.t_end = t1
            for f in obs_step:
                f(n, t1, self)
            for f in obs_prog:
                f(n + 1, t1, self)
        return rec

    def _native_stepper(self):
        """``(stepper, None)``: the C kernel (plain and multi-rate loop) when every unit
        is an in-process FMI 2.0 FMU (see :mod:`.native`); else ``(None, why)``, the
        reason the run stays on the Python loop."""
        from . import native
        from .fmu_unit import FMUParticipant

        for u in self.units:
            if type(u.participant) is not FMUParticipant:
                return None, f"unit '{u.name}' is a {type(u.participant).__name__} (not an in-process FMI 2.0 FMU)"
        fn = native.kernel()
        if fn is None:
            return None, native.unavailable() or "native kernel unavailable"
        return native.NativeStepper(self, fn, self.algorithm == "gauss-seidel"), None

    def _run_native(self, native, rec, stop):
        import time

        t0, h, n_steps = self.t0, self.h, self.n_steps
        n, batch = 0, 8
        while n < n_steps:
            if stop is not None and stop.signum is not None:
                stop.check(t0 + n * h)
            w = time.monotonic()
            done, code = native.run(n, min(batch, n_steps - n))
            # batches of about 0.1-0.5 s wall time: stop requests and flushes stay timely
            w = time.monotonic() - w
            batch = max(1, batch // 2) if w > 0.5 else min(native.BATCH, batch * 2) if w < 0.1 else batch
            if done:
                rec.extend(native.rows[:done])
            n += done
            self.rows = rec.rows
            self.t_end = t0 + n * h
            for f in self._obs_progress:
                f(n, self.t_end, self)
            if code == 1:
                try:
                    native.failure(n)
                except UnitTerminated as e:
                    self.terminated_by = {"unit": e.unit, "time": t0 + n * h, "message": str(e)}
                    return rec
            elif code == 2:
                self._check_finite(t0 + (n + 1) * h)
        return rec

    def shutdown(self) -> list[str]:
        """terminate + free every unit, then the factory's resources (extracted FMUs,
        workers); safe after errors and when called twice. Returns the failures (every
        unit is still freed) for the manifest."""
        problems = []
        for u in self.units:
            for fn in (u.participant.terminate, u.participant.free):
                try:
                    fn()
                except Exception as e:  # noqa: BLE001 - free everything, report what failed
                    problems.append(f"{u.name}: {fn.__name__}: {e}")
        try:
            if self.factory is not None:
                self.factory.close()
        except Exception as e:  # noqa: BLE001
            problems.append(f"factory: close: {e}")
        return problems


def load(ssp, **kw) -> SystemLoader:
    """Load and check an SSP (path or :class:`SspPackage`) without running anything:
    the :class:`~.loader.SystemLoader` (``.plan()``, ``.execution()``, ``.close()``)."""
    pkg = ssp if isinstance(ssp, SspPackage) else load_ssp(ssp)
    return SystemLoader(pkg, **kw)
