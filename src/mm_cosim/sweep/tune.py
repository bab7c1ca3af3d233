"""Gain tuning by differential evolution (the thesis tuned its gains with a genetic algorithm).

Spec (TOML)::

    [tune]
    ssp = "../demo_pid"            # relative to the spec file
    ssv = "default"                # the condition to tune under (optional)
    stop_time = 5.0                # s (optional)
    step = 0.01                    # s (optional)
    metric = "position.itae"       # minimised; a vector metric is summed over its axes
    maxiter = 5                    # DE generations
    popsize = 5                    # population = popsize * number of gains (scipy's rule)
    seed = 1                       # DE's rng: the same seed gives the same gains
    strategy = "best1bin"          # optional, scipy strategy
    out = "runs/tune/demo"         # optional

    [fixed]                        # applied to every evaluation
    "plant.m" = 1.0

    [gains."ctrl.kp"]
    bounds = [1.0, 200.0]
    start = 10.0                   # optional: the starting gain (baseline, and DE's x0)

Every evaluation is one run of the master in ``OUT/evals/e_<hash>`` (the hash of the
gains), executed on the sweep executors (process pool or Dask) through scipy's
``workers=`` map interface (``updating="deferred"``, no polishing: it would be serial).
A failed run scores ``PENALTY``. Results: ``OUT/tune.json`` (baseline and best metric,
best gains, per-generation best, seed, evaluation count), ``OUT/evals.parquet`` and
``OUT/best.ssv`` — the base parameter set plus ``[fixed]`` plus the best gains, with the
stop time and step it was tuned at (an ``org.mm-cosim.tune`` annotation) — and
``OUT/best.toml`` with the exact ``mm-cosim run ... --ssv OUT/best.ssv --stop-time T --step H``
that reproduces the best metric. Optima within 1 % of a bound are listed (``at_bound``).
"""
from __future__ import annotations

import hashlib
import json
import math
import sys
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .runner import metric_value, read_row, run_one
from .spec import _err, _number, _scalar, _variable

PENALTY = 1e12  # finite, so that DE's convergence test stays defined when runs fail
_TUNE_KEYS = {"ssp", "ssv", "stop_time", "step", "metric", "maxiter", "popsize", "seed", "strategy",
              "out", "algorithm", "tol", "name"}


@dataclass
class Gain:
    variable: str
    low: float
    high: float
    start: float | None = None


@dataclass
class TuneSpec:
    source: str
    name: str
    ssp: Path
    ssv: str | None
    stop_time: float | None
    step: float | None
    metric: str
    maxiter: int
    popsize: int
    seed: int
    strategy: str
    gains: list[Gain]
    fixed: dict[str, Any] = field(default_factory=dict)
    out: str | None = None
    algorithm: str = "jacobi"
    tol: float = 0.01


