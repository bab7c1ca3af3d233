"""Self-contained HTML reports of runs and sweeps (``mm-cosim report ... -o report.html``).

The page needs no network: plotly.js is inlined from the ``plotly`` package's bundled
``plotly.min.js`` and the figures are plain JSON specs drawn by ``Plotly.newPlot``.

Contents, per run (several runs are overlaid in the same figures): manifest summary,
metrics table (one column per run), 3-D desired vs actual path, tracking-error norms
over time, actuator commands (``*_cmd`` ports and plant inputs), fault labels (the
manifest's ``events``/``faults`` entries ``{"t": s, "label": str}`` and steps of
``*fault*``/``*health*`` signals, drawn as labelled vertical lines). Per sweep: the
sweep manifest, the table of runs, robustness heat maps (metric over each pair of swept
parameters, mean over the others) or lines (one parameter).

When the page has drawn every figure it writes ``MM-STATUS: ok plots=N errors=0`` into
``#mm-status`` (``errors=K`` lists script errors otherwise), which is what the headless
browser test reads.
"""
from __future__ import annotations

import html
import json
import math
import re
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .data import RunData, is_sweep, load_run

MAX_POINTS = 1500
_ACT = re.compile(r"(^|_)cmd($|_)|^(tau|torque|force|F|u)$")
# bulky manifest entries left out of the summary table (they stay in manifest.json)
_MANIFEST_SKIP = ("versions.", "parameters_applied.", "units.", "connections", "order", "ssp_sha256")
# signals whose steps are labelled events: fault-injector labels/health, payload changes
_FAULT = re.compile(r"fault|health|failed|^label_|^payload(_mass)?$", re.I)


def plotly_js() -> str:
    try:
        f = resources.files("plotly") / "package_data" / "plotly.min.js"
        return f.read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError) as e:
        raise ConfigError("the report needs the 'plotly' package (pip install plotly) for its bundled "
                          "plotly.min.js", element="plotly") from e


def _arr(x) -> list:
    a = np.asarray(x, dtype=float)
    return [None if not math.isfinite(v) else float(f"{v:.7g}") for v in a.tolist()]


def _stride(n: int) -> int:
    return max(1, math.ceil(n / MAX_POINTS))


def _fmt(v: Any) -> str:
    if v is None:  # an empty window or a value not recorded
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (dict, list)):
        s = json.dumps(v, default=str)
        return s if len(s) < 300 else s[:297] + "..."
    return str(v)


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(d, list) and d and all(isinstance(v, (int, float)) for v in d) and len(d) <= 9:
        for i, v in enumerate(d, 1):
            out[f"{prefix}[{i}]"] = v
    else:
        out[prefix] = d
    return out


def _table(header: list[str], rows: list[list[Any]], cls: str = "") -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


class Report:
    """Collects sections and figure specs; :meth:`html` renders the page."""

    def __init__(self, title: str):
        self.title = title
        self.sections: list[str] = []
        self.figs: list[dict] = []

    def fig(self, data: list[dict], layout: dict, kind: str = "2d") -> str:
        fid = f"fig{len(self.figs)}"
        layout = _titles({"margin": {"l": 60, "r": 20, "t": 40, "b": 50}, "height": 420, **layout})
        self.figs.append({"id": fid, "data": data, "layout": layout, "kind": kind})
        return f'<div class="fig" id="{fid}" data-kind="{kind}"></div>'

    def html(self) -> str:
        figs = json.dumps(self.figs, separators=(",", ":"), allow_nan=False)
        when = datetime.now(timezone.utc).isoformat(timespec="seconds")
        return _PAGE.format(title=html.escape(self.title), when=when, body="\n".join(self.sections),
                            plotly=plotly_js(), figs=figs.replace("</", "<\\/"))


def _titles(d: Any) -> Any:
    """plotly.js 3 dropped the ``title: "string"`` shorthand: use ``{"text": ...}`` everywhere."""
    if isinstance(d, dict):
        return {k: ({"text": v} if k == "title" and isinstance(v, str) else _titles(v)) for k, v in d.items()}
    if isinstance(d, list):
        return [_titles(v) for v in d]
    return d


