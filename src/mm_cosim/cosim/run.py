"""``run_ssp``: load, check, run and record one co-simulation (the library entry point)."""
from __future__ import annotations

import datetime as _dt
import functools
import platform
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ConfigError
from ..results import ResultsFolder, RunResult
from .master import Execution, load
from .participant import Participant
from .ssp import SspPackage, load_ssp, load_ssv

_PACKAGES = ("mm-cosim", "fmpy", "pythonfmu", "numpy", "scipy", "exudyn", "pyarrow", "lxml")


def package_versions() -> dict[str, str]:
    """Versions for the manifest (a new dict; looked up once per process: reading the
    distributions' metadata costs ~30 ms, paid by every run of a sweep worker otherwise),
    with ``exudyn_module``: the compiled Exudyn module this process runs (``exudynCPPfast`` or
    ``exudynCPP``: their results differ in the last bits) when in-process FMUs loaded Exudyn."""
    out = dict(_package_versions())
    exu = sys.modules.get("exudyn")
    if exu is not None:
        out["exudyn_module"] = str(getattr(exu, "_compiledModuleName", "exudynCPP"))
    return out


@functools.lru_cache(maxsize=1)
def _package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            pass
    return dict(out)


def metric_signals(pkg: SspPackage) -> list[str]:
    """Signal base names the root system's metrics annotation refers to."""
    out = []
    for m in pkg.ssd.system.metrics:
        out += m.signals()
    return out


def system_metrics(pkg: SspPackage, columns: dict[str, np.ndarray]) -> dict:
    """Metrics declared in the root system's ``org.mm-cosim.metrics`` annotation."""
    from .. import metrics as M

    out: dict = {}
    src = pkg.ssd.path
    for spec in pkg.ssd.system.metrics:
        ln, attrs = spec.kind, dict(spec.attrs)
        try:
            if ln == "Tracking":
                d = M.signal_matrix(columns, attrs["desired"])
                act = M.signal_matrix(columns, attrs["actual"])
                tf = float(attrs["t_from"]) if "t_from" in attrs else None
                out["tracking"] = {"desired": attrs["desired"], "actual": attrs["actual"],
                                   **M.tracking_metrics(columns["time"], d, act, tf)}
            elif ln == "Metric":
                name, kind = attrs.get("name"), attrs.get("kind")
                if not name or kind not in M.METRIC_KINDS:
                    raise ConfigError(f"mm:Metric needs name and a kind in {sorted(M.METRIC_KINDS)}, "
                                      f"got name={name!r} kind={kind!r}", source=src, element="Metric")
                out[name] = M.METRIC_KINDS[kind](columns, attrs)
        except KeyError as e:
            raise ConfigError(f"metric {ln} {attrs}: no recorded signal or attribute {e}",
                              source=src, element=ln) from None
    # each family once: a top-level "position"/"orientation" (an explicit mm:Metric of kind
    # tracking_position/orientation) with the same numbers as the tracking block is not
    # stored twice; "position.itae" still names "tracking.position.itae" (metric lookups)
    return M.dedupe(out)


def _make_pacer(real_time, h: float):
    if real_time is None or real_time is False:
        return None
    if hasattr(real_time, "wait"):
        return real_time
    from .pacing import Pacer

    factor = 1.0 if real_time is True else float(real_time)
    return Pacer(h, factor)


def ssv_stop_time(pkg: SspPackage, ssv) -> float | None:
    """The stop time annotated on the parameter set ``ssv`` (name, path or ParameterSet), or None
    (also when the set is not found: the parameter step reports that)."""
    if hasattr(ssv, "parameters"):
        return getattr(ssv, "stop_time", None)
    s = str(ssv)
    for c in (Path(s), pkg.root / s, pkg.root / f"{s}.ssv"):
        if c.is_file():
            return load_ssv(c).stop_time
    return None


