"""Figures from results folders (matplotlib, Agg backend: no display needed).

``plot_runs(runs, out_png, kind="timeseries")`` overlays one or more runs (the
controllers' comparison figures). Figure kinds live in :data:`FIGURE_KINDS`
(``kind -> fn(results, labels, variables) -> Figure``); a scenario may register its own.

* ``timeseries``: one panel per signal and unit (y label with the unit from the results),
  every recorded variable or ``variables`` (vector base names expand); colour by run,
  line style by channel; panels/lines beyond the caps are dropped with a warning.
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


class CappedWarning(UserWarning):
    """Panels or lines beyond the caps were not drawn. :func:`plot_runs` adds how to
    choose them (``var_option``: the option of the command the user typed)."""


def _figure(n_panels: int):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n_panels, 1, figsize=(9, 2.4 * n_panels + 0.6), sharex=True, squeeze=False)
    return fig, axes[:, 0]


def _units_of(r: RunResult) -> dict[str, str]:
    """Column units of a run (the parquet metadata of its folder), {} when unknown."""
    if r.out_dir is None:
        return {}
    try:
        from .results import read_units

        return read_units(r.out_dir)
    except Exception:  # noqa: BLE001 - a figure without units is still a figure
        return {}


def expand_variables(names: Sequence[str], columns: Sequence[str]) -> list[str]:
    """Column names for ``names``: a vector base name (``plant.ee_pose``) expands to its
    elements (``plant.ee_pose[1]`` ..). Unknown names raise ConfigError with close matches."""
    cols = [c for c in columns if c != "time"]
    out: list[str] = []
    for n in names:
        hit = [c for c in cols if c == n or (c.startswith(n + "[") and c.endswith("]"))]
        if not hit:
            from .cli.common import suggest

            bases = sorted({c.split("[")[0] for c in cols})
            close = suggest(n, bases + cols)
            hint = f"; did you mean {' or '.join(close)}?" if close else ""
            raise ConfigError(f"variable '{n}' is not recorded{hint}", element="variables")
        out += [c for c in hit if c not in out]
    return out


def _panels(names: list[str], units: dict[str, str]) -> dict[tuple[str, str], list[str]]:
    """One panel per signal and unit: ``plant.ee_pose`` in m and in rad are two panels."""
    groups: dict[tuple[str, str], list[str]] = {}
    for n in names:
        u = units.get(n) or "1"
        groups.setdefault((n.split("[")[0], u), []).append(n)
    return groups


def _timeseries(results: Sequence[RunResult], labels: Sequence[str], variables=None):
    """One panel per signal (and unit), y label with its unit; colour by run and line
    style by channel (a single run: colour by channel); what does not fit is dropped with
    a warning and a note in the figure."""
    import warnings

    cols0 = list(results[0].columns)
    names = expand_variables(variables, cols0) if variables else [c for c in cols0 if c != "time"]
    for r, lab in zip(results, labels):
        missing = [n for n in names if n not in r.columns]
        if variables and missing:
            raise ConfigError(f"variables {missing} not recorded in run '{lab}'", element="variables")
    units = {}
    for r in results:
        for k, v in _units_of(r).items():
            units.setdefault(k, v)
    groups = _panels(names, units)
    keys = list(groups)
    dropped_panels = keys[_MAX_PANELS:]
    keys = keys[:_MAX_PANELS]
    fig, axes = _figure(max(1, len(keys)))
    styles = ["-", "--", ":", "-."]
    capped = []
    multi = len(results) > 1
    for ax, k in zip(axes, keys):
        chans = groups[k]
        if len(chans) > _MAX_LINES:
            capped.append(f"{k[0]}: {len(chans) - _MAX_LINES} of {len(chans)} channels")
            chans = chans[:_MAX_LINES]
        for j, (r, lab) in enumerate(zip(results, labels)):
            for i, n in enumerate(chans):
                if n not in r.columns:
                    continue
                el = n[len(k[0]):] or n.split(".")[-1]
                color = f"C{j % 10}" if multi else f"C{i % 10}"
                ls = styles[i % len(styles)] if multi else "-"
                ax.plot(r.columns["time"], r.columns[n], ls, color=color, lw=1.1,
                        label=(el if not multi else None))
        unit = "" if k[1] in ("1", "") else f" [{k[1]}]"
        ax.set_ylabel(f"{k[0]}{unit}", fontsize=8)
        ax.grid(True, alpha=0.3)
        from matplotlib.lines import Line2D

        if multi and len(chans) > 1:  # compact: runs by colour (one figure legend), channels by style
            hs = [Line2D([], [], color="0.3", ls=styles[i % len(styles)]) for i in range(len(chans))]
            ax.legend(hs, [n[len(k[0]):] or n for n in chans], fontsize=6, loc="upper left",
                      bbox_to_anchor=(1.0, 1.0), ncol=1 + len(chans) // 8)
        elif len(chans) > 1:
            ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0), ncol=1 + len(chans) // 8)
    if multi:  # the runs once, for the whole figure
        from matplotlib.lines import Line2D

        h = [Line2D([], [], color=f"C{j % 10}", lw=1.5) for j in range(len(results))]
        fig.legend(h, labels, fontsize=7, loc="upper center", ncol=min(len(results), 6), frameon=False)
    if dropped_panels:
        names = list(dict.fromkeys(k[0] for k in dropped_panels))  # a signal in m and rad: once
        capped.append(f"{len(dropped_panels)} more panels ({', '.join(names[:4])}"
                      f"{', ...' if len(names) > 4 else ''})")
    if capped:
        msg = "not shown: " + "; ".join(capped)
        warnings.warn(CappedWarning(msg), stacklevel=3)
        fig.text(0.01, 0.003, msg, fontsize=6, color="0.4", va="bottom")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout(rect=(0, 0.02 if capped else 0, 1, 0.96 if multi else 1))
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
              labels: Sequence[str] | None = None, title: str | None = None,
              var_option: str = "variables=[...]") -> Path:
    """Overlay ``runs`` (folders or results) in one PNG; returns its path. A capped figure
    warns (:class:`CappedWarning`) naming ``var_option`` as the way to choose the signals
    (the CLI passes its own option: ``--var`` for ``plot``, ``--plot-var`` for ``run``)."""
    import warnings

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
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fig = FIGURE_KINDS[kind](results, list(labels), variables)
    for w in caught:  # re-issued at the caller, a capped figure with how to choose
        capped = issubclass(w.category, CappedWarning)
        warnings.warn(CappedWarning(f"{w.message} (choose with {var_option})") if capped else w.message,
                      stacklevel=2)
    if title:
        fig.suptitle(title)
        fig.tight_layout(rect=(0, 0, 1, 0.97))
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")  # legends sit outside the axes
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out


# figure kinds of other modules register themselves on import
from . import plots_tracking as _plots_tracking  # noqa: E402,F401  (registers "tracking3d")
