"""The end-of-run summary: a few lines, each quantity once, with units.

``brief`` (default)::

    s3_resolved: complete, 2700 steps of 0.01 s (jacobi), wall 3.1 s (stepping 2.06 s, sim/wall 13.1)
    tracking plant.ee_pose vs traj.pose_d        x          y          z     max |e|
      position    RMS  [m]                 0.00528     0.0150    0.00379    0.0255
      position    ITAE [m.s2]              ...
      orientation RMS  [rad]               ...
    after t = 3 s: position RMS [m] ...
    min_ee_vehicle_distance   0.735 m
    ...
    results: runs/...

``full`` adds ITAE rows after the transient, norms (RMS, final); ``none`` prints only
the first and the last line.
"""
from __future__ import annotations

from typing import Any

from ..metrics import TRACKING_UNITS, dedupe, metric_unit, same_values

MODES = ("brief", "full", "none")


def _g(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _metric_specs(pkg) -> dict[str, tuple[str, dict]]:
    """``{name: (kind, attrs)}`` of the root system's mm:Metric declarations."""
    out = {}
    if pkg is None:
        return out
    from ..cosim.ssp import _local

    for a in pkg.ssd.system.annotations:
        if a.type == "org.mm-cosim.metrics":
            for el in a.element.iter():
                if _local(el.tag) == "Metric" and el.get("name"):
                    out[el.get("name")] = (el.get("kind"), dict(el.attrib))
    return out


def _tracking_rows(block: dict, mode: str, prefix: str = "  ") -> list[str]:
    rows = []
    for q in ("position", "orientation"):
        b = block.get(q)
        if not isinstance(b, dict):
            continue
        for k in ("rms", "itae"):
            vec = b.get(k)
            if not isinstance(vec, list):
                continue
            unit = TRACKING_UNITS[q][k]
            tail = f"{_g(b.get('max_norm')):>10}" if k == "rms" else f"{'':>10}"
            rows.append(f"{prefix}{q:<11} {k.upper():<4} [{unit}]".ljust(34)
                        + "".join(f"{_g(x):>10}" for x in vec[:3]) + tail)
        if mode == "full":
            rows.append(f"{prefix}{q:<11} norm: RMS {_g(b.get('rms_norm'))}, final {_g(b.get('final_norm'))} "
                        f"{TRACKING_UNITS[q]['rms_norm']}")
    return rows


def summary_lines(res, pkg=None, *, mode: str = "brief", units: dict | None = None,
                  wall_s: float | None = None) -> list[str]:
    """The summary of ``res`` (a :class:`~mm_cosim.results.RunResult`) as lines."""
    m = res.manifest or {}
    units = units or {}
    wall = wall_s if wall_s is not None else m.get("wall_time_s")
    sim = max(0, m.get("steps_done", 0)) * (m.get("step") or 0.0)
    loop = m.get("loop_time_s") or 0.0
    # sim/wall is the stepping loop's: the wall time also holds FMU builds, load and writing
    ratio = f" (stepping {_g(loop)} s, sim/wall {sim / loop:.3g})" if loop > 0 and sim > 0 else ""
    head = (f"{m.get('system', '?')}: {res.status}, {m.get('steps_done', 0)} steps of {m.get('step')} s "
            f"({m.get('algorithm')}), wall {_g(wall)} s{ratio}")
    lines = [head]
    rt = m.get("real_time")
    if isinstance(rt, dict) and rt:  # HIL / paced runs: the pacer's figures
        lines.append(real_time_line(rt))
    if mode != "none" and res.metrics:
        mets = dedupe(dict(res.metrics))  # no top-level copies of tracking.* (older metrics.json)
        tr = mets.pop("tracking", None)
        if isinstance(tr, dict):
            lines.append(f"tracking {tr.get('actual')} vs {tr.get('desired')}".ljust(34)
                         + "".join(f"{c:>10}" for c in ("x", "y", "z", "max|e|")))
            lines += _tracking_rows(tr, mode)
            at = tr.get("after_transient") or {}
            if all(same_values(at.get(q), tr.get(q)) for q in ("position", "orientation")):
                at = {}  # the window starts at the run's start (a short run): the same numbers
            if any(isinstance(at.get(q), dict) for q in ("position", "orientation")):
                if mode == "full":
                    lines.append(f"after t = {_g(at.get('t_from'))} s")
                    lines += _tracking_rows(at, mode, prefix="  ")
                else:
                    p = at.get("position") or {}
                    lines.append(f"after t = {_g(at.get('t_from'))} s: position RMS [m] "
                                 + " ".join(_g(x) for x in p.get("rms", [])[:3])
                                 + f", max |e| {_g(p.get('max_norm'))} m")
        specs = _metric_specs(pkg)
        for name, v in mets.items():
            kind, attrs = specs.get(name, (None, {}))
            unit = metric_unit(kind, attrs, units) if kind else None
            u = "" if unit in (None, "1") else f" {unit}"
            if isinstance(v, dict):
                if mode == "full":
                    lines.append(f"{name}: " + ", ".join(f"{k} {_g(x)}" for k, x in v.items()
                                                         if not isinstance(x, (dict, list))))
                continue
            if isinstance(v, list):
                v = " ".join(_g(x) for x in v[:6])
            lines.append(f"{name:<25} {_g(v)}{u}")
    if res.out_dir is not None:
        lines.append(f"results: {res.out_dir}")
    return lines


def real_time_line(rt: dict) -> str:
    """``real time x1: 3 misses in 500 steps, lateness p99 0.21 ms (max 2.3), compute p99 0.8 ms``."""
    def ms(k):
        v = rt.get(k)
        return None if v is None else f"{1e3 * float(v):.3g}"

    parts = [f"real time x{_g(rt.get('factor'))}"]
    if "misses" in rt:
        parts.append(f"{rt['misses']} missed deadlines in {rt.get('steps', '?')} steps")
    if ms("lateness_s_p99") is not None:
        parts.append(f"lateness p99 {ms('lateness_s_p99')} ms (max {ms('lateness_s_max')})")
    if ms("compute_s_p99") is not None:
        parts.append(f"compute p99 {ms('compute_s_p99')} ms")
    if ms("bus_s_p99") is not None:
        parts.append(f"bus p99 {ms('bus_s_p99')} ms")
    return parts[0] + (": " + ", ".join(parts[1:]) if len(parts) > 1 else "")


def _unit_tag(unit: str | None) -> str:
    return "" if unit in (None, "", "1") else f" [{unit}]"


def group_vectors(flat: dict[str, float]) -> dict[str, list[float]]:
    """``{"a[1]": x, "a[2]": y, "b": z}`` -> ``{"a": [x, y], "b": [z]}`` (x/y/z on one row)."""
    out: dict[str, list[float]] = {}
    for k, v in flat.items():
        base = k.split("[", 1)[0] if k.endswith("]") else k
        out.setdefault(base, []).append(v)
    return out


def metric_value_lines(flat: dict[str, float], *, specs: dict | None = None, units: dict | None = None,
                       prefix: str = "  ") -> list[str]:
    """One row per metric of a flattened metrics dict (a sweep or tune row): name, unit,
    the value or the x/y/z values on the same row."""
    from ..metrics import flat_metric_unit

    rows = []
    for name, vals in group_vectors(flat).items():
        label = f"{prefix}{name}{_unit_tag(flat_metric_unit(name, specs, units))}"
        rows.append(f"{label:<44}" + "".join(f"{_g(v):>10}" for v in vals[:6]))
    return rows


#: the tracking figures a sweep summary shows first (after the spec's and the SSD's own metrics)
SWEEP_TRACKING = ("tracking.position.rms_norm", "tracking.position.max_norm", "tracking.position.itae",
                  "tracking.orientation.rms_norm", "tracking.orientation.max_norm")


def sweep_metric_lines(rows: list[dict], mode: str = "brief", *, preferred: tuple[str, ...] = (),
                       specs: dict | None = None, units: dict | None = None, brief_rows: int = 8) -> list[str]:
    """min / median / max over the complete runs of a sweep, one metric a row.

    Order: ``preferred`` (the spec's plotted metrics), the scenario's own metrics,
    :data:`SWEEP_TRACKING`, the rest. A vector metric is summed over its axes
    (``position.itae`` = ITAE x + y + z, as the sweep plots and ``tune`` use it).
    ``brief`` shows at most ``brief_rows`` rows, ``full`` every metric, ``none`` nothing."""
    import math
    import statistics

    from ..metrics import flat_metric_unit
    from ..sweep.plots import metric_names
    from ..sweep.runner import metric_value

    ok = [r for r in rows if r.get("status") == "complete"]
    if mode == "none" or not ok:
        return []
    flats = [{k[len("metric:"):]: v for k, v in r.items() if k.startswith("metric:")} for r in ok]
    names = [n for n in metric_names(ok) if not n.endswith(".t_from")]  # a window's start, not a metric
    first = list(preferred) + [n for n in names if not n.startswith("tracking.")] + list(SWEEP_TRACKING)
    names = list(dict.fromkeys([n for n in first if n in names] + names))
    shown = names[:brief_rows] if mode == "brief" else names
    body = []
    for n in shown:
        vals = [v for v in (metric_value(f, n) for f in flats) if not math.isnan(v)]
        if vals:
            axes = "" if any(n in f for f in flats) else " (x+y+z)"
            body.append((f"  {n}{axes}{_unit_tag(flat_metric_unit(n, specs, units))}",
                         (min(vals), statistics.median(vals), max(vals))))
    width = max([len(lab) for lab, _ in body] + [34]) + 2
    out = [f"{'metrics over ' + str(len(ok)) + ' complete runs':<{width}}"
           + "".join(f"{c:>10}" for c in ("min", "median", "max"))]
    out += [f"{lab:<{width}}" + "".join(f"{_g(float(v)):>10}" for v in vals) for lab, vals in body]
    if len(shown) < len(names):
        out.append(f"  (+{len(names) - len(shown)} more metrics: --metrics full)")
    return out


def ssp_metric_context(ssp, run_dirs=()) -> tuple[dict, dict]:
    """``(specs, units)`` for :func:`flat_metric_unit`: the SSP's declared metrics, and the
    column units of the first of ``run_dirs`` that kept its time series, else the units the
    SSD's connectors declare."""
    from pathlib import Path

    from ..cosim.ssp import Component, load_ssp
    from ..results import TIMESERIES, read_units

    try:
        pkg = load_ssp(ssp)
    except Exception:  # noqa: BLE001 - a summary without units is still a summary
        return {}, {}
    try:
        specs = _metric_specs(pkg)
        units = {f"{e.name}.{c.name}": c.unit for e in pkg.ssd.system.elements if isinstance(e, Component)
                 for c in e.connectors if c.unit}
    finally:
        pkg.close()
    for d in run_dirs:
        if (Path(d) / TIMESERIES).is_file():
            return specs, read_units(d)
    return specs, units
