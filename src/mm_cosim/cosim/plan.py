"""The loaded system as an immutable, typed record (what the loader decided).

:func:`make_plan` turns a loaded :class:`~.master.Execution` and its checked parameters
into a :class:`Plan`: the experiment (times, step count, algorithm and where it came
from), the units (source FMU, step multiple, participant kind), the resolved routes
with typed endpoints, every parameter value with its source, the recorded outputs,
the Gauss-Seidel order and the typed metrics annotation. Nothing in it changes while the
system runs; the manifest is written from it, and a caller that reuses a loaded system
(sweeps) can compare plans.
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


@dataclass(frozen=True)
class UnitPlan:
    name: str
    fmu: str | None
    step_multiple: int
    participant: str  # class name of the participant (FMUParticipant, IsolatedParticipant, ...)


@dataclass(frozen=True)
class ParameterRecord:
    name: str
    value: Any
    type: str
    source: str  # the file (SSD, SSV) or "--param"


@dataclass(frozen=True)
class Plan:
    system: str
    experiment: Experiment
    units: tuple[UnitPlan, ...]
    routes: tuple[RoutePlan, ...]
    parameters: tuple[ParameterRecord, ...]
    recorded: tuple[str, ...]
    order: tuple[str, ...]
    metrics: tuple[MetricSpec, ...]

    def to_dict(self) -> dict:
        return asdict(self)


def make_plan(ex, checked=()) -> Plan:
    """The :class:`Plan` of a loaded execution; ``checked``: the result of
    ``ex.check_parameters(...)`` (unit, variable, value, name, source)."""
    def ep(unit: str, var: str) -> Endpoint:
        v = ex.by_name[unit].participant.variables[var]
        return Endpoint(unit, var, v.type, v.unit)

    return Plan(
        system=ex.pkg.name,
        experiment=Experiment(ex.t0, ex.t_stop, ex.h, ex.n_steps, ex.algorithm),
        units=tuple(UnitPlan(u.name, str(u.fmu_path) if u.fmu_path else None, u.step_multiple,
                             type(u.participant).__name__) for u in ex.units),
        routes=tuple(RoutePlan(ep(r.src_unit, r.src_var), ep(r.dst_unit, r.dst_var), r.factor, r.offset, r.via)
                     for r in ex.routes),
        parameters=tuple(ParameterRecord(name, val, vi.type, source) for _, vi, val, name, source in checked),
        recorded=tuple(ex.recorded),
        order=tuple(ex.order) if ex.algorithm == "gauss-seidel" else tuple(u.name for u in ex.units),
        metrics=tuple(ex.pkg.ssd.system.metrics),
    )
