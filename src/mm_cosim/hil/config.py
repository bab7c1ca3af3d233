"""HIL session configuration (TOML), parsed into typed classes.

A config file has these tables (see ``hil/jr2_cia402_emulated.toml`` for a full example)::

    [session]   component, robot, deadline_policy, max_misses, cpu_affinity, can_log,
                feedback_timeout_ms, real_time, external_pose, speed_margin, rt_priority
    [bus]       optional; python-can's own keys, passed to ``can.Bus(**bus)``: interface,
                channel, bitrate, ... (socketcan, pcan, kvaser, virtual, uds, remote, ...). Keys
                it leaves out come from python-can's configuration (``CAN_INTERFACE``,
                ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``, ``~/can.conf``); the CLI's
                ``--bus-interface/--bus-channel/--bus-bitrate`` override both.
    [protocol]  name ("cia402" | "odrive" | an entry point of ``mm_cosim.drive_protocols``),
                mode ("velocity" | "torque"), protocol-specific keys (eds, dbc, heartbeat ...)
    [limits]    command saturation overriding the robot description: wheel_speed,
                wheel_torque, wheel_accel (scalars), joint_speed, joint_torque, joint_accel
                (scalar or one per joint); rad/s, N m, rad/s^2
    [geometry]  wheel_radius, lx, ly (m; half wheelbase / half track) for odometry
    [[drives]]  name, node_id, axis ("wheel" | "joint"), index (1-based),
                counts_per_rev, rated_torque (N m), sign (+1/-1)
    [emulator]  plant (block name), serve ("127.0.0.1:PORT", only for [bus] interface
                "remote"; with "uds" the emulator serves the [bus] channel), virtual_channel,
                step_ms, heartbeat_ms, [emulator.params] plant parameters

Relative file names (EDS, DBC) are resolved against the config file's folder.
Every error is a :class:`ConfigError` naming the file and the key.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError

AXES = ("wheel", "joint")
MODES = ("velocity", "torque")


@dataclass(frozen=True)
class DriveConfig:
    """One drive node: ``axis`` ``index`` (1-based) of the plant's wheel_cmd/joint_cmd."""

    name: str
    node_id: int
    axis: str
    index: int
    counts_per_rev: int = 65536
    rated_torque: float = 10.0
    sign: int = 1


@dataclass(frozen=True)
class Limits:
    """Saturation per drive, in drive order (rad/s, N m, rad/s^2); inf = no limit."""

    speed: np.ndarray
    torque: np.ndarray
    accel: np.ndarray


@dataclass
class HILConfig:
    source: str
    base_dir: Path
    component: str
    bus: dict[str, Any]
    protocol: dict[str, Any]
    drives: list[DriveConfig]
    limits_raw: dict[str, Any]
    geometry: dict[str, float]
    robot: str | None = None
    mode: str = "velocity"
    deadline_policy: str = "warn"
    max_misses: int = 50
    cpu_affinity: list[int] = field(default_factory=list)
    can_log: str = "asc"
    feedback_timeout_s: float = 0.05
    real_time: float | None = 1.0
    emulator: dict[str, Any] = field(default_factory=dict)
    external_pose: bool = False
    #: measured speed above the limit by more than this fraction -> safe stop
    speed_margin: float = 0.10
    #: SCHED_FIFO priority of the master process (1-99), 0: default scheduling
    rt_priority: int = 0

    @property
    def protocol_name(self) -> str:
        return str(self.protocol.get("name", "cia402"))

    def path(self, key: str, table: str = "protocol") -> Path:
        """Resolve a file name from ``[table] key`` against the config folder."""
        tab = getattr(self, table)
        if key not in tab:
            raise ConfigError(f"missing key '{key}'", source=self.source, element=f"[{table}]")
        p = Path(str(tab[key]))
        if not p.is_absolute():
            p = self.base_dir / p
        if not p.exists():
            raise ConfigError(f"file not found: {p}", source=self.source, element=f"[{table}] {key}")
        return p

    def drives_on(self, axis: str) -> list[DriveConfig]:
        return sorted((d for d in self.drives if d.axis == axis), key=lambda d: d.index)

    @property
    def n_wheels(self) -> int:
        return len(self.drives_on("wheel"))

    @property
    def n_joints(self) -> int:
        return len(self.drives_on("joint"))

    def limits(self, robot_limits: dict[str, Any] | None = None) -> Limits:
        """Per-drive limits: config ``[limits]`` over the robot description's values."""
        merged = dict(robot_limits or {})
        merged.update(self.limits_raw)
        out = {}
        for kind in ("speed", "torque", "accel"):
            arr = np.full(len(self.drives), np.inf)
            for i, d in enumerate(self.drives):
                key = f"{d.axis}_{kind}"
                if key not in merged:
                    continue
                v = merged[key]
                try:
                    if np.ndim(v) == 0:
                        val = float(v)
                    else:
                        seq = [float(x) for x in v]
                        val = seq[d.index - 1]
                except (TypeError, ValueError, IndexError) as e:
                    raise ConfigError(f"bad limit {v!r} for {d.name} (index {d.index})",
                                      source=self.source, element=f"[limits] {key}") from e
                if not val > 0:
                    raise ConfigError(f"limit must be > 0, got {val}", source=self.source,
                                      element=f"[limits] {key}")
                arr[i] = val
            out[kind] = arr
        return Limits(**out)


