"""Sweep executors: 16 runs of the S2 scenario (ssp/sweeps/s2_robustness.toml).

Measures, in one session, the wall time of the same sweep on a process pool with 1 and 2
workers and on a Dask LocalCluster (127.0.0.1) with 2 workers, and prints the ratios:

* speed-up 2 workers vs 1 (target >= 1.85x on 2 otherwise idle cores, issue 13);
* Dask LocalCluster vs process pool, both 2 workers (target within 5 %).

Each case runs in a fresh Python process (``--case``, started by this script), as
``mm-cosim sweep`` does: the fork server, worker start-up and every parent-side import
(e.g. ``distributed`` for Dask) are paid by the case that needs them, never inherited from
an earlier case. The process first does what a parent does once per process before a
sweep (imports of mm_cosim, FMU builds, the block registry) and then times what a user
waits for: from creating the executor (fork server start and preload, or spawned
workers' imports; for Dask also importing ``distributed`` and starting the scheduler and
nannies) through ``run_sweep`` to closing the executor (workers exit and free their FMUs).
Runs are submitted right away, as ``mm-cosim sweep`` does, so worker start-up overlaps the
parent's preparation; ``--barrier`` waits for the workers first.

Per case it prints: start-up (executor created -> first run starts), the runs' span
(first run starts -> last run ends, from ``sweep_worker`` in each run's manifest: the
"sweep phase"), the tail (-> executor closed), the per-run overhead (run wall time minus
the master's stepping loop: median, and the first run of a worker), the CPU time of the
worker processes (with the fork server's) split into per-run CPU (median) and per-worker
fixed CPU (start-up + first-run loading + exit: the workers' total minus the runs') and
the parent's CPU. Because the 2 cores are shared, it also prints the speed-ups these CPU
times project for 2 free cores. Per-run CPU 2 workers vs 1 above 1 is contention between
the two workers (memory, caches, the host), not work the sweep adds.

Before and after the cases it prints what the host gives two CPU-bound processes
(:func:`host_capacity`: a pure-Python loop alone and two copies at once, 2.0 on two free
cores): on a VM whose vCPUs run at different speeds, no sweep scales beyond it.

It then prints each case's phase timeline (s from the executor's creation, with the CPU
time of the process by then: the parent's phases from ``run_sweep(timeline=...)``, the
fork server's preload end, each worker's fork and first run, the last run, the table and
the close) and the serial critical path from CPU times (the longer of the fork server's
preload and the parent's work before the runs, each worker's own start-up, the runs over
the workers, the parent's tail): the ratios it gives are what 2 free cores would show,
less the Dask workers' registration latency.

``--runs N`` with N > 16 runs a ceil(sqrt(N))^2 grid over the same ranges (e.g. ``--runs 100``,
a user's robustness sweep: an extra figure; the default workload stays 16 runs).

``--running-cluster`` adds two cases: a Dask cluster of 2 workers started before the clock
(``dask scheduler`` + ``dask worker --nworkers 2 --nthreads 1 --preload
mm_cosim.sweep.preload``, see :class:`RunningCluster`), timing what ``mm-cosim sweep
--scheduler ADDRESS`` costs a user whose cluster already runs: importing ``distributed``,
connecting, the sweep and closing the client. In the first, the sweep is the cluster's
first (each worker's first run loads the system and extracts its FMUs); in the second
("warm"), a 4-run sweep of the same system ran before, from another process, so the
workers hold the FMU instances already, as for a user's later sweeps.

``--cli`` times ``mm-cosim sweep`` itself instead, from process start to exit (the
command's own imports, spec and summary included, no plots), -j 1, -j 2 and
``--scheduler local -j 2``: what a user waits for at the shell.

``--compare-spawn`` runs the three cases also with spawned workers (the start method
before the fork server), interleaved, for a before/after in the same session. The tables
of all sweeps are compared (wall times aside); the largest relative metric difference is
printed when they differ. ``--repeat N`` runs the cases N times (interleaved), medians.

    python bench/bench_sweep.py [--stop-time 3] [--runs 16] [--repeat 1] [--barrier] [--no-reuse] [--compare-spawn]
                                [--running-cluster]
    python bench/bench_sweep.py --cli [--repeat N]   # `mm-cosim sweep` end to end, as a user runs it
    python bench/bench_sweep.py --runs 100      # extra figure: a 100-run sweep
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers (and fork server), once they have exited
    return r.ru_utime + r.ru_stime


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def _burn(n: int = 3_000_000) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t0


def host_capacity(pairs: int = 5) -> tuple[float, float, float]:
    """What this host gives two CPU-bound processes: a pure-Python loop alone, then two
    copies at once in two processes, ``pairs`` times; (median throughput of two relative to
    one, its min, its max). 2.0 on two free cores; a VM whose second vCPU is slower, or
    shared with the host's other guests, gives less, and then no sweep can scale to 2x."""
    import multiprocessing as mp

    ratios = []
    with mp.get_context("fork").Pool(2) as pool:
        pool.map(abs, range(2))  # started
        for _ in range(pairs):
            one = _burn()
            t0 = time.perf_counter()
            pool.map(_burn, [3_000_000, 3_000_000], chunksize=1)
            ratios.append(2 * one / (time.perf_counter() - t0))
    return float(np.median(ratios)), min(ratios), max(ratios)


