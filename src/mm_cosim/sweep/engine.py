"""Run a sweep: tasks, executors, resume, crash recording, ``sweep.parquet`` and manifest.

Folder layout (``OUT``)::

    OUT/sweep_manifest.json   spec (text + digest), executor, seeds, counts, versions, times
    OUT/sweep.parquet         one row per run (see mm_cosim.sweep.runner for the columns)
    OUT/runs/run_0000/        the master's result folder of run 0 (+ row.json when done)
    OUT/plots/                the spec's [[plots]] (PNG)

A run is *done* when its folder holds ``row.json`` (written atomically at its end, by the
worker, or by the parent for a crashed worker). ``resume=True`` keeps done runs and
executes the rest; the spec digest must match the one in the manifest. Runs that end
with status ``error`` or ``crashed`` are kept as done unless ``retry_failed``.
"""
from __future__ import annotations

import atexit
import json
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .runner import read_row, run_one, write_row
from .spec import SweepSpec
from .table import write_table

MANIFEST = "sweep_manifest.json"
TABLE = "sweep.parquet"
FAILED = ("error", "crashed", "failed")


@dataclass
class SweepResult:
    out_dir: Path
    rows: list[dict]
    manifest: dict

    @property
    def counts(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for r in self.rows:
            c[r["status"]] = c.get(r["status"], 0) + 1
        return c


def default_out(spec: SweepSpec) -> Path:
    return Path(spec.out) if spec.out else Path("runs") / "sweeps" / spec.name


def make_tasks(spec: SweepSpec, out_dir: Path, runner: str | None = None, reuse: bool = True) -> list[dict]:
    """One task per point of ``spec``, all with one new ``sweep_id`` (workers that outlive a
    sweep resolve the system's FMU files again for the next one)."""
    import uuid

    sweep_id = uuid.uuid4().hex
    tasks = []
    for i, pt in enumerate(spec.points()):
        rid = f"run_{i:04d}"
        rel = f"runs/{rid}"
        tasks.append({"index": i, "run_id": rid, "point": pt, "params": spec.run_params(pt, i),
                      "ssp": str(spec.ssp), "ssv": spec.ssv, "stop_time": spec.stop_time,
                      "step": spec.step, "algorithm": spec.algorithm, "rel_dir": rel,
                      "out_dir": str((out_dir / rel).resolve()), "runner": runner,
                      "keep_timeseries": spec.keep_timeseries, "reuse": reuse, "sweep_id": sweep_id})
    return tasks


def prebuild(ssp: Path) -> list[str]:
    """Build (or find cached) the FMUs the master would build on demand for ``ssp``, once in
    the parent, so that N workers do not all build the same FMU at their first run. Only
    ``resources/<block>.fmu`` sources of known blocks that are absent from the SSP; anything
    else is left to the master, which reports it per run."""
    from lxml import etree

    from ..fmi.build import build_fmu, registry

    ssd = ssp / "SystemStructure.ssd" if ssp.is_dir() else ssp
    if ssd.suffix != ".ssd":
        return []
    try:
        comps = etree.parse(str(ssd)).getroot().iter("{*}Component")
        reg = registry()
    except Exception:  # noqa: BLE001 - the master reports a broken SSP with its location
        return []
    built = []
    for c in comps:
        src = Path(c.get("source") or "")
        if src.parent.name == "resources" and src.suffix == ".fmu" and not (ssd.parent / src).is_file() \
                and src.stem in reg and src.stem not in built:
            try:
                build_fmu(src.stem)
                built.append(src.stem)
            except Exception:  # noqa: BLE001 - the runs will fail with the build error
                pass
    return built


def _mark(timeline: dict | None, name: str) -> None:
    """Record phase ``name`` in ``timeline`` (``run_sweep(timeline=...)``, the benchmark's):
    (``time.time()``, this process's CPU time ``time.process_time()``), s."""
    if timeline is not None:
        timeline[name] = (time.time(), time.process_time())


def local_fmus(executor, ssp: str | Path, stop_time=None, step=None,
               timeline: dict | None = None) -> tuple[dict, dict] | None:
    """For workers on this machine (pool, Dask LocalCluster): the system's FMU files
    (component -> file, see :func:`mm_cosim.sweep.runner.fmu_units`) and the folders this
    process extracted them into (:func:`shared_unzip`), to hand to every task
    (``task["fmus"]``, ``task["unzip"]``) instead of every worker loading the system and
    extracting the FMUs first. None for a remote cluster (its workers resolve their own
    paths), an SSP archive (its FMUs live in a folder this process extracted) or a system
    that does not load (each run reports the problem with its location)."""
    from .runner import fmu_units

    local = executor.kind == "pool" or getattr(executor, "address", None) == "local"
    ssp = Path(ssp)
    if not local or not (ssp.is_dir() or ssp.suffix == ".ssd"):
        return None
    try:
        fmus = fmu_units(str(ssp), stop_time, step)
    except Exception:  # noqa: BLE001 - each run reports the problem with its location
        return None
    _mark(timeline, "fmus_found")
    return fmus, shared_unzip(fmus)


def _share_fmus(executor, spec: SweepSpec, todo: list[dict], timeline: dict | None = None) -> None:
    """:func:`local_fmus` into every task of the default runner with worker reuse."""
    from .runner import DEFAULT_RUNNER

    tasks = [t for t in todo if t.get("reuse", True) and (t.get("runner") or DEFAULT_RUNNER) == DEFAULT_RUNNER]
    if not tasks:
        return
    got = local_fmus(executor, spec.ssp, spec.stop_time, spec.step, timeline)
    _mark(timeline, "fmus_extracted")
    if got is None:
        return
    fmus, unzip = got
    for t in tasks:
        t["fmus"] = fmus
        if unzip:
            t["unzip"] = unzip


# FMU file (path, size, mtime_ns) -> the folder this process extracted it into
_UNZIPPED: dict[tuple[str, int, int], Path] = {}


def shared_unzip(fmus: dict[str, str]) -> dict[str, list]:
    """Extract each FMU file once in this (the parent) process for all local workers:
    component -> [folder, size, mtime_ns of the file] (``task["unzip"]``, see
    :func:`mm_cosim.sweep.runner.kept_units`). A worker's first run otherwise extracts
    every FMU itself (~0.06 s CPU per S2 FMU of ~190 files) before it can start; here
    it overlaps with the workers' start-up. The instances only read the folders (pythonfmu
    imports the slave module from ``resources/``; its bytecode cache is written atomically).
    The folders live as long as this process (kept instances of a reused executor may
    outlive the sweep); a changed file gets a new folder. An FMU that cannot be extracted
    is left to the workers, which report it."""
    from ..cosim.fmu_unit import extract_fmu
    from .runner import _fmu_key

    out = {}
    for name, f in fmus.items():
        try:
            fk = _fmu_key(Path(f))
            d = _UNZIPPED.get(fk)
            if d is None or not d.is_dir():
                d = _UNZIPPED[fk] = extract_fmu(f)
                _compile_slave_sources(d)
        except Exception:  # noqa: BLE001 - the run extracts its own copy and reports any problem
            continue
        out[name] = [str(d), fk[1], fk[2]]
    return out


def _compile_slave_sources(folder: Path) -> None:
    """Write the bytecode of the Python sources a worker imports from an extracted FMU at
    its first run (pythonfmu's slave module in ``resources/`` and the block package it
    imports, ``resources/fmus/``), once here instead of in every worker (~50 ms CPU per
    S2 worker). Only what those two folders hold (~10 ms): compiling all ~190 sources of
    an FMU would cost more than it saves. A source that does not compile is left to the
    import, which reports it."""
    import py_compile

    res = folder / "resources"
    for src in [*res.glob("*.py"), *res.glob("fmus/*.py")]:
        try:
            py_compile.compile(str(src), doraise=True)
        except (py_compile.PyCompileError, OSError):
            pass


def _remove_unzipped() -> None:
    for d in _UNZIPPED.values():
        shutil.rmtree(d, ignore_errors=True)
    _UNZIPPED.clear()


atexit.register(_remove_unzipped)


def _versions() -> dict:
    import numpy

    from .. import __version__

    v = {"mm_cosim": __version__, "python": platform.python_version(), "numpy": numpy.__version__}
    for mod in ("fmpy", "pythonfmu", "exudyn", "dask", "distributed", "scipy"):
        m = sys.modules.get(mod)
        if m is not None:
            v[mod] = getattr(m, "__version__", "?")
    return v


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str), encoding="utf-8")
    tmp.replace(path)


