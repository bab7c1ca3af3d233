"""Drive emulator: drive nodes on a CAN bus driving one plant Block in-process.

:class:`DriveEmulator` hosts one emulated drive node per ``[[drives]]`` entry of a HIL
config (the node class comes from the protocol registry, ``EMULATOR``) and one plant
Block (``[emulator] plant``: a block name such as ``jr2_plant``, or ``module:Class``).
The plant advances by one step each time the protocol's trigger completes (CiA 402:
SYNC; ODrive: every axis asked for its encoder estimate), so runs are lock-step and
deterministic; the step size comes from the master (CiA 402: object 0x1006) or from
``[emulator] step_ms``.

Transport: in-process on the ``virtual`` bus (pass ``bus=``, or ``[emulator]
virtual_channel``); for a separate process, with ``[bus] interface = "uds"`` (the
default of the shipped configs) the emulator serves the private Unix-socket bus
(:mod:`mm_cosim.hil.udsbus`) named by ``[bus] channel``; with ``interface = "remote"``
it serves python-can-remote on ``[emulator] serve = "127.0.0.1:PORT"`` (loopback only;
kept for users who want it: any local user can join it).

Time: the emulated drives supervise on ``time.monotonic()``; a frame's time stamp is
converted to it (:meth:`DriveEmulator.frame_time`).

Fault injection (tests, demos): :meth:`inject_emcy`, :meth:`inject_bus_error`,
:meth:`go_silent`.
"""
from __future__ import annotations

import gc
import importlib
import logging
import threading
import time
from typing import Any, Callable

import can

from ...errors import ConfigError
from ..config import HILConfig
from ..protocols import get_emulator
from ..udsbus import F_ERR, F_RTR, message_of

log = logging.getLogger(__name__)

DEFAULT_PLANT = "mm_cosim.hil.devplant:KinematicPlant"


def load_plant_class(spec: str, source: str | None = None):
    """``"module:Class"`` or an FMU block name (``fmus/mmfmu_<name>.py``) -> Block class."""
    try:
        if ":" in spec:
            mod, _, attr = spec.partition(":")
            return getattr(importlib.import_module(mod), attr)
        from ...fmi.build import entry

        e = entry(spec)
        mod = importlib.import_module(f"fmus.{e.source.stem}")
        return getattr(mod, e.class_name).block_class
    except ConfigError as e:
        raise ConfigError(str(e), source=source, element="[emulator] plant") from e
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"cannot load plant {spec!r}: {e}", source=source,
                          element="[emulator] plant") from e


