"""S5 fault study (thesis 5.5): the case list, an in-process Jacobi run of each case, the metrics.

Case names (also the parameter-set names of ``ssp/s5_ftc``):

* ``nofault`` - circle, four healthy wheels, ``B⁺`` allocation;
* ``onefault_pi_a<i>`` / ``onefault_wpi_a<i>`` - circle, actuator ``i`` (1 FL, 2 FR, 3 RL, 4 RR)
  dead from t = 20 s, reduced-B inverse / weighted pseudo-inverse allocation;
* ``twofault_<task>_c<k>_a<i><j>`` - ``task`` ``setpoint`` ((0,0) -> (10,10) m) or ``circle``,
  roller configuration ``k`` 1..4, actuators ``i < j`` dead from t = 0, LOS guidance
  (e.g. ``twofault_circle_c3_a14``: diagonal FL+RR failed, FR+RL live).

All cases share one set of gains (``Kp = 2``, ``K_psi = 4``); the fault comes from the injector
(``dead`` on ``wheel_cmd[i]``) and the controller takes the injector's ``health`` output as the
detected fault (the thesis' assumption). :func:`run_case` wires trajectory -> controller ->
injector -> plant exactly like ``ssp/s5_ftc/SystemStructure.ssd`` and steps them with the
Jacobi scheme of the master (all blocks read the outputs of step n, then all step), so the
numbers equal a master run of the same SSP with the same step.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from ..blocks import Block
from ..errors import ConfigError

ONE_FAULT_CONFIG = 3  # thesis: "actuator-1 fails after 20 seconds for the wheel configuration-3"
FAULT_TIME = 20.0  # the one-fault cases' scenario start; metrics read it from the case's scenario
CIRCLE = {"kind": "circle", "radius": 1.0, "period": 40.0}
SETPOINT = {"kind": "setpoint", "x_goal": 10.0, "y_goal": 10.0}
STOP = {"circle": 40.0, "setpoint": 50.0}
PAIRS = ((1, 2), (3, 4), (1, 3), (2, 4), (1, 4), (2, 3))


@dataclass
class Case:
    """One S5 case: component parameters keyed ``component.parameter``, stop time, labels."""

    name: str
    params: dict[str, Any]
    stop_time: float
    task: str
    config: int
    failed: tuple[int, ...] = ()
    allocation: str = "nominal"
    meta: dict[str, Any] = field(default_factory=dict)


def case_names() -> list[str]:
    names = ["nofault"]
    names += [f"onefault_{a}_a{i}" for a in ("pi", "wpi") for i in range(1, 5)]
    names += [f"twofault_{task}_c{k}_a{i}{j}" for task in ("setpoint", "circle") for k in range(1, 5)
              for (i, j) in PAIRS]
    return names


def _scenario(failed: Iterable[int], start: float) -> str:
    import json

    return json.dumps([{"kind": "dead", "target": f"wheel_cmd[{i}]", "start": start} for i in failed])


def case(name: str, **overrides) -> Case:
    """The :class:`Case` called ``name`` (see module doc); ``overrides`` update its parameters."""
    m1 = re.fullmatch(r"onefault_(pi|wpi)_a([1-4])", name)
    m2 = re.fullmatch(r"twofault_(setpoint|circle)_c([1-4])_a([1-4])([1-4])", name)
    if name == "nofault":
        c = Case(name, {}, STOP["circle"], "circle", ONE_FAULT_CONFIG, (), "nominal")
        traj = CIRCLE
    elif m1:
        alloc, i = m1.group(1), int(m1.group(2))
        c = Case(name, {"inj.scenario": _scenario([i], FAULT_TIME), "ctrl.allocation": alloc},
                 STOP["circle"], "circle", ONE_FAULT_CONFIG, (i,), alloc)
        traj = CIRCLE
    elif m2:
        task, k, i, j = m2.group(1), int(m2.group(2)), int(m2.group(3)), int(m2.group(4))
        if (i, j) not in PAIRS:
            raise ConfigError(f"two-fault case needs actuators i < j, got a{i}{j}", element=name)
        c = Case(name, {"inj.scenario": _scenario([i, j], 0.0)}, STOP[task], task, k, (i, j), "los")
        traj = CIRCLE if task == "circle" else SETPOINT
    else:
        raise ConfigError(f"unknown S5 case '{name}'; names: nofault, onefault_pi_a1..4, onefault_wpi_a1..4, "
                          "twofault_<setpoint|circle>_c<1-4>_a<ij>", element=name)
    c.params.update({f"traj.{k}": v for k, v in traj.items()})
    c.params.update({"ctrl.config": c.config, "plant.config": c.config})
    c.params.update(overrides)
    return c


# --------------------------------------------------------------------------- in-process Jacobi loop
CONNECTIONS = (
    ("traj.eta_d", "ctrl.eta_d"), ("traj.eta_d_dot", "ctrl.eta_d_dot"),
    ("plant.eta_meas", "ctrl.eta"), ("plant.wheel_speed", "ctrl.wheel_speed"),
    ("inj.health", "ctrl.health_in"),
    ("ctrl.wheel_cmd", "inj.wheel_cmd_in"), ("inj.wheel_cmd", "plant.wheel_cmd"),
)


#: the S5 plants: kinematic (xi = B+ w, as the thesis), dynamic (Exudyn rigid body, viscous roller
#: slip), hifi (Exudyn rolling-disc wheel contacts, plant_models.ftc_platform_hifi)
PLANTS = ("kinematic", "dynamic", "hifi")


def plant_class(plant: str) -> type[Block]:
    """The plant Block class of ``plant`` (one of :data:`PLANTS`)."""
    if plant == "kinematic":
        from plant_models.ftc_platform import FTCPlatformKinematic as cls
    elif plant == "dynamic":
        from plant_models.ftc_platform import FTCPlatformDynamic as cls
    elif plant == "hifi":
        from plant_models.ftc_platform_hifi import FTCPlatformHifi as cls
    else:
        raise ConfigError(f"unknown S5 plant '{plant}'; valid: {', '.join(PLANTS)}", element="plant")
    return cls


def make_blocks(c: Case, plant: str = "kinematic") -> dict[str, Block]:
    from ..control.ftc import FTCController, FTCTrajectory
    from .injector import FaultInjector

    classes = {"traj": FTCTrajectory, "ctrl": FTCController, "inj": FaultInjector, "plant": plant_class(plant)}
    params: dict[str, dict] = {k: {} for k in classes}
    for key, v in c.params.items():
        comp, _, var = key.partition(".")
        if comp not in classes:
            raise ConfigError(f"no component '{comp}' in the S5 system; valid: {', '.join(classes)}", element=key)
        params[comp][var] = v
    return {k: cls(**params[k]) for k, cls in classes.items()}


def run_blocks(blocks: dict[str, Block], connections, t0: float, h: float, n_steps: int,
               record: Iterable[str]) -> dict[str, np.ndarray]:
    """Jacobi co-simulation of in-process blocks; returns ``time`` and each ``comp.port`` (N+1, size)."""
    for b in blocks.values():
        b.initialize(t0)
    conns = []
    for src, dst in connections:
        sc, sp = src.split(".")
        dc, dp = dst.split(".")
        conns.append((blocks[sc].y[sp], blocks[dc].u[dp]))
    rec_ports = [(r, blocks[r.split(".")[0]].y[r.split(".")[1]]) for r in record]
    out = {r: np.empty((n_steps + 1, len(a))) for r, a in rec_ports}
    for r, a in rec_ports:
        out[r][0] = a
    for n in range(n_steps):
        t = t0 + n * h
        vals = [s.copy() for s, _ in conns]  # outputs of step n, read before anyone steps
        for (_src, d), v in zip(conns, vals):
            d[:] = v
        for b in blocks.values():
            b.do_step(t, h)
        for r, a in rec_ports:
            out[r][n + 1] = a
    out["time"] = t0 + h * np.arange(n_steps + 1)
    return out


RECORD = ("traj.eta_d", "plant.eta", "plant.wheel_speed", "ctrl.wheel_cmd", "ctrl.mode", "inj.label_wheel_cmd")


def run_case(name: str | Case, *, plant: str = "kinematic", h: float = 0.01, stop_time: float | None = None,
             **overrides) -> dict[str, Any]:
    """Run one case in-process; returns the recorded columns plus ``metrics`` (:func:`case_metrics`)."""
    c = name if isinstance(name, Case) else case(name, **overrides)
    stop = c.stop_time if stop_time is None else stop_time
    n = int(round(stop / h))
    blocks = make_blocks(c, plant)
    res = run_blocks(blocks, CONNECTIONS, 0.0, h, n, RECORD)
    res["case"] = c
    res["metrics"] = case_metrics(res, c)
    return res


def fault_time(c: Case) -> float | None:
    """The earliest fault start of the case's injector scenario (s), None without faults."""
    import json

    raw = c.params.get("inj.scenario", "[]")
    try:
        faults = json.loads(raw) if isinstance(raw, str) else list(raw)
    except json.JSONDecodeError as e:
        raise ConfigError(f"inj.scenario is not valid JSON: {e}", element=f"{c.name}: inj.scenario") from None
    starts = [float(f.get("start", 0.0)) for f in faults if isinstance(f, dict)]
    return min(starts) if starts else None


