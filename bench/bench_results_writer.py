"""Benchmark: how long the results writer holds the GIL per flush (issue 15's stalls).

A paced loop (HIL) waits whenever another thread holds the GIL in a C call the switch
interval cannot break. This bench measures it directly: a probe thread sleeps 0.2 ms in a
loop (``nanosleep`` in a small C helper built with gcc, called through ctypes with the GIL
released, which stamps its wake-up) and records how long it then waits until it runs
Python again: the GIL wait, free of the wake-up noise of a shared VM. Its worst wait
inside one flush, next to its worst wait in an equally long window without a flush, is
the GIL hold the flush caused. The probe runs under SCHED_FIFO when permitted (root), so
the other processes do not delay it either, and so does the whole process by default
(``--no-fifo`` to keep it off): otherwise a writer thread preempted by another process
while it holds the GIL shows as a long wait that is the machine's, not the writer's. Per flush, back to back in one process, alternating:

  * ``before``: what a flush did until this change: ``Recorder.columns(start)`` on the
    loop thread (a copy per column), then on the writer thread a parquet part
    (``results._table`` + ``results._write_parquet``, the calls of the old
    ``ResultsFolder.write_part``) and the manifest encoded and written (``write_json``;
    building the manifest dict, also done per flush before, is not included);
  * ``after``: ``Recorder.pending(start)`` on the loop thread, then
    ``ResultsFolder.append_rows`` (the spill file) + ``update_manifest`` on the writer thread.

The columns, units and manifest are those of a real ``ssp/s3_resolved`` run (a 0.05 s run
at the start); the rows per flush are ``--rate`` x ``--flush-s`` (250 Hz x 2 s = 500).
Printed: per mode the probe's worst lateness over the flushes (max and median), the noise
windows' worst, the writer thread's CPU per flush and the loop thread's handover CPU, and
the load average before/after (the machine is shared: the GIL figures are what counts).

``--run-cpu`` adds ``mm-cosim run ssp/s3_resolved --ssv eight --stop-time 27 --out DIR``
(a whole run with its results folder, unpaced): the child's CPU time (user+sys) and
wall time, with ``--baseline DIR`` (a checkout, e.g. ``git archive 3632e8b | tar -x -C
DIR``) alternating before/after runs.

Usage: python bench/bench_results_writer.py [--flushes 12] [--rate 250] [--flush-s 2]
       [--switch 0.0005] [--run-cpu [--baseline DIR] [--repeat 2]]
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


_PROBE_C = r"""
#include <time.h>
#include <stdint.h>
/* sleep ns, then stamp the wake-up (CLOCK_MONOTONIC ns) before returning to Python */
int64_t probe_sleep(int64_t ns) {
    struct timespec d = {0, (long)ns}, w;
    nanosleep(&d, 0);
    clock_gettime(CLOCK_MONOTONIC, &w);
    return (int64_t)w.tv_sec * 1000000000LL + w.tv_nsec;
}
"""


def _probe_lib(tmp: Path):
    """A one-function C library (gcc): ``probe_sleep(ns)`` returns its wake-up time, stamped
    before the call returns and ctypes takes the GIL back; None without a compiler."""
    import ctypes
    import shutil

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return None
    src, so = tmp / "probe.c", tmp / "probe.so"
    src.write_text(_PROBE_C)
    if subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(so), str(src)], capture_output=True).returncode:
        return None
    lib = ctypes.CDLL(str(so))  # CDLL: the GIL is released during the call
    lib.probe_sleep.restype = ctypes.c_int64
    lib.probe_sleep.argtypes = [ctypes.c_int64]
    return lib


class Probe(threading.Thread):
    """Sleeps ``period`` in a loop; ``window()`` returns the worst GIL wait (s) since the
    previous call: with the C helper, the time from the wake-up (stamped in C) to the
    thread running Python again, i.e. waiting for the GIL only; without it, the wake-up
    lateness (GIL wait + scheduling noise)."""

    def __init__(self, lib=None, period: float = 2e-4):
        super().__init__(daemon=True, name="gil-probe")
        self.lib, self.period, self.worst, self._halt = lib, period, 0.0, False
        self.fifo = False

    def run(self) -> None:
        # SCHED_FIFO (root): the probe preempts the other processes on its wake-up
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(10))
            self.fifo = True
        except (PermissionError, OSError, AttributeError):
            pass
        p = self.period
        if self.lib is not None:
            f, ns, now = self.lib.probe_sleep, int(p * 1e9), time.monotonic_ns
            while not self._halt:
                woke = f(ns)
                wait = (now() - woke) * 1e-9
                if wait > self.worst:
                    self.worst = wait
            return
        clk, sleep = time.perf_counter, time.sleep
        while not self._halt:
            t = clk()
            sleep(p)
            late = clk() - t - p
            if late > self.worst:
                self.worst = late

    def window(self) -> float:
        w, self.worst = self.worst, 0.0
        return w

    def stop(self) -> None:
        self._halt = True
        self.join()


def s3_sample(tmp: Path):
    """Recorded names, units and the running manifest of a real S3 run (0.05 s)."""
    from mm_cosim.cosim import run_ssp
    from mm_cosim.results import read_units

    out = tmp / "s3"
    r = run_ssp(ROOT / "ssp" / "s3_resolved", ssv="eight", stop_time=0.05, out=out)
    names = [n for n in r.columns if n != "time"]
    return names, read_units(out), {**r.manifest, "status": "running"}


class Writer(threading.Thread):
    """A persistent writer thread fed through a queue, as the recorder's is."""

    def __init__(self):
        super().__init__(daemon=True, name="mm-cosim-results-writer")
        import queue

        self.q, self.done = queue.Queue(), queue.Queue()

    def run(self) -> None:
        while (fn := self.q.get()) is not None:
            t0 = time.thread_time()
            fn()
            self.done.put(time.thread_time() - t0)


