"""One folder per run: ``timeseries.parquet``, ``manifest.json``, ``metrics.json``.

``timeseries.parquet`` has a ``time`` column (s) plus one float64 column per recorded
``component.variable``; the schema metadata ``mm_cosim.units`` maps columns to units.
``manifest.json`` records what was run (SSP path and sha256, algorithm, step, start/stop,
every parameter value applied, seeds, package versions, wall time, ``status``
complete | incomplete | failed and the error). ``metrics.json`` exists when the system
declares metrics. ``timeseries.csv`` is written on request.

While a run is going the folder is live (see :class:`ResultsFolder`): a lock file
``.mm_cosim.lock`` holds the pid of the run that owns the folder (a second run into it is
refused), the recorded rows are appended every few seconds of wall time to the spill file
``timeseries.spill`` (raw float64 rows behind a small JSON header, see :func:`read_spill`;
appending is a ``write(2)``, which releases the GIL, where a parquet part held it for
milliseconds and stalled a paced loop) and ``manifest.json`` says ``status: running``
with ``steps_done`` updated at every flush. At the end ``timeseries.parquet`` is written
and the spill removed. A run killed with SIGKILL leaves the spill and a ``running``
manifest whose pid is gone: :func:`read_results` reads the spill's whole rows, reports
the run as ``incomplete`` and, when it can take the folder's lock, converts the folder
to a finished one (``timeseries.parquet``, manifest ``incomplete``; :func:`recover_results`)
so every other reader (``load_results``, ``mm-cosim report``/``summary``) sees it too.
Every file but the spill is written under a unique temporary name and renamed.
"""
from __future__ import annotations

import json
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from .errors import ConfigError