def case_metrics(res: dict, c: Case) -> dict[str, float]:
    """RMS x/y error (whole run, m), final distance, goal tolerance (% of the (0,0)->goal distance),
    peak live wheel-speed rate around the fault (rad/s², the fault time taken from the case's
    injector scenario), peak wheel speed."""
    t = res["time"]
    ed = res["traj.eta_d"][:, :2] - res["plant.eta"][:, :2]
    w = res["plant.wheel_speed"]
    out = {"rms_x": float(np.sqrt(np.mean(ed[:, 0] ** 2))), "rms_y": float(np.sqrt(np.mean(ed[:, 1] ** 2))),
           "final_error": float(np.hypot(*ed[-1])), "max_error": float(np.hypot(ed[:, 0], ed[:, 1]).max()),
           "peak_wheel_speed": float(np.abs(w).max())}
    if c.task == "setpoint":
        dist = float(np.hypot(*res["traj.eta_d"][0, :2]))
        out["goal_tolerance_pct"] = 100.0 * out["final_error"] / dist
    if c.task == "circle" and len(c.failed) == 2:
        r = np.hypot(res["plant.eta"][:, 0], res["plant.eta"][:, 1] - c.params.get("traj.radius", 1.0))
        out["radius_drift"] = float(r[-1] - r[len(r) // 2])
    tf = fault_time(c)
    if len(c.failed) == 1 and tf is not None:
        h = t[1] - t[0]
        live = [k for k in range(4) if k + 1 not in c.failed]
        cmd = res["ctrl.wheel_cmd"][:, live]
        win = (t > tf - 1.0) & (t < tf + 3.0)
        rate = np.abs(np.diff(cmd, axis=0)) / h
        before = (t[1:] > 5.0) & (t[1:] < tf - 1.0)
        if win[1:].any():  # short runs may end before the fault
            out["peak_rate_at_fault"] = float(rate[win[1:]].max())
        if before.any():
            out["peak_rate_before"] = float(rate[before].max())
    return out


def thesis_value(name: str) -> tuple[float, float] | None:
    """The thesis' (x, y) RMS for a case (Tables 5.5-5.7), None where it gives none."""
    m1 = re.fullmatch(r"onefault_(pi|wpi)_a([1-4])", name)
    if m1:
        return THESIS_T55[m1.group(1)][int(m1.group(2)) - 1]
    m2 = re.fullmatch(r"twofault_(setpoint|circle)_c([1-4])_a([1-4])([1-4])", name)
    if m2:
        task, k = m2.group(1), int(m2.group(2))
        failed = {int(m2.group(3)), int(m2.group(4))}
        live = tuple(sorted({1, 2, 3, 4} - failed))
        tab = THESIS_T56 if task == "setpoint" else THESIS_T57
        return tab[k][LIVE_ORDER.index(live)]
    return None


#: Table 5.5, (x, y) RMS per failed actuator 1..4
THESIS_T55 = {"pi": [(0.027, 0.033), (0.111, 0.013), (0.011, 0.135), (0.030, 0.031)],
              "wpi": [(0.006, 0.008)] * 4}
#: live pairs in the thesis' row order: front, rear, left, right, primary diag., secondary diag.
LIVE_ORDER = [(1, 2), (3, 4), (1, 3), (2, 4), (1, 4), (2, 3)]
THESIS_T56 = {
    1: [(0.980, 1.192), (0.967, 1.521), (1.187, 1.578), (1.227, 1.362), (1.357, 2.065), (1.071, 1.003)],
    2: [(0.951, 1.362), (1.183, 1.308), (1.227, 1.362), (1.187, 1.578), (1.233, 1.871), (1.019, 1.050)],
    3: [(0.980, 1.192), (1.012, 1.731), (1.192, 0.979), (1.183, 1.308), (1.237, 1.921), (1.032, 1.026)],
    4: [(0.951, 1.362), (0.967, 1.521), (1.362, 1.779), (1.530, 1.882), (1.032, 1.026), (1.237, 1.921)],
}
THESIS_T57 = {
    1: [(0.280, 0.271), (0.067, 0.075), (0.068, 0.071), (0.033, 0.033), (0.079, 0.080), (0.027, 0.028)],
    2: [(0.015, 0.017), (0.252, 0.257), (0.033, 0.033), (0.068, 0.071), (0.062, 0.061), (0.063, 0.065)],
    3: [(0.280, 0.271), (0.252, 0.257), (0.251, 0.256), (0.313, 0.313), (0.233, 0.251), (0.205, 0.223)],
    4: [(0.015, 0.017), (0.067, 0.075), (0.030, 0.030), (0.073, 0.073), (0.166, 0.185), (0.250, 0.267)],
}


# --------------------------------------------------------------------------- SSP files
PLANT_BLOCKS = {"kinematic": "ftc_platform_kinematic", "dynamic": "ftc_platform_plant",
                "hifi": "ftc_platform_plant_hifi"}
BLOCKS = {"traj": "ftc_trajectory", "ctrl": "ftc_controller", "inj": "fault_injector"}


def _port_sizes(plant: str) -> dict[str, dict[str, tuple[int, str, str]]]:
    """component -> port -> (size, unit, causality), from the block declarations."""
    from ..control.ftc import FTCController, FTCTrajectory
    from .injector import FaultInjector

    classes = {"traj": FTCTrajectory, "ctrl": FTCController, "inj": FaultInjector, "plant": plant_class(plant)}
    out = {}
    for comp, cls in classes.items():
        d = {p.name: (p.size, p.unit, "input") for p in cls.INPUTS}
        d.update({p.name: (p.size, p.unit, "output") for p in cls.OUTPUTS})
        out[comp] = d
    return out


def ssd_text(plant: str = "kinematic") -> str:
    """The SystemStructure.ssd of ``ssp/s5_ftc`` (``plant``: kinematic | dynamic | hifi)."""
    from xml.sax.saxutils import escape

    sizes = _port_sizes(plant)
    used: dict[str, set] = {c: set() for c in sizes}
    for s, d in CONNECTIONS:
        used[s.split(".")[0]].add(s.split(".")[1])
        used[d.split(".")[0]].add(d.split(".")[1])
    # recorded outputs worth keeping as connectors too (labels, metrics)
    extra = {"plant": {"eta", "ee_pose", "xi"}, "traj": {"pose_d"}, "ctrl": {"mode", "health", "xi_cmd"},
             "inj": {"label_wheel_cmd", "n_active", "seed_used"}}
    for c, ports in extra.items():
        used[c] |= ports
    sources = dict(BLOCKS, plant=PLANT_BLOCKS[plant])
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<!-- S5 (thesis 4.2.5, 5.5): fault-tolerant kinematic control of the four-mecanum platform, {plant} plant.',
             '     traj -> ctrl (desired pose and rate), plant measurements -> ctrl, ctrl wheel commands -> inj (fault',
             '     injector) -> plant, inj.health -> ctrl (the detected fault). Parameter sets: one per case, named as in',
             '     docs/ftc.md (nofault, onefault_<pi|wpi>_a<i>, twofault_<setpoint|circle>_c<k>_a<ij>).',
             '     Generated by mm_cosim.faults.study.write_ssp; FMUs are built on demand from fmus/. -->',
             '<ssd:SystemStructureDescription version="1.0" name="s5_ftc"',
             '    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"',
             '    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
             '    xmlns:mm="urn:mm-cosim:ssp:1">',
             '  <ssd:System name="s5_ftc">',
             # SSP schema order: ParameterBindings before Elements
             '    <ssd:ParameterBindings>',
             '      <ssd:ParameterBinding source="nofault.ssv"/>',
             '    </ssd:ParameterBindings>',
             '    <ssd:Elements>']
    for comp in ("traj", "ctrl", "inj", "plant"):
        lines.append(f'      <ssd:Component name="{comp}" source="resources/{sources[comp]}.fmu" '
                     'type="application/x-fmu-sharedlibrary">')
        lines.append('        <ssd:Connectors>')
        for port, (n, unit, caus) in sizes[comp].items():
            if port not in used[comp]:
                continue
            names = [port] if n == 1 else [f"{port}[{i}]" for i in range(1, n + 1)]
            for nm in names:
                lines.append(f'          <ssd:Connector name="{nm}" kind="{caus}"><ssc:Real unit="{escape(unit)}"/>'
                             '</ssd:Connector>')
        lines += ['        </ssd:Connectors>', '      </ssd:Component>']
    lines += ['    </ssd:Elements>', '    <ssd:Connections>']
    for s, d in CONNECTIONS:
        sc, sp = s.split(".")
        dc, dp = d.split(".")
        n = sizes[sc][sp][0]
        for i in range(1, n + 1):
            lines.append(f'      <ssd:Connection startElement="{sc}" startConnector="{sp}[{i}]" '
                         f'endElement="{dc}" endConnector="{dp}[{i}]"/>')
    lines += ['    </ssd:Connections>',
              '    <ssd:Annotations>', '      <ssc:Annotation type="org.mm-cosim.metrics">',
              # one wrapper element: the SSP schema allows a single child per ssc:Annotation
              '        <mm:Metrics>',
              '          <mm:Tracking desired="traj.pose_d" actual="plant.ee_pose" t_from="0.0"/>',
              '          <mm:Metric name="peak_wheel_speed" kind="peak_abs" signal="plant.wheel_speed"/>',
              '        </mm:Metrics>',
              '      </ssc:Annotation>', '    </ssd:Annotations>', '  </ssd:System>',
              f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{STOP["circle"]}">',
              '    <ssd:Annotations>', '      <ssc:Annotation type="org.mm-cosim.experiment">',
              '        <mm:Experiment step="0.01" algorithm="jacobi"/>',
              '      </ssc:Annotation>', '    </ssd:Annotations>', '  </ssd:DefaultExperiment>',
              '</ssd:SystemStructureDescription>', '']
    return "\n".join(lines)


def ssv_text(name: str) -> str:
    from xml.sax.saxutils import quoteattr

    c = case(name)
    what = {"nofault": "circle, no fault, B+ allocation"}.get(name)
    if what is None and len(c.failed) == 1:
        what = (f"circle, actuator {c.failed[0]} dead from t = {fault_time(c):g} s, "
                f"{'reduced-B inverse' if c.allocation == 'pi' else 'weighted pseudo-inverse'} allocation")
    elif what is None:
        what = (f"{c.task}, configuration {c.config}, actuators {c.failed[0]} and {c.failed[1]} dead from t = 0, "
                "LOS on the differential-drive reduction" + (f" (run to t = {STOP['setpoint']:g} s)" if c.task == "setpoint" else ""))
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', f"<!-- S5 case {name}: {what}. -->",
             f'<ssv:ParameterSet version="1.0" name="{name}"',
             '    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"',
             '    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
             '    xmlns:mm="urn:mm-cosim:ssp:1">', '  <ssv:Parameters>']
    alloc = "nominal" if not c.failed else c.params.get("ctrl.allocation", "wpi")
    full = {"inj.scenario": "[]", "ctrl.allocation": alloc, "ctrl.health_source": "input", **c.params}
    for k in sorted(full):
        v = full[k]
        if isinstance(v, bool):
            typ, val = "Boolean", str(v).lower()
        elif isinstance(v, int):
            typ, val = "Integer", str(v)
        elif isinstance(v, float):
            typ, val = "Real", repr(v)
        elif k.split(".")[-1] in _ENUMS and v in _ENUMS[k.split(".")[-1]]:  # FMI Integer, 1-based
            lines.append(f'    <ssv:Parameter name="{k}"><ssv:Integer value="{_ENUMS[k.split(".")[-1]].index(v) + 1}"/>'
                         f'</ssv:Parameter><!-- {v} -->')
            continue
        else:
            typ, val = "String", str(v)
        lines.append(f'    <ssv:Parameter name="{k}"><ssv:{typ} value={quoteattr(val)}/></ssv:Parameter>')
    # the case's stop time travels with the set (mm-cosim run honours it without --stop-time)
    lines += ['  </ssv:Parameters>', '  <ssc:Annotations>',
              '    <ssc:Annotation type="org.mm-cosim.experiment">',
              f'      <mm:Experiment stopTime="{c.stop_time!r}"/>',
              '    </ssc:Annotation>', '  </ssc:Annotations>', '</ssv:ParameterSet>', '']
    return "\n".join(lines)


#: enumeration parameters (mm_cosim.blocks.Param choices) written as their Integer codes
_ENUMS = {"allocation": ("wpi", "pi", "nominal"), "health_source": ("input", "detector", "none"),
          "kind": ("circle", "setpoint"), "actuator_mode": ("velocity", "torque")}


def write_ssp(folder) -> list:
    """(Re)write ``folder``/SystemStructure.ssd and every case's .ssv, and the same under
    ``folder/dynamic`` for the Exudyn plant and ``folder/hifi`` for the rolling-disc plant (an SSP
    may not reference files outside its folder)."""
    from pathlib import Path

    folder = Path(folder)
    subs = {"kinematic": folder, "dynamic": folder / "dynamic", "hifi": folder / "hifi"}
    written = []
    for plant, sub in subs.items():
        sub.mkdir(parents=True, exist_ok=True)
        written.append(sub / "SystemStructure.ssd")
        written[-1].write_text(ssd_text(plant), encoding="utf-8")
    for n in case_names():
        for sub in subs.values():
            p = sub / f"{n}.ssv"
            p.write_text(ssv_text(n), encoding="utf-8")
            written.append(p)
    return written
