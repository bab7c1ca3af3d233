"""``mm-cosim run SSP``: run a co-simulation, write a results folder, print metrics."""
from __future__ import annotations

import argparse
import datetime as _dt
import sys
from pathlib import Path

from ..errors import ConfigError

#: runs with more steps than this show a progress bar (when stderr is a terminal)
PROGRESS_STEPS = 20000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a co-simulation from an SSP folder or file",
                       description="Run SSP (a folder with SystemStructure.ssd, a .ssd or a .ssp) and "
                                   "write timeseries.parquet, manifest.json and metrics.json to --out.")
    p.add_argument("ssp", metavar="SSP")
    p.add_argument("--stop-time", type=float, metavar="T", help="stop time (s); default: the SSD's")
    p.add_argument("--start-time", type=float, metavar="T", help="start time (s); default: the SSD's or 0")
    p.add_argument("--step", type=float, metavar="H", help="communication step (s); default: the SSD's")
    p.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                   help="default: the SSD's experiment annotation, else jacobi")
    p.add_argument("--ssv", metavar="NAME|FILE", help="parameter set: NAME.ssv in the SSP or a file")
    p.add_argument("--param", action="append", default=[], metavar="COMP.VAR=VALUE",
                   help="parameter value (repeatable; wins over --ssv)")
    p.add_argument("--record", action="append", metavar="PATTERN",
                   help="record only matching outputs (glob, repeatable); default all outputs")
    p.add_argument("--out", metavar="DIR", help="results folder (default runs/<system>-<UTC time>)")
    p.add_argument("--plot", action="store_true", help="save plot.png in the results folder")
    p.add_argument("--csv", action="store_true", help="also write timeseries.csv")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help=f"progress bar (default: on for runs over {PROGRESS_STEPS} steps on a terminal)")
    p.add_argument("--step-rejection", action="store_true",
                   help="redo a step in substeps when a unit returns fmi2Discard (needs get/setFMUstate)")
    p.add_argument("--isolate", action="store_true",
                   help="run every FMU unit in a worker process (a crash ends the run, results kept)")
    p.add_argument("--step-timeout", type=float, metavar="S",
                   help="longest doStep of an isolated unit (s); implies --isolate")
    p.add_argument("--hil", metavar="CONFIG.toml", help="replace a component by the HIL adapter")
    p.add_argument("--real-time", nargs="?", const=1.0, type=float, metavar="FACTOR",
                   help="pace the run to the wall clock (FACTOR > 1 faster); default with --hil")
    p.add_argument("--no-real-time", action="store_true", help="with --hil: run as fast as possible")
    p.add_argument("--replay-timing", metavar="LOG", help="replay a recorded timing log (manipulator)")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    p.set_defaults(func=run)


def _hil_replacement(config: str, pkg, out: Path):
    try:
        from ..hil.session import make_replacement
    except ImportError as e:
        raise ConfigError("HIL support not available (mm_cosim.hil.session)", source=config,
                          element="--hil") from e
    # the CAN and timing logs go next to the results
    name, participant = make_replacement(config, pkg.ssd, out_dir=out)
    return {name: participant}


def run(args: argparse.Namespace) -> int:
    from ..cosim.interrupt import StopGuard
    from ..results import ResultsFolder

    # --out is created, checked and locked before anything is loaded
    folder = ResultsFolder.open(args.out) if args.out else None
    try:
        with StopGuard():
            return _run(args, folder)
    finally:
        if folder is not None:
            folder.close()


def _run(args: argparse.Namespace, folder) -> int:
    from ..cosim.ssp import load_ssp
    from ..results import ResultsFolder

    pkg = load_ssp(args.ssp)
    own = None
    try:
        if folder is None:  # the default folder is named after the system
            own = folder = ResultsFolder.open(Path("runs") / (
                f"{pkg.name}-{_dt.datetime.now(_dt.timezone.utc).strftime('%Y%m%d-%H%M%S')}"))
        return _run_pkg(args, folder, pkg)
    finally:
        if own is not None:
            own.close()
        pkg.close()


