"""The loader role: an SSP description -> checked units, routes, layout and parameters.

:class:`SystemLoader` checks the experiment (times, step, integer step count, algorithm),
flattens the SSD's nested systems (component ``c`` in system ``sub`` is unit ``sub.c``), asks the
participant factory for each unit, checks the declared connectors against the units
(names, causality, type, units from the SSD's ``ssc:Unit`` and the FMU's
``UnitDefinitions``), traces every connection through system connectors to one output ->
input pair with the SSP linear transformation and the unit conversion folded into one
``factor*x + offset`` (:class:`Route`), lays out the signal vector, computes the
Gauss-Seidel order, and collects and type-checks parameter values with their source.
:meth:`SystemLoader.plan` returns the result as an immutable :class:`~.plan.Plan`, and
:meth:`SystemLoader.execution` the :class:`~.master.Execution` built from it.
"""
from __future__ import annotations

import fnmatch
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ConfigError
from .algorithm import normalise_algorithm
from .participant import Participant, VariableInfo
from .ssp import Component, SspPackage, System, load_ssv
from .units import UnitError, check_unit, conversion

#: most steps a run may have (refused at load above it; MM_COSIM_MAX_STEPS changes it)
MAX_STEPS = 10**9


def max_step_count() -> int:
    import os

    try:
        return int(os.environ.get("MM_COSIM_MAX_STEPS", MAX_STEPS))
    except ValueError:
        raise ConfigError(f"MM_COSIM_MAX_STEPS={os.environ['MM_COSIM_MAX_STEPS']!r} is not an integer",
                          element="MM_COSIM_MAX_STEPS") from None


@dataclass(eq=False)
class Unit:
    """A unit of the loaded system and its routing (runtime; the SSD stays in ``component``).

    ``in_groups``: per type with connected inputs ``(type, vrs, src_idx, factor, offset,
    identity)``; ``out_groups``: per type with outputs ``(type, vrs, slice)`` into the
    signal vector (the :class:`~.plan.UnitPlan` carries both as typed records)."""

    name: str  # dotted path, e.g. "plant" or "sub.plant"
    component: Component | None
    participant: Participant
    step_multiple: int = 1
    fmu_path: Path | None = None
    in_names: list[str] = field(default_factory=list)  # Real inputs (override positions)
    out_names: list[str] = field(default_factory=list)  # Real outputs
    in_groups: list = field(default_factory=list)
    in_group_names: list = field(default_factory=list)  # the input names of each in_groups entry
    out_groups: list = field(default_factory=list)


@dataclass(frozen=True)
class Route:
    """One resolved connection: ``dst = factor * src + offset``."""

    src_unit: str
    src_var: str
    dst_unit: str
    dst_var: str
    factor: float
    offset: float
    via: str  # the SSD connection(s), for messages
    type: str = "Real"  # Real | Integer | Boolean (the discrete ones pass values unchanged)


def _param_value(raw: str, source: str = "--param", name: str = "") -> Any:
    s = raw.strip()
    for conv in (int, float):
        try:
            v = conv(s)
        except ValueError:
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"value {raw!r} is not a finite number", source=source, element=name or raw)
        return v
    if s.lower() in ("true", "false"):
        return s.lower() == "true"
    return s


def parse_param_args(items: Iterable[str], source: str = "--param") -> dict[str, Any]:
    """``["comp.var=1.5", ...]`` -> ``{"comp.var": 1.5}`` (numbers, true/false, strings)."""
    out = {}
    for it in items or ():
        if "=" not in it:
            raise ConfigError(f"expected COMP.VAR=VALUE, got {it!r}", source=source, element=it)
        k, v = it.split("=", 1)
        if "." not in k.strip():
            raise ConfigError(f"expected COMP.VAR=VALUE, got {it!r}", source=source, element=it)
        out[k.strip()] = _param_value(v, source, k.strip())
    return out



