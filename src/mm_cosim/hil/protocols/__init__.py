"""Drive-protocol registry (like python-can's interface registry).

``get_protocol(name)`` returns the :class:`~.base.DriveProtocol` subclass registered
under ``name``. Built in: ``cia402`` (CANopen CiA 402 via ``canopen``) and ``odrive``
(ODrive CAN Simple via a DBC and ``cantools``). Third parties add a protocol through the
entry-point group ``mm_cosim.drive_protocols``::

    [project.entry-points."mm_cosim.drive_protocols"]
    mydrive = "my_pkg.mydrive:MyDriveProtocol"

A protocol class may name its drive emulator in ``EMULATOR = "module:Class"``.
"""
from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from ...errors import ConfigError

GROUP = "mm_cosim.drive_protocols"

BUILTIN = {
    "cia402": "mm_cosim.hil.protocols.cia402:CiA402Protocol",
    "odrive": "mm_cosim.hil.protocols.odrive:ODriveProtocol",
}


def _load(spec: str):
    mod, _, attr = spec.partition(":")
    return getattr(importlib.import_module(mod), attr)


def available() -> dict[str, str]:
    """name -> "module:Class" of every known protocol (built-ins and entry points)."""
    out = dict(BUILTIN)
    for ep in entry_points(group=GROUP):
        out.setdefault(ep.name, ep.value)
    return out


def get_protocol(name: str, source: str | None = None):
    """The protocol class registered as ``name``; ConfigError lists the valid names."""
    specs = available()
    if name not in specs:
        raise ConfigError(f"unknown drive protocol {name!r}; valid: {', '.join(sorted(specs))}",
                          source=source, element="[protocol] name")
    try:
        return _load(specs[name])
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"drive protocol {name!r} ({specs[name]}) cannot be loaded: {e}",
                          source=source, element="[protocol] name") from e


def get_emulator(name: str, source: str | None = None):
    """The drive-emulator class of protocol ``name``."""
    cls = get_protocol(name, source)
    spec = getattr(cls, "EMULATOR", None)
    if not spec:
        raise ConfigError(f"drive protocol {name!r} has no emulator", source=source,
                          element="[protocol] name")
    return _load(spec)