TIMESERIES = "timeseries.parquet"
MANIFEST = "manifest.json"
METRICS = "metrics.json"
CSV = "timeseries.csv"
PARTS = "timeseries.parts"  # parquet parts streamed by earlier versions (still read, removed on open)
SPILL = "timeseries.spill"
SPILL_MAGIC = b"MMSPILL1"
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
    import pyarrow as pa
    import pyarrow.parquet as pq

    # dictionary encoding only where values repeat (text, integers, flags): a float signal
    # rarely does, and trying it took half of a 3000 x 77 time series' write (17 -> 9 ms,
    # the file 14 % smaller); the values are the same either way
    dict_cols = [f.name for f in table.schema if not pa.types.is_floating(f.type)]
    tmp = _tmp_name(path)
    try:
        pq.write_table(table, tmp, use_dictionary=dict_cols)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_all(fd: int, mv: memoryview) -> None:
    while mv:
        mv = mv[os.write(fd, mv):]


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
        self._spill_fd: int | None = None
        self._spill_cols = 0
        self._live: tuple[str, list, Path] | None = None

    @classmethod
    def open(cls, path: str | os.PathLike) -> "ResultsFolder":
        f = cls(path)
        f._open()
        return f

    def _lock(self) -> bool:
        """Take the lock of an existing folder without waiting (recovery); False if taken."""
        fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        if self._take_lock(fd):
            return True
        os.close(fd)
        return False

    def _take_lock(self, fd: int) -> bool:
        """``flock`` the open lock file ``fd`` without waiting and write this pid in it
        (the folder's owner from then on); False when another process holds it."""
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return True

    def _open(self) -> None:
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
        if not self._take_lock(fd):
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
                              element="--out")
        # what an earlier run left here would mix with this one's results
        import shutil

        shutil.rmtree(out / PARTS, ignore_errors=True)
        for name in (TIMESERIES, CSV, METRICS, SPILL):
            (out / name).unlink(missing_ok=True)
        for stale in out.glob(".*.tmp"):
            stale.unlink(missing_ok=True)

    # -- while running ---------------------------------------------------------------
    def begin_rows(self, names: Sequence[str], t0: float, h: float,
                   units: dict[str, str] | None = None) -> None:
        """Create the spill of the rows to come, header only (``names``: the recorded
        columns without ``time``; row ``k`` is at ``t0 + k*h``). Called before the loop,
        so a flush only appends."""
        head = json.dumps({"format": "mm_cosim.spill", "version": 1, "dtype": "<f8", "order": "rows",
                           "t0": float(t0), "h": float(h), "columns": list(names), "units": units or {},
                           "run_id": self.run_id}).encode()
        head += b" " * (-(len(head) + 16) % 8)  # the rows start 8-byte aligned
        self._close_spill()
        self._spill_cols = len(names)
        self._spill_fd = os.open(self.path / SPILL, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        _write_all(self._spill_fd, memoryview(SPILL_MAGIC + len(head).to_bytes(8, "little") + head))

    def append_rows(self, blocks: Iterable[np.ndarray]) -> None:
        """Append row blocks (C-contiguous float64, ``(k, len(names))``) to the spill of
        :meth:`begin_rows`.

        Called from the recorder's writer thread: the Python work is a few calls per block;
        the copy into the page cache happens inside ``writev(2)`` with the GIL released.
        The file is never rewritten, so a reader (or a killed writer) sees whole rows plus
        at most one partial row at the end, which :func:`read_spill` drops."""
        fd = self._spill_fd
        if fd is None:
            raise RuntimeError("append_rows before begin_rows")
        bufs = []
        for b in blocks:
            if b.dtype != np.float64 or b.ndim != 2 or b.shape[1] != self._spill_cols \
                    or not b.flags.c_contiguous:
                raise ValueError(f"a spill block must be C-contiguous float64 (k, {self._spill_cols}), "
                                 f"got {b.dtype} {b.shape}")
            bufs.append(memoryview(b).cast("B"))
        for k in range(0, len(bufs), 512):  # one syscall per 512 blocks (IOV_MAX is 1024)
            group = bufs[k:k + 512]
            n = os.writev(fd, group)
            for mv in group:  # a short write (a signal, a full disk): the rest one by one
                if n >= len(mv):
                    n -= len(mv)
                    continue
                _write_all(fd, mv[n:])
                n = 0

    def write_manifest(self, manifest: dict, *, live: bool = False) -> None:
        """Write ``manifest.json``. ``live``: also keep its text as the template that
        :meth:`update_manifest` rewrites at every flush (no JSON encoding then)."""
        data = {**manifest, "run_id": self.run_id, "pid": os.getpid()}
        if not live:
            write_json(self.path / MANIFEST, data)
            return
        mark = f"@mm_cosim.{uuid.uuid4().hex}."
        for key in ("steps_done", "wall_time_s"):
            data[key] = mark + key
        text = json.dumps(_jsonable(data), indent=1, sort_keys=False) + "\n"
        self._live = (text, [(f'"{mark}{k}"', k) for k in ("steps_done", "wall_time_s")],
                      _tmp_name(self.path / MANIFEST))
        self.update_manifest(steps_done=manifest.get("steps_done", 0), wall_time_s=manifest.get("wall_time_s", 0.0))

    def update_manifest(self, **values) -> None:
        """Rewrite the live manifest with new ``steps_done`` / ``wall_time_s`` (str.replace
        on the template of :meth:`write_manifest` ``live=True``; written under a temporary
        name fixed at that call, then renamed: few syscalls, no JSON encoding)."""
        text, marks, tmp = self._live
        for mark, key in marks:
            text = text.replace(mark, json.dumps(values[key]))
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, memoryview(text.encode()))
            finally:
                os.close(fd)
            os.replace(tmp, self.path / MANIFEST)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def _close_spill(self) -> None:
        if self._spill_fd is not None:
            os.close(self._spill_fd)
            self._spill_fd = None

    # -- at the end ------------------------------------------------------------------
    def finish(self, columns: dict[str, np.ndarray], manifest: dict, metrics: dict | None = None, *,
               units: dict[str, str] | None = None, csv: bool = False) -> Path:
        import shutil

        out = self.path
        _write_parquet(out / TIMESERIES, _table(columns, units, self.run_id))
        self._close_spill()
        (out / SPILL).unlink(missing_ok=True)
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
        self._close_spill()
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


