"""``mm-cosim run SSP``: run a co-simulation, write a results folder, print metrics."""
from __future__ import annotations

import argparse
import datetime as _dt
import sys
from pathlib import Path

from ..errors import ConfigError

from .common import add_bus, add_metrics, add_out, bus_override


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a co-simulation from an SSP folder or file",
                       description="Run SSP (a folder with SystemStructure.ssd, a .ssd or a .ssp) and "
                                   "write timeseries.parquet, manifest.json and metrics.json to --out.")
    p.add_argument("ssp", metavar="SSP")
    p.add_argument("--stop-time", type=float, metavar="T", help="stop time (s); default: the SSD's")
    p.add_argument("--start-time", type=float, metavar="T", help="start time (s); default: the SSD's or 0")
    p.add_argument("--step", "--step-size", dest="step", type=float, metavar="H",
                   help="communication step (s); default: the SSD's")
    p.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default=None,
                   help="default: the SSD's experiment annotation, else jacobi")
    p.add_argument("--ssv", metavar="NAME|FILE", help="parameter set: NAME.ssv in the SSP or a file")
    p.add_argument("--param", action="append", default=[], metavar="COMP.VAR=VALUE",
                   help="parameter value (repeatable; wins over --ssv)")
    p.add_argument("--start-values", nargs="+", action="append", default=[], metavar="NAME VALUE",
                   help="FMPy style: COMP.VAR VALUE pairs (same as --param COMP.VAR=VALUE)")
    p.add_argument("--record", action="append", metavar="PATTERN",
                   help="record only matching outputs (glob, repeatable); default all outputs")
    add_out(p, help="results folder (default runs/<system>-<UTC time>)", aliases=())
    p.add_argument("--output-file", metavar="FILE.csv",
                   help="FMPy style: also write the recorded outputs as CSV (time first)")
    p.add_argument("--output-interval", type=float, metavar="DT",
                   help="sample interval of --output-file (a multiple of the step; default every step)")
    add_metrics(p)
    p.add_argument("--plot", action="store_true", help="save plot.png in the results folder")
    p.add_argument("--plot-var", action="append", dest="plot_vars", metavar="COMP.VAR",
                   help="with --plot: plot only these signals (repeatable; a vector expands)")
    p.add_argument("--csv", action="store_true", help="also write timeseries.csv")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress (default on, off with -q): a bar after 2 s on a terminal, "
                        "else a line per 10 %%")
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
    add_bus(p)
    p.set_defaults(func=run)


def _hil_replacement(config: str, pkg, out: Path, bus: dict | None = None):
    try:
        from ..hil.session import make_replacement
    except ImportError as e:
        raise ConfigError("HIL support not available (mm_cosim.hil.session)", source=config,
                          element="--hil") from e
    # the CAN and timing logs go next to the results
    if bus:  # --bus-* overrides
        from ..hil.config import load_config

        config = load_config(config, bus_override=bus)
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
    params.update(_start_values(args.start_values))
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
    replace = _hil_replacement(args.hil, pkg, out, bus_override(args)) if args.hil else None
    progress = not args.quiet if args.progress is None else args.progress
    observers = []
    if progress:
        from .progress import RunProgress

        observers.append(RunProgress(pkg.name))
    res = run_ssp(pkg, stop_time=args.stop_time, start_time=args.start_time, step=args.step,
                  algorithm=args.algorithm, ssv=args.ssv, params=params, out=folder, replace=replace,
                  manipulators=manipulators, real_time=real_time, observers=observers, record=args.record,
                  step_rejection=args.step_rejection, csv=args.csv, raise_on_error=False,
                  isolate=args.isolate, step_timeout=args.step_timeout)
    con = Console(stderr=False, quiet=args.quiet)
    if args.output_file:
        _write_output_file(res, args.output_file, args.output_interval)
    elif args.output_interval is not None:
        raise ConfigError("--output-interval applies to --output-file", element="--output-interval")
    from ..results import read_units
    from .summary import summary_lines

    units = {}
    if res.out_dir is not None and (Path(res.out_dir) / "timeseries.parquet").is_file():
        units = read_units(res.out_dir)
    lines = summary_lines(res, pkg, mode=args.metrics, units=units)
    if not args.quiet:
        print("\n".join(lines[:-1] if res.out_dir is not None else lines))
        if res.manifest.get("terminated_by"):
            tb = res.manifest["terminated_by"]
            print(f"ended at t={tb['time']:g} s: {tb['message']}")
    if args.plot and res.columns and len(res.columns["time"]) > 1:
        from ..plotting import plot_runs

        png = plot_runs([res], out / "plot.png", title=f"{pkg.name} ({res.status})", labels=[pkg.name],
                        variables=args.plot_vars, var_option="--plot-var")
        con.print(f"plot: {png}")
        if (res.metrics or {}).get("tracking"):
            # the thesis-style figure: 3-D desired vs actual path, error norm, per-axis errors
            png = plot_runs([res], out / "tracking.png", kind="tracking3d",
                            title=f"{pkg.name} ({res.status})", labels=[pkg.name])
            con.print(f"tracking figure: {png}")
    con.print(f"results: {res.out_dir}", markup=False, highlight=False, soft_wrap=True)
    if getattr(args, "debug", False) and res.manifest.get("stepper"):
        why = res.manifest.get("native_fallback")
        print(f"mm-cosim: stepper: {res.manifest['stepper']}" + (f" ({why})" if why else ""), file=sys.stderr)
    if isinstance(res.error, Interrupted):  # SIGINT 130, SIGTERM 143, results kept
        print(f"mm-cosim: {res.error}", file=sys.stderr)
        return res.error.exit_code
    if res.error is not None:
        raise res.error
    return 0


def _start_values(groups: list[list[str]]) -> dict:
    """``--start-values A 1 B 2`` (FMPy's spelling) as a params dict."""
    from ..cosim.loader import _param_value

    out = {}
    for g in groups:
        if len(g) % 2:
            raise ConfigError(f"--start-values takes NAME VALUE pairs, got {len(g)} words: {' '.join(g)}",
                              element="--start-values")
        for name, value in zip(g[::2], g[1::2]):
            out[name] = _param_value(value)
    return out


def _write_output_file(res, path: str, interval: float | None) -> None:
    """The recorded columns as CSV (FMPy's layout: a header row, time first)."""
    import numpy as np

    cols = res.columns
    if not cols or "time" not in cols:
        return
    h = res.manifest["step"]
    every = 1
    if interval is not None:
        k = interval / h
        if interval <= 0 or abs(k - round(k)) > 1e-9 * max(1.0, k):
            raise ConfigError(f"--output-interval {interval} is not a positive multiple of the step {h}",
                              element="--output-interval")
        every = int(round(k))
    names = ["time"] + [n for n in cols if n != "time"]
    data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])[::every]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    header = ",".join(f'"{n}"' for n in names)
    np.savetxt(p, data, delimiter=",", header=header, comments="", fmt="%.17g")