def _crash_row(task: dict, exc: BaseException) -> dict:
    row = {"run_id": task["run_id"], "index": task["index"], "out_dir": task["rel_dir"],
           "status": "crashed", "error": f"worker process died: {type(exc).__name__}: {exc}",
           "wall_time_s": float("nan")}
    row.update({f"param:{k}": v for k, v in task["point"].items()})
    out = Path(task["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    write_row(out, row)
    return row


def run_sweep(spec: SweepSpec, out: str | Path | None = None, *, workers: int = 1,
              scheduler: str | None = None, executor=None, resume: bool = False,
              overwrite: bool = False, retry_failed: bool = False, progress: bool = False,
              runner: str | None = None, make_plots: bool = True, reuse: bool = True,
              timeline: dict | None = None) -> SweepResult:
    """Execute every run of ``spec`` (see the module docstring). ``executor`` (a
    :mod:`mm_cosim.sweep.executors` object) is used as given and left open; otherwise
    one is made from ``workers``/``scheduler`` and closed at the end. ``runner`` is an
    importable ``"module:function"`` replacing :func:`mm_cosim.cosim.run_ssp`. ``reuse``:
    workers keep their FMU instances between runs (:mod:`mm_cosim.sweep.runner`); False
    loads every run afresh (same results, bit for bit). ``timeline``: a dict that gets the
    phases' (``time.time()``, ``time.process_time()``) of this process (the benchmark's
    phase timeline: manifest, prebuilt, fmus_found, fmus_extracted, submitted, last_result,
    table, closed, plots)."""
    out_dir = Path(out) if out is not None else default_out(spec)
    man_path = out_dir / MANIFEST
    digest = spec.digest()
    old = None
    if man_path.is_file():
        try:
            old = json.loads(man_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            old = {}
        if resume:
            if old.get("spec_digest") != digest:
                raise ConfigError(f"{out_dir} holds a sweep of a different spec (digest {old.get('spec_digest')} "
                                  f"!= {digest}); use another --out or --overwrite", source=spec.source)
        elif overwrite:
            shutil.rmtree(out_dir)
            old = None
        else:
            raise ConfigError(f"{out_dir} already holds a sweep; use --resume to continue it or --overwrite",
                              source=spec.source)
    elif out_dir.exists() and any(out_dir.iterdir()) and not resume:
        raise ConfigError(f"{out_dir} exists and is not a sweep folder; choose another --out", source=spec.source)
    out_dir.mkdir(parents=True, exist_ok=True)

    tasks = make_tasks(spec, out_dir, runner, reuse)
    done: dict[int, dict] = {}
    if resume:
        for t in tasks:
            row = read_row(Path(t["out_dir"]))
            if row is not None and not (retry_failed and row.get("status") in FAILED):
                done[t["index"]] = row
    todo = [t for t in tasks if t["index"] not in done]
    own = executor is None
    if own:
        from .executors import make_executor

        executor = make_executor(workers, scheduler)
    manifest = {
        "kind": "mm_cosim.sweep", "name": spec.name, "spec_file": spec.source, "spec_digest": digest,
        "spec_text": spec.text, "ssp": str(spec.ssp), "ssv": spec.ssv, "stop_time": spec.stop_time,
        "step": spec.step, "algorithm": spec.algorithm, "fixed": spec.fixed, "sampling": spec.sampling,
        "seed": spec.seed, "run_seed": spec.run_seed, "n_runs": len(tasks),
        "parameters": [p.key for p in spec.parameters], "executor": executor.describe(),
        "started": (old or {}).get("started", _now()), "resumed": bool(resume and done),
        "reused_runs": len(done), "worker_reuse": bool(reuse), "status": "running", "versions": _versions(),
    }
    _write_json(man_path, manifest)
    _mark(timeline, "manifest")
    t_start = time.perf_counter()
    status = "interrupted"
    try:
        if todo:
            prebuild(spec.ssp)
            _mark(timeline, "prebuilt")
            _share_fmus(executor, spec, todo, timeline)
        _execute(executor, todo, done, progress, len(tasks), timeline)
        status = "complete"
    finally:
        rows = [done[i] for i in sorted(done)]
        if rows:
            write_table(rows, out_dir / TABLE)
        _mark(timeline, "table")
        counts: dict[str, int] = {}
        for r in rows:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        manifest.update(status=status, finished=_now(), counts=counts,
                        wall_time_s=time.perf_counter() - t_start, table=TABLE)
        _write_json(man_path, manifest)
        if own:
            executor.close()
            _mark(timeline, "closed")
    if make_plots and spec.plots:
        from .plots import spec_plots

        manifest["plots"] = [str(p.relative_to(out_dir)) for p in spec_plots(spec, out_dir, rows)]
        _write_json(man_path, manifest)
        _mark(timeline, "plots")
    return SweepResult(out_dir, rows, manifest)


def _execute(executor, todo: list[dict], done: dict[int, dict], progress: bool, total: int,
             timeline: dict | None = None) -> None:
    """Submit every task; record each row as it arrives. A process-pool crash fails every
    in-flight future, so those runs become suspects and are re-run one at a time in a fresh
    pool: the one that kills its worker alone is recorded as ``crashed``. (Dask names the
    culprit itself with ``KilledWorker`` after its retries.)"""
    bar = _Bar(progress, total, len(done), sum(r["status"] in FAILED for r in done.values()))
    with bar:
        queue, suspects = list(todo), []
        while queue or suspects:
            if suspects:
                batch, isolated = [suspects.pop(0)], True
            else:
                batch, queue, isolated = queue, [], False
            futs = {executor.submit(run_one, t): t for t in batch}
            if timeline is not None and "submitted" not in timeline:
                _mark(timeline, "submitted")
            crashed = False
            try:
                for fut in executor.as_completed(futs):
                    task = futs[fut]
                    try:
                        row = executor.result(fut)
                    except Exception as exc:  # a worker death is data, not an error of the sweep
                        crash = executor.is_crash(exc)
                        crashed |= crash
                        if crash and executor.kind == "pool" and not isolated:
                            suspects.append(task)
                            continue
                        row = _crash_row(task, exc) if crash else _error_row(task, exc)
                    done[task["index"]] = row
                    bar.advance(row)
            except KeyboardInterrupt:
                executor.abort(futs)  # unfinished runs leave no row.json: --resume redoes them
                raise
            if crashed and executor.kind == "pool":
                executor.restart()
            suspects.sort(key=lambda t: t["index"])
    _mark(timeline, "last_result")


def _error_row(task: dict, exc: BaseException) -> dict:
    row = {"run_id": task["run_id"], "index": task["index"], "out_dir": task["rel_dir"],
           "status": "error", "error": f"{type(exc).__name__}: {exc}", "wall_time_s": float("nan")}
    row.update({f"param:{k}": v for k, v in task["point"].items()})
    out = Path(task["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    write_row(out, row)
    return row


class _Bar:
    """rich progress bar (done / failed / ETA) on stderr; silent when disabled."""

    def __init__(self, enabled: bool, total: int, done: int, failed: int):
        import sys

        self.failed = failed
        # without a terminal: one line per 10 % instead of a bar (logs of long sweeps)
        self.lines = enabled and not sys.stderr.isatty()
        self.enabled = enabled and not self.lines
        self.total, self.done, self._next = total, done, 10
        if self.enabled:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._p = Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(),
                               TextColumn("[red]{task.fields[failed]} failed"), TimeElapsedColumn(),
                               TextColumn("ETA"), TimeRemainingColumn(), console=Console(stderr=True))
            self._id = self._p.add_task("sweep", total=total, completed=done, failed=failed)

    def __enter__(self):
        if self.enabled:
            self._p.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._p.stop()

    def advance(self, row: dict) -> None:
        if row["status"] in FAILED:
            self.failed += 1
        self.done += 1
        if self.lines and self.total:
            import sys

            pct = 100 * self.done // self.total
            if pct >= self._next:
                print(f"sweep: {pct}% ({self.done}/{self.total} runs, {self.failed} failed)",
                      file=sys.stderr, flush=True)
                self._next = (pct // 10 + 1) * 10
        if self.enabled:
            self._p.update(self._id, advance=1, failed=self.failed)
