"""The end-of-run summary: a few lines, each quantity once, with units.

``brief`` (default)::

    s3_resolved: complete, 2700 steps of 0.01 s (jacobi), wall 21.4 s, sim/wall 1.26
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

from ..metrics import TRACKING_UNITS, metric_unit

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
    ratio = f", sim/wall {sim / loop:.3g}" if loop > 0 and sim > 0 else ""
    head = (f"{m.get('system', '?')}: {res.status}, {m.get('steps_done', 0)} steps of {m.get('step')} s "
            f"({m.get('algorithm')}), wall {_g(wall)} s{ratio}")
    lines = [head]
    rt = m.get("real_time")
    if isinstance(rt, dict) and rt:  # HIL / paced runs: the pacer's figures
        lines.append(real_time_line(rt))
    if mode != "none" and res.metrics:
        mets = dict(res.metrics)
        tr = mets.pop("tracking", None)
        for q in ("position", "orientation"):  # top-level copies of tracking.* (metrics.json shape)
            if tr is not None and isinstance(mets.get(q), dict) and mets.get(q) == tr.get(q):
                mets.pop(q)
        if isinstance(tr, dict):
            lines.append(f"tracking {tr.get('actual')} vs {tr.get('desired')}".ljust(34)
                         + "".join(f"{c:>10}" for c in ("x", "y", "z", "max|e|")))
            lines += _tracking_rows(tr, mode)
            at = tr.get("after_transient") or {}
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
            lines.append(f"{name:<26}{_g(v)}{u}")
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
