"""The loaded system as an immutable, typed record: what the loader decided.

:func:`make_plan` turns a :class:`~.loader.SystemLoader` and its checked parameters into
a :class:`Plan`: the experiment (times, integer step count, algorithm and where it came
from), the units (source FMU, step multiple, participant kind, and their typed input and
output groups in the signal vector), the resolved routes with typed endpoints, every
parameter value with its source and value reference, the output layout, the recorded
outputs, the Gauss-Seidel order and the typed metrics annotation.

:class:`~.master.Execution` is built from a Plan and the participants the factory made
for it, and reads nothing else from the loader. Nothing in a Plan changes while the
system runs; the manifest is written from it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from .ssp import MetricSpec


@dataclass(frozen=True)
class Experiment:
    start_time: float
    stop_time: float
    step: float
    n_steps: int
    algorithm: str
    algorithm_source: str = "default"  # "argument" | "SSD" | "default"


@dataclass(frozen=True)
class Endpoint:
    unit: str
    variable: str
    type: str  # Real | Integer | Boolean
    unit_of_measure: str | None = None


@dataclass(frozen=True)
class RoutePlan:
    """``dst = factor * src + offset`` (unit conversion and SSP transformation folded)."""

    src: Endpoint
    dst: Endpoint
    factor: float
    offset: float
    via: str

    # the flat names manipulators use (``execution.routes``)
    @property
    def src_unit(self) -> str:
        return self.src.unit

    @property
    def src_var(self) -> str:
        return self.src.variable

    @property
    def dst_unit(self) -> str:
        return self.dst.unit

    @property
    def dst_var(self) -> str:
        return self.dst.variable

    @property
    def type(self) -> str:
        return self.dst.type


@dataclass(frozen=True)
class InputGroup:
    """A unit's connected inputs of one type, set with one call:
    ``value[i] = factor[i] * signals[src[i]] + offset[i]`` (sorted by value reference)."""

    type: str  # Real | Integer | Boolean
    value_references: tuple[int, ...]
    variables: tuple[str, ...]
    src: tuple[int, ...]  # indices into the signal vector
    factor: tuple[float, ...]
    offset: tuple[float, ...]

    @property
    def identity(self) -> bool:
        return all(f == 1.0 for f in self.factor) and all(o == 0.0 for o in self.offset)


@dataclass(frozen=True)
class OutputGroup:
    """A unit's outputs of one type, read with one call into ``signals[start:stop]``."""

    type: str
    value_references: tuple[int, ...]
    variables: tuple[str, ...]
    start: int
    stop: int


@dataclass(frozen=True)
class UnitPlan:
    name: str
    fmu: str | None
    step_multiple: int
    participant: str  # class name of the participant (FMUParticipant, IsolatedParticipant, ...)
    inputs: tuple[InputGroup, ...] = ()
    outputs: tuple[OutputGroup, ...] = ()

    def input_group(self, typ: str) -> InputGroup | None:
        return next((g for g in self.inputs if g.type == typ), None)

    def output_group(self, typ: str) -> OutputGroup | None:
        return next((g for g in self.outputs if g.type == typ), None)


@dataclass(frozen=True)
class ParameterRecord:
    name: str
    value: Any
    type: str
    source: str  # the file (SSD, SSV) or "--param"
    unit: str = ""  # the unit (component path) it is set on
    value_reference: int = -1


@dataclass(frozen=True)
class Plan:
    system: str
    experiment: Experiment
    units: tuple[UnitPlan, ...]
    routes: tuple[RoutePlan, ...]
    parameters: tuple[ParameterRecord, ...]
    recorded: tuple[str, ...]
    order: tuple[str, ...]  # the stepping order (Gauss-Seidel order, else declaration order)
    metrics: tuple[MetricSpec, ...]
    #: every output in the signal vector (Real, then Integer, then Boolean), and its unit
    outputs: tuple[str, ...] = ()
    output_units: tuple[str, ...] = ()
    record_index: tuple[int, ...] = ()  # signal index of every recorded output
    init_order: tuple[str, ...] = ()  # the Gauss-Seidel order (initialization uses it)

    def unit(self, name: str) -> UnitPlan:
        return next(u for u in self.units if u.name == name)

    def to_dict(self) -> dict:
        return asdict(self)


def make_plan(ld, checked=()) -> Plan:
    """The :class:`Plan` of a :class:`~.loader.SystemLoader`; ``checked``: the result of
    ``ld.check_parameters(...)`` (unit, variable, value, name, source)."""
    def ep(unit: str, var: str) -> Endpoint:
        v = ld.by_name[unit].participant.variables[var]
        return Endpoint(unit, var, v.type, v.unit)

    def unit_plan(u) -> UnitPlan:
        vs = u.participant.variables
        by_vr = {}
        for v in vs.values():
            by_vr.setdefault((v.type, v.value_reference), v.name)
        ins = tuple(InputGroup(typ, tuple(int(x) for x in vrs), tuple(names), tuple(int(i) for i in src),
                               tuple(float(x) for x in f), tuple(float(x) for x in o))
                    for (typ, vrs, src, f, o, _ident), names in zip(u.in_groups, u.in_group_names))
        outs = tuple(OutputGroup(typ, tuple(int(x) for x in vrs), tuple(by_vr[(typ, vr)] for vr in vrs),
                                 sl.start, sl.stop) for typ, vrs, sl in u.out_groups)
        return UnitPlan(u.name, str(u.fmu_path) if u.fmu_path else None, u.step_multiple,
                        type(u.participant).__name__, ins, outs)

    owner = [""] * ld.n_signals
    for u in ld.units:
        for _, _, sl in u.out_groups:
            owner[sl] = [u.name] * (sl.stop - sl.start)
    return Plan(
        system=ld.pkg.name,
        experiment=Experiment(ld.t0, ld.t_stop, ld.h, ld.n_steps, ld.algorithm, ld.algorithm_source),
        units=tuple(unit_plan(u) for u in ld.units),
        routes=tuple(RoutePlan(ep(r.src_unit, r.src_var), ep(r.dst_unit, r.dst_var), r.factor, r.offset, r.via)
                     for r in ld.routes),
        parameters=tuple(ParameterRecord(name, val, vi.type, source, u.name, vi.value_reference)
                         for u, vi, val, name, source in checked),
        recorded=tuple(ld.recorded),
        order=tuple(ld.order) if ld.algorithm == "gauss-seidel" else tuple(u.name for u in ld.units),
        metrics=tuple(ld.pkg.ssd.system.metrics),
        outputs=tuple(ld.output_names),
        output_units=tuple(owner),
        record_index=tuple(int(i) for i in ld.record_index),
        init_order=tuple(ld.order),
    )
