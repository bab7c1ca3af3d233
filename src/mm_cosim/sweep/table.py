"""``sweep.parquet``: one row per run, written and read with pyarrow (no pandas needed).

Columns: ``index`` (int64), ``run_id``, ``param:<key>`` (int64, float64 or string),
``status``, ``error``, ``wall_time_s`` (float64), ``out_dir`` (relative to the sweep
folder), ``metric:<name>`` (float64, NaN when a run has no value).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FIXED = ("index", "run_id")
TRAILING = ("status", "error", "wall_time_s", "out_dir")


def _validity(values: list):
    """Arrow validity bitmap (None -> null) or None when every value is present."""
    if all(v is not None for v in values):
        return None
    bits = np.packbits(np.array([v is not None for v in values], dtype=bool), bitorder="little")
    return pa.py_buffer(bits)


def _array(values: list, typ: pa.DataType) -> pa.Array:
    """``pa.array(values, type=typ)`` for bool, int64, float64 and string, built from buffers:
    ``pa.array`` imports pandas (~0.5 s of the sweep's serial part) when it is installed."""
    n, valid = len(values), _validity(values)
    if typ == pa.string():
        data = [b"" if v is None else v.encode("utf-8") for v in values]
        offsets = np.zeros(n + 1, dtype=np.int32)
        np.cumsum([len(b) for b in data], out=offsets[1:])
        return pa.Array.from_buffers(typ, n, [valid, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))])
    if typ == pa.bool_():
        bits = np.packbits(np.array([bool(v) for v in values], dtype=bool), bitorder="little")
        return pa.Array.from_buffers(typ, n, [valid, pa.py_buffer(bits)])
    dtype = np.int64 if typ == pa.int64() else np.float64
    vals = np.array([0 if v is None else v for v in values], dtype=dtype)
    return pa.Array.from_buffers(typ, n, [valid, pa.py_buffer(vals)])


def _column(values: list) -> pa.Array:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return _array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return _array(values, pa.int64())
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return _array([math.nan if v is None else float(v) for v in values], pa.float64())
    return _array([None if v is None else str(v) for v in values], pa.string())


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
        data[c] = _array(vals, pa.float64()) if c == "wall_time_s" else (
            _array([math.nan if v is None else float(v) for v in vals], pa.float64())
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
