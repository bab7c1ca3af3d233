"""``mm-cosim tune SPEC.toml``: gain tuning by differential evolution (see docs/sweeps.md)."""
from __future__ import annotations

import argparse

from .common import add_jobs, add_metrics, add_out, add_scheduler, add_stop_time_override, apply_stop_time, jobs_or_cpus


def register(sub) -> None:
    p = sub.add_parser("tune", help="tune bounded gains by differential evolution",
                       description="Minimise a run metric over bounded gains with scipy's differential "
                                   "evolution, evaluating each population in parallel; writes OUT/tune.json, "
                                   "OUT/evals.parquet and OUT/best.ssv (use it with mm-cosim run --ssv).")
    p.add_argument("spec", help="tune spec (TOML), e.g. ssp/sweeps/tune_demo_pid.toml")
    add_out(p, help="output folder (default: the spec's tune.out or runs/tune/NAME)")
    add_jobs(p, help="worker processes (default: number of CPUs)")
    add_scheduler(p)
    add_stop_time_override(p)
    add_metrics(p, help="end-of-tune summary: brief (default: the best gains), full (and every metric "
                        "of the best run), or none (the objective and the files written)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import warnings

    from ..sweep.executors import prestart

    prestart(args.scheduler)  # first: the workers' fork server imports while the spec loads
    from ..sweep.tune import load_tune_spec, run_tune

    spec = apply_stop_time(load_tune_spec(args.spec), args)
    res = run_tune(spec, args.out, workers=jobs_or_cpus(args), scheduler=args.scheduler, progress=not args.quiet)
    for b in res.get("at_bound", []):
        warnings.warn(f"{b['gain']} = {b['value']:.6g} is at its {b['bound']} bound {b['bounds']}: "
                      "the optimum may lie outside, widen the bounds", stacklevel=1)
    if not args.quiet:
        print("\n".join(tune_summary(spec, res, args.metrics)))
    return 0


def tune_summary(spec, res: dict, mode: str = "brief") -> list[str]:
    """The end-of-tune lines: the objective, the best gains (``brief``), every metric of the
    best evaluation (``full``), the files written and the command that reproduces the best."""
    lines = [f"{spec.metric}: {res['baseline_metric']:.6g} (start) -> {res['best_metric']:.6g} (best) "
             f"in {res['evaluations']} evaluations, wall {res['wall_time_s']:.1f} s"]
    if mode != "none":
        lines.append("best gains: " + ", ".join(f"{k} = {v:.6g}" for k, v in res["best_gains"].items()))
    if mode == "full":
        lines += _best_run_lines(spec, res)
    lines.append(f"wrote {res['best_ssv']} and {res['best_toml']} (tuned at stop time {res['stop_time']} s, "
                 f"step {res['step']} s); reproduce with:\n  {res['run_command']}")
    return lines


def _best_run_lines(spec, res: dict) -> list[str]:
    from pathlib import Path

    from ..sweep import read_table
    from ..sweep.tune import score
    from .summary import metric_value_lines, ssp_metric_context

    table = Path(res["best_toml"]).parent / "evals.parquet"
    if not table.is_file():
        return []
    cols = read_table(table)
    rows = [dict(zip(cols, vals)) for vals in zip(*cols.values())]
    best = min(rows, key=lambda r: score(r, spec.metric), default=None)
    if best is None:
        return []
    specs, units = ssp_metric_context(spec.ssp)
    flat = {k[len("metric:"):]: v for k, v in best.items() if k.startswith("metric:") and v == v}
    return [f"best run ({best['run_id']}) metrics:"] + metric_value_lines(flat, specs=specs, units=units)