def _scene_framing(data: list[dict]) -> dict:
    """Equal scale on every axis (a path keeps its shape), but no axis thinner than a
    quarter of the widest (a flat path would otherwise be a line), camera far enough out
    that nothing is clipped."""
    import numpy as np

    ranges = []
    for k in ("x", "y", "z"):
        vals = np.concatenate([np.asarray(tr[k], dtype=float) for tr in data if tr.get(k)] or [np.zeros(1)])
        ranges.append(float(np.ptp(vals)) if vals.size else 0.0)
    top = max(ranges) or 1.0
    ratio = {k: max(r / top, 0.25) for k, r in zip(("x", "y", "z"), ranges)}
    return {"aspectmode": "manual", "aspectratio": ratio, "camera": {"eye": {"x": 1.6, "y": -1.6, "z": 1.1}}}


def _time_shapes(runs: list[RunData]) -> tuple[list[dict], list[dict]]:
    """Vertical lines + labels for fault events of every run."""
    shapes, notes = [], []
    for run in runs:
        for t, label in fault_events(run):
            shapes.append({"type": "line", "xref": "x", "yref": "paper", "x0": t, "x1": t, "y0": 0, "y1": 1,
                           "line": {"dash": "dot", "width": 1, "color": "#c0392b"}})
            notes.append({"x": t, "y": 1, "xref": "x", "yref": "paper", "text": html.escape(label),
                          "showarrow": False, "textangle": -90, "xanchor": "right", "yanchor": "top",
                          "font": {"size": 10, "color": "#c0392b"}})
    return shapes, notes


def fault_events(run: RunData) -> list[tuple[float, str]]:
    ev = []
    for e in run.events:
        if isinstance(e, dict):
            t = e.get("t", e.get("time"))
            label = str(e.get("label") or e.get("name") or e.get("kind") or "fault")
        else:  # (t, target, kind, "start"|"end") of the fault manipulator
            t, label = e[0], " ".join(str(x) for x in e[1:])
        if isinstance(t, (int, float)):
            ev.append((float(t), label))
    t = run.time
    for name, col in run.columns.items():
        if name == "time" or not _FAULT.search(name.split(".", 1)[-1]) or len(col) < 2:
            continue
        idx = np.flatnonzero(np.diff(col) != 0)
        for i in idx[:10]:
            ev.append((float(t[i + 1]), f"{run.label}: {name} {col[i]:g}→{col[i + 1]:g}"))
    return ev


def actuator_columns(run: RunData) -> list[str]:
    cols = []
    for name in run.columns:
        if name == "time" or "." not in name:
            continue
        var = name.split(".", 1)[1].split("[", 1)[0]
        if _ACT.search(var):
            cols.append(name)
    return cols