def load_tune_spec(path: str | Path) -> TuneSpec:
    path = Path(path)
    src = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read tune spec: {e.strerror}", source=src) from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", source=src) from e
    unknown = set(data) - {"tune", "gains", "fixed"}
    if unknown:
        raise _err(src, sorted(unknown)[0], "unknown table; valid: tune, gains, fixed")
    tu = data.get("tune")
    if not isinstance(tu, dict):
        raise _err(src, "tune", "missing [tune] table")
    unknown = set(tu) - _TUNE_KEYS
    if unknown:
        raise _err(src, f"tune.{sorted(unknown)[0]}", f"unknown key; valid: {', '.join(sorted(_TUNE_KEYS))}")
    if not isinstance(tu.get("ssp"), str):
        raise _err(src, "tune.ssp", f"expected the path of an SSP folder, got {tu.get('ssp')!r}")
    ssp = (path.resolve().parent / tu["ssp"]).resolve()
    if not (ssp / "SystemStructure.ssd").is_file():
        raise _err(src, "tune.ssp", f"no SSP system at {ssp} (expected a folder with SystemStructure.ssd)")
    if not isinstance(tu.get("metric"), str):
        raise _err(src, "tune.metric", f"expected a metric name such as 'position.itae', got {tu.get('metric')!r}")
    gains_raw = data.get("gains")
    if not isinstance(gains_raw, dict) or not gains_raw:
        raise _err(src, "gains", 'no gains to tune (add [gains."component.var"] tables)')
    gains = []
    for var, g in gains_raw.items():
        key = f'gains."{var}"'
        _variable(src, key, var)
        if not isinstance(g, dict) or set(g) - {"bounds", "start"}:
            raise _err(src, key, f"expected a table with 'bounds' and optional 'start', got {g!r}")
        b = g.get("bounds")
        if (not isinstance(b, list) or len(b) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in b) or not b[0] < b[1]):
            raise _err(src, f"{key}.bounds", f"expected [low, high] with low < high, got {b!r}")
        start = g.get("start")
        if start is not None:
            _number(src, f"{key}.start", start)
            if not b[0] <= start <= b[1]:
                raise _err(src, f"{key}.start", f"{start} is outside the bounds {b}")
        gains.append(Gain(var, float(b[0]), float(b[1]), None if start is None else float(start)))
    starts = [g.start is not None for g in gains]
    if any(starts) and not all(starts):
        raise _err(src, "gains", "give 'start' for every gain or for none")
    fixed = {}
    for k, v in (data.get("fixed") or {}).items():
        _variable(src, f'fixed."{k}"', k)
        fixed[k] = _scalar(src, f'fixed."{k}"', v)
    clash = set(fixed) & {g.variable for g in gains}
    if clash:
        raise _err(src, f'fixed."{sorted(clash)[0]}"', "is also a tuned gain")
    from .spec import _check_components

    _check_components(src, ssp, [(f'gains."{g.variable}"', g.variable) for g in gains]
                      + [(f'fixed."{k}"', k) for k in fixed])
    stop = tu.get("stop_time")
    step = tu.get("step")
    seed = _number(src, "tune.seed", tu.get("seed", 0), integer=True)
    return TuneSpec(
        source=src, name=str(tu.get("name", path.stem)), ssp=ssp, ssv=tu.get("ssv"),
        stop_time=None if stop is None else float(_number(src, "tune.stop_time", stop, positive=True)),
        step=None if step is None else float(_number(src, "tune.step", step, positive=True)),
        metric=tu["metric"],
        maxiter=_number(src, "tune.maxiter", tu.get("maxiter", 10), integer=True, positive=True),
        popsize=_number(src, "tune.popsize", tu.get("popsize", 5), integer=True, positive=True),
        seed=seed, strategy=str(tu.get("strategy", "best1bin")), gains=gains, fixed=fixed,
        out=tu.get("out"), algorithm=str(tu.get("algorithm", "jacobi")),
        tol=float(_number(src, "tune.tol", tu.get("tol", 0.01), positive=True)))


class Objective:
    """``f(x) -> metric`` of one run with gains ``x``; picklable (runs in pool/Dask workers)."""

    def __init__(self, spec: TuneSpec, out_dir: Path, runner: str | None = None):
        self.ssp, self.ssv = str(spec.ssp), spec.ssv
        self.stop_time, self.step, self.algorithm = spec.stop_time, spec.step, spec.algorithm
        self.metric = spec.metric
        self.names = [g.variable for g in spec.gains]
        self.fixed = dict(spec.fixed)
        self.out_dir = str(Path(out_dir).resolve())
        self.runner = runner
        self.fmus: dict | None = None  # the parent's FMU files and extracted folders (local workers)
        self.unzip: dict | None = None
        self.sweep_id = uuid.uuid4().hex  # one tuning: workers resolve its system's FMU files once

    def task(self, x) -> dict:
        gains = {n: float(v) for n, v in zip(self.names, np.asarray(x, dtype=float))}
        h = hashlib.sha256(json.dumps(gains, sort_keys=True).encode()).hexdigest()[:12]
        rel = f"evals/e_{h}"
        task = {"index": 0, "run_id": f"e_{h}", "point": gains, "params": {**self.fixed, **gains},
                "ssp": self.ssp, "ssv": self.ssv, "stop_time": self.stop_time, "step": self.step,
                "algorithm": self.algorithm, "rel_dir": rel, "out_dir": str(Path(self.out_dir) / rel),
                "runner": self.runner, "keep_timeseries": False, "sweep_id": self.sweep_id}
        if self.fmus and not self.runner:
            task["fmus"] = self.fmus
            if self.unzip:
                task["unzip"] = self.unzip
        return task

    def __call__(self, x) -> float:
        task = self.task(x)
        row = read_row(Path(task["out_dir"]))  # the same gains twice: one run
        if row is None:
            row = run_one(task)
        return score(row, self.metric)


