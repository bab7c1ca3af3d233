"""Sweep specifications (TOML) and the sampling of their parameter points.

A spec names the SSP system, the parameter set, the horizon and the parameters to vary::

    [sweep]
    ssp = "../s2_adaptive_backstepping"   # relative to the spec file
    ssv = "uncertain"                     # parameter set (optional)
    stop_time = 20.0                      # s (optional: the SSP's default)
    step = 0.01                           # s (optional)
    sampling = "grid"                     # grid | random | lhs | oat
    samples = 16                          # random / lhs only
    seed = 1                              # random / lhs sampling and per-run seeds
    run_seed = "plant.noise_seed"         # optional: set to seed*1000003 + run index

    [fixed]                               # applied to every run
    "ctrl.K1" = 3.0

    [parameters."plant.payload_mass"]     # the key is the column name in sweep.parquet
    values = [0.0, 1.0, 2.0, 3.0]         # or range = [lo, hi] (+ num = n for grid)
    # choices = [1, 2, 3, 4]              # discrete values, any sampling
    # nominal = 0.0                       # oat: value while another parameter varies
    # integer = true                      # round sampled values
    # targets = ["plant.a", "plant.b"]    # default: the key itself ("component.var")
    # targets = {"plant.mass_factor" = {scale = 0.01, offset = 1.0}}   # affine map

    [[plots]]                             # written to OUT/plots after the sweep
    kind = "heatmap"                      # heatmap | line | sensitivity
    x = "plant.payload_mass"
    y = "uncertainty"
    metric = "position.itae"

Samplings: ``grid`` is the Cartesian product in declaration order (last key fastest);
``random`` draws ``samples`` points uniformly (seeded ``numpy.random.default_rng``);
``lhs`` is a Latin hypercube (``scipy.stats.qmc.LatinHypercube``, seeded); ``oat`` varies
one parameter at a time over its values with the others at ``nominal`` (the thesis'
sensitivity figures). Every error is a :class:`ConfigError` naming the file and the key.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError

SAMPLINGS = ("grid", "random", "lhs", "oat")
PLOT_KINDS = ("heatmap", "line", "sensitivity")
_SWEEP_KEYS = {"ssp", "ssv", "stop_time", "step", "algorithm", "sampling", "samples", "seed",
               "run_seed", "name", "out", "keep_timeseries"}
_PARAM_KEYS = {"values", "range", "num", "choices", "nominal", "integer", "targets", "label", "unit"}


@dataclass(frozen=True)
class Target:
    """``variable = offset + scale * value`` of one swept parameter."""

    variable: str
    scale: float = 1.0
    offset: float = 0.0

    def apply(self, value: Any) -> Any:
        if self.scale == 1.0 and self.offset == 0.0:
            return value
        return self.offset + self.scale * value


@dataclass(frozen=True)
class ParamSpec:
    """One varied parameter: explicit ``values``/``choices`` or a continuous ``range``."""

    key: str
    values: tuple | None = None
    range: tuple[float, float] | None = None
    num: int | None = None
    integer: bool = False
    nominal: Any = None
    targets: tuple[Target, ...] = ()
    label: str = ""
    unit: str = ""

    def grid_values(self) -> list:
        if self.values is not None:
            return list(self.values)
        lo, hi = self.range
        vals = np.linspace(lo, hi, self.num).tolist()
        return [int(round(v)) for v in vals] if self.integer else vals

    def from_unit(self, u: float) -> Any:
        """Map ``u`` in [0, 1) to a value (discrete values: equal-width bins)."""
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        lo, hi = self.range
        v = lo + u * (hi - lo)
        return int(round(v)) if self.integer else float(v)

    def assignments(self, value: Any) -> dict[str, Any]:
        return {t.variable: t.apply(value) for t in self.targets}


@dataclass
class PlotSpec:
    kind: str
    x: str | None = None
    y: str | None = None
    metric: str | None = None
    params: tuple[str, ...] = ()
    signal: str = "position"
    title: str = ""


@dataclass
class SweepSpec:
    """A parsed sweep spec. ``points()`` gives the parameter values of every run."""

    source: str
    name: str
    ssp: Path
    ssv: str | None
    stop_time: float | None
    step: float | None
    algorithm: str
    sampling: str
    samples: int | None
    seed: int
    run_seed: str | None
    parameters: list[ParamSpec]
    fixed: dict[str, Any] = field(default_factory=dict)
    plots: list[PlotSpec] = field(default_factory=list)
    out: str | None = None
    keep_timeseries: bool = True
    text: str = ""

    def points(self) -> list[dict[str, Any]]:
        """Values of the varied parameters, one dict per run (keys = parameter keys)."""
        ps = self.parameters
        if self.sampling == "grid":
            return [dict(zip([p.key for p in ps], combo))
                    for combo in itertools.product(*(p.grid_values() for p in ps))]
        if self.sampling == "oat":
            nominal = {p.key: p.nominal for p in ps}
            pts = []
            for p in ps:
                for v in p.grid_values():
                    pt = {**nominal, p.key: v}
                    if pt not in pts:  # the all-nominal point once, not once per parameter
                        pts.append(pt)
            return pts
        if self.sampling == "random":
            rng = np.random.default_rng(self.seed)
            u = rng.random((self.samples, len(ps)))
        else:  # lhs
            from scipy.stats import qmc

            try:
                lhs = qmc.LatinHypercube(d=len(ps), rng=self.seed)
            except TypeError:  # scipy < 1.15 names it seed
                lhs = qmc.LatinHypercube(d=len(ps), seed=self.seed)
            u = lhs.random(self.samples)
        return [{p.key: p.from_unit(float(u[i, j])) for j, p in enumerate(ps)}
                for i in range(self.samples)]

    def run_params(self, point: dict[str, Any], index: int) -> dict[str, Any]:
        """The ``"component.var" -> value`` map given to the master for one run."""
        params = dict(self.fixed)
        for p in self.parameters:
            params.update(p.assignments(point[p.key]))
        if self.run_seed:
            params[self.run_seed] = self.seed * 1000003 + index
        return params

    def digest(self) -> str:
        """Hash of everything that decides the runs (used to refuse a mismatched --resume)."""
        d = {"ssp": str(self.ssp), "ssv": self.ssv, "stop_time": self.stop_time, "step": self.step,
             "algorithm": self.algorithm, "points": self.points(), "fixed": self.fixed,
             "run_seed": self.run_seed, "seed": self.seed,
             "targets": {p.key: [(t.variable, t.scale, t.offset) for t in p.targets] for p in self.parameters}}
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _err(src: str, key: str, msg: str) -> ConfigError:
    return ConfigError(msg, source=src, element=key)


def _number(src, key, v, *, integer=False, positive=False):
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or (not integer and not math.isfinite(v)):
        raise _err(src, key, f"expected {'an integer' if integer else 'a number'}, got {v!r}")
    if positive and v <= 0:
        raise _err(src, key, f"must be > 0, got {v!r}")
    return v


def _scalar(src, key, v):
    if isinstance(v, (bool, int, float, str)):
        return v
    raise _err(src, key, f"expected a number, boolean or string, got {v!r}")


def _variable(src, key, name):
    if not isinstance(name, str) or "." not in name or name.startswith(".") or name.endswith("."):
        raise _err(src, key, f"expected a 'component.variable' name, got {name!r}")
    return name


def _parse_targets(src, key, raw, pkey) -> tuple[Target, ...]:
    if raw is None:
        if not ("." in pkey and not pkey.startswith(".") and not pkey.endswith(".")):
            raise _err(src, key, f"{pkey!r} is not a 'component.variable' name: name one, or map it "
                                 "with targets = [\"component.variable\", ...]")
        return (Target(pkey),)
    if isinstance(raw, str):
        raw = [raw]
    if isinstance(raw, list):
        if not raw:
            raise _err(src, f"{key}.targets", "empty list")
        return tuple(Target(_variable(src, f"{key}.targets", t)) for t in raw)
    if isinstance(raw, dict):
        out = []
        for var, m in raw.items():
            k = f"{key}.targets.{var}"
            _variable(src, k, var)
            if not isinstance(m, dict) or set(m) - {"scale", "offset"}:
                raise _err(src, k, f"expected a table with 'scale' and/or 'offset', got {m!r}")
            out.append(Target(var, float(_number(src, f"{k}.scale", m.get("scale", 1.0))),
                              float(_number(src, f"{k}.offset", m.get("offset", 0.0)))))
        if not out:
            raise _err(src, f"{key}.targets", "empty table")
        return tuple(out)
    raise _err(src, f"{key}.targets", f"expected a list of names or a table, got {raw!r}")


def _parse_param(src: str, pkey: str, raw: Any, sampling: str) -> ParamSpec:
    key = f'parameters."{pkey}"'
    if not isinstance(raw, dict):
        raise _err(src, key, f"expected a table, got {raw!r}")
    unknown = set(raw) - _PARAM_KEYS
    if unknown:
        raise _err(src, f"{key}.{sorted(unknown)[0]}",
                   f"unknown key; valid: {', '.join(sorted(_PARAM_KEYS))}")
    given = [k for k in ("values", "range", "choices") if k in raw]
    if len(given) != 1:
        raise _err(src, key, "give exactly one of 'values', 'range' or 'choices'"
                   + (f" (found {', '.join(given)})" if given else ""))
    integer = raw.get("integer", False)
    if not isinstance(integer, bool):
        raise _err(src, f"{key}.integer", f"expected true or false, got {integer!r}")
    values = rng = num = None
    if "values" in raw or "choices" in raw:
        k = given[0]
        vals = raw[k]
        if not isinstance(vals, list) or not vals:
            raise _err(src, f"{key}.{k}", f"expected a non-empty list, got {vals!r}")
        values = tuple(_scalar(src, f"{key}.{k}[{i + 1}]", v) for i, v in enumerate(vals))
        if "num" in raw:
            raise _err(src, f"{key}.num", f"'num' only goes with 'range', not '{k}'")
    else:
        r = raw["range"]
        if (not isinstance(r, list) or len(r) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
                or not r[0] < r[1]):
            raise _err(src, f"{key}.range", f"expected [low, high] with low < high, got {r!r}")
        rng = (float(r[0]), float(r[1]))
        if sampling in ("grid", "oat"):
            if "num" not in raw:
                raise _err(src, f"{key}.num", f"a range needs 'num' (number of values) for {sampling} sampling")
            num = _number(src, f"{key}.num", raw["num"], integer=True, positive=True)
        elif "num" in raw:
            raise _err(src, f"{key}.num", f"'num' has no meaning for {sampling} sampling")
    nominal = raw.get("nominal")
    if sampling == "oat":
        if nominal is None:
            raise _err(src, f"{key}.nominal", "oat sampling needs a 'nominal' value for every parameter")
        _scalar(src, f"{key}.nominal", nominal)
    for k in ("label", "unit"):
        if k in raw and not isinstance(raw[k], str):
            raise _err(src, f"{key}.{k}", f"expected a string, got {raw[k]!r}")
    targets = _parse_targets(src, key, raw.get("targets"), pkey)
    affine = any(t.scale != 1.0 or t.offset != 0.0 for t in targets)
    if affine and values is not None and not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                 for v in values):
        raise _err(src, f"{key}.targets", "scale/offset need numeric values")
    return ParamSpec(pkey, values, rng, num, integer, nominal, targets, raw.get("label", ""), raw.get("unit", ""))


def _parse_plots(src: str, raw: Any, pkeys: list[str]) -> list[PlotSpec]:
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise _err(src, "plots", "expected an array of tables ([[plots]])")
    out = []
    for i, p in enumerate(raw, 1):
        key = f"plots[{i}]"
        if not isinstance(p, dict):
            raise _err(src, key, f"expected a table, got {p!r}")
        unknown = set(p) - {"kind", "x", "y", "metric", "params", "signal", "title"}
        if unknown:
            raise _err(src, f"{key}.{sorted(unknown)[0]}", "unknown key")
        kind = p.get("kind")
        if kind not in PLOT_KINDS:
            raise _err(src, f"{key}.kind", f"expected one of {', '.join(PLOT_KINDS)}, got {kind!r}")
        for axis in ("x", "y"):
            if axis in p and p[axis] not in pkeys:
                raise _err(src, f"{key}.{axis}", f"{p[axis]!r} is not a swept parameter; valid: {', '.join(pkeys)}")
        if kind in ("heatmap", "line") and ("x" not in p or "metric" not in p):
            raise _err(src, key, f"a {kind} plot needs 'x' and 'metric'")
        if kind == "heatmap" and "y" not in p:
            raise _err(src, f"{key}.y", "a heatmap needs 'y'")
        params = p.get("params", pkeys if kind == "sensitivity" else [])
        for q in params:
            if q not in pkeys:
                raise _err(src, f"{key}.params", f"{q!r} is not a swept parameter; valid: {', '.join(pkeys)}")
        signal = p.get("signal", "position")
        if signal not in ("position", "orientation"):
            raise _err(src, f"{key}.signal", f"expected 'position' or 'orientation', got {signal!r}")
        out.append(PlotSpec(kind, p.get("x"), p.get("y"), p.get("metric"), tuple(params), signal,
                            str(p.get("title", ""))))
    return out


def parse_spec(data: dict, source: str, base_dir: Path, text: str = "") -> SweepSpec:
    """Validate a loaded TOML document (see the module docstring for the schema)."""
    src = source
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        hint = " (this is a tune spec: use mm-cosim tune)" if "tune" in data else ""
        raise _err(src, "sweep", "missing [sweep] table" + hint)
    unknown = set(data) - {"sweep", "parameters", "fixed", "plots"}
    if unknown:
        raise _err(src, sorted(unknown)[0], "unknown table; valid: sweep, parameters, fixed, plots")
    unknown = set(sw) - _SWEEP_KEYS
    if unknown:
        raise _err(src, f"sweep.{sorted(unknown)[0]}", f"unknown key; valid: {', '.join(sorted(_SWEEP_KEYS))}")
    if not isinstance(sw.get("ssp"), str):
        raise _err(src, "sweep.ssp", f"expected the path of an SSP folder, got {sw.get('ssp')!r}")
    ssp = (base_dir / sw["ssp"]).resolve()
    if not (ssp / "SystemStructure.ssd").is_file() and not (ssp.is_file() and ssp.suffix in (".ssd", ".ssp")):
        raise _err(src, "sweep.ssp", f"no SSP system at {ssp} (expected a folder with SystemStructure.ssd)")
    ssv = sw.get("ssv")
    if ssv is not None and not isinstance(ssv, str):
        raise _err(src, "sweep.ssv", f"expected a parameter set name, got {ssv!r}")
    stop = sw.get("stop_time")
    if stop is not None:
        stop = float(_number(src, "sweep.stop_time", stop, positive=True))
    step = sw.get("step")
    if step is not None:
        step = float(_number(src, "sweep.step", step, positive=True))
    sampling = sw.get("sampling", "grid")
    if sampling not in SAMPLINGS:
        raise _err(src, "sweep.sampling", f"expected one of {', '.join(SAMPLINGS)}, got {sampling!r}")
    samples = sw.get("samples")
    if sampling in ("random", "lhs"):
        if samples is None:
            raise _err(src, "sweep.samples", f"{sampling} sampling needs 'samples' (number of runs)")
        samples = _number(src, "sweep.samples", samples, integer=True, positive=True)
    elif samples is not None:
        raise _err(src, "sweep.samples", f"'samples' has no meaning for {sampling} sampling")
    seed = _number(src, "sweep.seed", sw.get("seed", 0), integer=True)
    if seed < 0:
        raise _err(src, "sweep.seed", f"must be >= 0, got {seed}")
    run_seed = sw.get("run_seed")
    if run_seed is not None:
        _variable(src, "sweep.run_seed", run_seed)
    algorithm = sw.get("algorithm", "jacobi")
    if not isinstance(algorithm, str):
        raise _err(src, "sweep.algorithm", f"expected a string, got {algorithm!r}")
    keep = sw.get("keep_timeseries", True)
    if not isinstance(keep, bool):
        raise _err(src, "sweep.keep_timeseries", f"expected true or false, got {keep!r}")
    params_raw = data.get("parameters", {})
    if not isinstance(params_raw, dict):
        raise _err(src, "parameters", "expected a table of tables")
    if not params_raw:
        raise _err(src, "parameters", "no parameters to vary")
    params = [_parse_param(src, k, v, sampling) for k, v in params_raw.items()]
    fixed_raw = data.get("fixed", {})
    if not isinstance(fixed_raw, dict):
        raise _err(src, "fixed", "expected a table of 'component.variable' = value")
    fixed = {}
    for k, v in fixed_raw.items():
        _variable(src, f'fixed."{k}"', k)
        fixed[k] = _scalar(src, f'fixed."{k}"', v)
    swept_vars = {}
    for p in params:
        for t in p.targets:
            if t.variable in swept_vars:
                raise _err(src, f'parameters."{p.key}".targets',
                           f"variable {t.variable} is already set by parameter {swept_vars[t.variable]!r}")
            if t.variable in fixed:
                raise _err(src, f'parameters."{p.key}".targets', f"variable {t.variable} is also in [fixed]")
            swept_vars[t.variable] = p.key
    _check_components(src, ssp, [(f'parameters."{p.key}"', t.variable) for p in params for t in p.targets]
                      + [(f'fixed."{k}"', k) for k in fixed]
                      + ([("sweep.run_seed", run_seed)] if run_seed else []))
    name = sw.get("name", Path(source).stem)
    out = sw.get("out")
    if out is not None and not isinstance(out, str):
        raise _err(src, "sweep.out", f"expected a folder path, got {out!r}")
    spec = SweepSpec(source=source, name=str(name), ssp=ssp, ssv=ssv, stop_time=stop, step=step,
                     algorithm=algorithm, sampling=sampling, samples=samples, seed=seed, run_seed=run_seed,
                     parameters=params, fixed=fixed,
                     plots=_parse_plots(src, data.get("plots"), [p.key for p in params]),
                     out=out, keep_timeseries=keep, text=text)
    return spec


def ssd_components(ssp: Path) -> set[str] | None:
    """Component names of the SSP (every level; ``None`` when it cannot be read here),
    from the master's own SSP loader."""
    from ..cosim.ssp import System, load_ssp
    from ..errors import ConfigError

    try:
        pkg = load_ssp(ssp)
    except ConfigError:
        return None  # the master reports broken SSDs with their line numbers
    try:
        names: set[str] = set()

        def walk(system):
            for el in system.elements:
                if isinstance(el, System):
                    walk(el)
                else:
                    names.add(el.name)
        walk(pkg.ssd.system)
        return names
    finally:
        pkg.close()


def _check_components(src: str, ssp: Path, names: list[tuple[str, str]]) -> None:
    comps = ssd_components(ssp)
    if not comps:
        return
    for key, var in names:
        comp = var.split(".", 1)[0]
        if comp not in comps:
            raise _err(src, key, f"component {comp!r} of {var!r} is not in {ssp.name}; valid: {', '.join(sorted(comps))}")


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec TOML file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read sweep spec: {e.strerror}", source=str(path)) from e
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", source=str(path)) from e
    return parse_spec(data, str(path), path.resolve().parent, text)
