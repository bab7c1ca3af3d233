"""``mm-cosim emulate-drives CONFIG.toml``: run the drive emulator of a HIL config.

Serves the config's drives (CiA 402 or ODrive nodes driving the ``[emulator] plant``)
until SIGINT/SIGTERM or ``--duration``, on the bus the config's master uses:

* ``[bus] interface = "uds"`` (shipped configs): the private Unix-socket bus named by
  ``[bus] channel`` (mode 0600, same user only; :mod:`mm_cosim.hil.udsbus`);
* ``[bus] interface = "remote"``: python-can-remote on ``[emulator] serve``
  (127.0.0.1:PORT; any local user can join it).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from ..errors import ConfigError
from .common import add_bus, bus_override


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate-drives", help="emulate the drives of a HIL config (loopback bus)",
                       description="Emulated CiA 402 / ODrive drives driving a plant model, served on "
                                   "127.0.0.1 for a HIL master in another process.")
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="plant parameter (repeatable; wins over [emulator.params])")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the emulator under SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE)")
    p.add_argument("--serve", metavar="127.0.0.1:PORT",
                   help="override [emulator] serve (interface remote only)")
    add_bus(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..hil.config import load_config
    from .cmd_export import parse_assignments
    from ..hil.emulator import DriveEmulator

    cfg = load_config(args.config, bus_override=bus_override(args))
    if args.serve:
        cfg.emulator["serve"] = args.serve
    iface = cfg.bus.get("interface")
    serve = cfg.emulator.get("serve")
    if args.serve and str(serve).rpartition(":")[0] not in ("127.0.0.1", "localhost", "::1"):
        raise ConfigError(f"serve on the loopback address only, got {serve!r}", source=cfg.source,
                          element="--serve")
    if iface == "uds":
        from ..hil.udsbus import socket_path

        where = f"uds {socket_path(cfg.bus.get('channel'))} (mode 0600)"
    elif iface == "remote":
        if not serve:
            raise ConfigError("[bus] interface = \"remote\" needs an [emulator] serve address "
                              "(e.g. serve = \"127.0.0.1:54701\")", source=cfg.source,
                              element="[emulator] serve")
        where = f"ws://{serve}/ (virtual channel {cfg.emulator.get('virtual_channel', 'mm_cosim_hil')})"
    else:
        raise ConfigError(f"a separate emulator process needs an inter-process bus: [bus] interface "
                          f"\"uds\" (private Unix socket) or \"remote\", got {iface!r}",
                          source=cfg.source, element="[bus] interface")
    params = {}
    for k, v in parse_assignments(args.param).items():
        try:
            params[k] = json.loads(v)  # numbers and [lists]
        except ValueError:
            params[k] = v

    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    # a short GIL switch interval keeps the bus threads responsive next to the plant step
    sys.setswitchinterval(0.0005)
    if args.rt_priority:
        from ..cosim.pacing import set_realtime_priority

        set_realtime_priority(args.rt_priority)  # before the bus threads start: they inherit it
    emu = DriveEmulator(cfg, plant_params=params)
    try:
        emu.start()
        print(f"emulating {len(emu.nodes)} {cfg.protocol_name} drives ({cfg.mode} mode), plant "
              f"{emu.plant_spec}, on {where}", flush=True)
        stop.wait(args.duration)
    finally:
        emu.stop()
        for s, h in old.items():
            signal.signal(s, h)
    odrive_states = {1: "IDLE", 8: "CLOSED_LOOP_CONTROL"}
    summary = ", ".join(f"{n.drive.name}: {getattr(n.state, 'name', odrive_states.get(n.state, n.state))}"
                        for n in emu.nodes)
    print(f"stopped after {emu.n_steps} plant steps; {summary}", file=sys.stderr)
    return 0
