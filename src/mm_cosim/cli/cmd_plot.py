"""``mm-cosim plot RUN [RUN ...] -o FILE.png``: overlay results folders in one figure."""
from __future__ import annotations

import argparse

from .common import add_out, say


def register(sub: argparse._SubParsersAction) -> None:
    from ..plotting import FIGURE_KINDS

    p = sub.add_parser("plot", help="plot one or more results folders (overlaid)",
                       description="Overlay the time series of several runs (e.g. controllers compared).")
    p.add_argument("runs", nargs="+", metavar="RUN", help="results folders")
    add_out(p, default="plot.png", metavar="FILE.png", help="figure file (default: plot.png)")
    p.add_argument("--kind", default="timeseries", choices=sorted(FIGURE_KINDS))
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
