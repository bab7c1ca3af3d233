"""Benchmark of the co-simulation master (prints ratios measured in this one run).

1. Ring of 4 pythonfmu FMUs (12 inputs, 12 outputs each, 48 connections), h = 1 ms, 2 s,
   on one SSP file: our master vs FMPy's ``simulate_ssp`` vs OSP libcosim (libcosimpy).
2. The FMI boundary: the same blocks stepped in-process (no FMI), same routing.
3. Scaling: master cost per step against units (2..32, ring) and connections (10 wide
   blocks, 100..1000 connections); load time of a 1000-connection SSP.
4. Native FMUs: a ring of 4 of the project's C test FMUs (mm_cosim.cosim.testfmu; Real,
   Integer and Boolean ports, all recorded), h = 1 ms, 2 s: our master vs libcosim (with a
   last-value observer, so it reads every variable each step too); target <= 0.7.
5. ``--isolate`` overhead: the same C ring with every unit in a worker process, per unit
   and step; and how soon a ``doStep`` that never returns ends the run with
   ``--step-timeout 2`` (issue 14: within 3 s).

    python bench/bench_master.py [--quick] [--skip-fmpy] [--skip-libcosim] [--only-native]

Wall-clock numbers depend on the machine and its load; compare the ratios.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mm_cosim.cli.cmd_pack import pack
from mm_cosim.cosim import load, run_ssp
from mm_cosim.cosim.writer import SsdWriter

H = 1e-3


def ring_ssp(folder: Path, n_units: int, stop: float) -> Path:
    w = SsdWriter(f"ring{n_units}", stop_time=stop, step=H)
    for i in range(n_units):
        w.component(f"r{i}", "resources/ring_block.fmu",
                    inputs={f"u[{k}]": None for k in range(1, 13)},
                    outputs={f"y[{k}]": None for k in range(1, 13)})
    for i in range(n_units):
        for k in range(1, 13):
            w.connect(f"r{i}.y[{k}]", f"r{(i + 1) % n_units}.u[{k}]")
    w.write(folder)
    return folder


def wide_ssp(folder: Path, n_conn_per_unit: int, n_units: int = 10, stop: float = 0.2) -> Path:
    w = SsdWriter(f"wide{n_conn_per_unit}", stop_time=stop, step=H)
    for i in range(n_units):
        w.component(f"w{i}", "resources/wide_block.fmu")
    for i in range(n_units):
        for k in range(1, n_conn_per_unit + 1):
            w.connect(f"w{i}.y[{k}]", f"w{(i + 1) % n_units}.u[{k}]")
    w.write(folder)
    return folder


def timed(fn, repeat: int = 1):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def ours(ssp, repeat):
    """Wall time of the stepping loop (the manifest's loop_time_s) and of the whole call."""
    loops, walls = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        r = run_ssp(ssp)
        walls.append(time.perf_counter() - t)
        loops.append(r.manifest["loop_time_s"])
    return min(loops), min(walls), r


def in_process(n_units: int, n_steps: int) -> float:
    """The same ring blocks stepped without FMI, routed with the same numpy gather."""
    from mm_cosim.cosim.testblocks import RingBlock

    blocks = [RingBlock() for _ in range(n_units)]
    for b in blocks:
        b.initialize(0.0)
    sig = np.zeros(12 * n_units)
    src = [np.arange(12 * ((i - 1) % n_units), 12 * ((i - 1) % n_units) + 12) for i in range(n_units)]
    t0 = time.perf_counter()
    for n in range(n_steps):
        t = n * H
        for i, b in enumerate(blocks):
            b.u["u"][:] = sig[src[i]]
        for b in blocks:
            b.do_step(t, H)
        for i, b in enumerate(blocks):
            sig[12 * i:12 * i + 12] = b.y["y"]
    return time.perf_counter() - t0


def fmpy_ssp(ssp_file: Path, stop: float) -> float:
    from fmpy.ssp.simulation import simulate_ssp

    t = time.perf_counter()
    simulate_ssp(str(ssp_file), stop_time=stop, step_size=H)
    return time.perf_counter() - t


def libcosim(ssp_dir: Path, stop: float) -> float:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)  # its debug log would be timed too
    ex = CosimExecution.from_ssp_file(str(ssp_dir), step_size=int(round(H * 1e9)))  # integer ns
    t = time.perf_counter()
    ok = ex.simulate_until(int(round(stop * 1e9)))
    dt = time.perf_counter() - t
    if not ok:
        raise RuntimeError("libcosim simulate_until failed")
    return dt


