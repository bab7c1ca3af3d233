"""Declarative fault scenarios: parse TOML/YAML/JSON (or a list of dicts), validate, locate errors.

A scenario is a seed plus a list of faults::

    seed = 7                      # optional; the injector records the seed it used
    [[fault]]
    kind = "dead"                 # see KINDS
    target = "wheel_cmd[1]"       # port[i] (one channel) or port (every channel)
    start = 20.0                  # s; or  when = "eta_in[1] > 2.0"  (latched on first true)
    end = 30.0                    # s, optional (or duration = 10.0)

Kinds and their fields (units of the target channel):

=============  ===========================  =============================================
kind           targets                      fields
=============  ===========================  =============================================
dead           actuator                     -            output 0
stuck          actuator                     -            output held at its value at start
loss           actuator                     k            output k * input (0 <= k <= 1)
bias           actuator, sensor             value        input + value
noise          actuator, sensor             sigma        input + N(0, sigma²), seeded
delay          actuator, sensor             steps        input from ``steps`` steps earlier
dropout        sensor                       -            last value before start held
payload_step   payload                      value        payload + value (kg)
wrench         wrench                       mode, amplitude, omega, phase, sigma
=============  ===========================  =============================================

``wrench`` modes: ``constant`` (amplitude), ``sinusoid`` (amplitude·sin(omega·(t-start)+phase)),
``random`` (N(0, sigma²) per step). Every error is a :class:`ConfigError` naming the file,
the key path (``fault[2].kind``) and, when it can be found, the line.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError

ACTUATOR_KINDS = ("dead", "stuck", "loss", "bias", "noise", "delay")
SENSOR_KINDS = ("dropout", "bias", "noise", "delay")
KINDS = ("dead", "stuck", "loss", "bias", "noise", "delay", "dropout", "payload_step", "wrench")
#: bit of each kind in the per-channel label (label = sum of 2**bit over active faults)
LABEL_BIT = {k: i for i, k in enumerate(KINDS)}
WRENCH_MODES = ("constant", "sinusoid", "random")
_FIELDS = {"kind", "target", "start", "when", "end", "duration", "k", "value", "sigma", "steps",
           "mode", "amplitude", "omega", "phase", "label"}
_COND = re.compile(r"^\s*([A-Za-z_][\w.]*(?:\[\d+\])?)\s*(<=|>=|<|>|==|!=)\s*([-+0-9.eE]+)\s*$")


@dataclass(frozen=True)
class Condition:
    """``signal op value``; ``signal`` is an injector input element (``eta_in[1]``) or, for the
    master-side manipulator, a ``component.variable`` name."""

    signal: str
    op: str
    value: float

    def holds(self, x: float) -> bool:
        return {"<": x < self.value, ">": x > self.value, "<=": x <= self.value,
                ">=": x >= self.value, "==": x == self.value, "!=": x != self.value}[self.op]

    def __str__(self) -> str:
        return f"{self.signal} {self.op} {self.value:g}"


@dataclass(frozen=True)
class Fault:
    """One validated fault. ``port``/``channel``: the target (channel None = every channel)."""

    kind: str
    port: str
    channel: int | None
    start: float | None = None
    when: Condition | None = None
    end: float | None = None
    k: float = 1.0
    value: tuple[float, ...] = (0.0,)
    sigma: tuple[float, ...] = (0.0,)
    steps: int = 0
    mode: str = "constant"
    amplitude: tuple[float, ...] = (0.0,)
    omega: float = 0.0
    phase: float = 0.0
    label: str = ""

    @property
    def target(self) -> str:
        return self.port if self.channel is None else f"{self.port}[{self.channel}]"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["when"] = str(self.when) if self.when else None
        return d


@dataclass
class Scenario:
    """A seed (None: the injector's default) and validated faults; ``source`` names the file."""

    faults: list[Fault] = field(default_factory=list)
    seed: int | None = None
    source: str = "<inline>"

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "source": self.source, "faults": [f.to_dict() for f in self.faults]}


# --------------------------------------------------------------------------- target classes
#: port name -> (class, number of channels). The injector's ports and the plant port scheme.
TARGETS: dict[str, tuple[str, int]] = {
    "wheel_cmd": ("actuator", 4), "joint_cmd": ("actuator", 6),
    "eta_meas": ("sensor", 9), "xi_meas": ("sensor", 9), "wheel_speed_meas": ("sensor", 4),
    "payload_mass": ("payload", 1), "wrench": ("wrench", 6),
}


def target_class(port: str) -> str | None:
    """``actuator|sensor|payload|wrench`` of a port name (also ``comp.port``), None if unknown."""
    base = port.rsplit(".", 1)[-1]
    if base in TARGETS:
        return TARGETS[base][0]
    for name in TARGETS:  # plant-side names used master-side (eta -> sensor, ...)
        if base == name.replace("_meas", ""):
            return TARGETS[name][0]
    return None


