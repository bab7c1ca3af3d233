"""Run the shipped scenarios and compare their metrics.json against another set of runs.

  python tools/compare_metrics.py run DIR [--only NAME ...]   # `mm-cosim run` each case into DIR/<case>
  python tools/compare_metrics.py compare A B [--rtol 1e-9]   # every metric of A vs B

The cases (CASES below): S3 eight (resolved, J+), S2 both laws ideal/uncertain, S1 each law
(pick-and-place and circle), S4 ideal/uncertain, S5 onefault_wpi_a1, the PID demo.
``compare`` prints one line per case with the largest relative difference and the metric it
is in, and exits 1 when any metric differs by more than ``--rtol`` (relative to
max(|a|, |b|)) *and* by more than ``--atol`` absolute (default 1e-15: metrics at the
round-off floor, e.g. a final position error of 4e-12 m, carry no relative digits; such
metrics are listed), when non-finite values differ, or when a metric is missing.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "s3_resolved_eight": ("ssp/s3_resolved", "eight"),
    "s3_jplus_eight": ("ssp/s3_jplus", "eight"),
    "s2_backstepping_ideal": ("ssp/s2_backstepping", "ideal"),
    "s2_backstepping_uncertain": ("ssp/s2_backstepping", "uncertain"),
    "s2_adaptive_ideal": ("ssp/s2_adaptive_backstepping", "ideal"),
    "s2_adaptive_uncertain": ("ssp/s2_adaptive_backstepping", "uncertain"),
    "s1_ctc_pickplace": ("ssp/s1_ctc", "pickplace"),
    "s1_lpid_pickplace": ("ssp/s1_lpid", "pickplace"),
    "s1_npid_pickplace": ("ssp/s1_npid", "pickplace"),
    "s1_npid_estimator_pickplace": ("ssp/s1_npid_estimator", "pickplace"),
    "s1_ctc_circle": ("ssp/s1_ctc", "circle"),
    "s1_lpid_circle": ("ssp/s1_lpid", "circle"),
    "s1_npid_circle": ("ssp/s1_npid", "circle"),
    "s1_npid_estimator_circle": ("ssp/s1_npid_estimator", "circle"),
    "s4_double_loop_ideal": ("ssp/s4_double_loop", "ideal"),
    "s4_double_loop_uncertain": ("ssp/s4_double_loop", "uncertain"),
    "s5_onefault_wpi_a1": ("ssp/s5_ftc", "onefault_wpi_a1"),
    "demo_pid_gains": ("ssp/demo_pid", "gains"),
}


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("mm-cosim")
    return [str(exe)] if exe.exists() else [sys.executable, "-c",
                                            "import sys; from mm_cosim.cli.main import console_main; "
                                            "sys.exit(console_main())"]


def run(out: Path, only: list[str] | None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    rc = 0
    for name, (ssp, ssv) in CASES.items():
        if only and name not in only:
            continue
        dest = out / name
        t0 = time.perf_counter()
        p = subprocess.run([*_cli(), "run", str(ROOT / ssp), "--ssv", ssv, "-o", str(dest), "-q",
                            "--metrics", "none", "--no-progress"], capture_output=True, text=True)
        print(f"{name:30s} exit {p.returncode} ({time.perf_counter() - t0:.1f} s)", flush=True)
        if p.returncode != 0:
            print(p.stderr.strip(), file=sys.stderr)
            rc = 1
    return rc


def _flat(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _flat(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _flat(v, f"{prefix}[{i}]")
    else:
        yield prefix, d


def _rel(a, b) -> float:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        a, b = float(a), float(b)
        if not (math.isfinite(a) and math.isfinite(b)):
            return 0.0 if (a == b or (math.isnan(a) and math.isnan(b))) else math.inf
        return abs(a - b) / max(abs(a), abs(b), 1e-300)
    return 0.0 if a == b else math.inf


def _abs(a, b) -> float:
    try:
        return abs(float(a) - float(b))
    except (TypeError, ValueError):
        return math.inf


def compare(a: Path, b: Path, rtol: float, atol: float = 1e-15, only: list[str] | None = None) -> int:
    rc = 0
    for name in CASES:
        if only and name not in only:
            continue
        fa, fb = a / name / "metrics.json", b / name / "metrics.json"
        if not fa.exists() and not fb.exists():
            continue
        if not (fa.exists() and fb.exists()):
            print(f"{name:30s} MISSING in {'A' if not fa.exists() else 'B'}")
            rc = 1
            continue
        ma, mb = dict(_flat(json.loads(fa.read_text()))), dict(_flat(json.loads(fb.read_text())))
        worst, where, ok, floor = 0.0, "-", True, []
        for k in sorted(set(ma) | set(mb)):
            r = _rel(ma.get(k), mb.get(k)) if (k in ma and k in mb) else math.inf
            if r > worst:
                worst, where = r, k
            if r > rtol:
                d = _abs(ma.get(k), mb.get(k))
                if d <= atol:
                    floor.append(f"{k} ({ma[k]:.3g} vs {mb[k]:.3g}, |diff| {d:.1e})")
                else:
                    ok = False
        rc |= 0 if ok else 1
        print(f"{name:30s} {len(ma):4d} metrics  max rel diff {worst:.3e}  {'ok' if ok else 'DIFFERS'}"
              f"{'' if worst == 0 else '  (' + where + ')'}")
        for f in floor:
            print(f"{'':32s}within --atol: {f}")
    return rc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run every case into DIR/<case>")
    r.add_argument("dir", type=Path)
    r.add_argument("--only", nargs="*", help="case names (default all)")
    c = sub.add_parser("compare", help="compare two run folders")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--rtol", type=float, default=1e-9)
    c.add_argument("--atol", type=float, default=1e-15, help="absolute floor (default 1e-15)")
    c.add_argument("--only", nargs="*", help="case names (default all)")
    a = ap.parse_args()
    os.chdir(ROOT)
    return run(a.dir, a.only) if a.cmd == "run" else compare(a.a, a.b, a.rtol, a.atol, a.only)


if __name__ == "__main__":
    sys.exit(main())
