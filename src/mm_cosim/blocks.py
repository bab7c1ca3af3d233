"""Blocks: small pure classes with named, sized, unit-carrying ports.

A block knows nothing of FMI. The FMU adapter (:mod:`mm_cosim.fmi.slave`) and the
in-process runner read the port declarations to build the modelDescription and the
value buffers, so ports are declared once, where the block is defined.

Contract
--------
* ``INPUTS``, ``OUTPUTS``: tuples of :class:`Port`; a port of ``size`` n > 1 becomes the
  FMI structured names ``name[1]`` .. ``name[n]``.
* ``PARAMETERS``: tuple of :class:`Param` (float, int, bool or str start values; a fixed
  set of names is a ``choices`` enumeration, an Integer in FMI).
* ``__init__(**params)`` stores parameters; unknown names raise :class:`ConfigError`.
* ``self.u[name]`` / ``self.y[name]`` are float64 numpy arrays (views into flat buffers
  owned by whoever runs the block). Never rebind them, write in place: ``self.y["x"][:] = ...``.
* ``initialize(t0)`` is called once after parameters and start inputs are set; it sets
  the outputs valid at ``t0``.
* ``do_step(t, h)`` advances from ``t`` to ``t + h`` with inputs held at their values at
  ``t`` and leaves the outputs valid at ``t + h``. A sampled controller computes its
  command from the inputs at ``t`` (zero-order hold, one communication step of delay
  under Jacobi).
* ``get_state()/set_state()`` return/restore a JSON-serialisable dict (for FMU state).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class Port:
    """A real-valued input or output of ``size`` elements, with SI ``unit`` ("1" for none).

    ``units`` gives one unit per element where they differ (a pose ``[x, y, z, roll,
    pitch, yaw]`` is ``("m", "m", "m", "rad", "rad", "rad")``); it overrides ``unit``.
    """

    name: str
    size: int = 1
    unit: str = "1"
    description: str = ""
    start: float | tuple[float, ...] = 0.0
    units: tuple[str, ...] | None = None

    def __post_init__(self):
        if self.units is not None and len(self.units) != self.size:
            raise ValueError(f"port {self.name}: {len(self.units)} units for {self.size} elements")

    def element_units(self) -> list[str]:
        return list(self.units) if self.units is not None else [self.unit] * self.size

    def names(self) -> list[str]:
        if self.size == 1:
            return [self.name]
        return [f"{self.name}[{i}]" for i in range(1, self.size + 1)]

    def start_array(self) -> np.ndarray:
        s = np.broadcast_to(np.asarray(self.start, dtype=float), (self.size,))
        return np.array(s, dtype=float)


@dataclass(frozen=True)
class Param:
    """A parameter: ``start`` fixes its type (float, int, bool, str). ``size`` > 1 gives
    structured names ``name[i]`` (real only). ``tunable`` parameters may change during a run.

    ``choices`` makes an enumeration: the block sees the choice name (``self.p[name]`` is
    a str), FMI sees an Integer, 1-based in the order of ``choices`` (documented in the
    variable's description as ``1=eight, 2=infinity, ...``), so every SSP tool can set it.
    Either form (``3`` or ``"circle"``) is accepted as a value.
    """

    name: str
    start: Any
    unit: str = "1"
    description: str = ""
    size: int = 1
    tunable: bool = False
    choices: tuple[str, ...] | None = None

    def __post_init__(self):
        if self.choices is not None and self.start not in self.choices:
            raise ValueError(f"parameter {self.name}: start {self.start!r} not in {self.choices}")

    @property
    def kind(self) -> type:
        if self.choices is not None:
            return int
        if self.size > 1:
            return float
        if isinstance(self.start, bool):
            return bool
        if isinstance(self.start, int):
            return int
        if isinstance(self.start, str):
            return str
        return float

    def names(self) -> list[str]:
        if self.size == 1:
            return [self.name]
        return [f"{self.name}[{i}]" for i in range(1, self.size + 1)]

    @property
    def fmi_description(self) -> str:
        """The description, plus the Integer coding of an enumeration."""
        if self.choices is None:
            return self.description
        coding = ", ".join(f"{i}={c}" for i, c in enumerate(self.choices, 1))
        return f"{self.description} ({coding})" if self.description else coding

    def choice(self, value: Any) -> str:
        """The choice name of ``value`` (a name, or its 1-based Integer code)."""
        assert self.choices is not None
        if isinstance(value, str) and value.strip() in self.choices:
            return value.strip()
        try:
            code = int(value)
            if float(value) == code and 1 <= code <= len(self.choices) and not isinstance(value, bool):
                return self.choices[code - 1]
        except (TypeError, ValueError):
            pass
        coding = ", ".join(f"{i}={c}" for i, c in enumerate(self.choices, 1))
        raise ValueError(f"{value!r} is not one of {coding}")

    def code(self, value: Any) -> int:
        """The 1-based Integer code of ``value`` (a name or a code)."""
        return self.choices.index(self.choice(value)) + 1


class Block:
    """Base class of every block. See the module docstring for the contract."""

    INPUTS: ClassVar[tuple[Port, ...]] = ()
    OUTPUTS: ClassVar[tuple[Port, ...]] = ()
    PARAMETERS: ClassVar[tuple[Param, ...]] = ()
    DESCRIPTION: ClassVar[str] = ""
    #: (start, stop, step) written as the FMU's DefaultExperiment
    DEFAULT_EXPERIMENT: ClassVar[tuple[float, float, float]] = (0.0, 10.0, 1e-3)

    def __init__(self, **params: Any):
        self.p: dict[str, Any] = {}
        for prm in self.PARAMETERS:
            v = prm.start
            self.p[prm.name] = np.array(v, dtype=float) if prm.size > 1 else v
        for k, v in params.items():
            self.set_param(k, v)
        self.u: dict[str, np.ndarray] = {p.name: p.start_array() for p in self.INPUTS}
        self.y: dict[str, np.ndarray] = {p.name: p.start_array() for p in self.OUTPUTS}

    # -- parameters -----------------------------------------------------------
    @classmethod
    def param_spec(cls, name: str) -> Param:
        for prm in cls.PARAMETERS:
            if prm.name == name:
                return prm
        valid = ", ".join(p.name for p in cls.PARAMETERS) or "(none)"
        raise ConfigError(f"no parameter '{name}' in block {cls.__name__}; valid: {valid}",
                          element=name)

    def set_param(self, name: str, value: Any) -> None:
        base, idx = _split_index(name)
        prm = self.param_spec(base)
        if idx is not None:
            if prm.size == 1 or not 1 <= idx <= prm.size:
                raise ConfigError(f"index {idx} out of range for parameter {base} (size {prm.size})",
                                  element=name)
            self.p[base] = np.array(self.p[base], dtype=float)
            self.p[base][idx - 1] = float(value)
            return
        try:
            if prm.size > 1:
                arr = np.broadcast_to(np.asarray(value, dtype=float), (prm.size,))
                self.p[base] = np.array(arr)
            elif prm.choices is not None:
                try:
                    self.p[base] = prm.choice(value)
                except ValueError:
                    coding = ", ".join(f"{i}={c}" for i, c in enumerate(prm.choices, 1))
                    raise ConfigError(f"unknown {base} {value!r}; valid: {coding}", element=name) from None
            elif prm.kind is bool:
                self.p[base] = _to_bool(value)
            elif prm.kind is int:
                self.p[base] = int(value)
            elif prm.kind is str:
                self.p[base] = str(value)
            else:
                self.p[base] = float(value)
        except (TypeError, ValueError) as e:
            what = prm.fmi_description if prm.choices is not None else prm.kind.__name__
            raise ConfigError(f"bad value {value!r} for parameter {base} ({what})",
                              element=name) from e

    # -- life cycle -----------------------------------------------------------
    def initialize(self, t0: float) -> None:
        """Set outputs valid at t0. Default: nothing."""

    def do_step(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def get_state(self) -> dict[str, Any]:
        """JSON-serialisable state. Default: every attribute that is a number/array."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if k in ("u", "y"):
                out[k] = {n: a.tolist() for n, a in v.items()}
            elif k == "p":
                out[k] = {n: (a.tolist() if isinstance(a, np.ndarray) else a) for n, a in v.items()}
            elif isinstance(v, np.ndarray):
                out[k] = {"__nd__": v.tolist()}
            elif isinstance(v, (int, float, bool, str)) or v is None:
                out[k] = v
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            if k in ("u", "y"):
                for n, a in v.items():
                    getattr(self, k)[n][:] = a
            elif k == "p":
                self.p.update({n: (np.array(a) if isinstance(a, list) else a) for n, a in v.items()})
            elif isinstance(v, dict) and "__nd__" in v:
                setattr(self, k, np.array(v["__nd__"]))
            else:
                setattr(self, k, copy.deepcopy(v))


def _split_index(name: str) -> tuple[str, int | None]:
    if name.endswith("]") and "[" in name:
        base, idx = name[:-1].split("[", 1)
        try:
            return base, int(idx)
        except ValueError:
            raise ConfigError(f"bad index in '{name}'", element=name) from None
    return name, None


def _to_bool(v: Any) -> bool:
    if isinstance(v, str):
        if v.strip().lower() in ("1", "true", "yes", "on"):
            return True
        if v.strip().lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(v)
    return bool(v)


def run_block(block: Block, t0: float, h: float, n_steps: int,
              inputs: "callable | None" = None) -> dict[str, np.ndarray]:
    """Step a block in-process (no FMI) for ``n_steps``; ``inputs(t, block)`` may set
    ``block.u`` before each step. Returns ``{"time": ..., "<output>": (n+1, size)}``."""
    block.initialize(t0)
    rec = {k: [v.copy()] for k, v in block.y.items()}
    times = [t0]
    for n in range(n_steps):
        t = t0 + n * h
        if inputs is not None:
            inputs(t, block)
        block.do_step(t, h)
        for k, v in block.y.items():
            rec[k].append(v.copy())
        times.append(t0 + (n + 1) * h)
    out = {k: np.array(v) for k, v in rec.items()}
    out["time"] = np.array(times)
    return out


# -- per-element units of the common mobile-manipulator vectors (Port(..., units=...)) --
#: pose [x, y, z, roll, pitch, yaw]
POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
#: twist [vx, vy, vz, wx, wy, wz]
TWIST_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")
#: twist rate
TWIST_RATE_UNITS = ("m/s2", "m/s2", "m/s2", "rad/s2", "rad/s2", "rad/s2")
#: wrench [Fx, Fy, Fz, Mx, My, Mz]
WRENCH_UNITS = ("N", "N", "N", "N.m", "N.m", "N.m")


def config_units(n: int) -> tuple[str, ...]:
    """Configuration [x m, y m, psi rad, joint angles rad] of ``n`` elements (n >= 3)."""
    return ("m", "m") + ("rad",) * (n - 2)


def rate_units(n: int) -> tuple[str, ...]:
    """Body twist and joint rates [u m/s, v m/s, r rad/s, joint rates rad/s] (n >= 3)."""
    return ("m/s", "m/s") + ("rad/s",) * (n - 2)


def generalized_force_units(n: int) -> tuple[str, ...]:
    """Generalised forces [Fx N, Fy N, Mz N.m, joint torques N.m] (n >= 3)."""
    return ("N", "N") + ("N.m",) * (n - 2)
