"""Run three systems with ``run_ssp`` in one Python process and return normally.

    python tools/run_three_systems.py             # one process, three systems
    python tools/run_three_systems.py --runs 20   # 20 fresh processes; prints the exit codes

Each process runs ssp/demo_pid (two pythonfmu FMUs), ssp/s3_resolved with eight.ssv
(trajectory, Pinocchio controller, Exudyn JR2 plant) and ssp/s5_ftc/dynamic (the Exudyn
FTC platform with Python user functions) for a short stop time, then exits through the
normal interpreter teardown (no os._exit). With pythonfmu's binary such scripts aborted
at exit ("corrupted double-linked list", status 134) in about half of the runs.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SYSTEMS = [("demo_pid", None, 0.5), ("s3_resolved", "eight", 0.2), ("s5_ftc/dynamic", "nofault", 0.2)]


def run_once() -> int:
    from mm_cosim.cosim import run_ssp

    with tempfile.TemporaryDirectory(prefix="mm_three_") as td:
        for name, ssv, stop in SYSTEMS:
            ssp = ROOT / "ssp" / name
            r = run_ssp(ssp, ssv=(ssp / f"{ssv}.ssv") if ssv else None, stop_time=stop,
                        out=Path(td) / name.replace("/", "_"))
            print(f"{name}: {r.status}, {len(r.columns['time'])} rows", flush=True)
            if r.status != "complete":
                return 1
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=0, help="run N fresh processes and count failures")
    a = ap.parse_args(argv)
    if not a.runs:
        return run_once()
    codes = []
    for i in range(a.runs):
        p = subprocess.run([sys.executable, __file__], capture_output=True, text=True)
        codes.append(p.returncode)
        bad = p.returncode != 0 or "corrupted" in p.stderr or "free()" in p.stderr
        print(f"run {i + 1}: exit {p.returncode}{'  ' + p.stderr.strip()[-300:] if bad else ''}", flush=True)
    n_bad = sum(c != 0 for c in codes)
    print(f"{a.runs - n_bad} of {a.runs} runs exited 0")
    return 1 if n_bad else 0


if __name__ == "__main__":
    sys.exit(main())