def add_runs(rep: Report, runs: list[RunData]) -> None:
    # manifest summary
    keys: dict[str, None] = {}
    flats = []
    for r in runs:
        f = {k: v for k, v in _flat(r.manifest).items()
             if not k.startswith(_MANIFEST_SKIP) and k not in ("events", "faults")}
        flats.append(f)
        keys.update(dict.fromkeys(f))
    head = ["manifest"] + [r.label for r in runs]
    main_keys = [k for k in keys if not k.startswith("parameters.")]
    pkeys = [k for k in keys if k.startswith("parameters.")]
    # parameters that differ between the runs go in the summary, all of them in a fold
    differ = [k for k in pkeys if len({json.dumps(f.get(k), default=str) for f in flats}) > 1]
    rows = [[k] + [f.get(k, "") for f in flats] for k in main_keys + differ]
    allp = [[k] + [f.get(k, "") for f in flats] for k in pkeys]
    rep.sections.append("<h2>Runs</h2>" + _table(head, rows, "manifest")
                        + (f"<details><summary>all {len(pkeys)} parameters</summary>"
                           + _table(head, allp, "parameters") + "</details>" if pkeys else ""))
    # metrics
    mflats = [_flat(r.metrics) for r in runs]
    mkeys: dict[str, None] = {}
    for f in mflats:
        mkeys.update(dict.fromkeys(k for k, v in f.items() if isinstance(v, (int, float))))
    if mkeys:
        rows = [[k] + [f.get(k, "") for f in mflats] for k in mkeys]
        rep.sections.append("<h2>Metrics</h2>" + _table(["metric"] + [r.label for r in runs], rows, "metrics"))
    shapes, notes = _time_shapes(runs)
    # 3-D path
    data = []
    for r in runs:
        tr = r.tracking()
        if tr is None or tr[0].shape[1] < 3:
            continue
        d, a = tr
        s = _stride(len(d))
        data.append({"type": "scatter3d", "mode": "lines", "name": f"{r.label} desired",
                     "x": _arr(d[::s, 0]), "y": _arr(d[::s, 1]), "z": _arr(d[::s, 2]),
                     "line": {"dash": "dash", "width": 3}})
        data.append({"type": "scatter3d", "mode": "lines", "name": f"{r.label} actual ({r.actual})",
                     "x": _arr(a[::s, 0]), "y": _arr(a[::s, 1]), "z": _arr(a[::s, 2]), "line": {"width": 4}})
    if data:
        rep.sections.append("<h2>Path: desired vs actual</h2>" + rep.fig(
            data, {"title": "end-effector path (m)", "height": 560,
                   "margin": {"l": 0, "r": 0, "t": 40, "b": 0},
                   "scene": {"xaxis": {"title": "x (m)"}, "yaxis": {"title": "y (m)"}, "zaxis": {"title": "z (m)"},
                             **_scene_framing(data)}}, "3d"))
    # error norms
    data = []
    for r in runs:
        t = r.time
        s = _stride(len(t))
        for sig, e in r.error_norms().items():
            data.append({"type": "scatter", "mode": "lines", "name": f"{r.label} |{sig} error|",
                         "x": _arr(t[::s]), "y": _arr(e[::s]), "yaxis": "y" if sig == "position" else "y2"})
    if data:
        lay = {"title": "tracking-error norms", "xaxis": {"title": "time (s)"}, "yaxis": {"title": "|p̃| (m)"},
               "shapes": shapes, "annotations": notes}
        if any(tr.get("yaxis") == "y2" for tr in data):
            lay["yaxis2"] = {"title": "|õ| (rad)", "overlaying": "y", "side": "right"}
        rep.sections.append("<h2>Tracking errors</h2>" + rep.fig(data, lay))
    # actuator commands: one figure per command signal, the runs overlaid (colour by run,
    # dash by channel)
    parts = []
    signals: dict[str, None] = {}
    for r in runs:
        for c in actuator_columns(r):
            signals.setdefault(c.split("[")[0], None)
    dashes = ["solid", "dash", "dot", "dashdot", "longdash", "longdashdot"]
    for sig in list(signals)[:8]:
        data = []
        for j, r in enumerate(runs):
            chans = [c for c in actuator_columns(r) if c.split("[")[0] == sig][:12]
            t = r.time
            s = _stride(len(t))
            for i, c in enumerate(chans):
                data.append({"type": "scatter", "mode": "lines", "name": f"{r.label} {c[len(sig):] or sig}",
                             "legendgroup": r.label, "x": _arr(t[::s]), "y": _arr(r.columns[c][::s]),
                             "line": {"color": _COLOURS[j % len(_COLOURS)], "dash": dashes[i % len(dashes)],
                                      "width": 1.4}})
        unit = next((r.units.get(c) for r in runs for c in actuator_columns(r)
                     if c.split("[")[0] == sig and getattr(r, "units", None) and r.units.get(c)), None)
        ytitle = sig + (f" ({unit})" if unit and unit != "1" else "")
        parts.append(rep.fig(data, {"title": f"{sig}", "xaxis": {"title": "time (s)"}, "yaxis": {"title": ytitle},
                                    "shapes": shapes, "annotations": notes}))
    if parts:
        rep.sections.append("<h2>Actuator commands</h2>" + "".join(parts))
    ev = [(r.label, t, lab) for r in runs for t, lab in fault_events(r)]
    if ev:
        rep.sections.append("<h2>Events and fault labels</h2>" + _table(["run", "t (s)", "event"], ev, "faults"))


_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf"]


def _param_title(spec_text: str, key: str) -> str:
    """The spec's ``label`` and ``unit`` of parameter ``key`` ("payload (kg)"), else the key."""
    try:
        import tomllib

        p = tomllib.loads(spec_text or "").get("parameters", {}).get(key, {})
    except Exception:  # noqa: BLE001 - an axis title is not worth failing the report
        p = {}
    label, unit = p.get("label") or key, p.get("unit") or ""
    return f"{label} ({unit})" if unit else label


def _metric_title(m: str) -> str:
    """A metric name with its unit (tracking blocks: m, rad; ITAE m.s2 ...)."""
    from ..metrics import flat_metric_unit

    u = flat_metric_unit(m)
    return f"{m} ({u})" if u else m


def _sweep_metrics(rows: list[dict], spec_text: str) -> list[str]:
    from ..sweep.plots import metric_names

    names = metric_names(rows)
    wanted = re.findall(r'metric\s*=\s*"([^"]+)"', spec_text or "")
    short = ["position.itae", "position.rms_norm", "position.max_norm"]
    pref = [m for m in wanted + short + [f"tracking.{s}" for s in short] if m in names]
    out = list(dict.fromkeys(pref))
    return out[:3] if out else names[:2]


