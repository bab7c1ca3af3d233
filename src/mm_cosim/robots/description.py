"""Typed robot descriptions and their TOML loader.

A robot is a data file (``robots/data/<name>.toml``, or any path). Schema (SI units;
keys ending in ``_deg`` are degrees and are converted to rad on load):

``name``, ``description``, optional ``extends = "<robot>"`` (deep-merge onto that robot;
tables merge key by key, arrays and arrays of tables replace);
``[base]`` length, width, height, d_v, max_speed, mass, com[3], inertia{ixx,iyy,izz,ixy,ixz,iyz};
``[wheels]`` radius *or* diameter, lx, ly (half distances), roller_angles_deg[4] (FL, FR, RL,
RR), mass, width, max_speed, optional inertia_spin / inertia_transverse (default: solid
cylinder);
``[arm]`` (optional) L_v, d_1, mount_yaw_deg, payload_max, home_deg[n], tool_xyz, tool_rpy_deg,
``[arm.base_link]`` inertial, ``[[arm.joints]]`` name, alpha_deg, a, d, offset_deg (modified
DH, ``T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i + offset_i) Tz(d_i)``), lower_deg,
upper_deg, velocity, effort, ``link = {name, mass, com, inertia}`` (COM and inertia about the
COM in DH frame i); ``[thesis]`` free-form numbers kept as ``extras``.

Frames: vehicle frame at the chassis centre, x forward, y left, z up, ``d_v`` above the
ground; the arm base frame sits at ``(L_v, 0, d_1)`` in the vehicle frame, turned by
``mount_yaw`` about z. Errors are :class:`~mm_cosim.errors.ConfigError` naming the file and
the dotted key.
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ConfigError

DATA_DIR = Path(__file__).parent / "data"


@dataclass(frozen=True)
class Inertial:
    """Rigid-body inertial: ``mass`` (kg), ``com`` (3,) m in the body frame, ``inertia``
    (3x3) kg m² about the COM in body-frame axes."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    name: str = ""

    def scaled(self, k: float) -> "Inertial":
        return Inertial(self.mass * k, self.com.copy(), self.inertia * k, self.name)


@dataclass(frozen=True)
class BaseSpec:
    """Chassis box size (m), vehicle frame height ``d_v`` (m), speed limit (m/s), chassis
    inertial (COM in the vehicle frame)."""

    length: float
    width: float
    height: float
    d_v: float
    max_speed: float
    inertial: Inertial


@dataclass(frozen=True)
class WheelSpec:
    """Four mecanum wheels, order FL, FR, RL, RR at ``(±lx, ±ly)``; ``roller_angles`` (rad)
    to the wheel axis; spin inertia about the axle and transverse inertia (kg m²)."""

    radius: float
    lx: float
    ly: float
    roller_angles: np.ndarray
    mass: float
    width: float
    inertia_spin: float
    inertia_transverse: float
    max_speed: float
    roller_diameter: float = 0.0   # m, informative (0 = not given)

    def allocation_matrix(self) -> np.ndarray:
        """B (4x3): wheel speeds = B @ [u, v, r] (see :mod:`mm_cosim.kinematics.mecanum`)."""
        from ..kinematics.mecanum import allocation_matrix
        return allocation_matrix(self.radius, self.lx, self.ly, self.roller_angles)

    def positions(self) -> np.ndarray:
        """(4, 2) wheel contact points (x, y) in the vehicle frame, order FL, FR, RL, RR
        (the wheel centres are at z = radius - d_v)."""
        from ..kinematics.mecanum import wheel_positions
        return wheel_positions(self.lx, self.ly)


@dataclass(frozen=True)
class JointSpec:
    """One revolute arm joint in modified DH (rad, m) with limits (rad, rad/s, N m) and the
    inertial of the link it moves (in DH frame i)."""

    name: str
    alpha: float
    a: float
    d: float
    offset: float
    lower: float
    upper: float
    velocity: float
    effort: float
    link: Inertial