def _get(tab: dict, key: str, kind, default, source: str, table: str):
    if key not in tab:
        return default
    v = tab[key]
    try:
        if kind is bool:
            if not isinstance(v, bool):
                raise TypeError
            return v
        return kind(v)
    except (TypeError, ValueError):
        raise ConfigError(f"expected {kind.__name__}, got {v!r}", source=source,
                          element=f"[{table}] {key}") from None


def load_config(path: str | Path, *, bus_override: dict[str, Any] | None = None) -> HILConfig:
    """Read and validate a HIL config file. ``bus_override`` replaces ``[bus]`` keys."""
    path = Path(path)
    src = str(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("HIL config file not found", source=src) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", source=src) from e
    known = {"session", "bus", "protocol", "limits", "geometry", "drives", "emulator"}
    for k in raw:
        if k not in known:
            raise ConfigError(f"unknown table [{k}]; valid: {', '.join(sorted(known))}",
                              source=src, element=k)
    ses = raw.get("session", {})
    session_keys = ("component", "robot", "deadline_policy", "max_misses", "cpu_affinity", "can_log",
                    "feedback_timeout_ms", "real_time", "external_pose", "speed_margin", "rt_priority")
    for k in ses:
        if k not in session_keys:
            raise ConfigError(f"unknown key; valid: {', '.join(session_keys)}", source=src,
                              element=f"[session] {k}")
    bus = dict(raw.get("bus", {}))
    if bus_override:
        bus.update({k: v for k, v in bus_override.items() if v is not None})
    if "interface" not in bus:  # python-can's own configuration (environment, can.conf)
        bus = _python_can_config(bus)
    if "interface" not in bus:
        raise ConfigError("no CAN interface: set [bus] interface, --bus-interface, CAN_INTERFACE or "
                          "python-can's config file (e.g. virtual, socketcan, pcan, kvaser)",
                          source=src, element="[bus]")
    if bus["interface"] == "udp_multicast":
        raise ConfigError("udp_multicast is not allowed (it leaves the host); use 'uds' "
                          "(private Unix socket) for a separate emulator process", source=src,
                          element="[bus] interface")
    prot = dict(raw.get("protocol", {}))
    mode = str(prot.get("mode", "velocity"))
    if mode not in MODES:
        raise ConfigError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}", source=src,
                          element="[protocol] mode")
    drives: list[DriveConfig] = []
    seen_ids: set[int] = set()
    seen_slots: set[tuple[str, int]] = set()
    for i, d in enumerate(raw.get("drives", [])):
        el = f"[[drives]] #{i + 1}"
        try:
            dc = DriveConfig(name=str(d.get("name", f"drive{i + 1}")), node_id=int(d["node_id"]),
                             axis=str(d["axis"]), index=int(d["index"]),
                             counts_per_rev=int(d.get("counts_per_rev", 65536)),
                             rated_torque=float(d.get("rated_torque", 10.0)),
                             sign=int(d.get("sign", 1)))
        except KeyError as e:
            raise ConfigError(f"missing key {e.args[0]!r}", source=src, element=el) from None
        except (TypeError, ValueError) as e:
            raise ConfigError(f"bad value: {e}", source=src, element=el) from None
        if dc.axis not in AXES:
            raise ConfigError(f"axis must be one of {AXES}, got {dc.axis!r}", source=src,
                              element=f"{el} axis")
        if not 1 <= dc.node_id <= 127:
            raise ConfigError(f"node_id must be 1..127, got {dc.node_id}", source=src,
                              element=f"{el} node_id")
        if dc.node_id in seen_ids:
            raise ConfigError(f"duplicate node_id {dc.node_id}", source=src, element=f"{el} node_id")
        if (dc.axis, dc.index) in seen_slots:
            raise ConfigError(f"two drives on {dc.axis} {dc.index}", source=src, element=f"{el} index")
        if dc.sign not in (1, -1):
            raise ConfigError(f"sign must be 1 or -1, got {dc.sign}", source=src, element=f"{el} sign")
        if dc.counts_per_rev <= 0 or dc.rated_torque <= 0:
            raise ConfigError("counts_per_rev and rated_torque must be > 0", source=src, element=el)
        seen_ids.add(dc.node_id)
        seen_slots.add((dc.axis, dc.index))
        drives.append(dc)
    if not drives:
        raise ConfigError("no [[drives]] configured", source=src, element="[[drives]]")
    for axis in AXES:
        idx = sorted(d.index for d in drives if d.axis == axis)
        if idx and idx != list(range(1, len(idx) + 1)):
            raise ConfigError(f"{axis} indices must be 1..{len(idx)}, got {idx}", source=src,
                              element="[[drives]] index")
    geometry = {}
    for k, v in raw.get("geometry", {}).items():
        geometry[k] = _get(raw["geometry"], k, float, None, src, "geometry")
    rt = ses.get("real_time", 1.0)
    if rt is False:
        rt = None
    elif rt is True:
        rt = 1.0
    cfg = HILConfig(
        source=src, base_dir=path.resolve().parent,
        component=_get(ses, "component", str, "plant", src, "session"),
        bus=bus, protocol=prot, drives=drives,
        limits_raw=dict(raw.get("limits", {})), geometry=geometry,
        robot=ses.get("robot"), mode=mode,
        deadline_policy=_get(ses, "deadline_policy", str, "warn", src, "session"),
        max_misses=_get(ses, "max_misses", int, 50, src, "session"),
        cpu_affinity=[int(c) for c in ses.get("cpu_affinity", [])],
        can_log=_get(ses, "can_log", str, "asc", src, "session"),
        feedback_timeout_s=_get(ses, "feedback_timeout_ms", float, 50.0, src, "session") / 1e3,
        real_time=None if rt is None else float(rt),
        emulator=dict(raw.get("emulator", {})),
        external_pose=_get(ses, "external_pose", bool, False, src, "session"),
        speed_margin=_get(ses, "speed_margin", float, 0.10, src, "session"),
        rt_priority=_get(ses, "rt_priority", int, 0, src, "session"),
    )
    if not 0 <= cfg.rt_priority <= 99:
        raise ConfigError(f"rt_priority must be 0 (off) or a SCHED_FIFO priority 1..99, got "
                          f"{cfg.rt_priority}", source=src, element="[session] rt_priority")
    if not 0 <= cfg.speed_margin < 10:
        raise ConfigError(f"speed_margin is a fraction (0.1 = 10 %), got {cfg.speed_margin}",
                          source=src, element="[session] speed_margin")
    if cfg.can_log not in ("asc", "blf", "none"):
        raise ConfigError(f"can_log must be asc, blf or none, got {cfg.can_log!r}", source=src,
                          element="[session] can_log")
    from ..cosim.pacing import DeadlinePolicy

    DeadlinePolicy.parse(cfg.deadline_policy, source=src)
    serve = cfg.emulator.get("serve")
    if serve is not None:
        host = str(serve).rsplit(":", 1)[0]
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ConfigError(f"the emulator serves on the loopback address only, got {serve!r}",
                              source=src, element="[emulator] serve")
    return cfg


