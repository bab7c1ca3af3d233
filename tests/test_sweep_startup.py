"""What a sweep worker pays once (issue 13): no pandas import for writing results or the
sweep table (same parquet bytes as ``pa.array``), the parent handing the FMU files to local
workers, and each run's manifest naming its worker and CPU time."""
from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from demo_specs import DEMO, sweep_spec, write
from mm_cosim.results import float64_array
from mm_cosim.sweep import load_spec, read_table, run_sweep
from mm_cosim.sweep.runner import fmu_units
from mm_cosim.sweep.table import _column, write_table



def _parquet(arrays: dict) -> bytes:
    buf = io.BytesIO()
    pq.write_table(pa.table(arrays), buf)
    return buf.getvalue()


def test_float64_array_writes_the_bytes_of_pa_array():
    x = np.linspace(0.0, 1.0, 301)
    x[3], x[7] = math.nan, math.inf
    strided = np.arange(40.0).reshape(10, 4)[:, 1]  # not contiguous
    for v in (x, strided, np.arange(5), [1.0, -0.0, math.nan]):
        ours = float64_array(v)
        assert ours.null_count == 0 and ours.type == pa.float64()
        assert _parquet({"c": ours}) == _parquet({"c": pa.array(np.asarray(v, dtype=float))})


def test_sweep_table_columns_equal_pa_array_with_nulls():
    cases = [[1, None, 3, 4, 5, 6, 7, 8, None], [True, None, False], ["é漢", None, "", "x" * 50],
             [0.5, None, 2], [None, None]]
    for vals in cases:
        ours = _column(vals)
        present = [v for v in vals if v is not None]
        if present and all(isinstance(v, bool) for v in present):
            ref = pa.array(vals, type=pa.bool_())
        elif present and all(isinstance(v, int) for v in present):
            ref = pa.array(vals, type=pa.int64())
        elif all(isinstance(v, (int, float)) for v in present):
            ref = pa.array([math.nan if v is None else float(v) for v in vals], type=pa.float64())
        else:
            ref = pa.array([None if v is None else str(v) for v in vals], type=pa.string())
        assert ours.type == ref.type and ours.null_count == ref.null_count, vals
        assert _parquet({"c": ours}) == _parquet({"c": ref}), vals


def test_writing_results_and_table_does_not_import_pandas(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from mm_cosim.cosim import run_ssp
        from mm_cosim.sweep.table import write_table
        res = run_ssp({str(DEMO)!r}, ssv="gains", stop_time=0.2, out={str(tmp_path / "run")!r})
        write_table([{{"index": 0, "run_id": "r", "status": res.status, "error": None, "wall_time_s": 1.0,
                      "out_dir": "run", "metric:x": 1.0}}], Path({str(tmp_path / "t.parquet")!r}))
        print(res.status, "pandas" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["complete", "False"]
    assert pq.read_table(tmp_path / "run" / "timeseries.parquet").num_rows == 201  # 0.2 s at the 1 ms step


def test_parent_hands_fmu_files_to_pool_workers(tmp_path):
    spec_file = write(tmp_path / "s.toml", sweep_spec(
        'sampling = "grid"\n[parameters."pid.kp"]\nvalues = [20.0, 80.0, 40.0]', stop_time=0.3))
    spec = load_spec(spec_file)
    fmus = fmu_units(str(DEMO), 0.3, 0.01)
    assert fmus and all(Path(f).is_file() for f in fmus.values())
    res = run_sweep(spec, tmp_path / "out", workers=1, make_plots=False)
    tab = read_table(res.out_dir)
    assert tab["status"] == ["complete"] * 3
    pids, cpu = set(), []
    for rel in tab["out_dir"]:
        man = json.loads((res.out_dir / rel / "manifest.json").read_text(encoding="utf-8"))
        assert {k: u["fmu"] for k, u in man["units"].items()} == fmus  # the parent's files, reused
        w = man["sweep_worker"]
        pids.add(w["pid"])
        cpu.append(w["process_cpu_s"])
        assert 0 < w["run_cpu_s"] <= w["process_cpu_s"]
    assert len(pids) == 1 and os.getpid() not in pids
    assert cpu == sorted(cpu)  # one worker, its CPU time only grows
    write_table(res.rows, tmp_path / "again.parquet")  # same rows, same file
    assert (tmp_path / "again.parquet").read_bytes() == (res.out_dir / "sweep.parquet").read_bytes()
