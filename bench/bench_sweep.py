"""Sweep executors: 16 runs of the S2 scenario (ssp/sweeps/s2_robustness.toml).

Measures, in one session, the wall time of the same sweep on a process pool with 1 and 2
workers and on a Dask LocalCluster (127.0.0.1) with 2 workers, and prints the ratios:

* speed-up 2 workers vs 1 (target >= 1.85x on 2 otherwise idle cores, issue 13);
* Dask LocalCluster vs process pool, both 2 workers (target within 5 %);
* the per-run overhead (run wall time minus the master's stepping loop, median over the
  runs, from each run's manifest): workers keep their FMU instances between runs
  (``mm_cosim.sweep.runner``: fmi2Reset + start values), so this is load/instantiate for
  the first run of each worker only; ``--no-reuse`` measures the old reload per run.

The horizon is shortened (``--stop-time``, default 3 s of the 32 s path) so that the
whole benchmark takes a few minutes; per-run cost is ~2.6 ms per 1 ms step here. FMUs are
built before timing; worker start-up (spawn + imports + FMU load) is part of each time.
Because the 2 cores are shared, it also prints the CPU time of the worker processes and of
the parent per case, and the speed-ups these project for 2 free cores (work that grows
with the worker count, e.g. a per-worker warm-up, shows as worker CPU 2 vs 1 above 1).
The tables of the three sweeps are compared (wall times aside); with S2 they can differ in
the last bits between worker processes (first seen in the trajectory FMU's ``vel_d`` at
t = 1.001 s, for 1 vs 2 pool workers alike), so the largest relative difference is printed.
The demo-system test (tests/test_sweep.py) asserts bit-identical pool and Dask tables.

    python bench/bench_sweep.py [--stop-time 3] [--runs 16] [--out bench/out/sweep] [--no-reuse]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop-time", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=16, help="first N runs of the 16-run grid")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "sweep"))
    ap.add_argument("--no-reuse", action="store_true", help="load every run afresh (the old behaviour)")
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
    from mm_cosim.sweep.executors import make_executor

    import resource

    def cpu_children() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers, once they have exited
        return r.ru_utime + r.ru_stime

    times, exec_times, tables, cpu_w, cpu_p = {}, {}, {}, {}, {}
    print(f"S2 sweep: {len(pts)} runs x {args.stop_time:g} s (h = 1 ms), {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} (other processes skew every ratio)", flush=True)
    for i, (name, kw) in enumerate(cases):
        c0, p0 = cpu_children(), time.process_time()
        t0 = time.perf_counter()
        ex = make_executor(kw["workers"], kw.get("scheduler"))
        ex.map(abs, range(kw["workers"]))  # worker processes up (start-up is in the total only)
        t1 = time.perf_counter()
        try:
            res = run_sweep(spec, out / f"case{i}", executor=ex, reuse=not args.no_reuse)
        finally:
            t2 = time.perf_counter()
            ex.close()
        times[name], exec_times[name] = time.perf_counter() - t0, t2 - t1
        cpu_w[name], cpu_p[name] = cpu_children() - c0, time.process_time() - p0
        tab = read_table(res.out_dir)
        tables[name] = tab
        runs = sum(tab["wall_time_s"])
        over = []
        for rel, wall in zip(tab["out_dir"], tab["wall_time_s"]):
            man = json.loads((res.out_dir / rel / "manifest.json").read_text(encoding="utf-8"))
            over.append(wall - man["loop_time_s"])
        print(f"  {name:30s} {times[name]:7.1f} s wall, {exec_times[name]:7.1f} s after start-up  "
              f"({res.counts}, sum of run times {runs:.1f} s, per-run overhead median "
              f"{1e3 * float(np.median(over)):.0f} ms, first run {1e3 * over[0]:.0f} ms)", flush=True)
    names = [c[0] for c in cases]
    for label, t in (("total", times), ("after executor start-up", exec_times)):
        print(f"{label}: speed-up 2 workers vs 1 {t[names[0]] / t[names[1]]:.2f}x (target >= 1.85x); "
              f"Dask / pool (2 workers) {t[names[2]] / t[names[1]]:.3f} (target 0.95..1.05)")
    # less load-dependent view: CPU seconds of the worker processes (and of the parent). On n
    # free cores the n workers share the work, so the wall time would be about
    # max(workers' CPU / n, ...) + the parent's serial part: the projected speed-up compares
    # (worker CPU + parent CPU) of 1 worker with (worker CPU / 2 + parent CPU) of 2.
    for name in names:
        print(f"  CPU {name:30s} workers {cpu_w[name]:6.1f} s, parent {cpu_p[name]:5.1f} s")
    w1, w2, wd = (cpu_w[n] for n in names)
    p1, p2, pd = (cpu_p[n] for n in names)
    if w1 > 0 and w2 > 0:
        print(f"projected on 2 free cores (from CPU time; contention inflates CPU time too): speed-up 2 workers vs 1 "
              f"{(w1 + p1) / (w2 / 2 + p2):.2f}x; Dask / pool {(wd / 2 + pd) / (w2 / 2 + p2):.3f}"
              f" (worker CPU 2 vs 1: {w2 / w1:.3f}x)")
    first = tables[names[0]]
    exact, worst = True, 0.0
    for tab in tables.values():
        for k, v in tab.items():
            if k == "wall_time_s":
                continue
            if v != first[k]:
                exact = False
                if k.startswith("metric:"):
                    a, b = np.array(first[k], dtype=float), np.array(v, dtype=float)
                    worst = max(worst, float(np.nanmax(np.abs(a - b) / np.maximum(np.abs(a), 1e-300))))
    print(f"tables identical across executors: {exact}"
          + ("" if exact else f" (largest relative metric difference {worst:.1e})")
          + f"; load average now {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
