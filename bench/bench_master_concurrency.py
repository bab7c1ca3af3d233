"""Two simultaneous ``mm-cosim run`` into one --out, N times (default 20): at most one
runs, the other is refused with exit 2 naming the owner's pid, and the folder always
holds one run's consistent results (manifest status complete, parquet run_id equal to
the manifest's, rows = n_steps + 1, no parts, spill or temp files left).

    python bench/bench_master_concurrency.py [--repeat 20]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

CLI = [sys.executable, "-m", "mm_cosim.cli.main"]


def race(ssp: Path, out: Path, env: dict) -> tuple[list[int], bool, list[str]]:
    import pyarrow.parquet as pq

    ps = [subprocess.Popen([*CLI, "run", str(ssp), "--out", str(out)], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in ps]
    codes = [p.returncode for p in ps]
    m = json.loads((out / "manifest.json").read_text())
    t = pq.read_table(out / "timeseries.parquet")
    meta = t.schema.metadata or {}
    ok = (m["status"] == "complete" and meta.get(b"mm_cosim.run_id", b"").decode() == m["run_id"]
          and t.num_rows == m["n_steps"] + 1 and not (out / "timeseries.parts").exists()
          and not (out / "timeseries.spill").exists()
          and not list(out.glob(".*.tmp")))
    ok = ok and all("in use by another run (pid " in e for c, (_, e) in zip(codes, outs) if c == 2)
    return codes, ok, [e for _, e in outs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=20)
    a = ap.parse_args(argv)
    from mm_cosim.cosim.testfmu import build_c_test_fmu, ring_ssp

    tmp = Path(tempfile.mkdtemp(prefix="mm_bench_conc_"))
    try:
        (tmp / "tmpdir").mkdir()
        env = {**os.environ, "TMPDIR": str(tmp / "tmpdir")}
        ssp = ring_ssp(tmp / "ring", build_c_test_fmu(tmp / "fmu"), stop_time=20.0, step=1e-3)
        tally, bad = Counter(), 0
        for i in range(a.repeat):
            codes, ok, errs = race(ssp, tmp / "out", env)
            tally[tuple(sorted(codes))] += 1
            bad += not ok
            if not ok:
                print(f"round {i}: INCONSISTENT codes={codes} {errs}")
        left = os.listdir(tmp / "tmpdir")
        print(f"{a.repeat} rounds of two simultaneous runs into one --out (load average "
              f"{os.getloadavg()[0]:.2f}): exit codes {dict(tally)}; inconsistent folders: {bad}; "
              f"temp folders left: {len(left)}")
        return 1 if bad or left else 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
