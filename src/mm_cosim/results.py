"""One folder per run: ``timeseries.parquet``, ``manifest.json``, ``metrics.json``.

``timeseries.parquet`` has a ``time`` column (s) plus one float64 column per recorded
``component.variable``; the schema metadata ``mm_cosim.units`` maps columns to units.
``manifest.json`` records what was run (SSP path and sha256, algorithm, step, start/stop,
every parameter value applied, seeds, package versions, wall time, ``status``
complete | incomplete | failed and the error). ``metrics.json`` exists when the system
declares metrics. ``timeseries.csv`` is written on request.

While a run is going the folder is live (see :class:`ResultsFolder`): a lock file
``.mm_cosim.lock`` holds the pid of the run that owns the folder (a second run into it is
refused), the recorded rows are appended every few seconds of wall time as complete
parquet files ``timeseries.parts/part-NNNNNN.parquet`` and ``manifest.json`` says
``status: running``. At the end the parts are replaced by one ``timeseries.parquet``.
A run killed with SIGKILL leaves the parts (readable: :func:`read_results` reads them)
and a ``running`` manifest whose pid is gone; :func:`read_results` reports it as
``incomplete``. Every file is written under a unique temporary name and renamed.
"""
from __future__ import annotations

import json
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

TIMESERIES = "timeseries.parquet"
MANIFEST = "manifest.json"
METRICS = "metrics.json"
CSV = "timeseries.csv"
PARTS = "timeseries.parts"
LOCK = ".mm_cosim.lock"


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