@dataclass(frozen=True)
class ArmSpec:
    """Serial arm on the vehicle: mount ``(L_v, 0, d_1)`` + ``mount_yaw`` in the vehicle frame,
    joints, fixed tool transform after the last joint (4x4), home joints (rad)."""

    name: str
    L_v: float
    d_1: float
    mount_yaw: float
    payload_max: float
    joints: tuple[JointSpec, ...]
    tool: np.ndarray
    home: np.ndarray
    base_link: Inertial | None

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    @property
    def velocity_limits(self) -> np.ndarray:
        return np.array([j.velocity for j in self.joints])

    def mount(self) -> np.ndarray:
        """4x4 arm base frame in the vehicle frame."""
        c, s = math.cos(self.mount_yaw), math.sin(self.mount_yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = [self.L_v, 0.0, self.d_1]
        return T


@dataclass(frozen=True)
class RobotDescription:
    """A whole robot: base, wheels, optional arm; ``source`` is the file it came from."""

    name: str
    description: str
    source: str
    base: BaseSpec
    wheels: WheelSpec
    arm: ArmSpec | None
    extras: dict = field(default_factory=dict)

    @property
    def n_arm(self) -> int:
        return 0 if self.arm is None else self.arm.n

    @property
    def dof(self) -> int:
        """Generalized coordinates: (x_v, y_v, θ_v) + arm joints."""
        return 3 + self.n_arm

    @property
    def d_v(self) -> float:
        return self.base.d_v


# ---------------------------------------------------------------------------- loading
def available_robots() -> list[str]:
    return sorted(p.stem for p in DATA_DIR.glob("*.toml"))


def _resolve(name_or_path: str | Path) -> Path:
    s = str(name_or_path)
    p = Path(s)
    if p.suffix == ".toml" or p.exists() or "/" in s:
        if not p.is_file():
            raise ConfigError("robot description file not found", source=s)
        return p
    cand = DATA_DIR / f"{s.replace('-', '_')}.toml"
    if not cand.is_file():
        raise ConfigError(f"unknown robot '{s}'; available: {', '.join(available_robots())} "
                          "(or pass the path of a .toml file)", element=s)
    return cand


#: parsed TOML documents of this process, by file content. A sweep worker's every run loads
#: its robots again (the controller, its nominal model, the plant): reading a file is a few
#: µs, parsing it ~4 ms. Keyed by the bytes, not the file's mtime: a file rewritten within
#: the file system's timestamp granularity is still parsed afresh.
_TOML_CACHE: dict[bytes, dict] = {}


def _read_toml(path: Path) -> dict:
    """The TOML document of ``path``: a fresh copy the caller may change."""
    with open(path, "rb") as f:
        raw = f.read()
    doc = _TOML_CACHE.get(raw)
    if doc is None:
        try:
            doc = tomllib.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as e:
            raise ConfigError(f"not valid TOML: not UTF-8 ({e})", source=str(path)) from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"not valid TOML: {e}", source=str(path)) from None
        if len(_TOML_CACHE) >= 64:  # robot files are few; a bound all the same
            _TOML_CACHE.clear()
        _TOML_CACHE[raw] = doc
    return copy.deepcopy(doc)


def _merge(base: dict, over: Mapping) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _raw(path: Path, _seen: tuple = ()) -> dict:
    data = _read_toml(path)
    parent = data.pop("extends", None)
    if parent is not None:
        if not isinstance(parent, str):
            raise ConfigError(f"expected a robot name, got {parent!r}", source=str(path), element="extends")
        if "/" in parent or parent.endswith(".toml"):
            ppath = path.parent / parent  # a file next to the child (absolute paths pass through)
            if not ppath.is_file():
                raise ConfigError(f"'extends' file not found: {ppath}", source=str(path),
                                  element="extends")
        else:
            ppath = _resolve(parent)
        if ppath.resolve() in _seen:
            raise ConfigError("circular 'extends'", source=str(path), element="extends")
        parent_data = _raw(ppath, _seen + (path.resolve(),))
        # wheel radius/diameter are alternatives: the child's choice replaces the parent's
        cw, pw = data.get("wheels", {}), parent_data.get("wheels", {})
        if isinstance(cw, dict) and isinstance(pw, dict):
            for k, other in (("radius", "diameter"), ("diameter", "radius")):
                if k in cw and other not in cw:
                    pw.pop(other, None)
        data = _merge(parent_data, data)
    return data


def _apply_overrides(data: dict, overrides: Mapping[str, Any], src: str) -> dict:
    data = copy.deepcopy(data)
    for key, val in overrides.items():
        parts = key.split(".")
        d = data
        for p in parts[:-1]:
            if not isinstance(d.get(p), dict):
                raise ConfigError(f"override of unknown table '{p}'", source=src, element=key)
            d = d[p]
        leaf = parts[-1]
        # radius/diameter are alternatives: overriding one removes the other
        if parts[:-1] == ["wheels"] and leaf in ("radius", "diameter"):
            d.pop("diameter" if leaf == "radius" else "radius", None)
        d[leaf] = val
    return data