def run_ssp(ssp, *, stop_time: float | None = None, step: float | None = None, algorithm: str | None = None,
            ssv=None, params: Mapping[str, Any] | None = None, out=None,
            replace: Mapping[str, Participant] | None = None, observers: Iterable = (),
            manipulators: Iterable = (), real_time=None, progress: bool = False,
            start_time: float | None = None, record: Iterable[str] | None = None,
            step_multiples: Mapping[str, int] | None = None, step_rejection: bool = False,
            csv: bool = False, raise_on_error: bool = True, factory=None,
            flush_s: float = 2.0, isolate=False, step_timeout: float | None = None,
            handle_signals: bool = False) -> RunResult:
    """Run an SSP (folder, ``.ssd`` or ``.ssp``) and return a :class:`RunResult`.

    ``algorithm=None`` (default) takes the SSD's experiment annotation (else jacobi).
    ``out``: results folder, a path or an open :class:`~mm_cosim.results.ResultsFolder`
    (None: nothing written); it is created, checked and locked before anything is
    loaded, and streamed to every ``flush_s`` seconds of wall time while running.
    ``real_time``: a factor (1.0 = wall clock) or a pacer with ``start()``/``wait(n)``.
    ``record``: output names or glob patterns (default all outputs). ``factory``: the
    :class:`~.factory.ParticipantFactory` (default FMU units). ``isolate``: True (every
    FMU unit) or component names to run in worker processes (:mod:`.isolation`; SSD
    components with ``<mm:Isolation enabled="true"/>`` always are); ``step_timeout``
    (s) bounds each isolated ``doStep`` (given alone, it isolates every unit).

    On a failure mid-run the results so far are written with status ``incomplete`` and
    the error is raised (with ``.result``) unless ``raise_on_error`` is False. With
    ``handle_signals`` (or inside the CLI's guard) SIGINT and SIGTERM end the run between
    steps the same way with :class:`~mm_cosim.errors.Interrupted`.
    A unit asking to terminate ends it ``complete`` with ``terminated_by`` in the
    manifest. Bad input raises :class:`ConfigError` before any step.
    """
    from . import tempdirs
    from .interrupt import StopGuard

    t_wall = time.perf_counter()
    folder = None
    if out is not None:
        folder = out if isinstance(out, ResultsFolder) else ResultsFolder.open(out)
    own_pkg = not isinstance(ssp, SspPackage)
    pkg = None
    try:
        with StopGuard(install=handle_signals) as stop:
            tempdirs.sweep_stale()
            pkg = ssp if not own_pkg else load_ssp(ssp)
            factory = _isolating(pkg, factory, isolate, step_timeout, replace)
            return _run(pkg, folder, stop, t_wall, stop_time=stop_time, step=step, algorithm=algorithm,
                        ssv=ssv, params=params, replace=replace, observers=observers,
                        manipulators=manipulators, real_time=real_time, progress=progress,
                        start_time=start_time, record=record, step_multiples=step_multiples,
                        step_rejection=step_rejection, csv=csv, raise_on_error=raise_on_error,
                        factory=factory, flush_s=flush_s)
    finally:
        if own_pkg and pkg is not None:
            pkg.close()
        if folder is not None and folder is not out:
            folder.close()