def _tmp_name(path: Path) -> Path:
    """A unique sibling of ``path`` for write-then-rename (never shared by two writers)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")


def write_json(path: Path, data: dict) -> None:
    tmp = _tmp_name(path)
    try:
        tmp.write_text(json.dumps(_jsonable(data), indent=1, sort_keys=False) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def float64_array(values):
    """A pyarrow float64 array over the bytes of ``values`` (NaN stays a value, no nulls),
    the same array as ``pa.array(np.asarray(values, dtype=float))``. Built from the buffer
    because ``pa.array`` imports pandas (~0.5 s) when it is installed, in every process that
    writes results (each sweep worker included), although nothing here uses pandas."""
    import pyarrow as pa

    a = np.ascontiguousarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"a column must be 1-D, got shape {a.shape}")
    return pa.Array.from_buffers(pa.float64(), len(a), [None, pa.py_buffer(a)])


def _table(columns: dict[str, np.ndarray], units: dict[str, str] | None, run_id: str | None = None):
    import pyarrow as pa

    table = pa.table({k: float64_array(v) for k, v in columns.items()})
    meta = {b"mm_cosim.units": json.dumps(units or {}).encode()}
    if run_id:
        meta[b"mm_cosim.run_id"] = run_id.encode()
    return table.replace_schema_metadata(meta)


def _write_parquet(path: Path, table) -> None:
    import pyarrow.parquet as pq

    tmp = _tmp_name(path)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class ResultsFolder:
    """A results folder owned by one run: created, checked writable and locked on
    :meth:`open` (before anything is loaded), streamed to while running, finished once.

    The lock is an ``flock`` on ``.mm_cosim.lock`` (released by the kernel however the
    process ends); the file holds the owner's pid. A second run into a locked folder
    gets a :class:`ConfigError` naming that pid. ``run_id`` (a random hex string) is
    written into the manifest and the parquet metadata, so readers can check that both
    come from the same run.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.run_id = uuid.uuid4().hex
        self._fd: int | None = None
        self._parts = 0

    @classmethod
    def open(cls, path: str | os.PathLike) -> "ResultsFolder":
        f = cls(path)
        f._open()
        return f

    def _open(self) -> None:
        import fcntl

        import pyarrow.parquet  # noqa: F401 - imported now, not by the first part written mid-run

        out = self.path
        try:
            out.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise ConfigError("results folder is an existing file, not a folder", source=str(out),
                              element="--out") from None
        except OSError as e:
            raise ConfigError(f"cannot create the results folder: {e.strerror}", source=str(out),
                              element="--out") from None
        if not os.access(out, os.W_OK | os.X_OK):
            raise ConfigError("results folder is not writable", source=str(out), element="--out")
        try:
            fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise ConfigError(f"results folder is not writable: {e.strerror}", source=str(out),
                              element="--out") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = ""
            for _ in range(50):  # the owner writes its pid right after taking the lock
                other = os.pread(fd, 64, 0).decode(errors="replace").strip()
                if other:
                    break
                import time

                time.sleep(0.01)
            os.close(fd)
            raise ConfigError(f"results folder is in use by another run (pid {other or 'unknown'}); "
                              f"wait for it or choose another --out", source=str(out),
                              element="--out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        # what an earlier run left here would mix with this one's results
        import shutil

        shutil.rmtree(out / PARTS, ignore_errors=True)
        for name in (TIMESERIES, CSV, METRICS):
            (out / name).unlink(missing_ok=True)
        for stale in out.glob(".*.tmp"):
            stale.unlink(missing_ok=True)

    # -- while running ---------------------------------------------------------------
    def write_part(self, columns: dict[str, np.ndarray], units: dict[str, str] | None = None) -> Path:
        """Append rows as the next complete parquet file under ``timeseries.parts/``."""
        d = self.path / PARTS
        d.mkdir(exist_ok=True)
        self._parts += 1
        p = d / f"part-{self._parts:06d}.parquet"
        _write_parquet(p, _table(columns, units, self.run_id))
        return p

    def write_manifest(self, manifest: dict) -> None:
        write_json(self.path / MANIFEST, {**manifest, "run_id": self.run_id, "pid": os.getpid()})

    # -- at the end ------------------------------------------------------------------
    def finish(self, columns: dict[str, np.ndarray], manifest: dict, metrics: dict | None = None, *,
               units: dict[str, str] | None = None, csv: bool = False) -> Path:
        import shutil

        out = self.path
        _write_parquet(out / TIMESERIES, _table(columns, units, self.run_id))
        shutil.rmtree(out / PARTS, ignore_errors=True)
        if csv:
            names = list(columns)
            data = (np.column_stack([np.asarray(columns[n], dtype=float) for n in names]) if names
                    else np.zeros((0, 0)))
            tmp = _tmp_name(out / CSV)
            try:
                np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
                os.replace(tmp, out / CSV)
            finally:
                tmp.unlink(missing_ok=True)
        if metrics:
            write_json(out / METRICS, metrics)
        self.write_manifest(manifest)
        return out

    def close(self) -> None:
        """Release the lock (the lock file stays: unlinking it would race a new owner)."""
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_results(out_dir: str | os.PathLike, columns: dict[str, np.ndarray], manifest: dict,
                  metrics: dict | None = None, *, units: dict[str, str] | None = None,
                  csv: bool = False) -> Path:
    """Write a results folder (see module docstring) in one go and return its path
    (takes the folder's lock for the time of the write)."""
    with ResultsFolder.open(out_dir) as f:
        return f.finish(columns, manifest, metrics, units=units, csv=csv)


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
    elif (p / PARTS).is_dir():  # a run still going, or killed: the rows streamed so far
        import pyarrow as pa

        parts = sorted((p / PARTS).glob("part-*.parquet"))
        if parts:
            t = pa.concat_tables([pq.read_table(x) for x in parts])
            columns = {n: t.column(n).to_numpy() for n in t.column_names}
    if manifest.get("status") == "running" and isinstance(manifest.get("pid"), int) \
            and not pid_alive(manifest["pid"]):
        manifest["status"] = "incomplete"
        manifest["error"] = manifest.get("error") or {
            "type": "Killed", "message": f"the run (pid {manifest['pid']}) ended without finishing "
                                         f"(killed); rows up to the last flush are kept"}
    metrics = json.loads((p / METRICS).read_text(encoding="utf-8")) if (p / METRICS).is_file() else {}
    return RunResult(manifest.get("status", "unknown"), p, metrics, columns, manifest)


def read_units(path: str | os.PathLike) -> dict[str, str]:
    import pyarrow.parquet as pq

    md = pq.read_schema(Path(path) / TIMESERIES).metadata or {}
    raw = md.get(b"mm_cosim.units")
    return json.loads(raw) if raw else {}
