"""``mm-cosim tune SPEC.toml``: gain tuning by differential evolution (see docs/sweeps.md)."""
from __future__ import annotations

import argparse

from .common import add_jobs, add_out


def register(sub) -> None:
    p = sub.add_parser("tune", help="tune bounded gains by differential evolution",
                       description="Minimise a run metric over bounded gains with scipy's differential "
                                   "evolution, evaluating each population in parallel; writes OUT/tune.json, "
                                   "OUT/evals.parquet and OUT/best.ssv (use it with mm-cosim run --ssv).")
    p.add_argument("spec", help="tune spec (TOML), e.g. ssp/sweeps/tune_demo_pid.toml")
    add_out(p, help="output folder (default: the spec's tune.out or runs/tune/NAME)")
    add_jobs(p, help="worker processes (default: number of CPUs)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler address, or 'local' for a LocalCluster on 127.0.0.1")
    p.add_argument("--stop-time", type=float, metavar="S", help="override the spec's stop time (s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    from ..sweep.tune import load_tune_spec, run_tune

    import sys

    from ..errors import ConfigError

    spec = load_tune_spec(args.spec)
    if args.stop_time is not None:
        if not args.stop_time > 0:
            raise ConfigError(f"--stop-time must be > 0, got {args.stop_time}", element="--stop-time")
        spec.stop_time = args.stop_time
    workers = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    res = run_tune(spec, args.out, workers=workers, scheduler=args.scheduler, progress=not args.quiet)
    gains = ", ".join(f"{k}={v:.6g}" for k, v in res["best_gains"].items())
    print(f"{spec.metric}: {res['baseline_metric']:.6g} (start) -> {res['best_metric']:.6g} (best) "
          f"in {res['evaluations']} evaluations; best gains {gains}")
    for b in res.get("at_bound", []):
        print(f"warning: {b['gain']} = {b['value']:.6g} is at its {b['bound']} bound "
              f"{b['bounds']}: the optimum may lie outside, widen the bounds", file=sys.stderr)
    print(f"wrote {res['best_ssv']} and {res['best_toml']} (tuned at stop time {res['stop_time']} s, "
          f"step {res['step']} s); reproduce with:\n  {res['run_command']}")
    return 0
