"""Sweep executors: 16 runs of the S2 scenario (ssp/sweeps/s2_robustness.toml).

Measures, in one session, the wall time of the same sweep on a process pool with 1 and 2
workers and on a Dask LocalCluster (127.0.0.1) with 2 workers, and prints the ratios:

* speed-up 2 workers vs 1 (target >= 1.85x on 2 otherwise idle cores, issue 13);
* Dask LocalCluster vs process pool, both 2 workers (target within 5 %).

The time of a case is what a user waits for: from creating the executor (worker
start-up: spawn, imports, for Dask also importing ``distributed`` in the parent and
starting the scheduler) through ``run_sweep`` to closing the executor (workers exit and
free their FMUs). Runs are submitted right away, as ``mm-cosim sweep`` does, so worker
start-up overlaps the parent's preparation; ``--barrier`` waits for the workers first
(the earlier "after start-up" figure). Work the parent does once per process (imports,
the FMU registry, FMU builds) is done before the first case, so no case pays it for the
others.

Per case it prints: the phases (executor up, sweep, close), the per-run overhead (run
wall time minus the master's stepping loop, from each run's manifest: median, and the
first run of a worker, which loads the FMUs), the CPU time of the worker processes split
into per-run CPU (median, from ``sweep_worker`` in each run's manifest) and per-worker
fixed CPU (start-up + first-run loading + exit: the workers' total minus the runs') and
the parent's CPU. Because the 2 cores are shared, it also prints the speed-ups these CPU
times project for 2 free cores. Per-run CPU 2 workers vs 1 above 1 is contention between
the two workers (memory, caches, the host), not work the sweep adds.

The tables of the three sweeps are compared (wall times aside); with S2 they can differ in
the last bits between worker processes (first seen in the trajectory FMU's ``vel_d`` at
t = 1.001 s, for 1 vs 2 pool workers alike), so the largest relative difference is printed.
The demo-system test (tests/test_sweep.py) asserts bit-identical pool and Dask tables.
``--repeat N`` runs the three cases N times (interleaved) and reports medians (a later
Dask case is charged the parent's import of ``distributed`` measured in the first).

    python bench/bench_sweep.py [--stop-time 3] [--runs 16] [--repeat 1] [--barrier] [--no-reuse]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers, once they have exited
    return r.ru_utime + r.ru_stime


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def run_case(spec, out: Path, workers: int, scheduler: str | None, barrier: bool, reuse: bool) -> dict:
    from mm_cosim.sweep import read_table, run_sweep
    from mm_cosim.sweep.executors import make_executor

    c0, p0 = cpu_children(), time.process_time()
    t0 = time.perf_counter()
    t_import = 0.0
    if scheduler:  # the parent's import of distributed is part of a Dask sweep's cost
        import distributed  # noqa: F401

        t_import = time.perf_counter() - t0
    ex = make_executor(workers, scheduler)
    if barrier:
        ex.map(abs, range(workers))
    t1 = time.perf_counter()
    try:
        res = run_sweep(spec, out, executor=ex, reuse=reuse)
    finally:
        t2 = time.perf_counter()
        ex.close()
    t3 = time.perf_counter()
    cpu_w, cpu_p = cpu_children() - c0, time.process_time() - p0
    tab = read_table(res.out_dir)
    over, run_cpu, other, first, pids = [], [], [], {}, set()
    for rel, wall in zip(tab["out_dir"], tab["wall_time_s"]):
        man = json.loads((res.out_dir / rel / "manifest.json").read_text(encoding="utf-8"))
        w = man.get("sweep_worker") or {}
        o = wall - man["loop_time_s"]
        over.append(o)
        run_cpu.append(w.get("run_cpu_s", float("nan")))
        other.append(w.get("run_cpu_s", float("nan")) - w.get("run_thread_cpu_s", float("nan")))
        pid = w.get("pid")
        pids.add(pid)
        key = w.get("process_cpu_s", len(over))  # (code without sweep_worker: one "worker")
        if pid not in first or key < first[pid][0]:
            first[pid] = (key, o)
    n_w = max(len(pids), 1)
    return {"total": t3 - t0, "import": t_import, "up": t1 - t0, "sweep": t2 - t1, "close": t3 - t2,
            "counts": res.counts, "sum_runs": float(sum(tab["wall_time_s"])),
            "over_median": float(np.median(over)), "over_first": float(np.median([v[1] for v in first.values()])),
            "run_cpu": float(np.median(run_cpu)), "other_cpu": float(np.median(other)), "sum_run_cpu": float(np.nansum(run_cpu)),
            "cpu_w": cpu_w, "cpu_p": cpu_p, "fixed_cpu": (cpu_w - float(np.nansum(run_cpu))) / n_w,
            "n_workers_seen": len(pids), "table": tab, "load": os.getloadavg()[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop-time", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=16, help="first N runs of the 16-run grid")
    ap.add_argument("--repeat", type=int, default=1, help="run the three cases N times, report medians")
    ap.add_argument("--barrier", action="store_true", help="wait for the workers before submitting runs")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "sweep"))
    ap.add_argument("--no-reuse", action="store_true", help="load every run afresh (the old behaviour)")
    args = ap.parse_args()

    from mm_cosim.fmi.build import build_fmu
    from mm_cosim.sweep import load_spec
    from mm_cosim.sweep.engine import _versions, prebuild

    spec = load_spec(ROOT / "ssp" / "sweeps" / "s2_robustness.toml")
    spec.stop_time = args.stop_time
    spec.plots = []
    pts = spec.points()[: args.runs]
    spec.points = lambda: pts  # type: ignore[method-assign]  # same runs for every executor
    for block in ("s2_trajectory", "adaptive_backstepping_controller", "jr2_3r_plant"):
        build_fmu(block)  # out of the timed region
    prebuild(spec.ssp)  # the parent's once-per-process work (block registry, lxml), out of every case
    _versions()
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    cases = [("pool, 1 worker", 1, None), ("pool, 2 workers", 2, None),
             ("dask LocalCluster, 2 workers", 2, "local")]
    names = [c[0] for c in cases]
    print(f"S2 sweep: {len(pts)} runs x {args.stop_time:g} s (h = 1 ms), {os.cpu_count()} CPUs, "
          f"{'barrier' if args.barrier else 'start-up overlapped with the runs'}, "
          f"load average {os.getloadavg()[0]:.1f} (other processes skew every ratio)", flush=True)
    results: dict[str, list[dict]] = {n: [] for n in names}
    for rep in range(args.repeat):
        for i, (name, workers, sched) in enumerate(cases):
            r = run_case(spec, out / f"r{rep}_case{i}", workers, sched, args.barrier, not args.no_reuse)
            results[name].append(r)
            print(f"  {name:30s} {r['total']:6.2f} s total (executor up {r['up']:.2f}"
                  + (f", of which importing distributed {r['import']:.2f}" if sched else "")
                  + f", sweep {r['sweep']:.2f}, close {r['close']:.2f}) {r['counts']}; per-run overhead "
                  f"median {1e3 * r['over_median']:.0f} ms, first run of a worker {1e3 * r['over_first']:.0f} ms; "
                  f"CPU: per run {r['run_cpu']:.3f} s (other threads {1e3 * r['other_cpu']:.0f} ms), fixed per worker {r['fixed_cpu']:.2f} s "
                  f"({r['n_workers_seen']} seen), workers {r['cpu_w']:.1f} s, parent {r['cpu_p']:.2f} s; "
                  f"load {r['load']:.1f}", flush=True)

    dask = results[names[2]]
    for r in dask[1:]:  # later repeats find distributed imported: charge them the first import
        r["total"] += dask[0]["import"] - r["import"]

    def med(name: str, key: str) -> float:
        return float(np.median([r[key] for r in results[name]]))

    t1, t2, td = (med(n, "total") for n in names)
    print(f"total{' (median of %d)' % args.repeat if args.repeat > 1 else ''}: speed-up 2 workers vs 1 "
          f"{t1 / t2:.2f}x (target >= 1.85x); Dask / pool (2 workers) {td / t2:.3f} (target 0.95..1.05); {load()}")
    s1, s2, sd = (med(n, "sweep") for n in names)
    print(f"sweep phase only (executor up and close left out): speed-up {s1 / s2:.2f}x; Dask / pool {sd / s2:.3f}")
    # less load-dependent view: on n free cores the n workers share the runs, so the wall time
    # would be about fixed CPU per worker + runs' CPU / n + the parent's CPU (serial part)
    proj = {n: med(n, "fixed_cpu") + med(n, "sum_run_cpu") / w + med(n, "cpu_p") for n, w, _ in cases}
    print(f"projected on 2 free cores from CPU time: speed-up 2 workers vs 1 {proj[names[0]] / proj[names[1]]:.2f}x; "
          f"Dask / pool {proj[names[2]] / proj[names[1]]:.3f}; per-run CPU 2 workers vs 1 "
          f"{med(names[1], 'run_cpu') / med(names[0], 'run_cpu'):.3f}x (contention), fixed CPU per worker "
          f"{med(names[0], 'fixed_cpu'):.2f} / {med(names[1], 'fixed_cpu'):.2f} / {med(names[2], 'fixed_cpu'):.2f} s")
    first = results[names[0]][0]["table"]
    exact, worst = True, 0.0
    for rs in results.values():
        for r in rs:
            for k, v in r["table"].items():
                if k == "wall_time_s" or v == first[k]:
                    continue
                exact = False
                if k.startswith("metric:"):
                    a, b = np.array(first[k], dtype=float), np.array(v, dtype=float)
                    worst = max(worst, float(np.nanmax(np.abs(a - b) / np.maximum(np.abs(a), 1e-300))))
    print(f"tables identical across executors: {exact}"
          + ("" if exact else f" (largest relative metric difference {worst:.1e})") + f"; {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