def score(row: dict, metric: str) -> float:
    if row.get("status") not in ("complete",):
        return PENALTY
    flat = {k[len("metric:"):]: v for k, v in row.items() if k.startswith("metric:")}
    v = metric_value(flat, metric)
    return PENALTY if math.isnan(v) else float(v)


def run_tune(spec: TuneSpec, out: str | Path | None = None, *, workers: int = 1, scheduler: str | None = None,
             executor=None, runner: str | None = None, progress: bool = False) -> dict:
    """Run DE (see the module docstring); returns the content of ``tune.json``."""
    from scipy.optimize import differential_evolution

    from .engine import _versions, _write_json
    from .table import write_table

    out_dir = Path(out) if out is not None else (Path(spec.out) if spec.out else Path("runs") / "tune" / spec.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    obj = Objective(spec, out_dir, runner)
    own = executor is None
    if own:
        from .executors import make_executor

        executor = make_executor(workers, scheduler)
    if not runner:  # as a sweep does: FMUs found and extracted once, here (see engine.local_fmus)
        from .engine import local_fmus

        got = local_fmus(executor, spec.ssp, spec.stop_time, spec.step)
        if got is not None:
            obj.fmus, obj.unzip = got
    bounds = [(g.low, g.high) for g in spec.gains]
    x0 = [g.start for g in spec.gains] if spec.gains[0].start is not None else None
    history: list[dict] = []
    t0 = time.perf_counter()
    try:
        # the baseline runs on the executor too, like every other evaluation
        if x0 is not None:
            baseline = executor.map(obj, [np.asarray(x0, dtype=float)])[0]
        else:
            base_task = {**obj.task([0.0] * len(obj.names)), "point": {}, "params": dict(obj.fixed),
                         "rel_dir": "evals/baseline", "run_id": "baseline",
                         "out_dir": str(out_dir.resolve() / "evals" / "baseline")}
            baseline = score(executor.map(run_one, [base_task])[0], spec.metric)

        def callback(intermediate_result):  # scipy passes an OptimizeResult by this name
            r = intermediate_result
            history.append({"generation": len(history) + 1, "best_gains": dict(zip(obj.names, map(float, r.x))),
                            "best_metric": float(r.fun)})
            if progress:
                # progress, like the sweep's lines: stderr, so stdout keeps only the results
                print(f"tune: generation {len(history)}/{spec.maxiter}: {spec.metric} = {history[-1]['best_metric']:.6g}",
                      file=sys.stderr, flush=True)

        kw = dict(strategy=spec.strategy, maxiter=spec.maxiter, popsize=spec.popsize, tol=spec.tol, x0=x0,
                  polish=False, updating="deferred", workers=executor.map, callback=callback,
                  init="latinhypercube")
        try:
            res = differential_evolution(obj, bounds, rng=spec.seed, **kw)
        except TypeError:  # scipy < 1.15 names it seed
            res = differential_evolution(obj, bounds, seed=spec.seed, **kw)
    finally:
        if own:
            executor.close()
    best = dict(zip(obj.names, map(float, res.x)))
    rows = []
    for d in sorted((out_dir / "evals").glob("*")):
        r = read_row(d)
        if r is not None:
            r.pop("index", None)
            rows.append(r)
    for i, r in enumerate(sorted(rows, key=lambda r: r["run_id"])):
        r["index"] = i
    if rows:
        write_table(rows, out_dir / "evals.parquet")
    stop, step = effective_experiment(spec)
    ssv_path = write_ssv(out_dir / "best.ssv", spec, {**spec.fixed, **best},
                         tuned={"stopTime": stop, "step": step, "algorithm": spec.algorithm,
                                "metric": spec.metric, "value": float(res.fun)})
    at_bound = bound_optima(spec, best)
    command = run_command(spec, ssv_path, stop, step)
    write_best_toml(out_dir / "best.toml", spec, best, stop, step, float(res.fun), command, at_bound)
    result = {
        "kind": "mm_cosim.tune", "name": spec.name, "spec_file": spec.source, "ssp": str(spec.ssp),
        "ssv": spec.ssv, "metric": spec.metric, "seed": spec.seed, "maxiter": spec.maxiter,
        "popsize": spec.popsize, "strategy": spec.strategy,
        "start_gains": dict(zip(obj.names, x0)) if x0 is not None else None,
        "baseline_metric": float(baseline), "best_metric": float(res.fun), "best_gains": best,
        "improvement": float(baseline / res.fun) if res.fun > 0 else math.inf,
        "evaluations": int(res.nfev), "runs": len(rows), "generations": history, "message": str(res.message),
        "best_ssv": str(ssv_path), "best_toml": str(out_dir / "best.toml"), "stop_time": stop,
        "step": step, "algorithm": spec.algorithm, "run_command": command, "at_bound": at_bound,
        "executor": getattr(executor, "describe", lambda: {})(),
        "wall_time_s": time.perf_counter() - t0, "versions": _versions(),
    }
    _write_json(out_dir / "tune.json", result)
    return result


SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"


def base_ssv_path(ssp: Path, ssv: str | None) -> Path | None:
    if not ssv:
        return None
    p = Path(ssv)
    for cand in (p, ssp / p, ssp / f"{ssv}.ssv"):
        if cand.is_file():
            return cand
    raise ConfigError(f"no parameter set {ssv!r} in {ssp}", element="ssv")


def effective_experiment(spec: TuneSpec) -> tuple[float, float]:
    """(stop time, step) the evaluations ran with: the spec's, else the SSD's."""
    from ..cosim.ssp import load_ssp

    de = load_ssp(spec.ssp).ssd.default_experiment
    stop = spec.stop_time if spec.stop_time is not None else de.stop_time
    step = spec.step if spec.step is not None else de.step
    return float(stop), float(step)


#: an optimum closer than this fraction of the range to a bound is reported
BOUND_FRACTION = 0.01


def bound_optima(spec: TuneSpec, best: dict[str, float]) -> list[dict]:
    """Gains whose optimum sits at a bound (within 1 % of the range): widen those bounds."""
    out = []
    for g in spec.gains:
        v = best[g.variable]
        tol = BOUND_FRACTION * (g.high - g.low)
        for side, b in (("low", g.low), ("high", g.high)):
            if abs(v - b) <= tol:
                out.append({"gain": g.variable, "value": v, "bound": side, "bounds": [g.low, g.high]})
    return out


def run_command(spec: TuneSpec, ssv_path: Path, stop: float, step: float) -> str:
    """The exact ``mm-cosim run`` that reproduces the best metric."""
    import shlex

    parts = ["mm-cosim", "run", str(spec.ssp), "--ssv", str(ssv_path), "--stop-time", repr(stop),
             "--step", repr(step)]
    if spec.algorithm != "jacobi":
        parts += ["--algorithm", spec.algorithm]
    return " ".join(shlex.quote(p) for p in parts)


def write_best_toml(path: Path, spec: TuneSpec, best: dict, stop: float, step: float, value: float,
                    command: str, at_bound: list[dict]) -> Path:
    """``best.toml``: the experiment, the gains and the exact command of the round trip."""
    def q(x):
        return json.dumps(str(x))

    lines = ["# written by mm-cosim tune: run `command` to reproduce best_metric", f"command = {q(command)}",
             f"ssp = {q(spec.ssp)}", f"ssv = {q(spec.ssv or '')}", f"stop_time = {stop!r}", f"step = {step!r}",
             f"algorithm = {q(spec.algorithm)}", f"metric = {q(spec.metric)}", f"best_metric = {value!r}",
             "", "[gains]", *[f"{q(k)} = {float(v)!r}" for k, v in best.items()]]
    if spec.fixed:
        lines += ["", "[fixed]", *[f"{q(k)} = {json.dumps(v)}" for k, v in spec.fixed.items()]]
    for b in at_bound:
        lines += ["", "[[at_bound]]", f"gain = {q(b['gain'])}", f"value = {b['value']!r}",
                  f"bound = {q(b['bound'])}", f"bounds = [{b['bounds'][0]!r}, {b['bounds'][1]!r}]"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_ssv(path: Path, spec: TuneSpec, values: dict[str, float], tuned: dict | None = None) -> Path:
    """The base parameter set (if any) with ``values`` overriding/added as Real parameters;
    ``tuned`` (stop time, step, metric...) goes in an ``org.mm-cosim.tune`` annotation."""
    from lxml import etree

    base = base_ssv_path(spec.ssp, spec.ssv)
    if base is not None:
        tree = etree.parse(str(base))
        root = tree.getroot()
        ns = root.nsmap.get(root.prefix) or SSV_NS
    else:
        ns = SSV_NS
        root = etree.Element(f"{{{ns}}}ParameterSet", nsmap={"ssv": ns})
        root.set("version", "1.0")
        tree = etree.ElementTree(root)
    root.set("name", f"{spec.name}_best")
    params = root.find(f"{{{ns}}}Parameters")
    if params is None:
        params = etree.SubElement(root, f"{{{ns}}}Parameters")
    existing = {p.get("name"): p for p in params.findall(f"{{{ns}}}Parameter")}
    for name, v in values.items():
        el = existing.get(name)
        if el is None:
            el = etree.SubElement(params, f"{{{ns}}}Parameter", name=name)
        unit = next((c.get("unit") for c in el if c.get("unit")), None)
        for child in list(el):
            el.remove(child)
        if isinstance(v, bool):
            etree.SubElement(el, f"{{{ns}}}Boolean", value="true" if v else "false")
        elif isinstance(v, int):
            etree.SubElement(el, f"{{{ns}}}Integer", value=str(v))
        elif isinstance(v, str):
            etree.SubElement(el, f"{{{ns}}}String", value=v)
        else:
            r = etree.SubElement(el, f"{{{ns}}}Real", value=repr(float(v)))
            if unit:
                r.set("unit", unit)
    if tuned:
        ssc = "http://ssp-standard.org/SSP1/SystemStructureCommon"
        for old in root.findall(f"{{{ssc}}}Annotations"):
            root.remove(old)
        anns = etree.SubElement(root, f"{{{ssc}}}Annotations", nsmap={"ssc": ssc})
        a = etree.SubElement(anns, f"{{{ssc}}}Annotation", type="org.mm-cosim.tune", nsmap={"ssc": ssc})
        etree.SubElement(a, "{urn:mm-cosim:ssp:1}Tuned", {k: str(v) for k, v in tuned.items()},
                         nsmap={"mm": "urn:mm-cosim:ssp:1"})
        root.insert(0, etree.Comment(f" tuned at stop time {tuned.get('stopTime')} s, step {tuned.get('step')} s: "
                                     "run it with the same stop time and step (see best.toml) "))
    path.parent.mkdir(parents=True, exist_ok=True)
    tree.write(str(path), xml_declaration=True, encoding="UTF-8", pretty_print=True)
    return path