def flush_once(mode: str, rec, start: int, folder, units, manifest, probe: Probe, part: list, writer: Writer):
    """One flush in ``mode`` (``handoff``: the writer is woken and does nothing); returns
    (probe worst s, writer CPU s, handover CPU s)."""
    from mm_cosim import results as R

    c0 = time.thread_time()
    if mode == "before":
        item = rec.columns(start)
    elif mode == "after":
        item = rec.pending(start)
    handover = time.thread_time() - c0

    def work():
        if mode == "before":
            d = folder.path / R.PARTS
            d.mkdir(exist_ok=True)
            part[0] += 1
            R._write_parquet(d / f"part-{part[0]:06d}.parquet", R._table(item, units, folder.run_id))
            R.write_json(folder.path / R.MANIFEST, {**manifest, "steps_done": rec.rows - 1,
                                                    "run_id": folder.run_id, "pid": os.getpid()})
        elif mode == "after":
            folder.append_rows(item)
            folder.update_manifest(steps_done=rec.rows - 1, wall_time_s=1.0)

    probe.window()
    writer.q.put(work)
    cpu = writer.done.get()
    return probe.window(), cpu, handover


def gil_bench(a, tmp: Path) -> None:
    from mm_cosim.cosim.recorder import Recorder
    from mm_cosim.results import ResultsFolder

    names, units, manifest = s3_sample(tmp)
    n_rows = int(round(a.rate * a.flush_s))
    rng = np.random.default_rng(0)
    rows = rng.standard_normal((n_rows, len(names)))
    sys.setswitchinterval(a.switch)
    if a.gc_freeze:  # as the HIL session does at arm: a full collection is not the writer's
        import gc

        gc.collect()
        gc.freeze()
    fifo_all = False
    if a.fifo:  # every thread of this process (they inherit it): no other process preempts a GIL holder
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
            fifo_all = True
        except (PermissionError, OSError):
            pass
    probe = Probe(_probe_lib(tmp))
    probe.start()
    modes = ("before", "after", "handoff")
    res = {m: [] for m in (*modes, "noise")}
    folders, recs, part = {}, {}, [0]
    for mode in modes:
        folders[mode] = ResultsFolder.open(tmp / mode)
        folders[mode].begin_rows(names, 0.0, 1.0 / a.rate, units)
        folders[mode].write_manifest(manifest, live=True)
        recs[mode] = Recorder(names, 0.0, 1.0 / a.rate)
    writer = Writer()
    writer.start()
    try:
        for i in range(a.flushes):
            for mode in (modes if i % 2 == 0 else modes[::-1]):
                rec = recs[mode]
                start = rec.rows
                rec.extend(rows)
                t0 = time.perf_counter()
                res[mode].append(flush_once(mode, rec, start, folders[mode], units, manifest, probe, part,
                                            writer))
                dt = time.perf_counter() - t0
                probe.window()
                time.sleep(max(dt, 0.01))  # a window as long as the flush, nothing running
                res["noise"].append((probe.window(), 0.0, 0.0))
    finally:
        writer.q.put(None)
        writer.join()
        probe.stop()
        for f in folders.values():
            f.close()
        if fifo_all:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    sys.setswitchinterval(0.005)
    us = 1e6
    print(f"results writer, S3 columns ({len(names)} + time), {n_rows} rows per flush "
          f"({a.rate:g} Hz x {a.flush_s:g} s), {a.flushes} flushes per mode, switch interval "
          f"{a.switch * 1e3:g} ms, probe sleep 0.2 ms, probe SCHED_FIFO {'on' if probe.fifo else 'off (not root)'}, "
          f"whole process SCHED_FIFO {'on' if fifo_all else 'off'}, gc frozen {'yes' if a.gc_freeze else 'no'}, "
          f"probe measures {'GIL wait only (C wake-up stamp)' if probe.lib else 'wake-up lateness (no C compiler)'}")
    print("| mode | probe GIL wait max | p90 | median | max w/o 1st flush | writer CPU/flush | "
          "handover CPU (loop thread) |")
    print("|---|---|---|---|---|---|---|")
    label = {"before": "before (parquet part + JSON manifest)", "after": "after (spill rows + manifest text)",
             "handoff": "writer woken, no work", "noise": "no flush (noise)"}
    for mode in (*modes, "noise"):
        r = np.array(res[mode]) * us
        w = r[:, 0]
        cpu = "-" if mode == "noise" else f"{np.median(r[:, 1]):.0f} us"
        hand = "-" if mode == "noise" else f"{np.median(r[:, 2]):.0f} us"
        print(f"| {label[mode]} | {w.max():.0f} us | {np.percentile(w, 90):.0f} us | {np.median(w):.0f} us | "
              f"{w[1:].max():.0f} us | {cpu} | {hand} |")
    print("(GIL hold per flush: the probe's wait in a flush, next to the noise row)")