def tree_cpu(pid: int) -> float:
    """CPU time (user + system, s) of process ``pid`` and all its descendants now (Linux
    ``/proc``): the running cluster's processes are not this process's reaped children."""
    kids: dict[int, list[int]] = {}
    cpu: dict[int, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            f = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(f[1]), []).append(int(d))
        cpu[int(d)] = (int(f[11]) + int(f[12])) / tick
    total, todo = 0.0, [pid]
    while todo:
        q = todo.pop()
        total += cpu.get(q, 0.0)
        todo += kids.get(q, [])
    return total


class RunningCluster:
    """A Dask cluster started before the clock, as a user with a cluster of their own runs
    it (docs/sweeps.md): ``dask scheduler`` and ``dask worker --nworkers N --nthreads 1
    --preload mm_cosim.sweep.preload`` on 127.0.0.1, in their own processes, with the
    settings of our LocalCluster (:data:`~mm_cosim.sweep.executors.LOCAL_DASK_CONFIG`, as
    ``DASK_*`` variables) and one BLAS thread. This process does not import ``distributed``
    for it: a helper process waits until the N workers are registered."""

    def __init__(self, n: int, folder: Path):
        from mm_cosim.sweep.executors import LOCAL_DASK_CONFIG, WORKER_ENV

        folder.mkdir(parents=True, exist_ok=True)
        sf = folder / "scheduler.json"
        sf.unlink(missing_ok=True)
        env = {**WORKER_ENV, **os.environ}
        for k, v in LOCAL_DASK_CONFIG.items():
            env.setdefault("DASK_" + k.upper().replace(".", "__").replace("-", "_"), str(v))
        self.log = open(folder / "cluster.log", "w")
        common = dict(env=env, stdout=self.log, stderr=subprocess.STDOUT, cwd=str(folder))
        self.procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                        "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)], **common)]
        for _ in range(600):
            if sf.is_file() and sf.stat().st_size:
                break
            time.sleep(0.1)
        self.procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sf),
                                            "--nworkers", str(n), "--nthreads", "1", "--no-dashboard",
                                            "--host", "127.0.0.1", "--preload", "mm_cosim.sweep.preload"], **common))
        subprocess.run([sys.executable, "-c", "import sys; from distributed import Client; "
                        "c = Client(scheduler_file=sys.argv[1], timeout=60); "
                        "c.wait_for_workers(int(sys.argv[2]), timeout=120); c.close()", str(sf), str(n)],
                       check=True, timeout=240, env=env)
        self.address = json.loads(sf.read_text())["address"]
        self.workers_pid = self.procs[1].pid
        self.env = env

    def warm(self, args, folder: Path) -> None:
        """One short sweep of the same system on the cluster, from another process (which pays
        its own import of ``distributed``): the workers keep the FMU instances it loads
        (:func:`mm_cosim.sweep.runner.kept_units`), as they do for a user's later sweeps."""
        subprocess.run([sys.executable, __file__, "--stop-time", str(args.stop_time), "--runs", "4",
                        "--case-warm", self.address, "--case-out", str(folder)],
                       check=True, timeout=600, env=self.env, capture_output=True)

    def close(self) -> None:
        for p in reversed(self.procs):  # workers first (they leave the scheduler), then the scheduler
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.log.close()


