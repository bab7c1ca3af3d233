"""``mm-cosim plot RUN [RUN ...] -o FILE.png``: overlay results folders in one figure."""
from __future__ import annotations

import argparse

from .common import add_out, say


def register(sub: argparse._SubParsersAction) -> None:
    # no import of mm_cosim.plotting here (numpy, the results reader: ~0.15 s at every
    # mm-cosim start, before `sweep` can start its workers' fork server); plot_runs checks
    # the kind against its registry and names the valid ones
    p = sub.add_parser("plot", help="plot one or more results folders (overlaid)",
                       description="Overlay the time series of several runs (e.g. controllers compared).")
    p.add_argument("runs", nargs="+", metavar="RUN", help="results folders")
    add_out(p, default="plot.png", metavar="FILE.png", help="figure file (default: plot.png)")
    p.add_argument("--kind", default="timeseries",
                   help="figure kind: timeseries (default), tracking, tracking3d, or one a module registered "
                        "in mm_cosim.plotting.FIGURE_KINDS")
    p.add_argument("--var", action="append", dest="variables", metavar="COMP.VAR",
                   help="plot only these signals (repeatable); a vector (plant.ee_pose) expands to its elements")
    p.add_argument("--label", action="append", dest="labels", metavar="NAME",
                   help="legend label per run (repeatable, in order)")
    p.add_argument("--title")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ConfigError
    from ..plotting import plot_runs

    if args.labels and len(args.labels) != len(args.runs):
        raise ConfigError(f"{len(args.labels)} labels for {len(args.runs)} runs", element="--label")
    out = plot_runs(args.runs, args.out, kind=args.kind, variables=args.variables, labels=args.labels,
                    title=args.title, var_option="--var")
    say(args, f"wrote {out}")
    return 0