def run_cpu(src: Path, out: Path, stop: float) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(src / "src") + os.pathsep + str(src)}
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "mm_cosim.cli.main", "run", "ssp/s3_resolved", "--ssv", "eight",
                        "--stop-time", str(stop), "--out", str(out)], cwd=src, env=env, capture_output=True,
                       text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"run failed in {src}: {p.stderr[-2000:]}")
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flushes", type=int, default=12)
    ap.add_argument("--rate", type=float, default=250.0, help="rows per second of the loop (default 250)")
    ap.add_argument("--flush-s", type=float, default=2.0, help="the recorder's flush interval (default 2 s)")
    ap.add_argument("--switch", type=float, default=5e-4, help="GIL switch interval (HIL session: 0.5 ms)")
    ap.add_argument("--run-cpu", action="store_true", help="also time whole `mm-cosim run --out` runs of S3")
    ap.add_argument("--stop", type=float, default=27.0, help="--run-cpu: simulated seconds (default 27)")
    ap.add_argument("--baseline", type=Path, help="--run-cpu: a checkout to compare with (before rows)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--skip-gil", action="store_true")
    ap.add_argument("--no-gc-freeze", dest="gc_freeze", action="store_false",
                    help="leave the heap unfrozen (default: gc.freeze() first, as the HIL session does)")
    ap.add_argument("--no-fifo", dest="fifo", action="store_false",
                    help="keep the writer threads at normal priority (then another process preempting "
                         "a GIL holder shows as GIL wait)")
    a = ap.parse_args()
    print(f"# {os.cpu_count()} CPUs, load average at start {tuple(round(x, 2) for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory(prefix="bench_rw_") as d:
        tmp = Path(d)
        if not a.skip_gil:
            gil_bench(a, tmp)
        if a.run_cpu:
            codes = ([("before", a.baseline.resolve())] if a.baseline else []) + [("after", ROOT)]
            got = {c: [] for c, _ in codes}
            for i in range(a.repeat):
                for c, src in codes:
                    got[c].append(run_cpu(src, tmp / f"run-{c}-{i}", a.stop))
                    print(f"  {c} run {i + 1}: CPU {got[c][-1][0]:.2f} s, wall {got[c][-1][1]:.2f} s, "
                          f"load {os.getloadavg()[0]:.2f}", flush=True)
            print(f"mm-cosim run ssp/s3_resolved --ssv eight --stop-time {a.stop:g} --out DIR "
                  f"(best of {a.repeat}):")
            for c, _ in codes:
                print(f"| {c} | CPU {min(x[0] for x in got[c]):.2f} s | wall {min(x[1] for x in got[c]):.2f} s |")
    print(f"# load average at end {tuple(round(x, 2) for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
