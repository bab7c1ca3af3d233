"""``run_ssp``: load, check, run and record one co-simulation (the library entry point)."""
from __future__ import annotations

import datetime as _dt
import platform
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import ConfigError
from ..results import RunResult, write_results
from .master import Execution, load
from .participant import Participant
from .ssp import SspPackage, load_ssp, load_ssv

_PACKAGES = ("mm-cosim", "fmpy", "pythonfmu", "numpy", "scipy", "exudyn", "pyarrow", "lxml")


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            pass
    return out


def metric_signals(pkg: SspPackage) -> list[str]:
    """Signal base names the root system's metrics annotation refers to."""
    out = []
    for a in pkg.ssd.system.annotations:
        if a.type == "org.mm-cosim.metrics":
            for el in a.element.iter():
                out += [el.get(k) for k in ("signal", "desired", "actual") if el.get(k)]
    return out


def system_metrics(pkg: SspPackage, columns: dict[str, np.ndarray]) -> dict:
    """Metrics declared in the root system's ``org.mm-cosim.metrics`` annotation."""
    from .. import metrics as M
    from .ssp import _local

    out: dict = {}
    src = pkg.ssd.path
    for a in pkg.ssd.system.annotations:
        if a.type != "org.mm-cosim.metrics":
            continue
        for el in a.element.iter():
            ln = _local(el.tag)
            attrs = dict(el.attrib)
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
    # the documented metrics.json shape has "position"/"orientation" at the top level
    # ({"position": {"rms": [x, y, z], "itae": [...], "max_norm": v}, ...}); an explicit
    # mm:Metric of that name wins
    for key in ("position", "orientation"):
        if key in out.get("tracking", {}) and key not in out:
            out[key] = out["tracking"][key]
    return out


def _make_pacer(real_time, h: float):
    if real_time is None or real_time is False:
        return None
    if hasattr(real_time, "wait"):
        return real_time
    try:
        from ..hil.pacing import Pacer
    except ImportError as e:
        raise ConfigError("HIL support not available (mm_cosim.hil.pacing)", element="real_time") from e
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


