"""Run the shipped scenarios that exercise the plants and compare their metrics.json with
an earlier run (plant changes must keep results: bit-identical or within 1e-9 relative).

    python tools/compare_plant_metrics.py run DIR [--only NAME ...]
    python tools/compare_plant_metrics.py compare BEFORE AFTER [--rtol 1e-9]

``run`` calls ``mm-cosim run`` (the one next to this interpreter) for each scenario and
keeps ``DIR/<name>/metrics.json`` and the manifest. To get the "before" set, run this
script from a checkout of the old commit, e.g. ``git archive OLD | tar -x -C /tmp/old``
and ``PYTHONPATH=/tmp/old/src:/tmp/old python /tmp/old/tools/compare_plant_metrics.py
run /tmp/before`` (or copy this file there). ``compare`` prints, per scenario, the largest
relative difference over every number in metrics.json and exits 1 when one exceeds
``--rtol`` or a metric is missing on one side.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: name: (SSP folder, parameter set); S3 eight, S2 both laws uncertain, S4, S5 one fault
SCENARIOS = {
    "s3_eight": ("ssp/s3_resolved", "eight"),
    "s2_backstepping_uncertain": ("ssp/s2_backstepping", "uncertain"),
    "s2_adaptive_uncertain": ("ssp/s2_adaptive_backstepping", "uncertain"),
    "s4_ideal": ("ssp/s4_double_loop", "ideal"),
    "s4_uncertain": ("ssp/s4_double_loop", "uncertain"),
    "s5_onefault_wpi_a1": ("ssp/s5_ftc", "onefault_wpi_a1"),
    "s5_dynamic_onefault_wpi_a1": ("ssp/s5_ftc/dynamic", "onefault_wpi_a1"),
}


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("mm-cosim")
    if exe.is_file():
        return [str(exe)]
    return [sys.executable, "-c", "import sys; from mm_cosim.cli.main import console_main; sys.exit(console_main())"]


def run(out: Path, only: list[str] | None, root: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    status = 0
    for name, (ssp, ssv) in SCENARIOS.items():
        if only and name not in only:
            continue
        d = out / name
        cmd = _cli() + ["run", str(root / ssp), "--ssv", ssv, "-o", str(d), "-q", "--no-progress",
                        "--metrics", "none"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        ok = r.returncode == 0 and (d / "metrics.json").is_file()
        print(f"{name:30s} {'ok' if ok else f'FAILED (exit {r.returncode})'}", flush=True)
        if not ok:
            sys.stderr.write(r.stderr[-2000:])
            status = 1
    return status


def _flatten(x, key: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    if isinstance(x, dict):
        for k, v in x.items():
            out.update(_flatten(v, f"{key}.{k}" if key else str(k)))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.update(_flatten(v, f"{key}[{i}]"))
    elif isinstance(x, bool) or x is None or isinstance(x, str):
        out[key] = x
    elif isinstance(x, (int, float)):
        out[key] = float(x)
    return out


def _rel(a, b) -> float:
    if isinstance(a, float) and isinstance(b, float):
        if a == b or (math.isnan(a) and math.isnan(b)):
            return 0.0
        return abs(a - b) / max(abs(a), abs(b), 1e-300)
    return 0.0 if a == b else math.inf


def compare(before: Path, after: Path, rtol: float) -> int:
    status = 0
    names = sorted({p.parent.name for p in before.glob("*/metrics.json")}
                   | {p.parent.name for p in after.glob("*/metrics.json")})
    if not names:
        print(f"no */metrics.json under {before} or {after}", file=sys.stderr)
        return 2
    for name in names:
        fa, fb = before / name / "metrics.json", after / name / "metrics.json"
        if not (fa.is_file() and fb.is_file()):
            print(f"{name:30s} missing in {'before' if not fa.is_file() else 'after'}")
            status = 1
            continue
        a, b = _flatten(json.loads(fa.read_text())), _flatten(json.loads(fb.read_text()))
        keys = set(a) | set(b)
        worst, wkey, n_eq = 0.0, "", 0
        for k in sorted(keys):
            r = _rel(a.get(k, "<missing>"), b.get(k, "<missing>"))
            n_eq += r == 0.0
            if r > worst:
                worst, wkey = r, k
        verdict = "identical" if worst == 0.0 else ("ok" if worst <= rtol else "DIFFERS")
        print(f"{name:30s} {len(keys):4d} numbers, {n_eq:4d} bit-identical, max rel. diff {worst:.2e}"
              f"{f' ({wkey})' if wkey else ''}: {verdict}")
        if worst > rtol:
            status = 1
    return status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the scenarios into DIR/<name>/")
    r.add_argument("dir", type=Path)
    r.add_argument("--only", nargs="*", choices=sorted(SCENARIOS), help="a subset of the scenarios")
    r.add_argument("--root", type=Path, default=Path(os.environ.get("MM_COSIM_ROOT", ROOT)),
                   help="checkout holding ssp/ (default: this script's)")
    c = sub.add_parser("compare", help="compare two run folders")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    c.add_argument("--rtol", type=float, default=1e-9)
    a = ap.parse_args(argv)
    if a.cmd == "run":
        return run(a.dir, a.only, a.root)
    return compare(a.before, a.after, a.rtol)


if __name__ == "__main__":
    sys.exit(main())