def libcosim_observed(ssp_dir: Path, stop: float) -> float:
    """libcosim with a last-value observer (every variable read each step)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(ssp_dir), step_size=int(round(H * 1e9)))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    t = time.perf_counter()
    ok = ex.simulate_until(int(round(stop * 1e9)))
    dt = time.perf_counter() - t
    if not ok:
        raise RuntimeError("libcosim simulate_until failed")
    return dt


def native_ring(tmp: Path, stop: float, repeat: int, skip_libcosim: bool) -> None:
    """Section 4 and 5 (see the module docstring)."""
    from mm_cosim.cosim.testfmu import build_c_test_fmu, ring_ssp as c_ring

    n_steps = int(round(stop / H))
    fmu = build_c_test_fmu(tmp / "cfmu")
    d = c_ring(tmp / "cring", fmu, n=4, stop_time=stop, step=H)
    run_ssp(d)  # warm up
    ours_t, lc = [], []
    for _ in range(repeat):  # interleaved
        ours_t.append(run_ssp(d).manifest["loop_time_s"])
        if not skip_libcosim:
            try:
                lc.append(libcosim_observed(d, stop))
            except Exception as e:  # noqa: BLE001
                print(f"libcosim failed: {type(e).__name__}: {e}")
                skip_libcosim = True
    us = lambda s: s / n_steps * 1e6  # noqa: E731
    print(f"\n## ring of 4 C FMUs (Real + Integer + Boolean, 12 routed connections, all recorded), "
          f"{repeat} interleaved rounds")
    print(f"mm_cosim                         best {us(min(ours_t)):8.1f} us/step  median "
          f"{us(float(np.median(ours_t))):8.1f} us/step")
    if lc:
        print(f"libcosim (last-value observer)   best {us(min(lc)):8.1f} us/step  median "
              f"{us(float(np.median(lc))):8.1f} us/step")
        print(f"  mm_cosim / libcosim (native ring) = {min(ours_t) / min(lc):6.3f}   (target <= 0.7)")
    # -- 5. --isolate overhead ----------------------------------------------------------------
    steps_iso = min(n_steps, 500)
    di = c_ring(tmp / "cring_iso", fmu, n=4, stop_time=steps_iso * H, step=H)
    iso, plain = [], []
    for _ in range(max(1, repeat // 2)):
        plain.append(run_ssp(di).manifest["loop_time_s"])
        iso.append(run_ssp(di, isolate=True).manifest["loop_time_s"])
    over = (min(iso) - min(plain)) / steps_iso / 4 * 1e6
    print(f"\n## --isolate (4 units in worker processes, {steps_iso} steps)")
    print(f"  in-process {us(min(plain)) * n_steps / steps_iso:8.1f} us/step, isolated "
          f"{min(iso) / steps_iso * 1e6:8.1f} us/step: overhead {over:.1f} us per unit and step")
    # a doStep that never returns (block_at) with --step-timeout 2: how soon the run ends
    from mm_cosim.errors import UnitCrashed

    db = c_ring(tmp / "cring_block", fmu, n=4, stop_time=1.0, step=0.01, params={"a2": {"block_at": 0.2}})

    class Started:  # when stepping starts (after load, worker start-up and initialization)
        def on_start(self, ex):
            self.t = time.perf_counter()

    st = Started()
    t = time.perf_counter()
    try:
        run_ssp(db, step_timeout=2.0, observers=[st])
        print("  step timeout: the blocking run did not fail (unexpected)")
    except UnitCrashed:
        end = time.perf_counter()
        print(f"  step timeout 2 s, doStep blocking from t=0.2 s: the call returned {end - st.t:.2f} s after "
              f"the first step (target: within 3 s); {st.t - t:.2f} s of load and worker start-up before")


def fit_linear(x, y) -> tuple[float, float, float]:
    """slope, intercept, R^2 of a least-squares line."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    a, b = np.polyfit(x, y, 1)
    res = y - (a * x + b)
    r2 = 1 - (res ** 2).sum() / ((y - y.mean()) ** 2).sum()
    return a, b, r2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="0.5 s instead of 2 s, fewer sizes")
    ap.add_argument("--skip-fmpy", action="store_true")
    ap.add_argument("--skip-libcosim", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--only-native", action="store_true", help="sections 4 and 5 only")
    a = ap.parse_args(argv)
    stop = 0.5 if a.quick else 2.0
    n_steps = int(round(stop / H))
    tmp = Path(tempfile.mkdtemp(prefix="mm_bench_"))
    try:
        import os

        print(f"# master benchmark, h = {H * 1e3:g} ms, {stop:g} s ({n_steps} steps), python "
              f"{sys.version.split()[0]}, load average {os.getloadavg()[0]:.2f}")
        if a.only_native:
            native_ring(tmp, stop, a.repeat, a.skip_libcosim)
            print(f"(load average at the end {os.getloadavg()[0]:.2f})")
            return 0
        # -- 1. the ring, three masters on one SSP -------------------------------------------
        ring = ring_ssp(tmp / "ring4", 4, stop)
        ssp_file = pack(ring, tmp / "ring4.ssp")
        packed = tmp / "ring4_packed"
        import zipfile

        with zipfile.ZipFile(ssp_file) as zf:
            zf.extractall(packed)
        run_ssp(ring)  # warm the build cache
        us = lambda s: s / n_steps * 1e6  # noqa: E731
        # interleave the contenders (A B C A B C ...) so that load from other processes
        # hits all of them alike; report the best and the median of each
        times: dict[str, list[float]] = {"mm_cosim": [], "in-process (no FMI)": [], "libcosim": []}
        wall = float("inf")
        for _ in range(a.repeat):
            loop, w1, res = ours(packed, 1)
            wall = min(wall, w1)
            times["mm_cosim"].append(loop)
            times["in-process (no FMI)"].append(in_process(4, n_steps))
            if not a.skip_libcosim:
                try:
                    times["libcosim"].append(libcosim(packed, stop))
                except Exception as e:  # noqa: BLE001 - report and continue
                    print(f"libcosim failed: {type(e).__name__}: {e}")
                    a.skip_libcosim = True
        if not times["libcosim"]:
            del times["libcosim"]
        if not a.skip_fmpy:
            try:
                times["FMPy simulate_ssp (incl. load)"] = [fmpy_ssp(ssp_file, stop)]
            except Exception as e:  # noqa: BLE001
                print(f"FMPy simulate_ssp failed: {type(e).__name__}: {e}")
        print(f"\n## ring of 4 FMUs x 12 in/12 out (48 connections), {a.repeat} interleaved rounds")
        for name, ts in times.items():
            print(f"{name:32s} best {us(min(ts)):8.1f} us/step  median {us(float(np.median(ts))):8.1f} us/step")
        print(f"(mm_cosim whole call incl. load and initialization: {wall:.3f} s)")
        loop = min(times["mm_cosim"])
        t_inproc = min(times["in-process (no FMI)"])
        rows = [(k, min(v)) for k, v in times.items() if k != "mm_cosim"]
        print("\nratios (ours / other; < 1 means we are faster):")
        for name, t in rows:
            print(f"  mm_cosim / {name:22s} = {loop / t:6.3f}")
        if "FMPy simulate_ssp (incl. load)" in times:
            print(f"  whole call, both incl. load:  mm_cosim / FMPy simulate_ssp = "
                  f"{wall / times['FMPy simulate_ssp (incl. load)'][0]:6.3f}")
        fmi_cost = (loop - t_inproc) / n_steps / 4 * 1e6
        print(f"FMI boundary: {fmi_cost:.1f} us per unit and step (ours minus in-process)")

        # -- 2. scaling with units --------------------------------------------------------------
        print("\n## scaling: units (ring, 12 connections per unit)")
        sizes = [2, 4, 8, 16] if a.quick else [2, 4, 8, 16, 32]
        per = []
        for n in sizes:
            d = ring_ssp(tmp / f"ring{n}", n, 0.2)
            steps = 200
            lp, _, _ = ours(d, 2)
            per.append(lp / steps * 1e6)
            print(f"  {n:3d} units {12 * n:4d} connections: {per[-1]:8.1f} us/step  {per[-1] / n:6.1f} us/unit/step")
        s, b, r2 = fit_linear(sizes, per)
        print(f"  linear fit: {s:.1f} us per unit + {b:.1f} us, R^2 = {r2:.4f}")

        # -- 3. scaling with connections ----------------------------------------------------------
        print("\n## scaling: connections (10 wide units, 1 FMU call per unit and direction)")
        conns, per_c = [], []
        for k in ([10, 50, 100] if a.quick else [10, 25, 50, 75, 100]):
            d = wide_ssp(tmp / f"wide{k}", k)
            lp, _, _ = ours(d, 2)
            conns.append(10 * k)
            per_c.append(lp / 200 * 1e6)
            print(f"  {10 * k:5d} connections: {per_c[-1]:8.1f} us/step")
        s, b, r2 = fit_linear(conns, per_c)
        print(f"  linear fit: {s * 1000:.1f} us per 1000 connections + {b:.1f} us, R^2 = {r2:.4f}")

        # -- 4. load time of a 1000-connection SSP ---------------------------------------------
        d = wide_ssp(tmp / "wide100", 100)
        t_load, ex = timed(lambda: load(d), repeat=3)
        print(f"\n## load + check of a {len(ex.routes)}-connection SSP: {t_load * 1e3:.1f} ms "
              f"(parse, resolve, unit checks, routing tables; FMUs cached)")
        native_ring(tmp, stop, a.repeat, a.skip_libcosim)
        print(f"(load average at the end {os.getloadavg()[0]:.2f})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