class SystemLoader:
    """An SSP package loaded and checked (see the module docstring); nothing runs.

    ``units``/``by_name``: the :class:`Unit` objects (their participants come from
    ``factory``, which the :class:`~.master.Execution` built from this loader takes
    over); ``routes``; ``output_names``; ``recorded``; ``order`` (Gauss-Seidel)."""

    def __init__(self, pkg: SspPackage, *, step: float | None = None, stop_time: float | None = None,
                 start_time: float | None = None, algorithm: str | None = None,
                 replace: Mapping[str, Participant] | None = None,
                 step_multiples: Mapping[str, int] | None = None, record: Iterable[str] | None = None,
                 factory=None):
        from .factory import FMUFactory, ReplacingFactory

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
        self.algorithm_source = "argument" if algorithm else "SSD" if de.algorithm else "default"
        self.units: list[Unit] = []
        self.replace = dict(replace or {})
        inner = factory if factory is not None else FMUFactory()
        self.factory = ReplacingFactory(self.replace, inner) if self.replace else inner
        try:
            self._load(ssd, step_multiples, record)
        except BaseException:
            self.factory.close()
            raise

    def _load(self, ssd, step_multiples, record) -> None:
        src = ssd.path
        self._collect(ssd.system, "", step_multiples or {})
        unknown = set(self.replace) - {u.name for u in self.units}
        if unknown:
            raise ConfigError(f"replace names unknown component(s) {sorted(unknown)}; valid: "
                              f"{', '.join(u.name for u in self.units)}", source=src, element="replace")
        self.by_name = {u.name: u for u in self.units}
        self._check_declared()
        self.routes = self._resolve_connections(ssd.system, "")
        self._layout(record)
        self.order = self._gs_order()

    # -- results ---------------------------------------------------------------------------
    def plan(self, checked=()):
        """The loaded system as an immutable :class:`~.plan.Plan` (``checked``: the
        result of :meth:`check_parameters`, applied at initialization)."""
        from .plan import make_plan

        return make_plan(self, checked)

    def execution(self, checked=()):
        """The :class:`~.master.Execution` built from :meth:`plan` and the participants
        the factory made; it takes over the factory (``shutdown`` closes it)."""
        from .master import Execution

        return Execution(self.plan(checked), {u.name: u.participant for u in self.units}, self.factory)

    def close(self) -> None:
        """Release the factory's resources when no execution is built (idempotent)."""
        self.factory.close()

    # -- units ---------------------------------------------------------------------------
    def _collect(self, system: System, prefix: str, mults: Mapping[str, int]) -> None:
        for el in system.elements:
            path = prefix + el.name
            if isinstance(el, System):
                self._collect(el, path + ".", mults)
                continue
            mult = int(mults.get(path, el.step_multiple))
            if mult < 1:
                raise ConfigError(f"step multiple {mult} of '{path}' must be >= 1", element=path)
            participant, fmu = self.factory.create(path, el, self.pkg)
            self.units.append(Unit(path, el, participant, mult, fmu))

    # -- connections -------------------------------------------------------------------------
    def _check_declared(self) -> None:
        """Connectors declared in the SSD must exist in the unit with the same kind and type."""
        src = self.pkg.ssd.path
        for u in self.units:
            if u.component is None:
                continue
            vs = self._unit_vars(u)
            for c in u.component.connectors:
                v = vs.get(c.name)
                if v is None:
                    valid = [n for n, x in vs.items() if x.causality in ("input", "output", "parameter")]
                    raise ConfigError(f"component '{u.name}' declares connector '{c.name}' (line {c.line}) "
                                      f"that its FMU does not have; valid: {', '.join(valid) or '(none)'}",
                                      source=src, element=f"{u.name}.{c.name}")
                if c.kind in ("input", "output", "parameter") and v.causality != c.kind:
                    raise ConfigError(f"connector '{u.name}.{c.name}' (line {c.line}) is declared {c.kind} "
                                      f"but the FMU variable is {v.causality}", source=src,
                                      element=f"{u.name}.{c.name}")
                if c.type != v.type:
                    raise ConfigError(f"type mismatch: connector '{u.name}.{c.name}' (line {c.line}) is "
                                      f"declared {c.type} but the FMU variable is {v.type}", source=src,
                                      element=f"{u.name}.{c.name}")
                defs = self._unit_defs(u)
                for what, unit in (("connector", c.unit), ("FMU variable", v.unit)):
                    try:
                        check_unit(unit, defs)
                    except UnitError as e:
                        raise ConfigError(f"{what} '{u.name}.{c.name}' (line {c.line}): {e}", source=src,
                                          element=f"{u.name}.{c.name}") from None
                try:
                    conversion(c.unit, v.unit, defs, strict=True)
                except UnitError:
                    raise ConfigError(f"unit mismatch: connector '{u.name}.{c.name}' (line {c.line}) is "
                                      f"declared [{c.unit}] but the FMU variable is [{v.unit}]", source=src,
                                      element=f"{u.name}.{c.name}") from None

    def _unit_vars(self, unit: Unit) -> dict[str, VariableInfo]:
        return unit.participant.variables

    def _unit_defs(self, unit: Unit) -> dict:
        """Unit definitions valid for ``unit``'s variables: its own (an FMU's
        UnitDefinitions), overridden by the SSD's ``ssc:Unit`` definitions."""
        return {**(getattr(unit.participant, "unit_definitions", None) or {}), **self.pkg.ssd.units}

    def _resolve_connections(self, root: System, _prefix: str) -> list[Route]:
        src = self.pkg.ssd.path
        units_defs = self.pkg.ssd.units
        # endpoint keys: ("c", unit_path, var) or ("s", system_path, connector)
        drivers: dict[tuple, tuple[tuple, float, float, str]] = {}

        def walk(system: System, spath: str):
            prefix = spath + "." if spath else ""
            sys_conns = {c.name: c for c in system.connectors}
            for c in system.connections:
                ends = []
                for elname, conn, role in ((c.start_element, c.start_connector, "start"),
                                           (c.end_element, c.end_connector, "end")):
                    if elname is None:
                        if conn not in sys_conns:
                            raise ConfigError(
                                f"connection {c.describe()} (line {c.line}): system '{system.name}' has "
                                f"no connector '{conn}'; valid: {', '.join(sys_conns) or '(none)'}",
                                source=src, element=conn)
                        kind = sys_conns[conn].kind
                        # a system input feeds its children: it is a source inside the system
                        if role == "start" and kind == "output" or role == "end" and kind == "input":
                            raise ConfigError(f"connection {c.describe()} (line {c.line}): system "
                                              f"connector '{conn}' is an {kind} and cannot be the {role}",
                                              source=src, element=conn)
                        ends.append(("s", spath, conn))
                        continue
                    el = system.element(elname)
                    if el is None:
                        raise ConfigError(
                            f"connection {c.describe()} (line {c.line}): no element '{elname}' in system "
                            f"'{system.name}'; valid: {', '.join(e.name for e in system.elements)}",
                            source=src, element=elname)
                    if isinstance(el, System):
                        sc = {x.name: x for x in el.connectors}
                        if conn not in sc:
                            raise ConfigError(
                                f"connection {c.describe()} (line {c.line}): system '{elname}' has no "
                                f"connector '{conn}'; valid: {', '.join(sc) or '(none)'}",
                                source=src, element=f"{elname}.{conn}")
                        if role == "start" and sc[conn].kind == "input" or role == "end" and sc[conn].kind == "output":
                            raise ConfigError(f"connection {c.describe()} (line {c.line}): connector "
                                              f"'{elname}.{conn}' is an {sc[conn].kind} and cannot be the {role}",
                                              source=src, element=f"{elname}.{conn}")
                        ends.append(("s", prefix + elname, conn))
                        continue
                    unit = self.by_name[prefix + elname]
                    vs = self._unit_vars(unit)
                    if conn not in vs:
                        valid = [n for n, v in vs.items() if v.causality in ("input", "output")]
                        raise ConfigError(
                            f"connection {c.describe()} (line {c.line}): component '{elname}' has no "
                            f"variable '{conn}'; valid inputs/outputs: {', '.join(valid) or '(none)'}",
                            source=src, element=f"{elname}.{conn}")
                    caus = vs[conn].causality
                    want = "output" if role == "start" else "input"
                    if caus != want:
                        raise ConfigError(
                            f"connection {c.describe()} (line {c.line}): '{elname}.{conn}' is {caus}, "
                            f"the {role} of a connection must be an {want} (connections go output -> input)",
                            source=src, element=f"{elname}.{conn}")
                    ends.append(("c", prefix + elname, conn))
                a, b = ends
                f, o = (c.transformation.factor, c.transformation.offset) if c.transformation else (1.0, 0.0)
                if b in drivers:
                    raise ConfigError(f"connection {c.describe()} (line {c.line}): "
                                      f"'{'.'.join(x for x in b[1:] if x)}' already has a driver "
                                      f"({drivers[b][3]})", source=src, element=b[2])
                drivers[b] = (a, f, o, c.describe())
            for el in system.elements:
                if isinstance(el, System):
                    walk(el, prefix + el.name)

        walk(root, "")
        routes = []
        for dst, (a, f, o, via) in drivers.items():
            if dst[0] != "c":
                continue
            vias = [via]
            seen = set()
            while a[0] == "s":
                if a in seen or a not in drivers:
                    break
                seen.add(a)
                a2, f2, o2, via2 = drivers[a]
                # y = f*(f2*x + o2) + o
                f, o = f * f2, f * o2 + o
                vias.append(via2)
                a = a2
            if a[0] != "c":
                continue  # an unconnected system input: the destination keeps its start value
            su, du = self.by_name[a[1]], self.by_name[dst[1]]
            sv, dv = self._unit_vars(su)[a[2]], self._unit_vars(du)[dst[2]]
            label = " via ".join(reversed(vias))
            if sv.type != dv.type:
                raise ConfigError(f"connection {label}: type mismatch {a[1]}.{a[2]} is {sv.type}, "
                                  f"{dst[1]}.{dst[2]} is {dv.type}", source=src, element=f"{dst[1]}.{dst[2]}")
            if sv.type != "Real":
                if sv.type not in ("Integer", "Boolean"):
                    raise ConfigError(f"connection {label}: {sv.type} connections are not routed "
                                      f"(Real, Integer, Boolean are)", source=src, element=f"{dst[1]}.{dst[2]}")
                if (f, o) != (1.0, 0.0):
                    raise ConfigError(f"connection {label}: linear transformation on a {sv.type} connection",
                                      source=src, element=f"{dst[1]}.{dst[2]}")
                routes.append(Route(a[1], a[2], dst[1], dst[2], 1.0, 0.0, label, sv.type))
                continue
            su_unit = sv.unit or _declared_unit(su, a[2])
            du_unit = dv.unit or _declared_unit(du, dst[2])
            try:
                check_unit(su_unit, self._unit_defs(su))
                check_unit(du_unit, self._unit_defs(du))
                cf, co = conversion(su_unit, du_unit, units_defs, from_defs=self._unit_defs(su),
                                    to_defs=self._unit_defs(du))
            except UnitError as e:
                raise ConfigError(f"connection {label}: unit mismatch {a[1]}.{a[2]} [{su_unit}] -> "
                                  f"{dst[1]}.{dst[2]} [{du_unit}]: {e}", source=src,
                                  element=f"{dst[1]}.{dst[2]}") from None
            # unit conversion first (source unit -> destination unit), then the SSP transform
            # y = f*(cf*x + co) + o  -- the transform is written in the destination's unit
            routes.append(Route(a[1], a[2], dst[1], dst[2], f * cf, f * co + o, label))
        return routes

    # -- layout of the signal vector ------------------------------------------------------
    def _layout(self, record: Iterable[str] | None) -> None:
        """One float64 signal vector: all Real outputs of all units, then the Integer and
        Boolean ones (so routing, recording and observers treat them alike); each unit
        reads and writes each type with one prepared call."""
        off = 0
        self.output_names: list[str] = []
        for typ in ("Real", "Integer", "Boolean"):
            for u in self.units:
                outs = [v for v in self._unit_vars(u).values() if v.causality == "output" and v.type == typ]
                if not outs:
                    continue
                u.out_groups.append((typ, [v.value_reference for v in outs], slice(off, off + len(outs))))
                if typ == "Real":
                    u.out_names = [v.name for v in outs]
                self.output_names += [f"{u.name}.{v.name}" for v in outs]
                off += len(outs)
        self.n_signals = off
        self._sig_index = {n: i for i, n in enumerate(self.output_names)}
        by_dst: dict[str, list[Route]] = {}
        for r in self.routes:
            by_dst.setdefault(r.dst_unit, []).append(r)
        for u in self.units:
            vs = self._unit_vars(u)
            allr = by_dst.get(u.name, [])
            for typ in ("Real", "Integer", "Boolean"):
                rs = sorted((r for r in allr if r.type == typ), key=lambda r: vs[r.dst_var].value_reference)
                if not rs:
                    continue
                f = np.array([r.factor for r in rs])
                o = np.array([r.offset for r in rs])
                if typ == "Real":
                    u.in_names = [r.dst_var for r in rs]
                u.in_group_names.append([r.dst_var for r in rs])
                u.in_groups.append((typ, [vs[r.dst_var].value_reference for r in rs],
                                    np.array([self._sig_index[f"{r.src_unit}.{r.src_var}"] for r in rs],
                                             dtype=np.intp),
                                    f, o, bool(np.all(f == 1.0) and np.all(o == 0.0))))
        self.select_record(record)

    def select_record(self, record: Iterable[str] | None, also: Iterable[str] = ()) -> None:
        """Record ``record`` (names or glob patterns; None: all outputs) plus the existing
        outputs among ``also`` (base names expand to ``name[i]``), without duplicates."""
        if record is None:
            self.recorded = list(self.output_names)
        else:
            sel: list[str] = []
            for pat in record:
                hits = [n for n in self.output_names if fnmatch.fnmatchcase(n, pat)]
                if not hits:
                    raise ConfigError(f"record pattern {pat!r} matches no output; outputs: "
                                      f"{', '.join(self.output_names[:30])}{' ...' if len(self.output_names) > 30 else ''}",
                                      element="record")
                sel += [h for h in hits if h not in sel]
            for base in also:
                sel += [n for n in self.output_names
                        if (n == base or (n.startswith(base + "[") and n.endswith("]"))) and n not in sel]
            self.recorded = sel
        self.record_index = np.array([self._sig_index[n] for n in self.recorded], dtype=np.intp)

    def signal_index(self, name: str) -> int:
        if name not in self._sig_index:
            raise ConfigError(f"no output '{name}'", element=name)
        return self._sig_index[name]

    def unconnected_inputs(self) -> list[str]:
        out = []
        for u in self.units:
            connected = {r.dst_var for r in self.routes if r.dst_unit == u.name}
            out += [f"{u.name}.{v.name}" for v in self._unit_vars(u).values()
                    if v.causality == "input" and v.name not in connected]
        return out

    def _gs_order(self) -> list[str]:
        names = [u.name for u in self.units]
        preds = {n: set() for n in names}
        for r in self.routes:
            if r.src_unit != r.dst_unit:
                preds[r.dst_unit].add(r.src_unit)
        done: list[str] = []
        remaining = list(names)
        while remaining:
            ready = [n for n in remaining if preds[n] <= set(done)]
            pick = ready[0] if ready else remaining[0]  # declaration order breaks cycles
            done.append(pick)
            remaining.remove(pick)
        return done

    # -- parameters -----------------------------------------------------------------------------
    def _split(self, name: str, source: str) -> tuple[Unit, str]:
        return split_unit_name(self.units, name, source, "parameter")

    def collect_parameters(self, ssv=None, params: Mapping[str, Any] | None = None) -> list[tuple[str, Any, str]]:
        """Every parameter value to apply, in order (later wins): component bindings,
        system bindings (inner to outer), the ``ssv`` set, then ``params``."""
        out: list[tuple[str, Any, str]] = []

        def binding_values(b, prefix_path: str):
            mapping = {e.source: e for e in b.mapping.entries} if b.mapping else {}
            for p in b.values.parameters:
                name = p.name
                if b.prefix:
                    if not name.startswith(b.prefix):
                        continue
                    name = name[len(b.prefix):]
                val = p.value
                if name in mapping:
                    e = mapping[name]
                    name = e.target
                    if e.transformation and isinstance(val, (int, float)) and not isinstance(val, bool):
                        val = e.transformation.factor * val + e.transformation.offset
                yield prefix_path + name, val, b.values.source

        def walk(system: System, prefix: str):
            for el in system.elements:
                if isinstance(el, System):
                    walk(el, prefix + el.name + ".")
                else:
                    for b in el.parameter_bindings:
                        out.extend(binding_values(b, prefix + el.name + "."))
            for b in system.parameter_bindings:
                out.extend(binding_values(b, prefix))

        walk(self.pkg.ssd.system, "")
        if ssv is not None:
            ps = self._load_ssv_arg(ssv)
            out += [(p.name, p.value, ps.source) for p in ps.parameters]
        for k, v in (params or {}).items():
            out.append((k, v, "--param"))
        return out

    def _load_ssv_arg(self, ssv):
        if hasattr(ssv, "parameters"):
            return ssv
        s = str(ssv)
        f = self.pkg.find_parameter_set(s)
        if f is not None:
            return load_ssv(f)
        names = ", ".join(f.stem for f in self.pkg.parameter_set_files()) or "(none)"
        raise ConfigError(f"no parameter set '{s}'; sets in the SSP: {names}", source=str(self.pkg.origin),
                          element="ssv")

    def check_parameters(self, items: list[tuple[str, Any, str]]) -> list[tuple[Unit, VariableInfo, Any, str, str]]:
        """Resolve and type-check ``items``; ConfigError names the file and parameter."""
        out = []
        for name, val, source in items:
            u, var = self._split(name, source)
            vs = self._unit_vars(u)
            if var not in vs:
                valid = [n for n, v in vs.items() if v.causality in ("parameter", "input")]
                raise ConfigError(f"parameter '{name}': component '{u.name}' has no variable '{var}'; "
                                  + _did_you_mean(var, valid, u.name), source=source, element=name)
            vi = vs[var]
            if vi.causality not in ("parameter", "input") or vi.variability == "constant":
                raise ConfigError(f"'{name}' is {vi.variability} {vi.causality}, not a settable parameter",
                                  source=source, element=name)
            out.append((u, vi, _coerce(vi, val, name, source), name, source))
        return out


