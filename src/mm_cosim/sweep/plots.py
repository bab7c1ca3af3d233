"""Sweep figures (matplotlib, PNG): robustness maps and sensitivity time histories.

* :func:`robustness_line` — a metric against one parameter (mean over the other
  parameters, with the min..max band).
* :func:`robustness_heatmap` — a metric over two parameters (mean over the others); grid
  sweeps give a cell per value pair, random/LHS sweeps a coloured scatter.
* :func:`sensitivity_figure` — the thesis' sensitivity figures (5.3, 5.4, 5.8, 5.13): one
  panel per parameter, the time history of the tracking-error norm of each run in which
  only that parameter differs from nominal (an ``oat`` sweep gives exactly these).

Metric names are those of ``metric:<name>`` columns; a vector metric name (e.g.
``position.itae``) means the sum over its axes (see :func:`runner.metric_value`).
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .runner import metric_value


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def row_metric(row: dict, name: str) -> float:
    flat = {k[len("metric:"):]: v for k, v in row.items() if k.startswith("metric:") and v is not None}
    return metric_value(flat, name)


def metric_names(rows: list[dict]) -> list[str]:
    """Scalar metric names plus the vector names (``a.b`` for ``a.b[1..n]``)."""
    names: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k.startswith("metric:"):
                n = k[len("metric:"):]
                names[n.split("[", 1)[0] if n.endswith("]") else n] = None
    return sorted(names)


def _label(spec, key: str) -> str:
    if spec is not None:
        for p in spec.parameters:
            if p.key == key:
                lab = p.label or key
                return f"{lab} ({p.unit})" if p.unit else lab
    return key


def _check_metric(rows, metric):
    if all(math.isnan(row_metric(r, metric)) for r in rows):
        raise ConfigError(f"no run has metric {metric!r}; available: {', '.join(metric_names(rows)) or '(none)'}",
                          element=metric)


def robustness_line(rows: list[dict], x: str, metric: str, out: Path, spec=None, title: str = "") -> Path:
    _check_metric(rows, metric)
    groups: dict = defaultdict(list)
    for r in rows:
        v = row_metric(r, metric)
        if not math.isnan(v):
            groups[r[f"param:{x}"]].append(v)
    xs = sorted(groups)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    mean = [np.mean(groups[k]) for k in xs]
    ax.plot(xs, mean, "o-", label="mean")
    if any(len(groups[k]) > 1 for k in xs):
        ax.fill_between(xs, [min(groups[k]) for k in xs], [max(groups[k]) for k in xs], alpha=0.25,
                        label="min..max over the other parameters")
        ax.legend()
    ax.set_xlabel(_label(spec, x))
    ax.set_ylabel(metric)
    ax.set_title(title or f"{metric} vs {x}")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def heatmap_grid(rows: list[dict], x: str, y: str, metric: str):
    """(xs, ys, Z) with Z[j, i] = mean metric at (xs[i], ys[j]); NaN where no run succeeded."""
    cells: dict = defaultdict(list)
    for r in rows:
        cells[(r[f"param:{x}"], r[f"param:{y}"])].append(row_metric(r, metric))
    xs = sorted({k[0] for k in cells})
    ys = sorted({k[1] for k in cells})
    z = np.full((len(ys), len(xs)), np.nan)
    for (a, b), vals in cells.items():
        vals = [v for v in vals if not math.isnan(v)]
        if vals:
            z[ys.index(b), xs.index(a)] = float(np.mean(vals))
    return xs, ys, z


def robustness_heatmap(rows: list[dict], x: str, y: str, metric: str, out: Path, spec=None,
                       title: str = "") -> Path:
    _check_metric(rows, metric)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    xs, ys, z = heatmap_grid(rows, x, y, metric)
    if len(xs) * len(ys) <= 2 * len(rows) and len(xs) > 1 and len(ys) > 1:
        im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, (int, float)) else str(v) for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, (int, float)) else str(v) for v in ys])
        for j in range(len(ys)):
            for i in range(len(xs)):
                ax.text(i, j, "failed" if np.isnan(z[j, i]) else f"{z[j, i]:.3g}", ha="center", va="center",
                        color="w", fontsize=8)
    else:  # scattered samples (random / LHS)
        pts = [(r[f"param:{x}"], r[f"param:{y}"], row_metric(r, metric)) for r in rows]
        ok = [p for p in pts if not math.isnan(p[2])]
        im = ax.scatter([p[0] for p in ok], [p[1] for p in ok], c=[p[2] for p in ok], cmap="viridis", s=60)
        bad = [p for p in pts if math.isnan(p[2])]
        if bad:
            ax.scatter([p[0] for p in bad], [p[1] for p in bad], marker="x", c="r", label="failed")
            ax.legend()
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_xlabel(_label(spec, x))
    ax.set_ylabel(_label(spec, y))
    ax.set_title(title or f"{metric}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def sensitivity_runs(rows: list[dict], param: str, spec=None) -> list[dict]:
    """Rows in which only ``param`` differs from nominal (spec ``nominal``, else the most
    common value of each other parameter, the first one in run order on ties), sorted by
    the value of ``param``."""
    keys = [k[len("param:"):] for k in rows[0] if k.startswith("param:")] if rows else []
    nominal = {}
    for k in keys:
        p = next((q for q in (spec.parameters if spec else []) if q.key == k), None)
        if p is not None and p.nominal is not None:
            nominal[k] = p.nominal
        else:
            vals = [r[f"param:{k}"] for r in rows]
            nominal[k] = max(dict.fromkeys(vals), key=vals.count)  # ties: the first in run order
    sel = [r for r in rows if all(r[f"param:{k}"] == nominal[k] for k in keys if k != param)]
    uniq = {}
    for r in sel:
        uniq.setdefault(r[f"param:{param}"], r)
    return [uniq[v] for v in sorted(uniq)]


def sensitivity_figure(sweep_dir: Path, rows: list[dict], params: list[str], out: Path, spec=None,
                       signal: str = "position", title: str = "") -> Path:
    from ..report.data import load_run

    plt = _plt()
    n = len(params)
    ncol = 2 if n > 1 else 1
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6 * ncol, 3.4 * nrow), squeeze=False)
    unit = "m" if signal == "position" else "rad"
    for ax, p in zip(axes.flat, params):
        for r in sensitivity_runs(rows, p, spec):
            if r["status"] not in ("complete", "incomplete"):
                continue
            try:
                run = load_run(Path(sweep_dir) / r["out_dir"])
            except ConfigError:
                continue
            e = run.error_norms().get(signal)
            if e is not None:
                v = r[f"param:{p}"]
                ax.plot(run.time, e, label=f"{v:g}" if isinstance(v, (int, float)) else str(v))
        ax.set_title(_label(spec, p))
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"|{signal} error| ({unit})")
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7, title=p.split(".")[-1], title_fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def spec_plots(spec, sweep_dir: Path, rows: list[dict]) -> list[Path]:
    """Draw the spec's ``[[plots]]`` into ``sweep_dir/plots``. A plot that cannot be drawn
    (e.g. every run failed) is reported on stderr and skipped: the table is the result."""
    import sys

    outdir = Path(sweep_dir) / "plots"
    outdir.mkdir(exist_ok=True)
    made = []
    for i, p in enumerate(spec.plots, 1):
        name = outdir / f"{i:02d}_{p.kind}_{(p.metric or p.signal).replace('.', '_').replace('[', '').replace(']', '')}.png"
        try:
            if p.kind == "heatmap":
                made.append(robustness_heatmap(rows, p.x, p.y, p.metric, name, spec, p.title))
            elif p.kind == "line":
                made.append(robustness_line(rows, p.x, p.metric, name, spec, p.title))
            else:
                made.append(sensitivity_figure(sweep_dir, rows, list(p.params), name, spec, p.signal, p.title))
        except ConfigError as e:
            print(f"mm-cosim: plot {i} ({p.kind}) skipped: {e}", file=sys.stderr)
    return made
