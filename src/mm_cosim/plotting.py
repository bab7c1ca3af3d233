"""Figures from results folders (matplotlib, Agg backend: no display needed).

``plot_runs(runs, out_png, kind="timeseries")`` overlays one or more runs (the
controllers' comparison figures). Figure kinds live in :data:`FIGURE_KINDS`
(``kind -> fn(results, labels, variables) -> Figure``); a scenario may register its own.

* ``timeseries``: one panel per component, every recorded variable (or ``variables``).
* ``tracking``: when the runs declare a tracking target (``metrics.json``): desired and
  actual components, and the position error norm.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .errors import ConfigError
from .results import RunResult, read_results

_MAX_PANELS = 8
_MAX_LINES = 12


def _figure(n_panels: int):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n_panels, 1, figsize=(9, 2.4 * n_panels + 0.6), sharex=True, squeeze=False)
    return fig, axes[:, 0]


def _timeseries(results: Sequence[RunResult], labels: Sequence[str], variables=None):
    names = list(variables) if variables else [c for c in results[0].columns if c != "time"]
    for r, lab in zip(results, labels):
        missing = [n for n in names if n not in r.columns]
        if variables and missing:
            raise ConfigError(f"variables {missing} not recorded in run '{lab}'", element="variables")
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(n.split(".", 1)[0], []).append(n)
    keys = list(groups)[:_MAX_PANELS]
    fig, axes = _figure(max(1, len(keys)))
    styles = ["-", "--", ":", "-."]
    for ax, k in zip(axes, keys):
        for j, (r, lab) in enumerate(zip(results, labels)):
            for n in groups[k][:_MAX_LINES]:
                if n in r.columns:
                    ax.plot(r.columns["time"], r.columns[n], styles[j % len(styles)],
                            label=(f"{lab}: {n}" if len(results) > 1 else n), lw=1.2)
        ax.set_ylabel(k)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def _tracking(results: Sequence[RunResult], labels: Sequence[str], variables=None):
    from .metrics import signal_matrix

    tr = [r.metrics.get("tracking") for r in results]
    if not all(tr):
        raise ConfigError("kind 'tracking' needs runs whose system declares a tracking target",
                          element="kind")
    fig, axes = _figure(2)
    for j, (r, lab, t) in enumerate(zip(results, labels, tr)):
        d, a = signal_matrix(r.columns, t["desired"]), signal_matrix(r.columns, t["actual"])
        time = r.columns["time"]
        if j == 0:
            for i in range(min(3, d.shape[1])):
                axes[0].plot(time, d[:, i], "k--", lw=1, label=f"desired {i + 1}")
        for i in range(min(3, a.shape[1])):
            axes[0].plot(time, a[:, i], lw=1.2, label=f"{lab} {i + 1}")
        axes[1].plot(time, np.linalg.norm(d[:, :3] - a[:, :3], axis=1), lw=1.2, label=lab)
    axes[0].set_ylabel("position")
    axes[1].set_ylabel("|position error|")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


FIGURE_KINDS: dict[str, Callable] = {"timeseries": _timeseries, "tracking": _tracking}


def plot_runs(runs: Sequence[str | os.PathLike | RunResult], out_png: str | os.PathLike, *,
              kind: str = "timeseries", variables: Sequence[str] | None = None,
              labels: Sequence[str] | None = None, title: str | None = None) -> Path:
    """Overlay ``runs`` (folders or results) in one PNG; returns its path."""
    if kind not in FIGURE_KINDS:
        raise ConfigError(f"unknown figure kind {kind!r}; valid: {', '.join(FIGURE_KINDS)}", element="kind")
    if not runs:
        raise ConfigError("no runs to plot", element="RUN")
    results = [r if isinstance(r, RunResult) else read_results(r) for r in runs]
    for r in results:
        if not r.columns or len(r.columns.get("time", ())) == 0:
            raise ConfigError("run has no recorded time series", source=str(r.out_dir))
    if labels is None:
        labels = [Path(r.out_dir).name if r.out_dir else f"run{i + 1}" for i, r in enumerate(results)]
    fig = FIGURE_KINDS[kind](results, list(labels), variables)
    if title:
        fig.suptitle(title)
        fig.tight_layout(rect=(0, 0, 1, 0.97))
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out


# figure kinds of other modules register themselves on import
from . import plots_tracking as _plots_tracking  # noqa: E402,F401  (registers "tracking3d")
