"""``sweep.parquet``: one row per run, written and read with pyarrow (no pandas needed).

Columns: ``index`` (int64), ``run_id``, ``param:<key>`` (int64, float64 or string),
``status``, ``error``, ``wall_time_s`` (float64), ``out_dir`` (relative to the sweep
folder), ``metric:<name>`` (float64, NaN when a run has no value).
"""
from __future__ import annotations

import math
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

FIXED = ("index", "run_id")
TRAILING = ("status", "error", "wall_time_s", "out_dir")


def _column(values: list) -> pa.Array:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([math.nan if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def column_order(rows: list[dict]) -> list[str]:
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r))
    params = [k for k in keys if k.startswith("param:")]
    metrics = sorted(k for k in keys if k.startswith("metric:"))
    other = [k for k in keys if k not in FIXED and k not in TRAILING and k not in params and k not in metrics]
    return list(FIXED) + params + list(TRAILING) + sorted(other) + metrics


def write_table(rows: list[dict], path: Path) -> Path:
    rows = sorted(rows, key=lambda r: r["index"])
    cols = column_order(rows)
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        data[c] = pa.array(vals, type=pa.float64()) if c == "wall_time_s" else (
            pa.array([math.nan if v is None else float(v) for v in vals], type=pa.float64())
            if c.startswith("metric:") else _column(vals))
    tmp = Path(path).with_suffix(".tmp")
    pq.write_table(pa.table(data), tmp)
    tmp.replace(path)
    return Path(path)


def read_table(path: str | Path) -> dict[str, list]:
    """``sweep.parquet`` (or a sweep folder) -> ``{column: list}``."""
    p = Path(path)
    if p.is_dir():
        p = p / "sweep.parquet"
    return pq.read_table(p).to_pydict()