def run_ssp(ssp, *, stop_time: float | None = None, step: float | None = None, algorithm: str = "jacobi",
            ssv=None, params: Mapping[str, Any] | None = None, out=None,
            replace: Mapping[str, Participant] | None = None, observers: Iterable = (),
            manipulators: Iterable = (), real_time=None, progress: bool = False,
            start_time: float | None = None, record: Iterable[str] | None = None,
            step_multiples: Mapping[str, int] | None = None, step_rejection: bool = False,
            csv: bool = False, raise_on_error: bool = True) -> RunResult:
    """Run an SSP (folder, ``.ssd`` or ``.ssp``) and return a :class:`RunResult`.

    ``algorithm=None`` takes the SSD's experiment annotation (default jacobi). ``out``:
    results folder (None: nothing written). ``real_time``: a factor (1.0 = wall clock)
    or a pacer with ``start()``/``wait(n)``. ``record``: output names or glob patterns
    (default all outputs). On a failure mid-run the results so far are written with
    status ``incomplete`` and the error is raised (with ``.result``) unless
    ``raise_on_error`` is False. Bad input raises :class:`ConfigError` before any step.
    """
    t_wall = time.perf_counter()
    pkg = ssp if isinstance(ssp, SspPackage) else load_ssp(ssp)
    if stop_time is None and ssv is not None:  # a parameter set may carry its condition's stop time
        stop_time = ssv_stop_time(pkg, ssv)
    ex = load(pkg, step=step, stop_time=stop_time, start_time=start_time, algorithm=algorithm,
              replace=replace, step_multiples=step_multiples, record=record)
    checked = ex.check_parameters(ex.collect_parameters(ssv, params))
    if record is not None:  # metrics need their signals whatever the selection
        ex.select_record(record, also=metric_signals(pkg))
    obs = list(observers)
    if progress:
        from .observers import ProgressBar

        obs.append(ProgressBar(pkg.name))
    pacer = _make_pacer(real_time, ex.h)
    status, err = "failed", None
    t_loop = 0.0
    try:
        ex.instantiate()
        ex.initialize(checked)
        ex.rows = 0
        if pacer is not None:
            pacer.start()
        t1 = time.perf_counter()
        try:
            ex.run(observers=obs, manipulators=manipulators, pacer=pacer, step_rejection=step_rejection)
            status = "complete"
        finally:
            t_loop = time.perf_counter() - t1
    except ConfigError:
        raise
    except (Exception, KeyboardInterrupt) as e:  # noqa: BLE001 - results first, then re-raise
        # a failing unit (MMCosimError) or an observer/manipulator bug: keep what was recorded
        err = e
        status = "incomplete" if getattr(ex, "rows", 0) > 0 else "failed"
    finally:
        shutdown_problems = ex.shutdown()
    for o in obs:
        if hasattr(o, "on_end"):
            try:
                o.on_end(ex, status)
            except Exception:  # noqa: BLE001 - an observer must not hide the run's result
                pass
    rows = getattr(ex, "rows", 0)
    columns: dict[str, np.ndarray] = {"time": ex.t0 + np.arange(rows) * ex.h}
    if rows:
        for j, name in enumerate(ex.recorded):
            columns[name] = ex.rec[:rows, j].copy()
    mets = {}
    if status == "complete":
        mets = system_metrics(pkg, columns)
    manifest = _manifest(ex, pkg, status, err, checked, t_wall, t_loop, rows, pacer,
                         step_rejection=step_rejection)
    if shutdown_problems:
        manifest["shutdown_problems"] = shutdown_problems
    out_dir = None
    if out is not None:
        units = {}
        for u in ex.units:
            for n, v in u.participant.variables.items():
                if f"{u.name}.{n}" in columns and v.unit:
                    units[f"{u.name}.{n}"] = v.unit
        units["time"] = "s"
        out_dir = write_results(out, columns, manifest, mets, units=units, csv=csv)
    res = RunResult(status, out_dir, mets, columns, manifest, err)
    if err is not None and raise_on_error:
        if isinstance(err, KeyboardInterrupt):
            raise err
        try:
            err.result = res
        except AttributeError:
            pass
        raise err
    return res


def _manifest(ex: Execution, pkg: SspPackage, status, err, checked, t_wall, t_loop, rows, pacer,
              step_rejection=False) -> dict:
    params = {}
    for u in ex.units:
        for n, v in u.participant.variables.items():
            if v.causality == "parameter":
                params[f"{u.name}.{n}"] = v.start
    for name, d in ex.applied.items():
        params[name] = d["value"]
    seeds = {k: v for k, v in params.items() if k.lower().endswith("seed")}
    m = {
        "status": status,
        "error": None if err is None else {"type": type(err).__name__, "message": str(err),
                                           **{k: getattr(err, k) for k in ("unit", "variable", "time", "function")
                                              if getattr(err, k, None) is not None}},
        "ssp": str(Path(pkg.origin).resolve()),
        "ssp_sha256": pkg.sha256,
        "system": pkg.name,
        "algorithm": ex.algorithm,
        "order": ex.order if ex.algorithm == "gauss-seidel" else [u.name for u in ex.units],
        "step": ex.h,
        "start_time": ex.t0,
        "stop_time": ex.t_stop,
        "n_steps": ex.n_steps,
        "steps_done": max(0, rows - 1),
        "step_multiples": {u.name: u.step_multiple for u in ex.units if u.step_multiple != 1},
        "units": {u.name: {"fmu": str(u.fmu_path) if u.fmu_path else None,
                           "participant": type(u.participant).__name__} for u in ex.units},
        "connections": len(ex.routes),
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
    if pacer is not None and hasattr(pacer, "log"):
        try:  # the HIL pacer's own summary (lateness/compute percentiles, misses)
            log = pacer.log
            summary = log.summary() if hasattr(log, "summary") else {}
            m["real_time"] = {"factor": getattr(pacer, "factor", None), **summary}
        except Exception:  # noqa: BLE001 - timing stats are informative only
            pass
    return m