def _run(pkg, folder, stop, t_wall, *, stop_time, step, algorithm, ssv, params, replace, observers,
         manipulators, real_time, progress, start_time, record, step_multiples, step_rejection, csv,
         raise_on_error, factory, flush_s) -> RunResult:
    if stop_time is None and ssv is not None:  # a parameter set may carry its condition's stop time
        stop_time = ssv_stop_time(pkg, ssv)
    loader = load(pkg, step=step, stop_time=stop_time, start_time=start_time, algorithm=algorithm,
                  replace=replace, step_multiples=step_multiples, record=record, factory=factory)
    try:
        checked = loader.check_parameters(loader.collect_parameters(ssv, params))
        if record is not None:  # metrics need their signals whatever the selection
            loader.select_record(record, also=metric_signals(pkg))
        ex = loader.execution(checked)
    except BaseException:
        loader.close()
        raise
    del loader, checked  # the execution has everything it needs in ex.plan
    obs = list(observers)
    if progress:
        from .observers import ProgressBar

        obs.append(ProgressBar(pkg.name))
    pacer = _make_pacer(real_time, ex.h)
    status, err = "failed", None
    t_loop = 0.0
    units = _column_units(ex)
    recorder = None

    def sink(start: int, blocks: list[np.ndarray]) -> None:
        # on the recorder's writer thread: write(2) calls and a str.replace, so the paced
        # loop never waits for the GIL here (no pyarrow, no JSON encoding while running)
        folder.append_rows(blocks)
        done = start + sum(len(b) for b in blocks)
        folder.update_manifest(steps_done=max(0, done - 1), wall_time_s=time.perf_counter() - t_wall)

    from .recorder import Recorder

    recorder = Recorder(ex.recorded, ex.t0, ex.h, sink=sink if folder is not None else None, flush_s=flush_s)
    ex.rows = 0
    try:
        if folder is not None:
            folder.begin_rows(ex.recorded, ex.t0, ex.h, units)
            # the running manifest is encoded once, here; flushes only update steps_done
            # and wall_time_s in its text (the final manifest has everything)
            folder.write_manifest(_manifest(ex, pkg, "running", None, t_wall, 0.0, 0, pacer,
                                            step_rejection=step_rejection), live=True)
        stop.check(ex.t0)
        ex.instantiate()
        ex.initialize()
        stop.check(ex.t0)
        if pacer is not None:
            pacer.start()
        t1 = time.perf_counter()
        try:
            ex.run(observers=obs, manipulators=manipulators, pacer=pacer, step_rejection=step_rejection,
                   recorder=recorder, stop=stop)
            status = "complete"
        finally:
            t_loop = time.perf_counter() - t1
            try:  # the streamed rows are on disk before the folder is finished
                recorder.close()
            except Exception:  # noqa: BLE001 - a failing loop's own error is the run's error
                if status == "complete":
                    raise
    except ConfigError as e:
        if recorder.rows == 0:
            ex.shutdown()
            raise
        err, status = e, "incomplete"
    except (Exception, KeyboardInterrupt, SystemExit) as e:  # noqa: BLE001 - results first, then re-raise
        # a failing unit (MMCosimError) or an observer/manipulator bug: keep what was recorded
        err = e
        status = "incomplete" if recorder.rows > 0 else "failed"
    finally:
        shutdown_problems = ex.shutdown()
    for o in obs:
        if hasattr(o, "on_end"):
            try:
                o.on_end(ex, status)
            except Exception:  # noqa: BLE001 - an observer must not hide the run's result
                pass
    rows = recorder.rows
    ex.rows = rows
    columns = recorder.columns()
    mets = {}
    if status == "complete":
        mets = system_metrics(pkg, columns)
    manifest = _manifest(ex, pkg, status, err, t_wall, t_loop, rows, pacer,
                         step_rejection=step_rejection)
    if shutdown_problems:
        manifest["shutdown_problems"] = shutdown_problems
    out_dir = None
    if folder is not None:
        out_dir = folder.finish(columns, manifest, mets, units=units, csv=csv)
    res = RunResult(status, out_dir, mets, columns, manifest, err)
    if err is not None and raise_on_error:
        if isinstance(err, (KeyboardInterrupt, SystemExit)):
            raise err
        try:
            err.result = res
        except AttributeError:
            pass
        raise err
    return res


def _isolating(pkg: SspPackage, factory, isolate, step_timeout, replace=None):
    from .ssp import System

    def comps(system, prefix=""):
        for el in system.elements:
            if isinstance(el, System):
                yield from comps(el, prefix + el.name + ".")
            else:
                yield prefix + el.name, el

    if step_timeout is not None and not (step_timeout > 0):
        raise ConfigError(f"step timeout must be > 0 s, got {step_timeout}", element="--step-timeout")
    all_comps = dict(comps(pkg.ssd.system))
    if not (isolate or step_timeout is not None or any(c.isolate for c in all_comps.values())):
        return factory
    if factory is not None:
        raise ConfigError("isolation and a custom participant factory cannot be combined", element="isolate")
    from .factory import FMUFactory
    from .isolation import IsolatingFactory

    names = True if isolate is True or (not isolate and step_timeout is not None) else set(isolate or ())
    if names is not True:
        unknown = sorted(names - set(all_comps))
        if unknown:
            raise ConfigError(f"isolate names unknown component(s) {', '.join(unknown)}; components: "
                              f"{', '.join(all_comps)}", source=pkg.ssd.path, element="isolate")
        replaced = sorted(names & set(replace or ()))
        if replaced:
            raise ConfigError(f"component(s) {', '.join(replaced)} are given with replace= (a HIL adapter) "
                              "and stay in-process; they cannot be isolated", element="isolate")
    return IsolatingFactory(FMUFactory(), names, step_timeout)