def _run_pkg(args: argparse.Namespace, folder, pkg) -> int:
    from rich.console import Console

    from ..cosim import parse_param_args, run_ssp
    from ..errors import Interrupted

    params = parse_param_args(args.param)
    real_time = args.real_time
    if args.hil and real_time is None and not args.no_real_time:
        real_time = 1.0
    if args.no_real_time:
        real_time = None
    manipulators = []
    if args.replay_timing:
        try:
            from ..hil.replay import TimingReplay
        except ImportError as e:
            raise ConfigError("HIL support not available (mm_cosim.hil.replay)", source=args.replay_timing,
                              element="--replay-timing") from e
        manipulators.append(TimingReplay(args.replay_timing))
    out = folder.path
    replace = _hil_replacement(args.hil, pkg, out) if args.hil else None
    progress = args.progress
    if progress is None:
        from ..cosim import load

        progress = False
        if sys.stderr.isatty():
            try:
                ex = load(pkg, step=args.step, stop_time=args.stop_time, start_time=args.start_time,
                          replace=replace)
                ex.factory.close()
                progress = ex.n_steps > PROGRESS_STEPS
            except ConfigError:
                progress = False
    res = run_ssp(pkg, stop_time=args.stop_time, start_time=args.start_time, step=args.step,
                  algorithm=args.algorithm, ssv=args.ssv, params=params, out=folder, replace=replace,
                  manipulators=manipulators, real_time=real_time, progress=progress, record=args.record,
                  step_rejection=args.step_rejection, csv=args.csv, raise_on_error=False,
                  isolate=args.isolate, step_timeout=args.step_timeout)
    con = Console(stderr=False)
    m = res.manifest
    con.print(f"[bold]{pkg.name}[/]: {res.status}, {m['steps_done']} steps of {m['step']} s "
              f"({m['algorithm']}), loop {m['loop_time_s']:.3f} s")
    if m.get("terminated_by"):
        con.print(f"ended at t={m['terminated_by']['time']:g} s: {m['terminated_by']['message']}")
    if res.metrics:
        from rich.table import Table

        t = Table(title="metrics")
        t.add_column("metric")
        t.add_column("value", justify="right")
        shown = dict(res.metrics)
        if "tracking" in shown:  # top-level position/orientation repeat tracking.*
            for key in ("position", "orientation"):
                if shown.get(key) is shown["tracking"].get(key):
                    shown.pop(key)
        for k, v in _flatten(shown):
            t.add_row(k, f"{v:.6g}" if isinstance(v, float) else str(v))
        con.print(t)
    if args.plot and res.columns and len(res.columns["time"]) > 1:
        from ..plotting import plot_runs

        png = plot_runs([res], out / "plot.png", title=f"{pkg.name} ({res.status})", labels=[pkg.name])
        con.print(f"plot: {png}")
        if (res.metrics or {}).get("tracking"):
            # the thesis-style figure: 3-D desired vs actual path, error norm, per-axis errors
            png = plot_runs([res], out / "tracking.png", kind="tracking3d",
                            title=f"{pkg.name} ({res.status})", labels=[pkg.name])
            con.print(f"tracking figure: {png}")
    con.print(f"results: {res.out_dir}")
    if isinstance(res.error, Interrupted):  # SIGINT 130, SIGTERM 143, results kept
        print(f"mm-cosim: {res.error}", file=sys.stderr)
        return res.error.exit_code
    if res.error is not None:
        raise res.error
    return 0


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        elif isinstance(v, list) and len(v) > 3:
            continue
        elif v is None:
            yield f"{prefix}{k}", "- (empty window)"
        elif isinstance(v, (int, float, str)) or isinstance(v, list):
            yield f"{prefix}{k}", v
