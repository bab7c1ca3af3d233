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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    from ..sweep.tune import load_tune_spec, run_tune

    spec = load_tune_spec(args.spec)
    workers = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    res = run_tune(spec, args.out, workers=workers, scheduler=args.scheduler, progress=not args.quiet)
    gains = ", ".join(f"{k}={v:.6g}" for k, v in res["best_gains"].items())
    print(f"{spec.metric}: {res['baseline_metric']:.6g} (start) -> {res['best_metric']:.6g} (best) "
          f"in {res['evaluations']} evaluations; best gains {gains}")
    print(f"wrote {res['best_ssv']}")
    return 0
