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
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ConfigError, FMUCallError, MMCosimError, SimulationError
from .observers import Overrides, as_observer
from .participant import Participant, VariableInfo
from .ssp import Component, SspPackage, System, load_ssp, load_ssv
from .units import UnitError, conversion

ALGORITHMS = ("jacobi", "gauss-seidel")


def normalise_algorithm(name: str) -> str:
    a = str(name).strip().lower().replace("_", "-")
    if a in ("gs", "gauss-seidel", "gaussseidel", "seidel"):
        return "gauss-seidel"
    if a == "jacobi":
        return "jacobi"
    raise ConfigError(f"unknown algorithm {name!r}; valid: {', '.join(ALGORITHMS)}", element="algorithm")


# -- load-time structures (runtime objects, kept apart from the parsed description) ------
@dataclass
class Unit:
    name: str  # dotted path, e.g. "plant" or "sub.plant"
    component: Component | None
    participant: Participant
    step_multiple: int = 1
    fmu_path: Path | None = None
    # routing
    in_names: list[str] = field(default_factory=list)
    in_vrs: list[int] = field(default_factory=list)
    in_src: np.ndarray | None = None
    in_factor: np.ndarray | None = None
    in_offset: np.ndarray | None = None
    out_names: list[str] = field(default_factory=list)
    out_vrs: list[int] = field(default_factory=list)
    out_slice: slice = field(default_factory=lambda: slice(0, 0))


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


def _param_value(raw: str) -> Any:
    s = raw.strip()
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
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
        out[k.strip()] = _param_value(v)
    return out