def _spec(stop_time: float, runs: int):
    from mm_cosim.sweep import load_spec

    spec = load_spec(ROOT / "ssp" / "sweeps" / "s2_robustness.toml")
    spec.stop_time = stop_time
    spec.plots = []
    pts = spec.points()[:runs]
    if runs > len(pts):
        # a bigger robustness map (--runs 100: a user's sweep): a k x k grid over the same
        # payload and uncertainty ranges, the first ``runs`` points
        import math

        k = math.ceil(math.sqrt(runs))
        lo_hi = {p.key: (min(p.values), max(p.values)) for p in spec.parameters}
        (ka, (a0, a1)), (kb, (b0, b1)) = lo_hi.items()
        pts = [{ka: float(a), kb: float(b)} for a in np.linspace(a0, a1, k) for b in np.linspace(b0, b1, k)][:runs]
    spec.points = lambda: pts  # type: ignore[method-assign]  # same runs for every executor
    return spec


def run_case(args) -> dict:
    """One case, in this (fresh) process; returns its figures (the table is read by the caller)."""
    from mm_cosim.fmi.build import build_fmu
    from mm_cosim.sweep import read_table, run_sweep
    from mm_cosim.sweep.engine import _versions, prebuild
    from mm_cosim.sweep.executors import make_executor

    assert "distributed" not in sys.modules  # a Dask case pays its import below
    spec = _spec(args.stop_time, args.runs)
    for block in ("s2_trajectory", "adaptive_backstepping_controller", "jr2_3r_plant"):
        build_fmu(block)  # out of the timed region
    prebuild(spec.ssp)  # the parent's once-per-process work (block registry, lxml)
    _versions()
    out = Path(args.case_out)
    cluster, scheduler = None, args.case_scheduler
    if scheduler in ("running", "warm"):  # started before the clock: its start-up is not what this case times
        cluster = RunningCluster(args.case_workers, out.parent / (out.name + "_cluster"))
        if scheduler == "warm":
            cluster.warm(args, out.parent / (out.name + "_warm"))
        scheduler = cluster.address
    c0, p0 = cpu_children(), time.process_time()
    cw0 = tree_cpu(cluster.workers_pid) if cluster else 0.0
    e0, t0 = time.time(), time.perf_counter()
    tl: dict = {}
    ex = make_executor(args.case_workers, scheduler, args.case_start)
    tl["executor"] = (time.time(), time.process_time())
    if args.barrier:
        ex.map(abs, range(args.case_workers))
    t1 = time.perf_counter()
    try:
        res = run_sweep(spec, out, executor=ex, reuse=not args.no_reuse, timeline=tl)
    finally:
        t2 = time.perf_counter()
        tl["returned"] = (time.time(), time.process_time())
        ex.close()
    t3 = time.perf_counter()
    cpu_p = time.process_time() - p0
    tl["closed"] = (time.time(), time.process_time())
    if cluster is not None:  # the workers' CPU while this case ran (they keep running)
        cpu_w = tree_cpu(cluster.workers_pid) - cw0
        cluster.close()
    else:
        if args.case_start == "forkserver":
            # bench only (private API): stop the fork server now so that its CPU time and that
            # of the workers it forked (and reaped) reach this process's RUSAGE_CHILDREN
            from multiprocessing import forkserver

            forkserver._forkserver._stop()
        cpu_w = cpu_children() - c0
    tab = read_table(res.out_dir)
    over, run_cpu, other, first, pids, starts, ends, upto = [], [], [], {}, set(), [], [], {}
    wk: dict = {}  # pid -> [process started, first run starts, last run ends]
    pre = None
    for rel, wall in zip(tab["out_dir"], tab["wall_time_s"]):
        man = json.loads((res.out_dir / rel / "manifest.json").read_text(encoding="utf-8"))
        w = man.get("sweep_worker") or {}
        o = wall - man["loop_time_s"]
        over.append(o)
        run_cpu.append(w.get("run_cpu_s", float("nan")))
        other.append(w.get("run_cpu_s", float("nan")) - w.get("run_thread_cpu_s", float("nan")))
        starts.append(w.get("started", float("nan")))
        ends.append(w.get("ended", float("nan")))
        pid = w.get("pid")
        pids.add(pid)
        pre = w.get("preloaded") or pre
        ps = w.get("process_started") or float("nan")
        got = wk.setdefault(pid, [ps - e0, np.inf, -np.inf])
        got[1], got[2] = min(got[1], w["started"] - e0), max(got[2], w["ended"] - e0)
        upto[pid] = max(upto.get(pid, 0.0), w.get("process_cpu_s", 0.0))  # the worker's CPU until its last run ended
        key = w.get("process_cpu_s", len(over))
        if pid not in first or key < first[pid][0]:
            first[pid] = (key, o)
    n_w = max(len(pids), 1)
    if cluster is not None:  # its workers' process CPU includes their start before the clock
        pre, upto = None, {}
    first_start, last_end = float(np.nanmin(starts)) - e0, float(np.nanmax(ends)) - e0
    return {"total": t3 - t0, "up": t1 - t0, "call": t2 - t1, "close": t3 - t2,
            "start": first_start, "sweep": last_end - first_start, "tail": (t3 - t0) - last_end,
            "counts": res.counts, "sum_runs": float(sum(tab["wall_time_s"])),
            "over_median": float(np.median(over)), "over_first": float(np.median([v[1] for v in first.values()])),
            "run_cpu": float(np.median(run_cpu)), "other_cpu": float(np.median(other)),
            "sum_run_cpu": float(np.nansum(run_cpu)), "cpu_w": cpu_w, "cpu_p": cpu_p,
            "fixed_cpu": (cpu_w - float(np.nansum(run_cpu))) / n_w, "n_workers_seen": len(pids),
            # fork server (its preload) and the workers' exits: what the workers' own CPU until
            # their last run does not hold; the workers' own start-up + first-run extra per worker
            "server_cpu": cpu_w - sum(upto.values()) if upto else float("nan"),
            "own_fixed_cpu": (sum(upto.values()) - float(np.nansum(run_cpu))) / n_w if upto else float("nan"),
            "load": os.getloadavg()[0],
            # phase timeline, s from the executor's creation: parent marks (wall, parent CPU),
            # the fork server's preload end (wall, the server's CPU by then), per worker
            "timeline": {k: [v[0] - e0, v[1] - p0] for k, v in tl.items()},
            "preload": None if not pre else [pre["ended"] - e0, pre["cpu"]],
            "workers": sorted(wk.values(), key=lambda v: v[1])}