class DriveEmulator:
    """Emulated drives + plant on one bus. ``start()``, ``stop()``; a context manager."""

    def __init__(self, cfg: HILConfig, bus: can.BusABC | None = None, *,
                 plant_params: dict[str, Any] | None = None, tick_s: float = 0.002):
        self.cfg = cfg
        self._own_bus = bus is None
        self.bus = bus
        self.tick_s = tick_s
        emu = cfg.emulator
        spec = str(emu.get("plant", DEFAULT_PLANT))
        cls = load_plant_class(spec, cfg.source)
        params = dict(emu.get("params", {}))
        params.update(plant_params or {})
        params.setdefault("actuator_mode", cfg.mode)
        if params["actuator_mode"] != cfg.mode:
            raise ConfigError(f"plant actuator_mode {params['actuator_mode']!r} differs from the "
                              f"drive mode {cfg.mode!r}", source=cfg.source,
                              element="[emulator.params] actuator_mode")
        self.plant = cls(**params)
        self.plant_spec = spec
        self.step_s = float(emu["step_ms"]) / 1e3 if "step_ms" in emu else None
        self.n_steps = 0
        self.t0 = 0.0
        self._initialized = False
        node_cls = get_emulator(cfg.protocol_name, cfg.source)
        self.node_cls = node_cls
        self.nodes = [node_cls(self, d) for d in cfg.drives]
        self._subs: dict[int, list[Callable]] = {}
        self._notifier: can.Notifier | None = None
        self._server = None
        self._server_thread = None
        self._stop = threading.Event()
        self._mono_stamps = False
        self._tick_thread: threading.Thread | None = None
        self.silent = False
        self.stall_end = 0.0
        self.lock = threading.RLock()
        self.cycle_log: list[float] = []
        self._gc_frozen = False
        self._slots = None  # per node (node, sign, command key, position key, speed key, index)
        self._outbox: list | None = None  # frames of the cycle being published
        self._send_raw = None
        self._raw_listener = None
        self._rx_thread: threading.Thread | None = None

    # -- plumbing ------------------------------------------------------------
    def subscribe(self, can_id: int, fn: Callable[[can.Message], None]) -> None:
        self._subs.setdefault(can_id, []).append(fn)

    def _dispatch(self, msg: can.Message) -> None:
        if self.silent or msg.is_error_frame:
            return
        for fn in self._subs.get(msg.arbitration_id, ()):
            try:
                fn(msg)
            except Exception:
                log.exception("emulator handler for 0x%X failed", msg.arbitration_id)

    def send(self, msg: can.Message) -> None:
        if not self.silent:
            if self._outbox is not None:
                self._outbox.append(msg)
                return
            self.bus.send(msg)

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        """Send a classic data frame (11-bit id) without a ``can.Message`` on a bus with
        a lean path (the uds link), else as a ``can.Message``. During :meth:`cycle` the
        frames are collected and sent back to back after the plant step."""
        if self.silent:
            return
        if self._outbox is not None:
            self._outbox.append((arbitration_id, data))
            return
        raw = self._send_raw
        if raw is not None:
            raw(arbitration_id, data)
        else:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def _flush_outbox(self) -> None:
        out, self._outbox = self._outbox, None
        if not out or self.silent:
            return
        many = getattr(self.bus, "send_raw_many", None)
        if many is not None and not any(isinstance(f, can.Message) for f in out):
            many(out)  # one system call: the master wakes once for the burst
            return
        raw, send = self._send_raw, self.bus.send
        for f in out:
            if isinstance(f, can.Message):
                send(f)
            elif raw is not None:
                raw(*f)
            else:
                send(can.Message(arbitration_id=f[0], data=f[1], is_extended_id=False))

    def _rx_lean(self) -> None:
        """Receive thread on the lean path (uds link, a node class with ``raw_listener``):
        frames drained per poll, handed to canopen without a ``can.Message`` (the same
        frames reach the same handlers as through the ``can.Notifier``: error frames and
        a silent emulator ignored, remote frames to ``subscribe`` handlers only)."""
        recv, raw, subs, stop = self.bus.recv_frames, self._raw_listener, self._subs, self._stop
        while not stop.is_set():
            try:
                frames = recv(0.1)
            except Exception:  # noqa: BLE001 - the bus is gone (as a Notifier thread would end)
                if not stop.is_set():
                    log.exception("emulator bus receive failed")
                return
            for fr in frames:
                if self.silent:
                    break
                ts, arb, flags, dlc, data = fr
                if flags & F_ERR:
                    continue
                fns = subs.get(arb)
                if fns:
                    msg = message_of(fr)
                    for fn in fns:
                        try:
                            fn(msg)
                        except Exception:
                            log.exception("emulator handler for 0x%X failed", arb)
                if flags & F_RTR:
                    continue
                try:
                    raw(arb, data, ts)
                except Exception:
                    log.exception("emulator handler for 0x%X failed", arb)

    def start(self) -> "DriveEmulator":
        emu = self.cfg.emulator
        if self.bus is None:
            if self.cfg.bus.get("interface") == "uds":
                from ..udsbus import UnixSocketBus

                try:
                    self.bus = UnixSocketBus(channel=self.cfg.bus.get("channel"), serve=True)
                except (can.CanError, OSError) as e:
                    raise ConfigError(f"cannot serve the uds bus: {e}", source=self.cfg.source,
                                      element="[bus] channel") from e
            else:
                channel = str(emu.get("virtual_channel", "mm_cosim_hil"))
                serve = emu.get("serve")
                if serve:
                    self._start_server(str(serve), channel)
                self.bus = can.Bus(interface="virtual", channel=channel)
        self._mono_stamps = bool(getattr(self.bus, "MONOTONIC_TIMESTAMPS", False))
        # build the plant now: a plant initialized later (GIL-bound) would stall the bus
        # threads while heartbeats are supervised
        self.ensure_initialized()
        listeners = [self._dispatch] + self.node_cls.listeners(self)
        make_raw = getattr(self.node_cls, "raw_listener", None)
        self._send_raw = getattr(self.bus, "send_raw", None)
        if make_raw is not None and hasattr(self.bus, "recv_frames"):
            self._raw_listener = make_raw(self)
            self._rx_thread = threading.Thread(target=self._rx_lean, daemon=True,
                                               name="mm-cosim-emulator-rx")
            self._rx_thread.start()
        else:
            self._notifier = can.Notifier(self.bus, listeners, timeout=0.1)
        for n in self.nodes:
            n.attach()
        self._tick_thread = threading.Thread(target=self._ticker, daemon=True,
                                             name="mm-cosim-emulator-supervision")
        self._tick_thread.start()
        if self._own_bus and not self._gc_frozen:
            # a bus of its own: the emulator is this process's job (`mm-cosim emulate-drives`).
            # A full collection of everything loaded (canopen object dictionaries, Exudyn,
            # numpy) took 20-30 ms in the middle of a run, a 30 ms bus round trip and a burst
            # of deadline misses; collect once now and freeze the survivors (stop() undoes it)
            gc.collect()
            gc.freeze()
            self._gc_frozen = True
        return self

    def _start_server(self, serve: str, channel: str) -> None:
        from can_remote.server import RemoteServer

        host, _, port = serve.rpartition(":")
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ConfigError(f"serve on loopback only, got {serve!r}", source=self.cfg.source,
                              element="[emulator] serve")
        logging.getLogger("can_remote").setLevel(logging.WARNING)
        self._server = RemoteServer("127.0.0.1" if host == "localhost" else host, int(port),
                                    interface="virtual", channel=channel)
        self._server_thread = threading.Thread(target=self._server.serve_forever, daemon=True,
                                               name="mm-cosim-can-remote")
        self._server_thread.start()

    #: a tick later than this means the emulator process itself stalled (scheduler, GIL)
    STALL_S = 0.02
    #: after a stall, time for the bus threads to deliver what queued up meanwhile
    STALL_GRACE_S = 0.02

    def frame_time(self, timestamp: float | None) -> float:
        """A received frame's time stamp on ``time.monotonic()`` (the uds bus stamps with
        it; virtual/remote stamp with ``time.time()``); now if missing or implausible."""
        now = time.monotonic()
        if not timestamp:
            return now
        t = timestamp if self._mono_stamps else timestamp - (time.time() - now)
        return t if -1.0 < now - t < 5.0 else now

    def rx_backlog(self) -> bool:
        """True while received frames wait unread (the bus thread is behind, e.g. busy
        stepping the plant): a heartbeat may be among them, so supervision waits until
        the queue is read before blaming the master (a real drive's receive path is
        never behind)."""
        bus = self.bus
        pending = getattr(bus, "pending", None)
        if pending is not None:
            return bool(pending())
        q = getattr(bus, "queue", None)  # python-can's virtual bus
        try:
            return q is not None and q.qsize() > 0
        except Exception:  # noqa: BLE001 - unknown bus: no backlog information
            return False

    def _ticker(self) -> None:
        prev = time.monotonic()
        stop, sleep, tick = self._stop, time.sleep, self.tick_s
        while not stop.is_set():
            # a plain sleep: Event.wait(timeout) costs a lock allocation and ~10 Python
            # calls per tick (500 ticks/s); stop() joins within one tick
            sleep(tick)
            if stop.is_set():
                break
            now = time.monotonic()  # the clock of frame_time
            if now - prev > self.STALL_S:
                # a real drive's firmware does not stall; the emulator's supervision clock
                # restarts after its own stall instead of blaming the master for it
                self.stall_end = now + self.STALL_GRACE_S
            prev = now
            for n in self.nodes:
                try:
                    n.tick(now)
                except Exception:
                    log.exception("emulated drive tick failed")

    def stop(self) -> None:
        self._stop.set()
        if self._gc_frozen:
            gc.unfreeze()
            self._gc_frozen = False
        for n in self.nodes:
            try:
                n.detach()
            except Exception:
                pass
        if self._notifier is not None:
            self._notifier.stop(0.5)
            self._notifier = None
        if self._rx_thread is not None:
            self._rx_thread.join(1.0)
            self._rx_thread = None
        if self._tick_thread is not None:
            self._tick_thread.join(1.0)
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        if self._own_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # -- plant ---------------------------------------------------------------
    def _slot(self, d) -> tuple[str, str, str, int]:
        if d.axis == "wheel":
            return "wheel_cmd", "wheel_angle", "wheel_speed", d.index - 1
        return "joint_cmd", "eta", "xi", 3 + d.index - 1

    def axis_state(self, d) -> tuple[float, float]:
        """(angle rad, speed rad/s) of drive ``d``'s axis, in the drive's frame (sign)."""
        _, pk, vk, i = self._slot(d)
        return d.sign * float(self.plant.y[pk][i]), d.sign * float(self.plant.y[vk][i])

    def cycle(self, h: float | None = None) -> None:
        """Latch every node's command, advance the plant one step, publish feedback."""
        with self.lock:
            h = h or self.step_s
            if not h:
                log.warning("emulator: no step size (0x1006 / step_ms); cycle ignored")
                return
            t_wall = time.perf_counter()
            if not self._initialized:
                self.plant.initialize(self.t0)
                self._initialized = True
            slots = self._slots
            if slots is None:
                slots = self._slots = [(n, n.drive.sign) + self._slot(n.drive) for n in self.nodes]
            plant = self.plant
            u, y = plant.u, plant.y
            # the plant's outputs once per cycle as plain floats (same values as axis_state)
            ys = {k: y[k].tolist() for k in ("wheel_angle", "wheel_speed", "eta", "xi")}
            for n, sign, ck, pk, vk, i in slots:
                u[ck][n.drive.index - 1] = sign * n.plant_command(sign * ys[pk][i], sign * ys[vk][i], h)
            t = self.t0 + self.n_steps * h
            plant.do_step(t, h)
            self.n_steps += 1
            ys = {k: y[k].tolist() for k in ("wheel_angle", "wheel_speed", "eta", "xi")}
            self._outbox = []  # every drive's feedback encoded first, then sent back to back
            try:
                for n, sign, ck, pk, vk, i in slots:
                    n.publish(sign * ys[pk][i], sign * ys[vk][i])
            finally:
                self._flush_outbox()
            self.cycle_log.append(time.perf_counter() - t_wall)

    def request_reset(self) -> None:
        """NMT reset node: the emulated plant restarts from its initial state (emulator
        convenience for repeated sessions; a real robot stays where it is)."""
        with self.lock:
            self._initialized = False
            self.n_steps = 0

    def ensure_initialized(self) -> None:
        with self.lock:
            if not self._initialized:
                self.plant.initialize(self.t0)
                self._initialized = True

    # -- fault injection -------------------------------------------------------
    def node(self, node_id: int):
        for n in self.nodes:
            if n.drive.node_id == node_id:
                return n
        raise KeyError(node_id)

    def inject_emcy(self, node_id: int, code: int = 0x2310) -> None:
        """Drive ``node_id`` faults with EMCY ``code`` (default over-current)."""
        self.node(node_id).fault(code)

    def inject_report(self, node_id: int, index: int, value: int, subindex: int = 0) -> None:
        """Drive ``node_id`` answers reads of ``index:subindex`` with ``value`` (a firmware
        that clamps or ignores a setting, or a setting changed behind the master's back).
        CiA 402: an SDO object; ODrive: the RxSdo endpoint ``index`` (``value`` float)."""
        node = self.node(node_id)
        if self.cfg.protocol_name == "odrive":
            node.report_override[int(index)] = float(value)
        else:
            node.report_override[(index, subindex)] = int(value)
            node._cache.clear()

    def inject_bus_error(self, error_class: int = 0x40) -> None:
        """Put an error frame (SocketCAN error class bits, default bus-off) on the bus."""
        self.bus.send(can.Message(is_error_frame=True, arbitration_id=error_class, dlc=8,
                                  data=bytes(8), is_extended_id=False))

    def go_silent(self) -> None:
        """The emulated side goes bus-off: no frame is received or sent any more."""
        self.silent = True
        for n in self.nodes:
            n.detach()

    def states(self) -> list:
        return [n.state for n in self.nodes]