def _isolation_info(ex: Execution) -> dict | None:
    """The manifest's ``isolation`` section: per unit where it runs and why (None when
    nothing was asked to be isolated)."""
    if __package__ + ".isolation" not in sys.modules:  # never imported: nothing is isolated
        return None  # (and importing it here would cost every run ~20 ms)
    from .factory import ReplacingFactory
    from .isolation import IsolatingFactory

    f = ex.factory
    replaced = set(f.replace) if isinstance(f, ReplacingFactory) else set()
    if isinstance(f, ReplacingFactory):
        f = f.inner
    if not isinstance(f, IsolatingFactory):
        return None
    out = {}
    for u in ex.plan.units:
        if u.participant == "IsolatedParticipant":
            out[u.name] = "worker process"
        elif u.name in replaced:
            out[u.name] = "in-process: a replace= participant (HIL adapter) owns its bus and real-time state"
        else:
            out[u.name] = "in-process: not selected for isolation"
    return out


def _column_units(ex: Execution) -> dict[str, str]:
    units = {}
    rec = set(ex.recorded)
    for u in ex.units:
        for n, v in u.participant.variables.items():
            if f"{u.name}.{n}" in rec and v.unit:
                units[f"{u.name}.{n}"] = v.unit
    units["time"] = "s"
    return units


def _manifest(ex: Execution, pkg: SspPackage, status, err, t_wall, t_loop, rows, pacer,
              step_rejection=False) -> dict:
    params = {}
    for u in ex.units:
        for n, v in u.participant.variables.items():
            if v.causality == "parameter":
                params[f"{u.name}.{n}"] = v.start
    for name, d in ex.applied.items():
        params[name] = d["value"]
    seeds = {k: v for k, v in params.items() if k.lower().endswith("seed")}
    plan = ex.plan
    m = {
        "status": status,
        "error": None if err is None else {"type": type(err).__name__, "message": str(err) or repr(err),
                                           **{k: getattr(err, k) for k in ("unit", "variable", "time", "function",
                                                                            "signal")
                                              if getattr(err, k, None) is not None}},
        "ssp": str(Path(pkg.origin).resolve()),
        "ssp_sha256": pkg.sha256,
        "system": pkg.name,
        "algorithm": plan.experiment.algorithm,
        "order": list(plan.order),
        "step": plan.experiment.step,
        "start_time": plan.experiment.start_time,
        "stop_time": ex.t_end if getattr(ex, "terminated_by", None) else plan.experiment.stop_time,
        "n_steps": plan.experiment.n_steps,
        "steps_done": max(0, rows - 1),
        "step_multiples": {u.name: u.step_multiple for u in ex.units if u.step_multiple != 1},
        "terminated_by": getattr(ex, "terminated_by", None),
        "units": {u.name: {"fmu": u.fmu, "participant": u.participant} for u in plan.units},
        "step_timeout_s": getattr(ex.factory, "step_timeout", None),
        "isolation": _isolation_info(ex),
        "connections": len(plan.routes),
        "stepper": getattr(ex, "stepper", None),
        "native_fallback": getattr(ex, "native_fallback", None),
        "parameters_applied": ex.applied,
        "parameters": params,
        "seeds": seeds,
        "versions": package_versions(),
        "wall_time_s": time.perf_counter() - t_wall,
        "loop_time_s": t_loop,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": sys.argv,
    }
    if step_rejection:
        m["rejected_steps"] = getattr(ex, "rejected_steps", 0)
    for u in ex.units:  # units that report their own status (the HIL adapter: real time, drives)
        info = getattr(u.participant, "manifest_info", None)
        if callable(info):
            try:
                m.setdefault("hil", {})[u.name] = info()
            except Exception:  # noqa: BLE001 - informative only
                pass
    if pacer is not None and hasattr(pacer, "log"):
        try:  # the HIL pacer's own summary (lateness/compute percentiles, misses)
            log = pacer.log
            summary = log.summary() if hasattr(log, "summary") else {}
            m["real_time"] = {"factor": getattr(pacer, "factor", None), **summary}
        except Exception:  # noqa: BLE001 - timing stats are informative only
            pass
    return m
