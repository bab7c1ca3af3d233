"""One folder per run: ``timeseries.parquet``, ``manifest.json``, ``metrics.json``.

``timeseries.parquet`` has a ``time`` column (s) plus one float64 column per recorded
``component.variable``; the schema metadata ``mm_cosim.units`` maps columns to units.
``manifest.json`` records what was run (SSP path and sha256, algorithm, step, start/stop,
every parameter value applied, seeds, package versions, wall time, ``status``
complete | incomplete | failed and the error). ``metrics.json`` exists when the system
declares metrics. ``timeseries.csv`` is written on request.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

TIMESERIES = "timeseries.parquet"
MANIFEST = "manifest.json"
METRICS = "metrics.json"
CSV = "timeseries.csv"


@dataclass
class RunResult:
    status: str
    out_dir: Path | None
    metrics: dict
    columns: dict[str, np.ndarray]
    manifest: dict
    error: Exception | None = field(default=None, repr=False)

    def signal(self, name: str) -> np.ndarray:
        from .metrics import signal_matrix

        return signal_matrix(self.columns, name)


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=1, sort_keys=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def write_results(out_dir: str | os.PathLike, columns: dict[str, np.ndarray], manifest: dict,
                  metrics: dict | None = None, *, units: dict[str, str] | None = None,
                  csv: bool = False) -> Path:
    """Write a results folder (see module docstring) and return its path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {k: pa.array(np.asarray(v, dtype=float)) for k, v in columns.items()}
    table = pa.table(arrays)
    meta = {b"mm_cosim.units": json.dumps(units or {}).encode()}
    table = table.replace_schema_metadata(meta)
    tmp = out / (TIMESERIES + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out / TIMESERIES)
    if csv:
        names = list(columns)
        data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names]) if names else np.zeros((0, 0))
        np.savetxt(out / CSV, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
    elif (out / CSV).exists():  # a stale CSV of an earlier run into the same folder
        (out / CSV).unlink()
    if metrics:
        write_json(out / METRICS, metrics)
    elif (out / METRICS).exists():
        (out / METRICS).unlink()
    write_json(out / MANIFEST, manifest)
    return out


def read_results(path: str | os.PathLike) -> RunResult:
    """Load a results folder written by :func:`write_results`."""
    import pyarrow.parquet as pq

    p = Path(path)
    mf = p / MANIFEST
    if not mf.is_file():
        raise ConfigError(f"not a results folder (no {MANIFEST})", source=str(p))
    try:
        manifest = json.loads(mf.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ConfigError(f"malformed JSON: {e}", source=str(mf)) from e
    columns: dict[str, np.ndarray] = {}
    if (p / TIMESERIES).is_file():
        t = pq.read_table(p / TIMESERIES)
        columns = {n: t.column(n).to_numpy() for n in t.column_names}
    metrics = json.loads((p / METRICS).read_text(encoding="utf-8")) if (p / METRICS).is_file() else {}
    return RunResult(manifest.get("status", "unknown"), p, metrics, columns, manifest)


def read_units(path: str | os.PathLike) -> dict[str, str]:
    import pyarrow.parquet as pq

    md = pq.read_schema(Path(path) / TIMESERIES).metadata or {}
    raw = md.get(b"mm_cosim.units")
    return json.loads(raw) if raw else {}
