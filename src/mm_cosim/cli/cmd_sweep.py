"""``mm-cosim sweep SPEC.toml``: run a parameter sweep (see docs/sweeps.md)."""
from __future__ import annotations

import argparse
import sys

from ..errors import ConfigError
from .common import add_jobs, add_metrics, add_out, add_scheduler, add_stop_time_override, apply_stop_time, jobs_or_cpus


def register(sub) -> None:
    p = sub.add_parser("sweep", help="run a parameter sweep from a TOML spec",
                       description="Run every point of a sweep spec on a process pool or a Dask cluster; "
                                   "writes OUT/sweep.parquet, OUT/sweep_manifest.json and one result "
                                   "folder per run.")
    p.add_argument("spec", help="sweep spec (TOML), e.g. ssp/sweeps/s2_robustness.toml")
    add_out(p, help="sweep folder (default: the spec's sweep.out or runs/sweeps/NAME)")
    add_jobs(p, help="worker processes (default: number of CPUs); with --scheduler local, Dask workers")
    add_scheduler(p)
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep, keeping finished runs")
    p.add_argument("--retry-failed", action="store_true", help="with --resume: run failed/crashed runs again")
    p.add_argument("--overwrite", action="store_true", help="delete an existing sweep folder first")
    p.add_argument("--no-progress", action="store_true", help=argparse.SUPPRESS)  # older -q
    p.add_argument("--no-plots", action="store_true", help="skip the spec's [[plots]]")
    add_stop_time_override(p, "the spec's (e.g. for a quick look)")
    p.add_argument("--dry-run", action="store_true", help="validate the spec and list the runs, run nothing")
    add_metrics(p, help="end-of-sweep summary: brief (default: min/median/max of the main metrics), "
                        "full (every metric), or none (the status line only)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.dry_run:
        from ..sweep.executors import prestart

        prestart(args.scheduler)  # first: the workers' fork server imports while the spec loads
    from ..sweep import load_spec, run_sweep

    spec = apply_stop_time(load_spec(args.spec), args)
    if args.dry_run:
        pts = spec.points()
        print(f"{spec.name}: {len(pts)} runs of {spec.ssp} ({spec.sampling}, seed {spec.seed})")
        for i, pt in enumerate(pts):
            print(f"  run_{i:04d} " + " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                              for k, v in pt.items()))
        return 0
    if args.retry_failed and not args.resume:
        raise ConfigError("--retry-failed needs --resume", element="--retry-failed")
    res = run_sweep(spec, args.out, workers=jobs_or_cpus(args), scheduler=args.scheduler, resume=args.resume,
                    overwrite=args.overwrite, retry_failed=args.retry_failed,
                    progress=not (args.no_progress or args.quiet),
                    make_plots=not args.no_plots)
    if not args.quiet:
        print("\n".join(sweep_summary(spec, res, args.metrics)))
    bad = [r for r in res.rows if r["status"] in ("error", "crashed", "failed")]
    for r in bad[:5]:
        print(f"  {r['run_id']} {r['status']}: {r['error']}", file=sys.stderr)
    # failed runs are results (rows with their error), not a failure of the sweep
    return 0


def sweep_summary(spec, res, mode: str = "brief") -> list[str]:
    """The end-of-sweep lines: status counts and wall time, the metrics (``mode``), plots."""
    from .summary import ssp_metric_context, sweep_metric_lines

    counts = ", ".join(f"{n} {s}" for s, n in sorted(res.counts.items()))
    lines = [f"{res.out_dir}/sweep.parquet: {len(res.rows)} runs ({counts}); "
             f"{res.manifest.get('reused_runs', 0)} reused, wall {res.manifest['wall_time_s']:.1f} s"]
    if mode != "none":
        dirs = [res.out_dir / r["out_dir"] for r in res.rows if r.get("status") == "complete"][:1]
        specs, units = ssp_metric_context(spec.ssp, dirs)
        lines += sweep_metric_lines(res.rows, mode, preferred=tuple(p.metric for p in spec.plots if p.metric),
                                    specs=specs, units=units)
    lines += [f"  plot {res.out_dir / p}" for p in res.manifest.get("plots", [])]
    return lines
