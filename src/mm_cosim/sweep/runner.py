"""One run of a sweep, executed in a worker process: call the master, return a table row.

The row is plain JSON (``run_id``, ``index``, ``status``, ``error``, ``wall_time_s``,
``out_dir`` relative to the sweep folder, ``param:<key>`` per swept parameter and
``metric:<name>`` per scalar metric) and is also written to ``<run>/row.json`` when the
run ends, which is what ``--resume`` looks for. A run that raises is recorded with
status ``error`` and the message; it never propagates out of :func:`run_one`.

Worker reuse (``task["reuse"]``, default on, default runner only): a worker process keeps
the FMU instances of a system between runs instead of extracting, loading and
instantiating every FMU again (about half a second per run for S2, dominated by unzipping
and deleting the FMU folders). Each kept instance is a :class:`ReusedFMU`, handed to the
master through ``run_ssp(replace=...)``: at the start of every run after the first it is
reset with ``fmi2Reset`` (FMI 2.0 4.2.1: back to the state right after
``fmi2Instantiate``, all variables at their start values; pythonfmu re-creates the slave
object), then the master sets the run's start values as for a fresh instance. The master's
``free`` keeps it; a run that does not complete frees the instances it used, so the next
run starts from a fresh load. A reset that fails falls back to a fresh instance too.
Results are bit-identical to fresh runs (tests/test_sweep_reuse.py). The run's
manifest.json still names each unit's FMU file, with ``"reused"`` = how many runs this
instance served before. Every run's manifest also gets ``sweep_worker`` (the worker's pid,
the run's CPU time and the worker's CPU time so far, s).
"""
from __future__ import annotations

import atexit
import importlib
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Sequence

from ..cosim.participant import Participant

DEFAULT_RUNNER = "mm_cosim.cosim:run_ssp"
ROW_FILE = "row.json"


class ReusedFMU(Participant):
    """An FMU unit (FMI 2.0/3.0 :class:`~mm_cosim.cosim.fmu_unit.FMUParticipant`) kept alive
    across runs of one worker (see the module docstring). Delegates every call to the
    wrapped unit; ``instantiate`` resets a used instance, ``free`` keeps it, :meth:`close`
    really frees it."""

    def __init__(self, name: str, fmu_path: Path, model_description=None, unzip_dir: str | None = None):
        from ..cosim.fmu_unit import make_fmu_participant

        self.name = name
        self.fmu_path = Path(fmu_path)
        self._md = model_description
        self._unzip = unzip_dir  # a folder the sweep's parent extracted (shared, not ours), or None
        self.inner = make_fmu_participant(name, fmu_path, model_description=model_description, unzip_dir=unzip_dir)
        self.runs = 0  # runs this instance served (0: not instantiated yet)
        self.resets = 0

    # -- life cycle ---------------------------------------------------------------------
    def instantiate(self) -> None:
        if self.runs and self.inner.fmu is not None:
            try:
                self.inner.reset()  # fmi2Reset / fmi3Reset
                self.resets += 1
                self.runs += 1
                return
            except Exception:  # noqa: BLE001 - an FMU that cannot reset gets a fresh instance
                self.close()
        if self.inner.fmu is None and self.runs:
            from ..cosim.fmu_unit import make_fmu_participant

            self.inner = make_fmu_participant(self.name, self.fmu_path, model_description=self._md,
                                              unzip_dir=self._unzip)
        self.inner.instantiate()
        self.runs = 1

    def setup(self, start_time: float, stop_time: float | None) -> None:
        self.inner.setup(start_time, stop_time)

    def exit_initialization(self) -> None:
        self.inner.exit_initialization()

    def terminate(self) -> None:
        self.inner.terminate()

    def free(self) -> None:
        """Kept for the next run (the master calls this at the end of every run)."""

    def close(self) -> None:
        """Free the instance and its extracted folder (idempotent)."""
        try:
            self.inner.terminate()
        except Exception:  # noqa: BLE001 - freeing matters, not how terminate went
            pass
        self.inner.free()

    # -- delegated ----------------------------------------------------------------------
    @property
    def variables(self):
        return self.inner.variables

    @property
    def can_get_set_state(self) -> bool:  # type: ignore[override]
        return self.inner.can_get_set_state

    def set_real(self, vrs: Sequence[int], values) -> None:
        self.inner.set_real(vrs, values)

    def get_real(self, vrs: Sequence[int]):
        return self.inner.get_real(vrs)

    def set_integer(self, vrs, values) -> None:
        self.inner.set_integer(vrs, values)

    def set_boolean(self, vrs, values) -> None:
        self.inner.set_boolean(vrs, values)

    def set_string(self, vrs, values) -> None:
        self.inner.set_string(vrs, values)

    def get_integer(self, vrs):
        return self.inner.get_integer(vrs)

    def get_boolean(self, vrs):
        return self.inner.get_boolean(vrs)

    def real_reader(self, vrs):
        return self.inner.real_reader(vrs)

    def real_writer(self, vrs):
        return self.inner.real_writer(vrs)

    def do_step(self, t: float, h: float) -> None:
        self.inner.do_step(t, h)

    def get_state(self):
        return self.inner.get_state()

    def set_state(self, state) -> None:
        self.inner.set_state(state)

    def free_state(self, state) -> None:
        self.inner.free_state(state)