# --------------------------------------------------------------------------- loading
def load_scenario(src: str | Path | list | dict, *, known_targets: dict[str, int] | None = None) -> Scenario:
    """Scenario from a file path (.toml, .yaml/.yml, .json), inline JSON/TOML text, or data.

    ``known_targets`` (port -> channel count) restricts targets, e.g. to an injector's ports or
    a system's ``comp.var`` names; by default the injector's :data:`TARGETS` are allowed, plus
    any ``component.port`` name (master side).
    """
    text, source, fmt = None, "<inline>", None
    if isinstance(src, (dict, list)):
        data = src
    else:
        s = str(src)
        stripped = s.lstrip()
        if stripped.startswith(("{", "[")) and Path(s).suffix.lower() not in (".toml", ".json", ".yaml", ".yml"):
            text, fmt = s, "json"
            data = _parse_text(text, fmt, source)
        elif "\n" in s or "=" in s and not Path(s).exists():
            text, fmt = s, "toml"
            data = _parse_text(text, fmt, source)
        else:
            path = Path(s)
            source = str(path)
            if not path.is_file():
                raise ConfigError(f"fault scenario file not found: {path}", source=source)
            fmt = {".toml": "toml", ".json": "json", ".yaml": "yaml", ".yml": "yaml"}.get(path.suffix.lower())
            if fmt is None:
                raise ConfigError(f"unknown scenario format '{path.suffix}' (use .toml, .yaml, .yml or .json)",
                                  source=source)
            text = path.read_text(encoding="utf-8")
            data = _parse_text(text, fmt, source)
    return _validate(data, source, text, known_targets)


def _parse_text(text: str, fmt: str, source: str) -> Any:
    if fmt == "toml":
        import tomllib

        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"TOML syntax error: {e}", source=source) from e
    if fmt == "json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"JSON syntax error at line {e.lineno}, column {e.colno}: {e.msg}",
                              source=source) from e
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"YAML syntax error{where}: {getattr(e, 'problem', e)}", source=source) from e


def _line_of(text: str | None, index: int, key: str) -> int | None:
    """Best-effort line of ``key`` inside the ``index``-th fault entry of ``text`` (1-based)."""
    if not text:
        return None
    lines = text.splitlines()
    starts = [i for i, ln in enumerate(lines)
              if re.match(r"^\s*\[\[\s*faults?\s*\]\]", ln) or re.match(r"^\s*-\s", ln)
              or re.match(r"^\s*\{", ln) and i > 0]
    lo = starts[index] if index < len(starts) else 0
    hi = starts[index + 1] if index + 1 < len(starts) else len(lines)
    pat = re.compile(rf"""(^|[\s{{,"']){re.escape(key)}["']?\s*[:=]""")
    for i in range(lo, hi):
        if pat.search(lines[i]):
            return i + 1
    return lo + 1 if starts else None


def _validate(data: Any, source: str, text: str | None, known: dict[str, int] | None) -> Scenario:
    def err(msg: str, idx: int | None = None, key: str | None = None):
        el = "faults" if idx is None else f"fault[{idx + 1}]" + (f".{key}" if key else "")
        line = _line_of(text, idx, key or "kind") if idx is not None else None
        raise ConfigError(msg + (f" (line {line})" if line else ""), source=source, element=el)

    seed = None
    if isinstance(data, dict):
        unknown = set(data) - {"seed", "fault", "faults"}
        if unknown:
            raise ConfigError(f"unknown top-level key(s) {sorted(unknown)}; valid: seed, fault (or faults)",
                              source=source, element=sorted(unknown)[0])
        seed = data.get("seed")
        if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}", source=source, element="seed")
        items = data.get("fault", data.get("faults", []))
    elif isinstance(data, list):
        items = data
    elif data is None:
        items = []
    else:
        raise ConfigError(f"a scenario is a table with 'fault' entries or a list, got {type(data).__name__}",
                          source=source)
    if isinstance(items, dict):
        items = [items]
    if not isinstance(items, list):
        raise ConfigError("'fault' must be a list of tables", source=source, element="fault")
    faults = []
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            err(f"each fault is a table, got {it!r}", i)
        unknown = set(it) - _FIELDS
        if unknown:
            k = sorted(unknown)[0]
            err(f"unknown key '{k}'; valid: {', '.join(sorted(_FIELDS))}", i, k)
        faults.append(_one(it, i, err, known))
    return Scenario(faults=faults, seed=seed, source=source)


def _num(it, key, i, err, default=None, *, lo=None, hi=None):
    if key not in it:
        if default is None:
            err(f"missing '{key}'", i, key)
        return default
    v = it[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        err(f"'{key}' must be a finite number, got {v!r}", i, key)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        err(f"'{key}' = {v!r} out of range [{lo}, {hi}]", i, key)
    return float(v)


def _vec(it, key, i, err, n, default=(0.0,)):
    if key not in it:
        return tuple(default)
    v = it[key]
    vals = v if isinstance(v, list) else [v]
    if not vals or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                       for x in vals):
        err(f"'{key}' must be a number or a list of numbers, got {v!r}", i, key)
    if len(vals) not in (1, n):
        err(f"'{key}' has {len(vals)} values, the target has {n} channel(s)", i, key)
    return tuple(float(x) for x in vals)


