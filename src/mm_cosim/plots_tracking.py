"""Thesis-style tracking figures (Fig. 5.1-5.8 style) for runs with a tracking target.

Kind ``tracking3d`` (registered in :data:`mm_cosim.plotting.FIGURE_KINDS` on import):
3-D desired vs actual end-effector path, the position error norm ``|mu_d - mu|`` over
time and the per-axis errors ``x_d - x``, ``y_d - y``, ``z_d - z`` (m), one line per run,
so several controllers overlay in one figure (``mm-cosim plot RUN1 RUN2 --kind tracking3d``
once the CLI imports this module, :func:`plot_tracking`, or
``python -m mm_cosim.plots_tracking -o FIG.png RUN1 RUN2 ...``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import ConfigError


def _pairs(results):
    from .metrics import signal_matrix

    out = []
    for r in results:
        tr = (r.metrics or {}).get("tracking")
        if not tr:
            raise ConfigError("kind 'tracking3d' needs runs whose system declares a tracking target",
                              source=str(r.out_dir), element="kind")
        out.append((r.columns["time"], signal_matrix(r.columns, tr["desired"]),
                    signal_matrix(r.columns, tr["actual"])))
    return out


def tracking3d_figure(results, labels: Sequence[str], variables=None):
    """The figure described in the module docstring (``variables`` is ignored)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    data = _pairs(results)
    fig = plt.figure(figsize=(12, 8))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    axn = fig.add_subplot(4, 2, 2)
    axes = [fig.add_subplot(4, 2, 2 * k + 2, sharex=axn) for k in (1, 2, 3)]
    for j, ((t, d, a), lab) in enumerate(zip(data, labels)):
        if j == 0:
            ax3.plot(d[:, 0], d[:, 1], d[:, 2], "k--", lw=1.2, label="desired")
        ax3.plot(a[:, 0], a[:, 1], a[:, 2], lw=1.2, label=lab)
        e = d[:, :3] - a[:, :3]
        axn.plot(t, np.linalg.norm(e, axis=1), lw=1.2, label=lab)
        for k, ax in enumerate(axes):
            ax.plot(t, e[:, k], lw=1.0, label=lab)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.legend(fontsize=7)
    ax3.set_title("end-effector path")
    axn.set_ylabel("|p error| (m)")
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"{'xyz'[k]} error (m)")
    axes[-1].set_xlabel("time (s)")
    for ax in [axn] + axes:
        ax.grid(True, alpha=0.3)
    axn.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_tracking(runs: Sequence[str | os.PathLike], out_png: str | os.PathLike, labels=None,
                  title: str | None = None) -> Path:
    """Overlay results folders ``runs`` in one ``tracking3d`` PNG."""
    from .plotting import plot_runs

    return plot_runs(list(runs), out_png, kind="tracking3d", labels=labels, title=title)


def register() -> None:
    from .plotting import FIGURE_KINDS

    FIGURE_KINDS.setdefault("tracking3d", tracking3d_figure)


register()


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m mm_cosim.plots_tracking",
                                 description="overlay results folders in one tracking3d figure")
    ap.add_argument("runs", nargs="+", metavar="RUN")
    ap.add_argument("-o", "--output", default="tracking.png", metavar="FILE.png")
    ap.add_argument("--label", action="append", dest="labels", help="one per RUN (default: folder names)")
    ap.add_argument("--title")
    a = ap.parse_args(argv)
    from .errors import ConfigError, MMCosimError

    try:
        print(plot_tracking(a.runs, a.output, labels=a.labels, title=a.title))
    except MMCosimError as e:  # same contract as mm-cosim: message, no traceback
        print(f"plots_tracking: error: {e}", file=__import__("sys").stderr)
        return 2 if isinstance(e, ConfigError) else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