# this worker's kept instances: (ssp path, component path) -> ReusedFMU
_KEPT: dict[tuple[str, str], ReusedFMU] = {}
# ssp path -> (the sweep that resolved it, component paths of its FMU units with (file, size,
# mtime) of each FMU). Resolved again at each new sweep: a worker of a running Dask cluster
# outlives sweeps, between which the system may name other FMU files (an edited SSD, a block
# rebuilt under a new build key)
_SYSTEMS: dict[str, tuple[str | None, dict[str, tuple[str, int, int]]]] = {}


def _fmu_key(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return (str(path), st.st_size, st.st_mtime_ns)


def fmu_units(ssp: str, stop_time=None, step=None) -> dict[str, str]:
    """Component path -> FMU file of every FMU component of ``ssp`` (the system is loaded
    with :func:`mm_cosim.cosim.load`, which builds missing project FMUs; nothing is
    extracted). The sweep's parent calls it once and passes the result in each task
    (``task["fmus"]``), so workers do not each load the system (~0.2 s) to find them."""
    from ..cosim import load
    from ..cosim.fmu_unit import FMUParticipant

    ex = load(ssp, stop_time=stop_time, step=step)
    try:
        return {u.name: str(u.fmu_path) for u in ex.units
                if isinstance(u.participant, FMUParticipant) and u.fmu_path is not None}
    finally:
        close = getattr(ex, "close", None)
        if close is not None:
            close()


def _shared_dir(unzip: dict | None, name: str, fk: tuple[str, int, int]) -> str | None:
    """The folder the parent extracted ``name``'s FMU into (``task["unzip"]``: component ->
    [folder, size, mtime_ns] of the file it came from), if it is of this very file."""
    got = (unzip or {}).get(name)
    if got and (int(got[1]), int(got[2])) == fk[1:] and Path(got[0], "modelDescription.xml").is_file():
        return str(got[0])
    return None


def _folder_description(folder: str | None):
    """The model description of an FMU the parent extracted (and checked: it read the same
    file), parsed from the folder's XML instead of opening the archive again (~25 ms per
    S2 FMU at a worker's first run); None: the unit reads it from the FMU file."""
    if folder is None:
        return None
    try:
        from fmpy import read_model_description

        return read_model_description(os.path.join(folder, "modelDescription.xml"), validate=False)
    except Exception:  # noqa: BLE001 - the unit reads the archive and reports what is wrong
        return None


_EXIT_PID: int | None = None


def _free_at_exit() -> None:
    """Make this process free its kept instances when it exits. ``atexit`` covers a plain or
    spawned process; a worker forked by the pool's fork server ends with ``os._exit`` after
    ``multiprocessing``'s own finalizers, which is where :func:`release` is registered too
    (once per pid: a forked child starts with an empty finalizer registry)."""
    global _EXIT_PID
    if _EXIT_PID != os.getpid():
        from multiprocessing import util

        util.Finalize(None, release, exitpriority=10)
        _EXIT_PID = os.getpid()


def kept_units(ssp: str, stop_time=None, step=None, fmus: dict[str, str] | None = None,
               unzip: dict[str, list] | None = None, sweep: str | None = None) -> dict[str, ReusedFMU]:
    """The :class:`ReusedFMU` of every FMU component of ``ssp`` in this worker, made on the
    first call (``fmus`` as from :func:`fmu_units`, found with it when not given; ``unzip``:
    folders the parent extracted them into, see :func:`mm_cosim.sweep.engine.shared_unzip`,
    else each instance extracts its own copy). The components' FMU files are found once per
    ``sweep`` (its id, ``task["sweep_id"]``; ~10 ms in a warm worker), so a worker that
    outlives a sweep sees the next one's system; an FMU file that changed since, or that a
    component no longer uses, gets a fresh instance."""
    _free_at_exit()
    key = str(Path(ssp).resolve())
    got = _SYSTEMS.get(key)
    if got is None or (sweep is not None and got[0] != sweep):
        found = fmus if fmus is not None else fmu_units(ssp, stop_time, step)
        got = _SYSTEMS[key] = (sweep, {name: _fmu_key(Path(f)) for name, f in found.items()})
        for k in [k for k in _KEPT if k[0] == key and k[1] not in got[1]]:  # components gone
            _KEPT.pop(k).close()
    comps = got[1]
    out = {}
    for name, fk in comps.items():
        kept = _KEPT.get((key, name))
        if kept is not None and _fmu_key(kept.fmu_path) != fk:
            kept.close()
            kept = None
        if kept is None:
            shared = _shared_dir(unzip, name, fk)
            kept = _KEPT[(key, name)] = ReusedFMU(name, Path(fk[0]), unzip_dir=shared,
                                                  model_description=_folder_description(shared))
        out[name] = kept
    return out


def release(ssp: str | None = None) -> None:
    """Free this worker's kept instances (of one system, or all)."""
    key = None if ssp is None else str(Path(ssp).resolve())
    for k in [k for k in _KEPT if key is None or k[0] == key]:
        try:
            _KEPT.pop(k).close()
        except Exception:  # noqa: BLE001 - free the others
            pass
    if key is None:
        _SYSTEMS.clear()
    else:
        _SYSTEMS.pop(key, None)


atexit.register(release)


def _process_started() -> float | None:
    """When this process started (``time.time()`` scale, s, 10 ms resolution; Linux
    ``/proc/self/stat``), None elsewhere."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        ago = time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
        return time.time() - ago
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def _note_worker(out_dir: Path, units: dict[str, ReusedFMU], worker: dict) -> None:
    """Name the FMU files and the reuse count in the run's manifest.json (the master only
    knows the replacement participants) and add ``sweep_worker``: this worker's pid, the
    run's CPU time (all threads, and the run's own thread: the rest is e.g. a Dask worker's
    event loop), the worker's CPU time so far (s; what the benchmark splits into
    per-worker start-up and per-run cost) and when the run started and ended (``time.time()``,
    s since the epoch: the benchmark's span of the runs)."""
    f = out_dir / "manifest.json"
    try:
        man = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):  # no results written (bad input): nothing to annotate
        return
    for name, u in units.items():
        man.setdefault("units", {})[name] = {"fmu": str(u.fmu_path), "participant": type(u.inner).__name__,
                                             "reused": u.runs - 1, "shared_unzip": u._unzip is not None}
    man["sweep_worker"] = worker
    tmp = f.with_suffix(".tmp")
    tmp.write_text(json.dumps(man, indent=1, default=str), encoding="utf-8")
    os.replace(tmp, f)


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
    t0, c0, th0, e0 = time.perf_counter(), time.process_time(), time.thread_time(), time.time()
    units: dict[str, ReusedFMU] = {}

    def note() -> None:
        c, th = time.process_time(), time.thread_time()
        _note_worker(out_dir, units, {"pid": os.getpid(), "run_cpu_s": c - c0, "run_thread_cpu_s": th - th0,
                                      "process_cpu_s": c, "started": e0, "ended": time.time(),
                                      "process_started": _process_started(),
                                      "preloaded": getattr(sys.modules.get("mm_cosim.sweep.preload"),
                                                           "PRELOADED", None)})

    try:
        runner = resolve(task.get("runner") or DEFAULT_RUNNER)
        kw = {"stop_time": task["stop_time"], "step": task["step"], "ssv": task["ssv"],
              "params": task["params"], "out": str(out_dir)}
        if task.get("algorithm") and task["algorithm"] != "jacobi":
            kw["algorithm"] = task["algorithm"]
        if task.get("reuse", True) and (task.get("runner") or DEFAULT_RUNNER) == DEFAULT_RUNNER:
            units = kept_units(task["ssp"], task["stop_time"], task["step"], task.get("fmus"), task.get("unzip"),
                               task.get("sweep_id"))
            kw["replace"] = units
        try:
            res = runner(task["ssp"], **kw)
        except BaseException:
            note()
            if units:
                release(task["ssp"])  # the next run loads afresh
            raise
        row["status"] = str(getattr(res, "status", "complete"))
        note()
        if units:
            if row["status"] != "complete" or (getattr(res, "manifest", None) or {}).get("shutdown_problems"):
                release(task["ssp"])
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