def add_sweep(rep: Report, path: Path) -> None:
    from ..sweep.plots import heatmap_grid, row_metric
    from ..sweep.table import read_table

    man = json.loads((path / "sweep_manifest.json").read_text(encoding="utf-8"))
    summary = [[k, v] for k, v in _flat({k: v for k, v in man.items() if k not in ("spec_text", "versions")}).items()]
    rep.sections.append(f"<h2>Sweep {html.escape(str(man.get('name', path.name)))}</h2>"
                        + _table(["sweep manifest", ""], summary, "manifest"))
    if not (path / "sweep.parquet").is_file():
        rep.sections.append("<p>no sweep.parquet (no run finished)</p>")
        return
    tab = read_table(path)
    cols = list(tab)
    n = len(tab["index"])
    rows = [{c: tab[c][i] for c in cols} for i in range(n)]
    show = [c for c in cols if not c.startswith("metric:")]
    spec = man.get("spec_text", "")
    metrics = _sweep_metrics(rows, spec)
    header = [c for c in show if c != "out_dir"] + metrics
    body = [[r.get(c) for c in header[:len(header) - len(metrics)]] + [row_metric(r, m) for m in metrics]
            for r in rows[:500]]
    rep.sections.append(_table(header, body, "sweep"))
    params = [c[len("param:"):] for c in cols if c.startswith("param:")]
    numeric = [p for p in params if all(isinstance(r[f"param:{p}"], (int, float)) for r in rows)]
    parts = []
    for m in metrics:
        if len(numeric) >= 2:
            for i in range(len(numeric)):
                for j in range(i + 1, len(numeric)):
                    x, y = numeric[i], numeric[j]
                    xt, yt = _param_title(spec, x), _param_title(spec, y)
                    xs, ys, z = heatmap_grid(rows, x, y, m)
                    if len(xs) * len(ys) <= 2 * len(rows):  # a grid: one equal cell per value pair
                        data = [{"type": "heatmap", "x": [_fmt(v) for v in xs], "y": [_fmt(v) for v in ys],
                                 "z": [_arr(zr) for zr in z],
                                 "colorscale": "Viridis", "colorbar": {"title": {"text": _metric_title(m)}},
                                 "hovertemplate": f"{xt}=%{{x}}<br>{yt}=%{{y}}<br>{m}=%{{z}}<extra></extra>"}]
                    else:  # scattered samples (random / LHS): coloured markers
                        vals = [row_metric(r, m) for r in rows]
                        data = [{"type": "scatter", "mode": "markers", "name": m,
                                 "x": [r[f"param:{x}"] for r in rows], "y": [r[f"param:{y}"] for r in rows],
                                 "marker": {"color": _arr(vals), "colorscale": "Viridis", "size": 10,
                                            "showscale": True, "colorbar": {"title": {"text": _metric_title(m)}}},
                                 "text": [r["run_id"] for r in rows]}]
                    cat = {"type": "category"} if data[0]["type"] == "heatmap" else {}
                    parts.append(rep.fig(data, {"title": f"{man.get('name', '')}: {_metric_title(m)}",
                                                "xaxis": {"title": xt, **cat}, "yaxis": {"title": yt, **cat}}))
        elif numeric:
            x = numeric[0]
            data = [{"type": "scatter", "mode": "markers+lines", "name": m,
                     "x": [r[f"param:{x}"] for r in rows], "y": _arr([row_metric(r, m) for r in rows])}]
            parts.append(rep.fig(data, {"title": f"{man.get('name', '')}: {_metric_title(m)}",
                                        "xaxis": {"title": _param_title(spec, x)},
                                        "yaxis": {"title": _metric_title(m)}}))
    if parts:
        rep.sections.append("<h3>Robustness maps</h3>" + "".join(parts))
    if man.get("sampling") == "oat" or len(params) == 1:
        add_sensitivity(rep, path, rows, params)