def read_spill(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """The whole rows of a spill file (``timeseries.spill``) as columns (``time`` first)
    and its header (``columns``, ``units``, ``run_id``, ``t0``, ``h``).

    Layout: 8 bytes ``MMSPILL1``, the header length ``n`` (uint64 little-endian), ``n``
    bytes of JSON (space-padded so the rows start at a multiple of 8), then the rows:
    ``len(columns)`` float64 (little-endian) per row, row ``k`` at ``t0 + k*h``. A partial
    last row (the writer was killed inside a write) is dropped; a file cut inside the
    header reads as no rows."""
    p = Path(path)
    with open(p, "rb") as f:
        raw = f.read()
    if len(raw) < 16 or raw[:8] != SPILL_MAGIC:
        if raw[:8] == SPILL_MAGIC[:len(raw[:8])]:  # created, header not (fully) written
            return {"time": np.empty(0)}, {}
        raise ConfigError("not a results spill file (bad magic)", source=str(p))
    n = int.from_bytes(raw[8:16], "little")
    if len(raw) < 16 + n:
        return {"time": np.empty(0)}, {}
    try:
        head = json.loads(raw[16:16 + n])
    except json.JSONDecodeError as e:
        raise ConfigError(f"malformed spill header: {e}", source=str(p)) from e
    names = head["columns"]
    width = 8 * len(names)
    rows = (len(raw) - 16 - n) // width if width else 0
    d = np.frombuffer(raw, dtype="<f8", count=rows * len(names), offset=16 + n).reshape(rows, len(names))
    # the same expression as Recorder.columns, so the times are bit-identical
    cols = {"time": head["t0"] + np.arange(0, rows) * head["h"]}
    for j, name in enumerate(names):
        cols[name] = d[:, j].astype(np.float64, copy=True)
    return cols, head


def _killed(manifest: dict) -> bool:
    return manifest.get("status") == "running" and isinstance(manifest.get("pid"), int) \
        and not pid_alive(manifest["pid"])


def _killed_error(manifest: dict) -> dict:
    return manifest.get("error") or {
        "type": "Killed", "message": f"the run (pid {manifest['pid']}) ended without finishing "
                                     f"(killed); rows up to the last flush are kept"}


def recover_results(path: str | os.PathLike) -> bool:
    """Finish the folder of a killed run (spill + ``running`` manifest of a dead pid): write
    ``timeseries.parquet`` from the spill's rows (units and run_id kept), the manifest as
    ``incomplete`` (error ``Killed``, ``steps_done`` from the rows) and remove the spill.
    Takes the folder's lock first; returns False (nothing changed) when the folder is not
    such a folder, is locked by a live run or cannot be written."""
    p = Path(path)
    if not (p / SPILL).is_file() or (p / TIMESERIES).exists():
        return False
    try:
        folder = ResultsFolder(p)
        if not folder._lock():
            return False
    except (OSError, ConfigError):
        return False
    try:
        manifest = json.loads((p / MANIFEST).read_text(encoding="utf-8"))
        if not _killed(manifest) or not (p / SPILL).is_file():
            return False
        cols, head = read_spill(p / SPILL)
        if not head:
            return False
        manifest["status"] = "incomplete"
        manifest["error"] = _killed_error(manifest)
        manifest["steps_done"] = max(0, len(cols["time"]) - 1)
        manifest["recovered_from"] = SPILL
        _write_parquet(p / TIMESERIES, _table(cols, head.get("units"), head.get("run_id")))
        write_json(p / MANIFEST, manifest)  # pid and run_id stay those of the killed run
        (p / SPILL).unlink(missing_ok=True)
        return True
    except (OSError, ValueError, KeyError, ConfigError):
        return False
    finally:
        folder.close()


def read_results(path: str | os.PathLike) -> RunResult:
    """Load a results folder written by :func:`write_results` or a run (finished, live,
    or killed: see the module docstring; a killed run's folder is recovered on the way)."""
    import pyarrow.parquet as pq

    p = Path(path)
    mf = p / MANIFEST
    if not mf.is_file():
        raise ConfigError(f"not a results folder (no {MANIFEST})", source=str(p))
    if (p / SPILL).is_file() and not (p / TIMESERIES).exists():
        recover_results(p)
    try:
        manifest = json.loads(mf.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ConfigError(f"malformed JSON: {e}", source=str(mf)) from e
    columns: dict[str, np.ndarray] = {}
    if (p / TIMESERIES).is_file():
        t = pq.read_table(p / TIMESERIES)
        columns = {n: t.column(n).to_numpy() for n in t.column_names}
    elif (p / SPILL).is_file():  # a run still going, or killed and not recoverable here
        columns = read_spill(p / SPILL)[0]
    elif (p / PARTS).is_dir():  # a killed run of an earlier version: its parquet parts
        import pyarrow as pa

        parts = sorted((p / PARTS).glob("part-*.parquet"))
        if parts:
            t = pa.concat_tables([pq.read_table(x) for x in parts])
            columns = {n: t.column(n).to_numpy() for n in t.column_names}
    if _killed(manifest):
        manifest["status"] = "incomplete"
        manifest["error"] = _killed_error(manifest)
    metrics = json.loads((p / METRICS).read_text(encoding="utf-8")) if (p / METRICS).is_file() else {}
    return RunResult(manifest.get("status", "unknown"), p, metrics, columns, manifest)


def read_units(path: str | os.PathLike) -> dict[str, str]:
    import pyarrow.parquet as pq

    md = pq.read_schema(Path(path) / TIMESERIES).metadata or {}
    raw = md.get(b"mm_cosim.units")
    return json.loads(raw) if raw else {}
