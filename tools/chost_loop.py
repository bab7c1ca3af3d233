"""Every block of ``mm-cosim export --list --all`` in a C host, N fresh processes each.

    python tools/chost_loop.py [--runs 10] [--blocks pid_controller,msd_plant]

The host (tests/data/fmi2_host.c, compiled here) runs under
``env -i PATH=/usr/bin:/bin HOME=$HOME``: load, instantiate, initialise, 1 s at 1 ms
with non-zero inputs, free, unload, exit. Prints per block the exit codes and whether
every run gave FMPy's outputs bit for bit, then the number of aborts (non-zero exits).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import fmu_hosts as fh  # noqa: E402


def main(argv=None) -> int:
    from mm_cosim.fmi.build import build_fmu, registry

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--blocks", help="comma-separated subset (default: all)")
    ap.add_argument("--steps", type=int, default=1000)
    a = ap.parse_args(argv)
    names = a.blocks.split(",") if a.blocks else sorted(registry())
    n, h = a.steps, 1e-3
    aborts, mismatched = 0, []
    with tempfile.TemporaryDirectory(prefix="mm_chost_") as td:
        td = Path(td)
        exe = fh.compile_host(td)
        for name in names:
            fmu = build_fmu(name)
            ref = fh.run_fmpy(fmu, td / name, n, h)
            codes, same = Counter(), True
            for _ in range(a.runs):
                r, y = fh.run_c_host(exe, fmu, td / name, n, h)
                codes[r.returncode] += 1
                if r.returncode:
                    aborts += 1
                    print(f"  {name}: exit {r.returncode}: {r.stderr.strip()[-300:]}")
                elif not np.array_equal(y, ref, equal_nan=True):
                    same = False
            if not same:
                mismatched.append(name)
            print(f"{name:34s} exits {dict(codes)}  {'== FMPy' if same else '!= FMPy'}", flush=True)
    print(f"\n{len(names)} blocks x {a.runs} runs: {aborts} aborts (non-zero exits), "
          f"{len(mismatched)} blocks differing from FMPy {mismatched or ''}")
    return 1 if aborts or mismatched else 0


if __name__ == "__main__":
    sys.exit(main())
