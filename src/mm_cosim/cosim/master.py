"""The fixed-step co-simulation master: :class:`Execution` owns time and the units.

Roles (one file each): the loader (:mod:`.loader`, the load-time half of
``Execution``: flatten, check, route, lay out, parameters; :meth:`Execution.plan` is
its immutable result), the participant factory (:mod:`.factory`, :mod:`.isolation`),
the stepping core (:mod:`.algorithm`: Jacobi / Gauss-Seidel, multi-rate and step
rejection wrappers; :mod:`.native`: the plain loop in C), the recorder
(:mod:`.recorder`), observers and manipulators (:mod:`.observers`), pacing
(:mod:`.pacing`) and stop requests (:mod:`.interrupt`). The master knows units,
variables and connections, not robots.

Time is an integer step count: step ``n`` advances ``t = t0 + n*h`` to ``t0 + (n+1)*h``.
A unit with step multiple ``k`` steps at ``n % k == 0`` with step ``k*h``; its outputs
become visible to the others when its step ends (after master step ``n + k - 1``).
All outputs live in one float64 ``signals`` vector (Real, then Integer and Boolean);
per unit and type the master keeps the source indices of its inputs and prepared calls.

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
from typing import Iterable, Mapping

import numpy as np

from ..errors import ConfigError, FMUCallError, SimulationError, UnitTerminated
from .factory import FMUFactory, ParticipantFactory, ReplacingFactory
from .loader import Route, SystemLoader, Unit, parse_param_args  # noqa: F401 - re-exported
from .observers import Overrides, as_observer
from .participant import Participant
from .ssp import SspPackage, load_ssp

ALGORITHMS = ("jacobi", "gauss-seidel")  # see .algorithm

#: most steps a run may have (refused at load above it; MM_COSIM_MAX_STEPS changes it)
MAX_STEPS = 10**9


def max_step_count() -> int:
    import os

    try:
        return int(os.environ.get("MM_COSIM_MAX_STEPS", MAX_STEPS))
    except ValueError:
        raise ConfigError(f"MM_COSIM_MAX_STEPS={os.environ['MM_COSIM_MAX_STEPS']!r} is not an integer",
                          element="MM_COSIM_MAX_STEPS") from None


def normalise_algorithm(name: str) -> str:
    from .algorithm import normalise_algorithm as _n

    return _n(name)


# -- load-time structures (runtime objects, kept apart from the parsed description) ------
class Execution(SystemLoader):
    """A loaded, checked system ready to run (see the module docstring)."""

    def __init__(self, pkg: SspPackage, *, step: float | None = None, stop_time: float | None = None,
                 start_time: float | None = None, algorithm: str | None = None,
                 replace: Mapping[str, Participant] | None = None,
                 step_multiples: Mapping[str, int] | None = None, record: Iterable[str] | None = None,
                 factory: ParticipantFactory | None = None):
        self.pkg = pkg
        ssd = pkg.ssd
        src = ssd.path
        de = ssd.default_experiment
        self.t0 = float(start_time if start_time is not None else (de.start_time or 0.0))
        stop = stop_time if stop_time is not None else de.stop_time
        h = step if step is not None else de.step
        if stop is None:
            raise ConfigError("no stop time: give --stop-time or DefaultExperiment stopTime", source=src)
        if h is None:
            raise ConfigError("no step size: give --step or the org.mm-cosim.experiment annotation",
                              source=src)
        self.t_stop, self.h = float(stop), float(h)
        for what, v in (("start time", self.t0), ("stop time", self.t_stop), ("step", self.h)):
            if not math.isfinite(v):
                raise ConfigError(f"{what} must be a finite number, got {v}", source=src,
                                  element={"start time": "startTime", "stop time": "stopTime"}.get(what, "step"))
        if not self.h > 0:
            raise ConfigError(f"step must be > 0, got {self.h}", source=src, element="step")
        if not self.t_stop > self.t0:
            raise ConfigError(f"stop time {self.t_stop} must be greater than start time {self.t0}",
                              source=src, element="stopTime")
        ratio = (self.t_stop - self.t0) / self.h
        max_steps = max_step_count()
        if not math.isfinite(ratio) or ratio > max_steps:
            raise ConfigError(f"step {self.h} s from {self.t0} to {self.t_stop} s is {ratio:.3g} steps, more "
                              f"than the limit {max_steps} (MM_COSIM_MAX_STEPS)", source=src, element="step")
        self.n_steps = int(round(ratio))
        if abs(ratio - self.n_steps) > 1e-6 * max(1.0, ratio):
            raise ConfigError(f"stop - start = {self.t_stop - self.t0} is not a multiple of the step {self.h}",
                              source=src, element="step")
        self.algorithm = normalise_algorithm(algorithm or de.algorithm or "jacobi")
        self.units: list[Unit] = []
        self._replace = dict(replace or {})
        inner = factory if factory is not None else FMUFactory()
        self.factory = ReplacingFactory(self._replace, inner) if self._replace else inner
        try:
            self._load(ssd, step_multiples, record)
        except BaseException:
            self.factory.close()
            raise
        self.applied: dict[str, dict] = {}
        self.status = "created"

    def _load(self, ssd, step_multiples, record) -> None:
        src = ssd.path
        self._collect(ssd.system, "", step_multiples or {})
        unknown = set(self._replace) - {u.name for u in self.units}
        if unknown:
            raise ConfigError(f"replace names unknown component(s) {sorted(unknown)}; valid: "
                              f"{', '.join(u.name for u in self.units)}", source=src, element="replace")
        self.by_name = {u.name: u for u in self.units}
        self._check_declared()
        self.routes = self._resolve_connections(ssd.system, "")
        self._route_to = {f"{r.dst_unit}.{r.dst_var}": r for r in self.routes}
        self._layout(record)
        self.order = self._gs_order()

    # -- running -------------------------------------------------------------------------------
    def instantiate(self) -> None:
        """Instantiate every unit (the factory shares extracted folders between instances)."""
        for u in self.units:
            u.participant.instantiate()

    def initialize(self, checked_params) -> None:
        for u in self.units:
            u.participant.setup(self.t0, self.t_stop)
        for u, vi, val, name, source in checked_params:
            p = u.participant
            try:
                {"Real": p.set_real, "Integer": p.set_integer, "Boolean": p.set_boolean,
                 "String": p.set_string}[vi.type]([vi.value_reference], [val])
            except FMUCallError as e:
                raise ConfigError(f"setting '{name}' = {val!r} failed: {e}", source=source, element=name) from e
            self.applied[name] = {"value": val, "source": source}
        self.signals = np.zeros(self.n_signals)
        for u in self.units:
            p = u.participant
            u.writers = [(p.typed_writer(typ, vrs), src, f, o, ident, np.zeros(len(vrs)))
                         for typ, vrs, src, f, o, ident in u.in_groups]
            u.readers = [(p.typed_reader(typ, vrs), sl) for typ, vrs, sl in u.out_groups]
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
    def write(self, u: Unit, ov) -> None:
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

    def read(self, u: Unit) -> None:
        sig = self.signals
        for read, sl in u.readers:
            sig[sl] = read()

    def _apply_overrides(self, u: Unit, buf, ov) -> None:
        for (kind, ou, pos), val in ov:
            if ou is u and kind == "in":
                buf[pos] = val

    def _apply_vr_overrides(self, u: Unit, ov) -> None:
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
            unit, _ = self._split(name, "outputs")
            raise SimulationError(f"unit '{unit.name}': output '{name[len(unit.name) + 1:]}' became "
                                  f"{self.signals[i]} at t={t:.6g} s", unit=unit.name,
                                  variable=name[len(unit.name) + 1:], time=t)

    def _resolve_override(self, name: str):
        if "." not in name:
            raise ConfigError(f"override '{name}': expected component.variable", element=name)
        u, var = self._split(name, "override")
        if var in u.in_names:
            return ("in", u, u.in_names.index(var))
        vi = self._unit_vars(u).get(var)
        if vi is None or vi.type != "Real" or not (vi.causality == "input" or vi.variability == "tunable"):
            raise ConfigError(f"override '{name}': not a Real input or tunable parameter of '{u.name}'",
                              element=name)
        return ("vr", u, vi.value_reference)

    def input_value(self, name: str) -> float:
        """What the connections set ``component.input`` to now (an output's value when
        ``name`` is an output): the read side of :class:`~.observers.Overrides`."""
        r = self._route_to.get(name)
        if r is not None:
            return r.factor * self.value(f"{r.src_unit}.{r.src_var}") + r.offset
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
        native = None
        if not (mans or obs_step or pacer is not None or step_rejection):
            native = self._native_stepper()
        self.stepper = "native" if native is not None else "python"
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

    def plan(self, checked=()):
        """The loaded system as an immutable :class:`~.plan.Plan` (``checked``: the
        result of :meth:`check_parameters`)."""
        from .plan import make_plan

        return make_plan(self, checked)

    def _native_stepper(self):
        """The C kernel for the plain loop when every unit is an in-process FMI 2.0 FMU
        with step multiple 1 (see :mod:`.native`); None otherwise."""
        from . import native
        from .fmu_unit import FMUParticipant

        if any(type(u.participant) is not FMUParticipant or u.step_multiple != 1 for u in self.units):
            return None
        fn = native.kernel()
        if fn is None:
            return None
        return native.NativeStepper(self, fn, self.algorithm == "gauss-seidel")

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
            self.factory.close()
        except Exception as e:  # noqa: BLE001
            problems.append(f"factory: close: {e}")
        return problems


def load(ssp, **kw) -> Execution:
    """Load and check an SSP (path or :class:`SspPackage`) without running anything."""
    pkg = ssp if isinstance(ssp, SspPackage) else load_ssp(ssp)
    return Execution(pkg, **kw)