def split_unit_name(units, name: str, source: str | None = None, what: str = "name"):
    """``"sub.plant.x"`` -> (the unit with the longest matching dotted name, ``"x"``);
    ConfigError naming the components when none matches."""
    best = None
    for u in units:
        if name.startswith(u.name + ".") and (best is None or len(u.name) > len(best.name)):
            best = u
    if best is None:
        raise ConfigError(f"{what} '{name}': no component of that name; components: "
                          f"{', '.join(u.name for u in units)}", source=source, element=name)
    return best, name[len(best.name) + 1:]


def _declared_unit(u: Unit, var: str) -> str | None:
    if u.component is None:
        return None
    for c in u.component.connectors:
        if c.name == var:
            return c.unit
    return None


def _did_you_mean(word: str, valid: list[str], comp: str) -> str:
    """"did you mean ctrl.K1?" (case-insensitive, then close matches), else a short list."""
    import difflib

    bases = list(dict.fromkeys(n.split("[")[0] for n in valid))
    same = [n for n in valid if n.lower() == word.lower()]
    low = {n.lower(): n for n in valid}
    close = same or [low[c] for c in difflib.get_close_matches(word.lower(), list(low), n=3, cutoff=0.6)]
    shown = ", ".join(bases[:12]) or "(none)"
    more = f", ... ({len(bases) - 12} more: mm-cosim inspect SSP)" if len(bases) > 12 else ""
    hint = ("; did you mean " + " or ".join(f"{comp}.{c}" for c in close) + "?") if close else ""
    return f"parameters/inputs: {shown}{more}{hint}"


