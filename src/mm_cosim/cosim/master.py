"""The fixed-step co-simulation master.

Roles: :class:`Execution` owns time and the units; the algorithm (Jacobi or
Gauss-Seidel) is a method of it; observers watch, manipulators override inputs
(:mod:`.observers`). The master knows units, variables and connections, not robots.

Load (once): the SSD's nested systems are flattened (component ``c`` in system ``sub``
is unit ``sub.c``), every connection is traced through system connectors to one
output -> input pair, checked (names, causality, type, unit) and resolved to value
references, with the SSP linear transformation and the unit conversion folded into one
``factor*x + offset``. Per unit the master keeps the index of each input's source in
one flat ``signals`` vector (all Real outputs of all units) and prepared readers and
writers (one ``fmi2GetReal``/``fmi2SetReal`` per unit and step).

Time is an integer step count: step ``n`` advances ``t = t0 + n*h`` to ``t0 + (n+1)*h``.
A unit with step multiple ``k`` steps at ``n % k == 0`` with step ``k*h``; its outputs
become visible to the others when its step ends (after master step ``n + k - 1``).

Jacobi: every due unit gets its inputs from the outputs at ``t``, then all step.
Gauss-Seidel: units step one after the other, each reading the newest outputs. The
order is a topological sort of the unit graph (edge: output's unit -> input's unit);
among ready units, and to break a cycle, the earlier one in SSD declaration order goes
first (``Execution.order`` lists it; the manifest records it).

Initialization: parameters and start values are set in initialization mode; then, in
the Gauss-Seidel order, each unit gets its inputs from the outputs known so far (start
values, or the values at ``t0`` of units already initialised), ends initialization and
publishes its outputs at ``t0`` (row 0 of the results).
"""
from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ConfigError, FMUCallError, SimulationError, UnitTerminated
from .factory import FMUFactory, ParticipantFactory, ReplacingFactory
from .observers import Overrides, as_observer
from .participant import Participant, VariableInfo
from .ssp import Component, SspPackage, System, load_ssp, load_ssv
from .units import UnitError, check_unit, conversion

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
@dataclass(eq=False)
class Unit:
    """A unit of the loaded system and its routing (runtime; the SSD stays in ``component``).

    ``in_groups``: per type with connected inputs ``(type, vrs, src_idx, factor, offset,
    identity)``; ``out_groups``: per type with outputs ``(type, vrs, slice)`` into the
    signal vector; ``writers``/``readers`` are the prepared calls made from them."""

    name: str  # dotted path, e.g. "plant" or "sub.plant"
    component: Component | None
    participant: Participant
    step_multiple: int = 1
    fmu_path: Path | None = None
    in_names: list[str] = field(default_factory=list)  # Real inputs (override positions)
    out_names: list[str] = field(default_factory=list)  # Real outputs
    in_groups: list = field(default_factory=list)
    out_groups: list = field(default_factory=list)
    real_group: int | None = None  # index of the Real group in in_groups
    writers: list = field(default_factory=list)
    readers: list = field(default_factory=list)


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


class Execution:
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
                    u.real_group = len(u.in_groups)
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
        self._rec_idx = np.array([self._sig_index[n] for n in self.recorded], dtype=np.intp)

    def signal_index(self, name: str) -> int:
        if name not in self._sig_index:
            raise ConfigError(f"no output '{name}'", element=name)
        return self._sig_index[name]

    def value(self, name: str) -> float:
        return float(self.signals[self.signal_index(name)])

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
        best = None
        for u in self.units:
            if name.startswith(u.name + ".") and (best is None or len(u.name) > len(best.name)):
                best = u
        if best is None:
            raise ConfigError(f"parameter '{name}': no component of that name; components: "
                              f"{', '.join(u.name for u in self.units)}", source=source, element=name)
        return best, name[len(best.name) + 1:]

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
                                  f"parameters/inputs: {', '.join(valid) or '(none)'}", source=source,
                                  element=name)
            vi = vs[var]
            if vi.causality not in ("parameter", "input") or vi.variability == "constant":
                raise ConfigError(f"'{name}' is {vi.variability} {vi.causality}, not a settable parameter",
                                  source=source, element=name)
            out.append((u, vi, _coerce(vi, val, name, source), name, source))
        return out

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


def _declared_unit(u: Unit, var: str) -> str | None:
    if u.component is None:
        return None
    for c in u.component.connectors:
        if c.name == var:
            return c.unit
    return None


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
            if isinstance(val, bool) or (isinstance(val, float) and not val.is_integer()) or isinstance(val, str):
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


def load(ssp, **kw) -> Execution:
    """Load and check an SSP (path or :class:`SspPackage`) without running anything."""
    pkg = ssp if isinstance(ssp, SspPackage) else load_ssp(ssp)
    return Execution(pkg, **kw)
