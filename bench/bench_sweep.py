"""Sweep executors: 16 runs of the S2 scenario (ssp/sweeps/s2_robustness.toml).

Measures, in one session, the wall time of the same sweep on a process pool with 1 and 2
workers and on a Dask LocalCluster (127.0.0.1) with 2 workers, and prints the ratios:

* speed-up 2 workers vs 1 (target >= 1.8x on 2 otherwise idle cores);
* Dask LocalCluster vs process pool, both 2 workers (target within 10 %).

The horizon is shortened (``--stop-time``, default 3 s of the 32 s path) so that the
whole benchmark takes a few minutes; per-run cost is ~2.6 ms per 1 ms step here. FMUs are
built before timing; worker start-up (spawn + imports + FMU load) is part of each time.
The tables of the three sweeps are checked to be identical (wall times aside).

    python bench/bench_sweep.py [--stop-time 3] [--runs 16] [--out bench/out/sweep]
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop-time", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=16, help="first N runs of the 16-run grid")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "sweep"))
    args = ap.parse_args()

    from mm_cosim.fmi.build import build_fmu
    from mm_cosim.sweep import load_spec, read_table, run_sweep

    spec = load_spec(ROOT / "ssp" / "sweeps" / "s2_robustness.toml")
    spec.stop_time = args.stop_time
    spec.plots = []
    pts = spec.points()[: args.runs]
    spec.points = lambda: pts  # type: ignore[method-assign]  # same runs for every executor
    for block in ("s2_trajectory", "adaptive_backstepping_controller", "jr2_3r_plant"):
        build_fmu(block)  # out of the timed region
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    cases = [("pool, 1 worker", dict(workers=1)), ("pool, 2 workers", dict(workers=2)),
             ("dask LocalCluster, 2 workers", dict(workers=2, scheduler="local"))]
    times, tables = {}, {}
    print(f"S2 sweep: {len(pts)} runs x {args.stop_time:g} s (h = 1 ms), {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} (other processes skew every ratio)", flush=True)
    for i, (name, kw) in enumerate(cases):
        t0 = time.perf_counter()
        res = run_sweep(spec, out / f"case{i}", **kw)
        times[name] = time.perf_counter() - t0
        tab = read_table(res.out_dir)
        tables[name] = {k: v for k, v in tab.items() if k != "wall_time_s"}
        runs = sum(tab["wall_time_s"])
        print(f"  {name:30s} {times[name]:7.1f} s wall  ({res.counts}, sum of run times {runs:.1f} s)", flush=True)
    first = next(iter(tables.values()))
    same = all(t == first for t in tables.values())
    t1, t2, td = times["pool, 1 worker"], times["pool, 2 workers"], times["dask LocalCluster, 2 workers"]
    print(f"speed-up 2 workers vs 1:        {t1 / t2:.2f}x  (target >= 1.8x)")
    print(f"Dask LocalCluster / pool (2 w): {td / t2:.3f}   (target within 10 %: 0.90..1.10)")
    print(f"tables identical across executors: {same}; load average now {os.getloadavg()[0]:.1f}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