class _Reader:
    """Typed access to a TOML table with errors naming the file and the dotted key."""

    def __init__(self, table: Mapping, src: str, prefix: str):
        self.t, self.src, self.prefix = table, src, prefix

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def only(self, allowed: set[str]) -> None:
        """Unknown keys are typos until proven otherwise: reject them, listing the valid ones."""
        for k in self.t:
            if k not in allowed:
                raise ConfigError(f"unknown key; valid: {', '.join(sorted(allowed))}",
                                  source=self.src, element=self.key(k))

    def sub(self, k: str, required: bool = True) -> "_Reader | None":
        v = self.t.get(k)
        if v is None:
            if required:
                raise ConfigError("missing table", source=self.src, element=self.key(k))
            return None
        if not isinstance(v, Mapping):
            raise ConfigError(f"expected a table, got {v!r}", source=self.src, element=self.key(k))
        return _Reader(v, self.src, self.key(k))

    def num(self, k: str, default: float | None = None, *, positive: bool = False,
            nonneg: bool = False) -> float:
        if k not in self.t:
            if default is None:
                raise ConfigError("missing key", source=self.src, element=self.key(k))
            return float(default)
        v = self.t[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"expected a number, got {v!r}", source=self.src, element=self.key(k))
        if positive and not v > 0:
            raise ConfigError(f"must be > 0, got {v!r}", source=self.src, element=self.key(k))
        if nonneg and v < 0:
            raise ConfigError(f"must be >= 0, got {v!r}", source=self.src, element=self.key(k))
        return float(v)

    def vec(self, k: str, n: int | None, default=None) -> np.ndarray:
        if k not in self.t:
            if default is None:
                raise ConfigError("missing key", source=self.src, element=self.key(k))
            return np.array(default, dtype=float)
        v = self.t[k]
        ok = isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                         for x in v)
        if not ok or (n is not None and len(v) != n):
            need = f"{n} numbers" if n is not None else "a list of numbers"
            raise ConfigError(f"expected {need}, got {v!r}", source=self.src, element=self.key(k))
        return np.array(v, dtype=float)

    def str(self, k: str, default: str | None = None) -> str:
        v = self.t.get(k, default)
        if not isinstance(v, str):
            raise ConfigError(f"expected a string, got {v!r}", source=self.src, element=self.key(k))
        return v

    def inertial(self, name: str = "", check_keys: bool = True) -> Inertial:
        if check_keys:
            self.only(_INERTIAL_KEYS)
        m = self.num("mass", positive=True)
        com = self.vec("com", 3)
        it = self.sub("inertia")
        it.only({"ixx", "iyy", "izz", "ixy", "ixz", "iyz"})
        I = np.array([[it.num("ixx", nonneg=True), it.num("ixy", 0.0), it.num("ixz", 0.0)],
                      [0.0, it.num("iyy", nonneg=True), it.num("iyz", 0.0)],
                      [0.0, 0.0, it.num("izz", nonneg=True)]])
        I[1, 0], I[2, 0], I[2, 1] = I[0, 1], I[0, 2], I[1, 2]
        ev = np.linalg.eigvalsh(I)
        tol = 1e-12 * max(1.0, ev.max())
        # a physical inertia tensor is positive semi-definite and obeys the triangle inequality
        if ev.min() < -tol or ev.max() > ev.sum() - ev.max() + 1e-9:
            raise ConfigError(f"not a physical inertia tensor (principal moments {ev})",
                              source=self.src, element=it.prefix)
        return Inertial(m, com, I, self.str("name", name))


_INERTIAL_KEYS = {"name", "mass", "com", "inertia"}
_TOP_KEYS = {"name", "description", "base", "wheels", "arm", "thesis"}
_BASE_KEYS = {"length", "width", "height", "d_v", "max_speed"} | _INERTIAL_KEYS - {"name"}
_WHEEL_KEYS = {"radius", "diameter", "lx", "ly", "roller_angles_deg", "mass", "width", "max_speed",
               "inertia_spin", "inertia_transverse", "roller_diameter"}
_ARM_KEYS = {"name", "L_v", "d_1", "mount_yaw_deg", "payload_max", "home_deg", "tool_xyz",
             "tool_rpy_deg", "base_link", "joints"}
_JOINT_KEYS = {"name", "alpha_deg", "a", "d", "offset_deg", "lower_deg", "upper_deg", "velocity",
               "effort", "link"}


def _rpy_matrix(rpy) -> np.ndarray:
    from ..kinematics.frames import rpy_to_matrix
    return rpy_to_matrix(*rpy)