def add_sensitivity(rep: Report, path: Path, rows: list[dict], params: list[str]) -> None:
    """Interactive form of the thesis' sensitivity figures: per swept parameter, the error-norm
    history of each run in which only that parameter differs from nominal."""
    from ..sweep.plots import sensitivity_runs

    parts = []
    for p in params:
        data = []
        for r in sensitivity_runs(rows, p)[:20]:
            if r["status"] not in ("complete", "incomplete"):
                continue
            try:
                run = load_run(path / r["out_dir"])
            except ConfigError:
                continue
            t = run.time
            s = _stride(len(t))
            for sig, e in run.error_norms().items():
                data.append({"type": "scatter", "mode": "lines", "name": f"{p} = {_fmt(r[f'param:{p}'])} ({sig})",
                             "x": _arr(t[::s]), "y": _arr(e[::s]), "yaxis": "y" if sig == "position" else "y2",
                             "line": {"dash": "solid" if sig == "position" else "dot"}})
        if data:
            lay = {"title": f"sensitivity to {p}", "xaxis": {"title": "time (s)"}, "yaxis": {"title": "|p̃| (m)"}}
            if any(d["yaxis"] == "y2" for d in data):
                lay["yaxis2"] = {"title": "|õ| (rad)", "overlaying": "y", "side": "right"}
            parts.append(rep.fig(data, lay))
    if parts:
        rep.sections.append("<h3>Sensitivity (error-norm histories)</h3>" + "".join(parts))


def build_report(paths: list[str | Path], out: str | Path, title: str | None = None,
                 labels: list[str] | None = None) -> Path:
    """Write the report of ``paths`` (run folders and/or sweep folders) to ``out``."""
    if not paths:
        raise ConfigError("give at least one run or sweep folder", element="RUN_OR_SWEEP")
    runs, sweeps = [], []
    for i, p in enumerate(paths):
        p = Path(p)
        if is_sweep(p):
            sweeps.append(p)
        else:
            runs.append(load_run(p, labels[i] if labels and i < len(labels) else None))
    seen: dict[str, int] = {}
    for r in runs:  # unique labels, so that overlaid traces can be told apart
        k = r.label
        seen[k] = seen.get(k, 0) + 1
        if seen[k] > 1:
            r.label = f"{k} ({seen[k]})"
    rep = Report(title or "mm_cosim report: " + ", ".join(Path(p).name for p in paths))
    for s in sweeps:
        add_sweep(rep, s)
    if runs:
        add_runs(rep, runs)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(rep.html(), encoding="utf-8")
    return out


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>{title}</title>
<script>window.__mmErrors=[];window.addEventListener('error',function(e){{window.__mmErrors.push(String(e.message||e));}});
window.addEventListener('unhandledrejection',function(e){{window.__mmErrors.push('unhandled rejection: '+String(e.reason));}});</script>
<style>
body{{font-family:system-ui,sans-serif;margin:1.5em;color:#222}} h1{{font-size:1.4em}}
table{{border-collapse:collapse;font-size:12px;margin:.5em 0 1.5em}} td,th{{border:1px solid #ccc;padding:2px 6px;text-align:left}}
th{{background:#f3f3f3}} .fig{{width:100%;max-width:1100px;border:1px solid #eee;margin-bottom:1em}}
#mm-status{{font-size:11px;color:#888}}
</style>
<script>{plotly}</script>
</head><body>
<h1>{title}</h1><p>generated {when} by mm-cosim report</p>
<div id="mm-status">MM-STATUS: pending</div>
{body}
<script>
(function(){{
var FIGS={figs};
var status=document.getElementById('mm-status');
function finish(){{
  var bad=[];
  FIGS.forEach(function(f){{
    var el=document.getElementById(f.id);
    var ok=f.kind==='3d' ? el.querySelector('.gl-container canvas, canvas')!==null && !/WebGL is not supported/i.test(el.textContent)
                         : el.querySelector('.main-svg')!==null && el.querySelectorAll('.trace, .hm, image').length>0;
    if(!ok) bad.push(f.id);
  }});
  var errs=window.__mmErrors;
  status.textContent='MM-STATUS: '+(errs.length||bad.length?'fail':'ok')+' plots='+(FIGS.length-bad.length)+'/'+FIGS.length+
    ' errors='+errs.length+(bad.length?' unrendered='+bad.join(','):'')+(errs.length?' messages='+errs.join(' | '):'');
}}
if(typeof Plotly==='undefined'){{window.__mmErrors.push('plotly.js missing');finish();return;}}
var ps=FIGS.map(function(f){{
  try{{return Plotly.newPlot(f.id,f.data,f.layout,{{responsive:true,displaylogo:false}});}}
  catch(e){{window.__mmErrors.push(f.id+': '+e);return Promise.resolve();}}
}});
Promise.all(ps).then(finish,function(e){{window.__mmErrors.push(String(e));finish();}});
}})();
</script>
</body></html>
"""