def spawn_case(args, out: Path, workers: int, scheduler: str | None, start: str) -> dict:
    cmd = [sys.executable, __file__, "--stop-time", str(args.stop_time), "--runs", str(args.runs),
           "--case-out", str(out), "--case-workers", str(workers), "--case-start", start]
    if scheduler:
        cmd += ["--case-scheduler", scheduler]
    if args.barrier:
        cmd.append("--barrier")
    if args.no_reuse:
        cmd.append("--no-reuse")
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=str(out.parent))
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("CASE ")]
    if p.returncode or not lines:
        raise RuntimeError(f"case {cmd} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    r = json.loads(lines[-1][5:])
    from mm_cosim.sweep import read_table

    r["table"] = read_table(out)
    return r


PARENT_PHASES = (("executor", "executor made"), ("manifest", "manifest"), ("prebuilt", "FMUs prebuilt"),
                 ("fmus_found", "system loaded"), ("fmus_extracted", "FMUs extracted"), ("submitted", "runs submitted"))
TAIL_PHASES = (("last_result", "last row in"), ("table", "table written"), ("returned", "run_sweep returned"),
               ("closed", "executor closed"))


def timeline(r: dict) -> list[tuple[str, float, float | None]]:
    """(phase, wall s from the executor's creation, CPU s of the process it belongs to by
    then or None) of one case, in time order of the parts that are serial in the sweep."""
    tl = r["timeline"]
    out = [(lbl, *tl[k]) for k, lbl in PARENT_PHASES if k in tl]
    if r.get("preload"):
        out.append(("fork server preloaded (its CPU)", *r["preload"]))
    for i, (ps, first, last) in enumerate(r["workers"]):
        out.append((f"worker {i + 1} process started", ps, None))
        out.append((f"worker {i + 1} first run starts", first, None))
    out.append(("last run ends", max(w[2] for w in r["workers"]), None))
    out += [(lbl, *tl[k]) for k, lbl in TAIL_PHASES if k in tl]
    return out


def print_timeline(name: str, rs: list[dict]) -> None:
    """Median of each phase over the repeats; parent CPU in brackets."""
    rows = [timeline(r) for r in rs]
    print(f"  timeline {name} (s from the executor's creation, median of {len(rs)}; [CPU s of the parent, "
          f"or of the fork server for its preload, by then]):")
    for i, (lbl, _, cpu) in enumerate(rows[0]):
        if any(len(t) <= i or t[i][0] != lbl for t in rows):
            continue
        w = float(np.median([t[i][1] for t in rows]))
        c = "" if cpu is None else f" [{float(np.median([t[i][2] for t in rows])):.2f}]"
        print(f"    {w:6.2f}{c:8s} {lbl}")


def cli_cases(args) -> int:
    """``--cli``: the sweep as a user runs it, ``mm-cosim sweep`` from process start to exit
    (interpreter start, imports, spec, FMU checks, executor, runs, table, summary; no plots),
    with 1 and 2 pool workers and a Dask LocalCluster of 2, interleaved ``--repeat`` times."""
    import shutil as _sh

    exe = _sh.which("mm-cosim", path=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    if exe is None:
        raise SystemExit("mm-cosim is not on PATH (pip install -e .)")
    spec = ROOT / "ssp" / "sweeps" / "s2_robustness.toml"
    cases = [("mm-cosim sweep -j 1", ["-j", "1"]), ("mm-cosim sweep -j 2", ["-j", "2"]),
             ("mm-cosim sweep -j 2 --scheduler local", ["-j", "2", "--scheduler", "local"])]
    out = Path(args.out) / "cli"
    if out.exists():
        shutil.rmtree(out)
    print(f"mm-cosim sweep {spec.relative_to(ROOT)} --stop-time {args.stop_time:g} --no-plots (16 runs), each "
          f"command from process start to exit, {os.cpu_count()} CPUs, {load()}", flush=True)
    got: dict[str, list[float]] = {n: [] for n, _ in cases}
    for rep in range(args.repeat):
        for i, (name, extra) in enumerate(cases):
            d = out / f"r{rep}_c{i}"
            t0 = time.perf_counter()
            p = subprocess.run([exe, "sweep", str(spec), *extra, "--stop-time", str(args.stop_time), "--no-plots",
                                "--no-progress", "--metrics", "none", "-o", str(d)], capture_output=True, text=True)
            dt = time.perf_counter() - t0
            if p.returncode:
                raise RuntimeError(f"{name} exited {p.returncode}:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
            got[name].append(dt)
            print(f"  {name:40s} {dt:6.2f} s; {load()}", flush=True)
    m = {n: float(np.median(v)) for n, v in got.items()}
    n1, n2, nd = (c[0] for c in cases)
    print(f"[cli] median of {args.repeat}: {m[n1]:.2f} / {m[n2]:.2f} / {m[nd]:.2f} s; speed-up 2 workers vs 1 "
          f"{m[n1] / m[n2]:.2f}x; Dask / pool {m[nd] / m[n2]:.3f}; {load()}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stop-time", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=16,
                    help="first N runs of the 16-run grid (N > 16: a ceil(sqrt(N))^2 grid over the same ranges)")
    ap.add_argument("--repeat", type=int, default=1, help="run the cases N times, report medians")
    ap.add_argument("--barrier", action="store_true", help="wait for the workers before submitting runs")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "sweep"))
    ap.add_argument("--no-reuse", action="store_true", help="load every run afresh (the old behaviour)")
    ap.add_argument("--compare-spawn", action="store_true", help="also run every case with spawned workers")
    ap.add_argument("--running-cluster", action="store_true",
                    help="also a Dask cluster started before the clock (mm-cosim sweep --scheduler ADDRESS)")
    ap.add_argument("--case-out", help=argparse.SUPPRESS)  # internal: run one case in this process
    ap.add_argument("--case-workers", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--case-scheduler", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--case-start", default="forkserver", help=argparse.SUPPRESS)
    ap.add_argument("--cli", action="store_true",
                    help="time `mm-cosim sweep` end to end instead (process start to exit), -j 1, -j 2, --scheduler local")
    ap.add_argument("--case-warm", default=None, help=argparse.SUPPRESS)  # internal: a warm-up sweep on ADDRESS
    args = ap.parse_args()
    if args.cli:
        return cli_cases(args)
    if args.case_warm:
        from mm_cosim.sweep import run_sweep
        from mm_cosim.sweep.executors import make_executor

        with make_executor(2, args.case_warm) as ex:
            run_sweep(_spec(args.stop_time, args.runs), Path(args.case_out), executor=ex)
        return 0
    if args.case_out:
        print("CASE " + json.dumps(run_case(args)), flush=True)
        return 0

    from mm_cosim.fmi.build import build_fmu

    for block in ("s2_trajectory", "adaptive_backstepping_controller", "jr2_3r_plant"):
        build_fmu(block)  # once, before any case (the cases find them cached)
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    starts = ["forkserver", "spawn"] if args.compare_spawn else ["forkserver"]
    cases = [(f"pool, {w} worker{'s' if w > 1 else ''}, {st}", w, sch, st)
             for st in starts for w, sch in ((1, None), (2, None), (2, "local"))]
    cases = [(n.replace("pool, 2 workers", "dask LocalCluster, 2 workers") if sch else n, w, sch, st)
             for n, w, sch, st in cases]
    if args.running_cluster:
        cases += [("dask running cluster, 2 workers", 2, "running", "forkserver"),
                  ("dask running cluster, warm, 2 workers", 2, "warm", "forkserver")]
    names = [c[0] for c in cases]
    bytecode = ("not written (PYTHONDONTWRITEBYTECODE: every process compiles the mm_cosim sources it imports)"
                if sys.dont_write_bytecode else "cached")
    print(f"S2 sweep: {args.runs} runs x {args.stop_time:g} s (h = 1 ms), {os.cpu_count()} CPUs, "
          f"{'barrier' if args.barrier else 'start-up overlapped with the runs'}, each case in a fresh process, "
          f"load average {os.getloadavg()[0]:.1f} (other processes skew every ratio), bytecode {bytecode}",
          flush=True)
    cap0 = host_capacity()
    print(f"host: two CPU-bound processes get {cap0[0]:.2f}x one's throughput (median of 5; "
          f"{cap0[1]:.2f}-{cap0[2]:.2f}); {load()}", flush=True)
    results: dict[str, list[dict]] = {n: [] for n in names}
    for rep in range(args.repeat):
        for i, (name, workers, sched, st) in enumerate(cases):
            r = spawn_case(args, out / f"r{rep}_case{i}", workers, sched, st)
            results[name].append(r)
            print(f"  {name:40s} {r['total']:6.2f} s total (start-up {r['start']:.2f}, runs {r['sweep']:.2f}, "
                  f"tail {r['tail']:.2f}; close {r['close']:.2f}) {r['counts']}; per-run overhead "
                  f"median {1e3 * r['over_median']:.0f} ms, first run of a worker {1e3 * r['over_first']:.0f} ms; "
                  f"CPU: per run {r['run_cpu']:.3f} s (other threads {1e3 * r['other_cpu']:.0f} ms), "
                  f"fixed per worker {r['fixed_cpu']:.2f} s ({r['n_workers_seen']} seen; of it: each worker's own "
                  f"{r['own_fixed_cpu']:.2f} s, fork server + exits {r['server_cpu']:.2f} s in all), workers {r['cpu_w']:.1f} s, "
                  f"parent {r['cpu_p']:.2f} s; load {r['load']:.1f}", flush=True)

    def med(name: str, key: str) -> float:
        return float(np.median([r[key] for r in results[name]]))

    for name in names:
        print_timeline(name, results[name])

    for k, st in enumerate(starts):
        n1, n2, nd = names[3 * k: 3 * k + 3]
        t1, t2, td = (med(n, "total") for n in (n1, n2, nd))
        print(f"[{st}] total{' (median of %d)' % args.repeat if args.repeat > 1 else ''}: speed-up 2 workers vs 1 "
              f"{t1 / t2:.2f}x (target >= 1.85x); Dask / pool (2 workers) {td / t2:.3f} (target 0.95..1.05); {load()}")
        s1, s2, sd = (med(n, "sweep") for n in (n1, n2, nd))
        print(f"[{st}] sweep phase (first run starts .. last run ends): speed-up {s1 / s2:.2f}x; Dask / pool {sd / s2:.3f}; "
              f"start-up {med(n1, 'start'):.2f} / {med(n2, 'start'):.2f} / {med(nd, 'start'):.2f} s, "
              f"tail {med(n1, 'tail'):.2f} / {med(n2, 'tail'):.2f} / {med(nd, 'tail'):.2f} s")
        # less load-dependent view: on n free cores the n workers share the runs, so the wall time
        # would be about each worker's own fixed CPU + runs' CPU / n + the parent's CPU, plus the
        # fork server's preload, which comes before any worker (spawn: the exits, in parallel)
        proj = {n: med(n, "own_fixed_cpu") + med(n, "sum_run_cpu") / w + med(n, "cpu_p")
                + med(n, "server_cpu") / (1 if st == "forkserver" else w)
                for n, w, _, s_ in cases if s_ == st}
        # the serial critical path from CPU times (forkserver cases): before the first run, the
        # longer of the fork server's preload and the parent's work until the runs are submitted
        # (they run side by side on the 2 cores), then each worker's own start-up, the runs
        # shared by the workers (with each worker's first-run extra in them), then the parent's
        # tail (table, manifest, close); the Dask workers' registration (latency) is not in it
        if st == "forkserver" and all(r.get("preload") for n in (n1, n2, nd) for r in results[n]):
            def crit(n: str, w: int) -> float:
                v = [max(r["preload"][1], r["timeline"]["submitted"][1]) + r["own_fixed_cpu"] + r["sum_run_cpu"] / w
                     + r["timeline"]["closed"][1] - r["timeline"]["last_result"][1] for r in results[n]]
                return float(np.median(v))

            c1, c2, cd = crit(n1, 1), crit(n2, 2), crit(nd, 2)
            pre = [float(np.median([r["preload"][1] for r in results[n]])) for n in (n1, n2, nd)]
            par = [float(np.median([r["timeline"]["submitted"][1] for r in results[n]])) for n in (n1, n2, nd)]
            print(f"[{st}] critical path from CPU times: {c1:.2f} / {c2:.2f} / {cd:.2f} s -> speed-up 2 workers vs 1 "
                  f"{c1 / c2:.2f}x, Dask / pool {cd / c2:.3f}; before the first run: fork server preload "
                  f"{pre[0]:.2f} / {pre[1]:.2f} / {pre[2]:.2f} s CPU beside the parent's {par[0]:.2f} / {par[1]:.2f} / "
                  f"{par[2]:.2f} s")
        print(f"[{st}] projected on 2 free cores from CPU time: speed-up 2 workers vs 1 {proj[n1] / proj[n2]:.2f}x; "
              f"Dask / pool {proj[nd] / proj[n2]:.3f}; per-run CPU 2 workers vs 1 "
              f"{med(n2, 'run_cpu') / med(n1, 'run_cpu'):.3f}x (contention), fixed CPU per worker "
              f"{med(n1, 'fixed_cpu'):.2f} / {med(n2, 'fixed_cpu'):.2f} / {med(nd, 'fixed_cpu'):.2f} s (own "
              f"{med(n1, 'own_fixed_cpu'):.2f} / {med(n2, 'own_fixed_cpu'):.2f} / {med(nd, 'own_fixed_cpu'):.2f} s, "
              f"fork server + exits {med(n1, 'server_cpu'):.2f} / {med(n2, 'server_cpu'):.2f} / {med(nd, 'server_cpu'):.2f} s)")
    if args.running_cluster:
        n2 = names[1]
        for nr, what in (("dask running cluster, 2 workers", "running cluster, its first sweep"),
                         ("dask running cluster, warm, 2 workers", "running cluster, after a sweep")):
            print(f"[{what}] total: Dask / pool (2 workers) {med(nr, 'total') / med(n2, 'total'):.3f} "
                  f"(target 0.95..1.05); sweep phase {med(nr, 'sweep') / med(n2, 'sweep'):.3f}; start-up "
                  f"{med(nr, 'start'):.2f} s (pool {med(n2, 'start'):.2f} s); first run of a worker "
                  f"{1e3 * med(nr, 'over_first'):.0f} ms overhead (pool {1e3 * med(n2, 'over_first'):.0f} ms); {load()}")
    if args.compare_spawn:
        print(f"forkserver vs spawn, total: " + ", ".join(
            f"{names[i].split(',')[0]} {names[i].split(',')[1].strip()} {med(names[i + 3], 'total') / med(names[i], 'total'):.2f}x"
            for i in range(3)) + " faster")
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
    cap1 = host_capacity()
    print(f"host: two CPU-bound processes get {cap1[0]:.2f}x one's throughput after the cases ({cap1[1]:.2f}-"
          f"{cap1[2]:.2f}; before: {cap0[0]:.2f}); the 2-worker speed-up cannot exceed what the host gives")
    print(f"tables identical across executors: {exact}"
          + ("" if exact else f" (largest relative metric difference {worst:.1e})") + f"; {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
