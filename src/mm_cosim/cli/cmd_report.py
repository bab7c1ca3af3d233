"""``mm-cosim report RUN_OR_SWEEP... -o report.html``: self-contained HTML report."""
from __future__ import annotations

import argparse

from .common import add_out, say


def register(sub) -> None:
    p = sub.add_parser("report", help="write a self-contained HTML report of runs and sweeps",
                       description="One HTML file (plotly.js inlined, no network needed to open it) with "
                                   "manifest summaries, metrics tables, 3-D paths, error norms, actuator "
                                   "commands, fault labels and, for sweeps, robustness heat maps. Several "
                                   "runs are overlaid.")
    p.add_argument("paths", nargs="+", metavar="RUN_OR_SWEEP", help="run result folders and/or sweep folders")
    add_out(p, default="report.html", metavar="FILE.html", help="output HTML file (default: report.html)")
    p.add_argument("--title", help="page title")
    p.add_argument("--label", action="append", help="label of the i-th run (repeat)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..report import build_report

    out = build_report(args.paths, args.out, title=args.title, labels=args.label)
    say(args, f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0