class Execution:
    """A loaded, checked system ready to run (see the module docstring)."""

    def __init__(self, pkg: SspPackage, *, step: float | None = None, stop_time: float | None = None,
                 start_time: float | None = None, algorithm: str | None = None,
                 replace: Mapping[str, Participant] | None = None,
                 step_multiples: Mapping[str, int] | None = None, record: Iterable[str] | None = None):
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
        if not (self.h > 0 and math.isfinite(self.h)):
            raise ConfigError(f"step must be > 0, got {self.h}", source=src, element="step")
        if not self.t_stop > self.t0:
            raise ConfigError(f"stop time {self.t_stop} must be greater than start time {self.t0}",
                              source=src, element="stopTime")
        ratio = (self.t_stop - self.t0) / self.h
        self.n_steps = int(round(ratio))
        if abs(ratio - self.n_steps) > 1e-6 * max(1.0, ratio):
            raise ConfigError(f"stop - start = {self.t_stop - self.t0} is not a multiple of the step {self.h}",
                              source=src, element="step")
        self.algorithm = normalise_algorithm(algorithm or de.algorithm or "jacobi")
        self._unzipped: dict[Path, Path] = {}
        self.units: list[Unit] = []
        self._replace = dict(replace or {})
        self._collect(ssd.system, "", step_multiples or {})
        unknown = set(self._replace) - {u.name for u in self.units}
        if unknown:
            raise ConfigError(f"replace names unknown component(s) {sorted(unknown)}; valid: "
                              f"{', '.join(u.name for u in self.units)}", source=src, element="replace")
        self.by_name = {u.name: u for u in self.units}
        self._check_declared()
        self.routes = self._resolve_connections(ssd.system, "")
        self._layout(record)
        self.order = self._gs_order()
        self.applied: dict[str, dict] = {}
        self.status = "created"

    # -- units ---------------------------------------------------------------------------
    def _collect(self, system: System, prefix: str, mults: Mapping[str, int]) -> None:
        from .fmu_unit import make_fmu_participant, read_description

        for el in system.elements:
            path = prefix + el.name
            if isinstance(el, System):
                self._collect(el, path + ".", mults)
                continue
            mult = int(mults.get(path, el.step_multiple))
            if mult < 1:
                raise ConfigError(f"step multiple {mult} of '{path}' must be >= 1", element=path)
            if path in self._replace:
                self.units.append(Unit(path, el, self._replace[path], mult))
                continue
            fmu = self._fmu_file(el, path)
            md = read_description(fmu)
            self.units.append(Unit(path, el, make_fmu_participant(path, fmu, model_description=md),
                                   mult, fmu))

    def _fmu_file(self, comp: Component, path: str) -> Path:
        src = self.pkg.ssd.path
        if not comp.source.lower().endswith(".fmu"):
            raise ConfigError(f"component '{path}' source '{comp.source}' is not an .fmu", source=src,
                              element=path)
        f = self.pkg.resolve(comp.source)
        if not f.is_relative_to(self.pkg.root):
            raise ConfigError(f"component '{path}' source '{comp.source}' points outside the SSP",
                              source=src, element=path)
        if f.is_file():
            return f
        from ..fmi.build import build_fmu, registry

        block = Path(comp.source).stem
        reg = registry()
        if Path(comp.source).parent.name == "resources" and block in reg:
            return build_fmu(block)
        raise ConfigError(f"FMU file '{comp.source}' of component '{path}' not found (and '{block}' "
                          f"is not a buildable block; blocks: {', '.join(sorted(reg))})",
                          source=src, element=path)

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

    def _unit_vars(self, unit: Unit) -> dict[str, VariableInfo]:
        return unit.participant.variables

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
                cf, co = conversion(su_unit, du_unit, units_defs)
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
        off = 0
        self.output_names: list[str] = []
        for u in self.units:
            outs = [v for v in self._unit_vars(u).values() if v.causality == "output" and v.type == "Real"]
            u.out_names = [v.name for v in outs]
            u.out_vrs = [v.value_reference for v in outs]
            u.out_slice = slice(off, off + len(outs))
            off += len(outs)
            self.output_names += [f"{u.name}.{n}" for n in u.out_names]
        # Integer/Boolean outputs follow all Real ones in the same (float64) vector, so
        # routing, recording and observers treat them alike; they are read and written
        # with their own typed call per unit, only for units that have them
        for u in self.units:
            u.d_out = []
            for typ in ("Integer", "Boolean"):
                outs = [v for v in self._unit_vars(u).values() if v.causality == "output" and v.type == typ]
                if outs:
                    u.d_out.append((typ, [v.value_reference for v in outs], np.arange(off, off + len(outs))))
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
            rs = sorted((r for r in allr if r.type == "Real"), key=lambda r: vs[r.dst_var].value_reference)
            u.in_names = [r.dst_var for r in rs]
            u.in_vrs = [vs[r.dst_var].value_reference for r in rs]
            u.in_src = np.array([self._sig_index[f"{r.src_unit}.{r.src_var}"] for r in rs], dtype=np.intp)
            u.in_factor = np.array([r.factor for r in rs])
            u.in_offset = np.array([r.offset for r in rs])
            u.identity = bool(np.all(u.in_factor == 1.0) and np.all(u.in_offset == 0.0))
            u.d_in = []
            for typ in ("Integer", "Boolean"):
                dr = [r for r in allr if r.type == typ]
                if dr:
                    u.d_in.append((typ, [vs[r.dst_var].value_reference for r in dr],
                                   np.array([self._sig_index[f"{r.src_unit}.{r.src_var}"] for r in dr], dtype=np.intp)))
            u.discrete = bool(u.d_in or u.d_out)
        self.any_discrete = any(u.discrete for u in self.units)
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
            connected = set(u.in_names)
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
        cands = [Path(s), self.pkg.root / s, self.pkg.root / f"{s}.ssv"]
        if isinstance(self.pkg.origin, Path) and self.pkg.origin.is_dir():
            cands.append(self.pkg.origin / f"{s}.ssv")
        for c in cands:
            if c.is_file():
                return load_ssv(c)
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

    # -- running -------------------------------------------------------------------------------
    def instantiate(self) -> None:
        """Instantiate every unit; instances of one FMU file share one extracted folder."""
        import tempfile

        from fmpy import extract

        from .fmu_unit import FMUParticipant

        for u in self.units:
            p = u.participant
            if isinstance(p, FMUParticipant) and p._unzip is None and u.fmu_path is not None:
                d = self._unzipped.get(u.fmu_path)
                if d is None:
                    d = Path(extract(str(u.fmu_path), unzipdir=tempfile.mkdtemp(prefix="mm_fmu_")))
                    self._unzipped[u.fmu_path] = d
                p._unzip = d
            p.instantiate()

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
            u.read = u.participant.real_reader(u.out_vrs)
            u.write = u.participant.real_writer(u.in_vrs)
            u.buf = np.zeros(len(u.in_vrs))
        # outputs' start values first; then, in the Gauss-Seidel order, each unit gets its
        # inputs from the units initialised before it, ends initialization and publishes
        # its outputs at t0 (so a controller initialises from the plant's initial state)
        for u in self.units:
            self._read_unit(u)
        for name in self.order:
            u = self.by_name[name]
            self._write_unit(u, ())
            u.participant.exit_initialization()
            self._read_unit(u)
        self._check_finite(self.t0)

    def _write_discrete(self, u: Unit) -> None:
        p = u.participant
        for typ, vrs, src in u.d_in:
            vals = self.signals[src]
            if typ == "Integer":
                p.set_integer(vrs, [int(x) for x in vals])
            else:
                p.set_boolean(vrs, [bool(x) for x in vals])

    def _read_discrete(self, u: Unit) -> None:
        p = u.participant
        for typ, vrs, idx in u.d_out:
            vals = p.get_integer(vrs) if typ == "Integer" else p.get_boolean(vrs)
            self.signals[idx] = np.asarray(vals, dtype=float)

    def _gather(self, u: Unit) -> np.ndarray:
        buf = u.buf
        np.take(self.signals, u.in_src, out=buf)
        if not u.identity:
            buf *= u.in_factor
            buf += u.in_offset
        return buf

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

    def run(self, *, observers=(), manipulators=(), pacer=None, step_rejection: bool = False):
        """Step from ``t0`` to ``t_stop``. Returns the recorded (rows, values) array."""
        h, t0, n_steps = self.h, self.t0, self.n_steps
        units = self.units
        rec = np.empty((n_steps + 1, len(self._rec_idx)))
        rec[0] = self.signals[self._rec_idx]
        self.rows = 1
        self.rec = rec
        obs = [as_observer(o) for o in observers]
        obs_step = [o.on_step for o in obs if hasattr(o, "on_step")]
        for o in obs:
            if hasattr(o, "on_start"):
                o.on_start(self)
        overrides = Overrides(self._resolve_override)
        mans = [m.before_step for m in manipulators]
        seq = [self.by_name[n] for n in self.order] if self.algorithm == "gauss-seidel" else units
        # the general path (per-unit step multiples) also serves Integer/Boolean routing
        multi = any(u.step_multiple > 1 for u in units) or (self.any_discrete and not step_rejection)
        if step_rejection and multi:
            raise ConfigError("step rejection and step multiples cannot be combined", element="step_rejection")
        if step_rejection:
            bad = [u.name for u in units if not u.participant.can_get_set_state]
            if bad:
                raise ConfigError(f"step rejection needs get/setFMUstate; not supported by: {', '.join(bad)}",
                                  element="step_rejection")
        self.rejected_steps = 0
        sig, rec_idx = self.signals, self._rec_idx
        gauss = self.algorithm == "gauss-seidel"
        for n in range(n_steps):
            t = t0 + n * h
            if mans:
                overrides.clear()
                for m in mans:
                    m(n, t, overrides)
                ov = overrides.pending
            else:
                ov = ()
            if pacer is not None:
                pacer.wait(n)
            if step_rejection:
                self._step_with_rejection(n, t, h, ov, seq, gauss)
            elif multi:
                self._step_multirate(n, t, h, ov, seq, gauss)
            elif gauss:
                for u in seq:
                    if u.in_vrs or ov:
                        self._write_inputs(u, ov)
                    u.participant.do_step(t, h)
                    if u.out_vrs:
                        sig[u.out_slice] = u.read()
            else:
                for u in units:
                    if u.in_vrs or ov:
                        self._write_inputs(u, ov)
                for u in units:
                    u.participant.do_step(t, h)
                for u in units:
                    if u.out_vrs:
                        sig[u.out_slice] = u.read()
            t1 = t0 + (n + 1) * h
            if not np.isfinite(sig).all():
                self._check_finite(t1)
            rec[n + 1] = sig[rec_idx]
            self.rows = n + 2
            for f in obs_step:
                f(n, t1, self)
        return rec

    def _write_inputs(self, u: Unit, ov) -> None:
        buf = self._gather(u) if u.in_vrs else None
        extra = None
        for (kind, ou, pos), val in ov:
            if ou is not u:
                continue
            if kind == "in":
                buf[pos] = val
            else:
                extra = extra or ([], [])
                extra[0].append(pos)
                extra[1].append(val)
        if buf is not None:
            u.write(buf)
        if extra:
            u.participant.set_real(extra[0], extra[1])

    def _write_unit(self, u: Unit, ov) -> None:
        if u.in_vrs or ov:
            self._write_inputs(u, ov)
        if u.d_in:
            self._write_discrete(u)

    def _read_unit(self, u: Unit) -> None:
        if u.out_vrs:
            self.signals[u.out_slice] = u.read()
        if u.d_out:
            self._read_discrete(u)

    def _step_multirate(self, n, t, h, ov, seq, gauss) -> None:
        write, read = self._write_unit, self._read_unit
        if gauss:
            for u in seq:
                if n % u.step_multiple == 0:
                    write(u, ov)
                    u.participant.do_step(t, h * u.step_multiple)
                if (n + 1) % u.step_multiple == 0:
                    read(u)
            return
        due = [u for u in seq if n % u.step_multiple == 0]
        for u in due:
            write(u, ov)
        for u in due:
            u.participant.do_step(t, h * u.step_multiple)
        for u in seq:
            if (n + 1) % u.step_multiple == 0:
                read(u)

    def _step_with_rejection(self, n, t, h, ov, seq, gauss, max_split: int = 16) -> None:
        """Try the step; on ``fmi2Discard`` restore every unit's state and redo it as
        2, 4, ... substeps (times ``t + j*h/m``) up to ``max_split``."""
        states = [u.participant.get_state() for u in seq]
        sig0 = self.signals.copy()
        m = 1
        try:
            while True:
                try:
                    for j in range(m):
                        ts = t + j * (h / m)
                        if gauss:
                            for u in seq:
                                self._write_unit(u, ov)
                                u.participant.do_step(ts, h / m)
                                self._read_unit(u)
                        else:
                            for u in seq:
                                self._write_unit(u, ov)
                            for u in seq:
                                u.participant.do_step(ts, h / m)
                            for u in seq:
                                self._read_unit(u)
                    return
                except FMUCallError as e:
                    if not e.recoverable or m >= max_split:
                        raise
                    self.rejected_steps += 1
                    for u, s in zip(seq, states):
                        u.participant.set_state(s)
                    self.signals[:] = sig0
                    m *= 2
        finally:
            for u, s in zip(seq, states):
                if hasattr(u.participant, "free_state"):
                    try:
                        u.participant.free_state(s)
                    except MMCosimError:
                        pass

    def shutdown(self) -> list[str]:
        """terminate + free every unit; safe after errors and when called twice. Returns
        the failures (every unit is still freed) for the manifest."""
        problems = []
        for u in self.units:
            for fn in (u.participant.terminate, u.participant.free):
                try:
                    fn()
                except Exception as e:  # noqa: BLE001 - free everything, report what failed
                    problems.append(f"{u.name}: {fn.__name__}: {e}")
        import shutil

        for d in self._unzipped.values():
            shutil.rmtree(d, ignore_errors=True)
        self._unzipped.clear()
        return problems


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
            return float(val)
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
    except (TypeError, ValueError):
        raise ConfigError(f"parameter '{name}': value {val!r} does not fit type {t}", source=source,
                          element=name) from None


def load(ssp, **kw) -> Execution:
    """Load and check an SSP (path or :class:`SspPackage`) without running anything."""
    pkg = ssp if isinstance(ssp, SspPackage) else load_ssp(ssp)
    return Execution(pkg, **kw)