_ENUM_CODE = re.compile(r"\b(\d+)=([A-Za-z_][\w-]*)")


def _coerce(vi: VariableInfo, val: Any, name: str, source: str) -> Any:
    t = vi.type
    try:
        if t == "Real":
            if isinstance(val, str) or isinstance(val, bool):
                raise ValueError
            x = float(val)
            if not math.isfinite(x):
                raise ConfigError(f"parameter '{name}': value {val!r} is not a finite number", source=source,
                                  element=name)
            return x
        if t in ("Integer", "Enumeration"):
            if isinstance(val, str):  # an enumeration by name (older sets): "1=eight, 2=..." coding
                coding = {n: int(c) for c, n in _ENUM_CODE.findall(vi.description or "")}
                if val.strip() in coding:
                    return coding[val.strip()]
                if coding:
                    raise ConfigError(f"parameter '{name}': value {val!r} is not one of "
                                      f"{', '.join(f'{c}={n}' for n, c in coding.items())}",
                                      source=source, element=name)
                val = int(val.strip())  # "3" from a string-typed value
            if isinstance(val, bool) or (isinstance(val, float) and not val.is_integer()):
                raise ValueError
            return int(val)
        if t == "Boolean":
            if isinstance(val, str):
                if val.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                return val.lower() in ("true", "1")
            if val not in (0, 1, True, False):
                raise ValueError
            return bool(val)
        return str(val)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"parameter '{name}': value {val!r} does not fit type {t}", source=source,
                          element=name) from None