def parse_robot(data: Mapping, source: str = "<dict>") -> RobotDescription:
    """Build a :class:`RobotDescription` from an already-read (merged) TOML dict."""
    r = _Reader(data, source, "")
    r.only(_TOP_KEYS)
    name = r.str("name")
    b = r.sub("base")
    b.only(_BASE_KEYS)
    base = BaseSpec(b.num("length", positive=True), b.num("width", positive=True),
                    b.num("height", positive=True), b.num("d_v", nonneg=True),
                    b.num("max_speed", positive=True), b.inertial("chassis", check_keys=False))
    w = r.sub("wheels")
    w.only(_WHEEL_KEYS)
    has_r, has_d = "radius" in w.t, "diameter" in w.t
    if has_r == has_d:
        raise ConfigError("give exactly one of 'radius' or 'diameter'", source=source,
                          element="wheels.radius")
    R = w.num("radius", positive=True) if has_r else 0.5 * w.num("diameter", positive=True)
    wm = w.num("mass", positive=True)
    width = w.num("width", positive=True)
    wheels = WheelSpec(
        radius=R, lx=w.num("lx", positive=True), ly=w.num("ly", positive=True),
        roller_angles=np.deg2rad(w.vec("roller_angles_deg", 4)),
        mass=wm, width=width,
        inertia_spin=w.num("inertia_spin", 0.5 * wm * R * R, positive=True),
        inertia_transverse=w.num("inertia_transverse", wm * (3 * R * R + width * width) / 12,
                                 positive=True),
        max_speed=w.num("max_speed", positive=True),
        roller_diameter=w.num("roller_diameter", 0.0, nonneg=True))
    for i, g in enumerate(wheels.roller_angles):
        if abs(math.cos(g)) < 1e-6:
            raise ConfigError(f"roller angle {math.degrees(g)} deg gives no drive", source=source,
                              element=f"wheels.roller_angles_deg[{i + 1}]")
    arm = None
    a = r.sub("arm", required=False)
    if a is not None:
        a.only(_ARM_KEYS)
        jt = a.t.get("joints")
        if not isinstance(jt, list) or not jt:
            raise ConfigError("expected a non-empty array of tables [[arm.joints]]", source=source,
                              element="arm.joints")
        joints = []
        for i, j in enumerate(jt):
            if not isinstance(j, Mapping):
                raise ConfigError("expected a table", source=source, element=f"arm.joints[{i + 1}]")
            jr = _Reader(j, source, f"arm.joints[{i + 1}]")
            jr.only(_JOINT_KEYS)
            lo, hi = math.radians(jr.num("lower_deg")), math.radians(jr.num("upper_deg"))
            if not lo < hi:
                raise ConfigError(f"lower_deg must be < upper_deg, got {jr.t['lower_deg']} >= "
                                  f"{jr.t['upper_deg']}", source=source, element=jr.key("lower_deg"))
            link = jr.sub("link")
            joints.append(JointSpec(
                name=jr.str("name", f"joint{i + 1}"), alpha=math.radians(jr.num("alpha_deg")),
                a=jr.num("a"), d=jr.num("d"), offset=math.radians(jr.num("offset_deg", 0.0)),
                lower=lo, upper=hi, velocity=jr.num("velocity", positive=True),
                effort=jr.num("effort", positive=True), link=link.inertial(f"link{i + 1}")))
        n = len(joints)
        tool = np.eye(4)
        tool[:3, :3] = _rpy_matrix(np.deg2rad(a.vec("tool_rpy_deg", 3, [0, 0, 0])))
        tool[:3, 3] = a.vec("tool_xyz", 3, [0, 0, 0])
        home = np.deg2rad(a.vec("home_deg", n, [0.0] * n))
        lo = np.array([j.lower for j in joints]); hi = np.array([j.upper for j in joints])
        bad = np.nonzero((home < lo) | (home > hi))[0]
        if bad.size:
            raise ConfigError(f"home joint {bad[0] + 1} outside its limits", source=source,
                              element="arm.home_deg")
        bl = a.sub("base_link", required=False)
        arm = ArmSpec(name=a.str("name", "arm"), L_v=a.num("L_v"), d_1=a.num("d_1"),
                      mount_yaw=math.radians(a.num("mount_yaw_deg", 0.0)),
                      payload_max=a.num("payload_max", 0.0, nonneg=True), joints=tuple(joints),
                      tool=tool, home=home, base_link=None if bl is None else bl.inertial("arm_base"))
    extras = dict(data.get("thesis", {}))
    return RobotDescription(name=name, description=r.str("description", ""), source=source,
                            base=base, wheels=wheels, arm=arm, extras=extras)


def load_robot(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None
               ) -> RobotDescription:
    """Load a robot by name (``jr2``, ``jr2_3r``, ``prototype``, ``ftc_platform``; ``-`` and
    ``_`` are equivalent) or by the path of a TOML file. ``overrides`` maps dotted keys to
    values, e.g. ``{"wheels.diameter": 0.253, "base.mass": 130.0}``."""
    path = _resolve(name_or_path)
    data = _raw(path)
    if overrides:
        data = _apply_overrides(data, overrides, str(path))
    return parse_robot(data, str(path))
