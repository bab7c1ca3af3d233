"""One run of a sweep, executed in a worker process: call the master, return a table row.

The row is plain JSON (``run_id``, ``index``, ``status``, ``error``, ``wall_time_s``,
``out_dir`` relative to the sweep folder, ``param:<key>`` per swept parameter and
``metric:<name>`` per scalar metric) and is also written to ``<run>/row.json`` when the
run ends, which is what ``--resume`` looks for. A run that raises is recorded with
status ``error`` and the message; it never propagates out of :func:`run_one`.
"""
from __future__ import annotations

import importlib
import json
import math
import os
import time
import traceback
from pathlib import Path
from typing import Any, Callable

DEFAULT_RUNNER = "mm_cosim.cosim:run_ssp"
ROW_FILE = "row.json"


def resolve(path: str) -> Callable:
    """``"package.module:function"`` -> the function."""
    mod, _, fn = path.partition(":")
    return getattr(importlib.import_module(mod), fn)


def flatten_metrics(metrics: Any, prefix: str = "") -> dict[str, float]:
    """Nested metrics -> ``{"a.b": x}``; lists of numbers become ``a.b[1]`` .. ``a.b[n]``
    (1-based, as FMI structured names); non-numeric leaves are dropped."""
    out: dict[str, float] = {}
    if isinstance(metrics, dict):
        for k, v in metrics.items():
            out.update(flatten_metrics(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(metrics, (list, tuple)):
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in metrics):
            for i, v in enumerate(metrics, 1):
                out[f"{prefix}[{i}]"] = float(v)
        else:
            for i, v in enumerate(metrics, 1):
                out.update(flatten_metrics(v, f"{prefix}[{i}]"))
    elif isinstance(metrics, bool):
        out[prefix] = float(metrics)
    elif isinstance(metrics, (int, float)):
        out[prefix] = float(metrics)
    return out


def metric_value(flat: dict[str, float], name: str) -> float:
    """A scalar metric by name; a vector metric (``name[i]`` keys) is summed over its axes
    (e.g. ``position.itae`` = ITAE x + y + z). ``nan`` when absent."""
    if name in flat:
        return flat[name]
    parts = [v for k, v in flat.items() if k.startswith(name + "[") and k.endswith("]")]
    if not parts and name.startswith(("position.", "orientation.", "after_transient.")):
        return metric_value(flat, "tracking." + name)  # stored once, under tracking
    return float(sum(parts)) if parts else math.nan


def _jsonable(v: Any) -> Any:
    if hasattr(v, "item"):
        return v.item()
    return v


def run_one(task: dict) -> dict:
    """Execute one run described by ``task`` (see :func:`mm_cosim.sweep.engine.make_tasks`)."""
    out_dir = Path(task["out_dir"])
    out_dir.mkdir(parents=True, exist_ok=True)
    row: dict[str, Any] = {"run_id": task["run_id"], "index": task["index"],
                           "out_dir": task["rel_dir"], "status": "error", "error": ""}
    row.update({f"param:{k}": _jsonable(v) for k, v in task["point"].items()})
    t0 = time.perf_counter()
    try:
        runner = resolve(task.get("runner") or DEFAULT_RUNNER)
        kw = {"stop_time": task["stop_time"], "step": task["step"], "ssv": task["ssv"],
              "params": task["params"], "out": str(out_dir)}
        if task.get("algorithm") and task["algorithm"] != "jacobi":
            kw["algorithm"] = task["algorithm"]
        res = runner(task["ssp"], **kw)
        row["status"] = str(getattr(res, "status", "complete"))
        metrics = getattr(res, "metrics", None) or {}
        for k, v in flatten_metrics(metrics).items():
            row[f"metric:{k}"] = v
        if not task.get("keep_timeseries", True):
            ts = out_dir / "timeseries.parquet"
            if ts.exists():
                ts.unlink()
        err = (getattr(res, "manifest", None) or {}).get("error") if row["status"] != "complete" else None
        if err:
            row["error"] = str(err)
    except Exception as e:  # recorded, never fatal to the sweep
        row["status"] = "error"
        row["error"] = f"{type(e).__name__}: {e}"
        (out_dir / "error.txt").write_text(traceback.format_exc(), encoding="utf-8")
    row["wall_time_s"] = time.perf_counter() - t0
    write_row(out_dir, row)
    return row


def write_row(out_dir: Path, row: dict) -> None:
    tmp = out_dir / f".{ROW_FILE}.{os.getpid()}"
    tmp.write_text(json.dumps(row, indent=1, default=str), encoding="utf-8")
    os.replace(tmp, out_dir / ROW_FILE)  # atomic: an interrupted run leaves no row


def read_row(out_dir: Path) -> dict | None:
    f = Path(out_dir) / ROW_FILE
    if not f.is_file():
        return None
    try:
        return json.loads(f.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
