"""HIL session set-up: the master's hook ``make_replacement`` and the e-stop command.

``mm-cosim run SSP --hil CONFIG.toml`` calls :func:`make_replacement` and hands the
returned participant to the master as ``replace={name: participant}``; connections
are untouched. Logs (``can_traffic.asc|blf``, ``hil_timing.jsonl``,
``hil_session.json``) go to the run's results folder (``--out``), else to
``hil-logs/<component>-<UTC time>/``.
"""
from __future__ import annotations

import datetime as _dt
import logging
import sys
from pathlib import Path

from ..errors import ConfigError
from .adapter import HILParticipant
from .config import HILConfig, load_config, open_bus

log = logging.getLogger(__name__)


def _find_component(system, name: str, prefix: str = ""):
    for el in getattr(system, "elements", ()):
        path = f"{prefix}{el.name}"
        if path == name:
            return el
        if hasattr(el, "elements"):
            found = _find_component(el, name, path + ".")
            if found is not None:
                return found
    return None


def _component_names(system, prefix: str = "") -> list[str]:
    out = []
    for el in getattr(system, "elements", ()):
        out.append(f"{prefix}{el.name}")
        if hasattr(el, "elements"):
            out += _component_names(el, f"{prefix}{el.name}.")
    return out


def _out_from_argv(argv: list[str]) -> Path | None:
    for i, a in enumerate(argv):
        if a == "--out" and i + 1 < len(argv):
            return Path(argv[i + 1])
        if a.startswith("--out="):
            return Path(a.split("=", 1)[1])
    return None


def _step_from_argv(argv: list[str]) -> float | None:
    for i, a in enumerate(argv):
        v = argv[i + 1] if a == "--step" and i + 1 < len(argv) else (
            a.split("=", 1)[1] if a.startswith("--step=") else None)
        if v is not None:
            try:
                return float(v)
            except ValueError:
                return None
    return None


def _plant_class(comp, cfg: HILConfig):
    src = str(getattr(comp, "source", ""))
    stem = Path(src).name
    if not stem.endswith(".fmu"):
        return None
    from .emulator import load_plant_class

    try:
        return load_plant_class(stem[:-4], cfg.source)
    except ConfigError:
        return None  # an external FMU: ports only, parameters unknown


def make_replacement(config_path, system_description=None, *, bus=None, out_dir=None,
                     master_heartbeat: bool = True, signals: bool = True, step: float | None = None
                     ) -> tuple[str, HILParticipant]:
    """``(component_name, participant)`` for the master's ``replace=``.

    ``config_path``: a HIL config file (or an already loaded :class:`HILConfig`).
    ``system_description``: the parsed SSD (or its ``System``) used to check that every
    connector of the replaced component exists on the adapter and to pick up the
    plant's parameters; ``bus``: a caller-owned ``can.BusABC`` (library use);
    ``out_dir``: where the CAN and timing logs go (default: ``--out`` of the command
    line, else ``hil-logs/...``); ``step``: the run's step size, written to the drives
    once at arm (default: ``--step`` of the command line, else the SSD's default experiment).
    """
    cfg = config_path if isinstance(config_path, HILConfig) else load_config(config_path)
    system = getattr(system_description, "system", system_description)
    comp = None
    if system is not None:
        comp = _find_component(system, cfg.component)
        if comp is None:
            raise ConfigError(f"no component '{cfg.component}' in the SSP; components: "
                              + ", ".join(_component_names(system)), source=cfg.source,
                              element="[session] component")
    plant_class = _plant_class(comp, cfg) if comp is not None else None
    period = step if step is not None else _step_from_argv(sys.argv)
    de = getattr(system_description, "default_experiment", None)
    if period is None and de is not None and getattr(de, "step", None):
        period = float(de.step)
    if out_dir is None:
        out_dir = _out_from_argv(sys.argv)
    if out_dir is None:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        out_dir = Path("hil-logs") / f"{cfg.component}-{stamp}"
    if cfg.cpu_affinity:
        from ..cosim.pacing import pin_cpu

        try:
            pin_cpu(cfg.cpu_affinity)
        except ConfigError as e:
            raise ConfigError(str(e), source=cfg.source, element="[session] cpu_affinity") from e
    if cfg.rt_priority:
        from ..cosim.pacing import set_realtime_priority

        try:  # before the adapter starts its threads: they inherit the policy
            log.info("HIL master: %s", set_realtime_priority(cfg.rt_priority))
        except ConfigError as e:
            raise ConfigError(str(e), source=cfg.source, element="[session] rt_priority") from e
    part = HILParticipant(cfg, name=cfg.component, plant_class=plant_class, bus=bus,
                          log_dir=out_dir, period_s=period, master_heartbeat=master_heartbeat,
                          signals=signals)
    if comp is not None:
        missing = [c.name for c in comp.connectors
                   if c.kind in ("input", "output") and c.name not in part.variables]
        if missing:
            raise ConfigError(f"component '{cfg.component}' has connectors the HIL adapter does not "
                              f"provide: {', '.join(missing[:8])}" + (" ..." if len(missing) > 8 else ""),
                              source=cfg.source, element="[session] component")
    return cfg.component, part


def estop(config_path, *, bus=None) -> dict[int, str]:
    """Quick-stop every drive of a config now, from any process (``mm-cosim hil --estop``)."""
    cfg = load_config(config_path)
    own = bus is None
    bus = bus or open_bus(cfg)
    try:
        from .protocols import get_protocol

        return get_protocol(cfg.protocol_name, cfg.source).estop(cfg, bus)
    finally:
        if own:
            bus.shutdown()