def _python_can_config(bus: dict[str, Any]) -> dict[str, Any]:
    """``bus`` completed from python-can's configuration (``can.util.load_config``: the
    CAN_* environment variables and config files); ``bus``'s own keys win."""
    try:
        from can.util import load_config as can_load_config

        found = can_load_config(config={k: v for k, v in bus.items() if k in ("interface", "channel")})
    except Exception:  # noqa: BLE001 - no usable python-can configuration
        return bus
    out = {k: v for k, v in found.items() if v is not None and k in ("interface", "channel", "bitrate",
                                                                        "fd", "data_bitrate")}
    out.update(bus)
    return out


def open_bus(cfg: HILConfig):
    """``can.Bus(**cfg.bus)`` with errors mapped to a ConfigError/HILError naming the file."""
    import can

    from ..errors import HILError

    kw = dict(cfg.bus)
    try:
        return can.Bus(**kw)
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as e:
        raise ConfigError(f"cannot use bus {kw}: {e}", source=cfg.source, element="[bus]") from e
    except (can.CanError, OSError) as e:
        hint = ""
        if kw.get("interface") in ("remote", "uds"):
            hint = f" (is `mm-cosim emulate-drives {cfg.source}` running?)"
        raise HILError(f"{cfg.source}: cannot open CAN bus {kw}: {e}{hint}") from e