def _one(it: dict, i: int, err, known: dict[str, int] | None) -> Fault:
    kind = it.get("kind")
    if kind not in KINDS:
        err(f"unknown kind {kind!r}; valid: {', '.join(KINDS)}", i, "kind")
    target = it.get("target")
    if kind == "payload_step" and target is None:
        target = "payload_mass"
    if not isinstance(target, str) or not re.match(r"^[A-Za-z_][\w.]*(\[\d+\])?$", target):
        err(f"'target' must be 'port' or 'port[i]', got {target!r}", i, "target")
    m = re.match(r"^(.*?)(?:\[(\d+)\])?$", target)
    port, ch = m.group(1), (int(m.group(2)) if m.group(2) else None)
    if known is not None:
        if port not in known:
            err(f"unknown target '{port}'; valid: {', '.join(sorted(known))}", i, "target")
        n = known[port]
    elif port in TARGETS:
        n = TARGETS[port][1]
    elif "." in port:
        n = 1 if ch is None else ch
    else:
        err(f"unknown target '{port}'; valid: {', '.join(sorted(TARGETS))} or component.variable", i, "target")
    if ch is not None and not 1 <= ch <= n:
        err(f"channel {ch} out of range 1..{n} for '{port}'", i, "target")
    cls = target_class(port)
    allowed = {"actuator": ACTUATOR_KINDS, "sensor": SENSOR_KINDS, "payload": ("payload_step",),
               "wrench": ("wrench",)}.get(cls, KINDS)
    if kind not in allowed:
        err(f"kind '{kind}' does not apply to {cls} target '{port}'; valid: {', '.join(allowed)}", i, "kind")
    width = 1 if ch is not None else n
    start = _num(it, "start", i, err, default=float("nan")) if "start" in it else None
    when = None
    if "when" in it:
        w = it["when"]
        mm = _COND.match(w) if isinstance(w, str) else None
        if not mm:
            err(f"'when' must read 'signal op number' (ops < > <= >= == !=), got {w!r}", i, "when")
        when = Condition(mm.group(1), mm.group(2), float(mm.group(3)))
    if start is None and when is None:
        err("give 'start' (s) or 'when' (condition)", i, "start")
    if start is not None and start < 0:
        err(f"'start' must be >= 0, got {start}", i, "start")
    end = _num(it, "end", i, err, default=float("nan")) if "end" in it else None
    if "duration" in it:
        if end is not None:
            err("give either 'end' or 'duration', not both", i, "duration")
        if start is None:
            err("'duration' needs a numeric 'start'", i, "duration")
        end = start + _num(it, "duration", i, err, lo=0.0)
    if end is not None and start is not None and end <= start:
        err(f"'end' ({end}) must be after 'start' ({start})", i, "end")
    kw: dict[str, Any] = {}
    if kind == "loss":
        kw["k"] = _num(it, "k", i, err, lo=0.0, hi=1.0)
    if kind in ("bias", "payload_step"):
        if "value" not in it:
            err("missing 'value'", i, "value")
        kw["value"] = _vec(it, "value", i, err, width)
    if kind == "noise":
        if "sigma" not in it:
            err("missing 'sigma'", i, "sigma")
        kw["sigma"] = _vec(it, "sigma", i, err, width)
        if min(kw["sigma"]) < 0:
            err("'sigma' must be >= 0", i, "sigma")
    if kind == "delay":
        st = it.get("steps")
        if isinstance(st, bool) or not isinstance(st, int) or st < 1:
            err(f"'steps' must be an integer >= 1, got {st!r}", i, "steps")
        kw["steps"] = st
    if kind == "wrench":
        mode = it.get("mode", "constant")
        if mode not in WRENCH_MODES:
            err(f"unknown mode {mode!r}; valid: {', '.join(WRENCH_MODES)}", i, "mode")
        kw["mode"] = mode
        if mode == "random":
            if "sigma" not in it:
                err("mode 'random' needs 'sigma'", i, "sigma")
            kw["sigma"] = _vec(it, "sigma", i, err, width)
        else:
            if "amplitude" not in it:
                err(f"mode '{mode}' needs 'amplitude'", i, "amplitude")
            kw["amplitude"] = _vec(it, "amplitude", i, err, width)
        if mode == "sinusoid":
            kw["omega"] = _num(it, "omega", i, err, lo=0.0)
            kw["phase"] = _num(it, "phase", i, err, default=0.0)
    for key in ("k", "value", "sigma", "steps", "amplitude", "omega", "phase", "mode"):
        if key in it and key not in kw:
            err(f"'{key}' does not apply to kind '{kind}'", i, key)
    label = it.get("label", "")
    if not isinstance(label, str):
        err("'label' must be a string", i, "label")
    return Fault(kind=kind, port=port, channel=ch, start=start, when=when, end=end, label=label, **kw)


def single_fault(kind: str, target: str, start: float, end: float | None = None, **fields) -> Scenario:
    """Convenience: a one-fault scenario (validated like a file)."""
    d = {"kind": kind, "target": target, "start": start, **fields}
    if end is not None:
        d["end"] = end
    return load_scenario([d])
