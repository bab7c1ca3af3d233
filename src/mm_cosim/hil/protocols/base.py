"""Master side of a drive protocol: the base class owns safety, protocols override hooks.

Like python-can's ``BusABC`` (public methods in the base, a private hook per driver),
:class:`DriveProtocol` implements the life cycle and every safety rule once:

* ``open()``: attach a :class:`TappedBus` (logs every frame sent and received on the
  session clock, screens every received frame -- bus supervision: a frame on an id the
  master owns (``owned``) or with a wrong DLC (``expected_dlc``) latches a fault naming
  id, node and frame --, counts frames from node ids not in the config, turns error
  frames into a fault), then ``_open()``.
* ``arm()``: ``_configure()`` (e.g. SDO: mode, consumer heartbeat time, PDO mapping),
  ``_verify()`` (read back what was written), prepare :meth:`stop_frames`, start the
  master heartbeat, ``_enable()``; then every drive must report
  :attr:`DriveState.ENABLED` within ``arm_timeout_s`` or the arm fails (drives are
  disabled again and the error names the drive and its state).
* ``cycle(targets) -> Feedback``: one communication step. Checks the fault latch first,
  writes the (already saturated) targets, triggers the drives (SYNC / RTR) and waits for
  every drive's feedback (timeout = ``feedback_timeout_s``). Any fault -> ``safe_stop``
  then :class:`HILError` naming the drive and the reason.
* ``safe_stop(reason)``: quick stop to every drive, then disable. Never raises.
  ``force_stop()``: the prepared stop frames, lock-free (second Ctrl-C).
* supervision per cycle: drive states, heartbeats, measured speed above the limit by
  more than ``[session] speed_margin`` (default 10 %).
* ``shutdown()``: idempotent; always leaves the drives disabled (if the bus still works),
  stops the heartbeat and closes the log.

Targets and feedback are SI at the drive's output shaft: rad, rad/s, N m; a drive's
``sign`` in the config flips its direction.
"""
from __future__ import annotations

import enum
import logging
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import can
import numpy as np

from ...errors import HILError, HILTimeoutError
from ..canlog import CanLog, SessionClock
from ..config import HILConfig
from ..udsbus import F_ERR, F_RTR, flags_of, message_of

log = logging.getLogger(__name__)


class DriveState(enum.IntEnum):
    """Protocol-neutral drive state reported in the adapter's ``drive_state`` outputs."""

    UNKNOWN = 0
    DISABLED = 1
    READY = 2
    ENABLED = 3
    QUICK_STOP = 4
    FAULT = 5


@dataclass
class Feedback:
    """Encoder feedback of every drive (config order): rad, rad/s, N m, DriveState."""

    position: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray
    state: np.ndarray
    bus_s: float = float("nan")


class TappedBus(can.BusABC):
    """A ``BusABC`` wrapping the caller's bus (which it does not shut down).

    * every frame sent and received is stamped with the session clock
      (:class:`~..canlog.SessionClock`) and queued to the CAN log without a lock;
    * every received frame goes through ``screen(msg) -> bool`` first (bus supervision:
      the protocol latches a fault for a foreign frame on an owned id or a wrong DLC and
      returns False); frames whose id is not expected (``is_known`` false) are counted
      and dropped; error frames go to ``on_error(msg)``;
    * sends take a lock only for an inner bus that is not thread-safe (python-can-remote's
      websocket); :meth:`force_send` never takes one (second Ctrl-C path).
    """

    def __init__(self, inner: can.BusABC, *, canlog: CanLog | None = None, clock: SessionClock | None = None,
                 is_known=None, on_error=None, screen=None):
        self.inner = inner
        self.canlog = canlog
        self.clock = clock or (canlog.clock if canlog is not None else SessionClock())
        self._mono_stamps = bool(getattr(inner, "MONOTONIC_TIMESTAMPS", False))
        threadsafe = getattr(inner, "THREAD_SAFE_SEND", False) or \
            type(inner).__name__ in ("VirtualBus", "SocketcanBus")
        self._slock = None if threadsafe else threading.Lock()
        self.is_known = is_known or (lambda _id: True)
        self.on_error = on_error
        self.screen = screen
        self.unknown_frames = 0
        self.unknown_ids: dict[int, int] = {}
        self.sent = 0
        #: ``quick_screen(id, dlc) -> bool``: True when a classic data frame needs no
        #: further screening (not an owned id, DLC as expected); None: screen every frame
        self.quick_screen = None
        self._send_raw = getattr(inner, "send_raw", None) if threadsafe else None
        self._send_many = getattr(inner, "send_raw_many", None) if threadsafe else None
        self._recv_lean = getattr(inner, "recv_frames", None)
        self.channel_info = f"tap({getattr(inner, 'channel_info', '?')})"
        super().__init__(channel=getattr(inner, "channel", None))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        ts = self.clock.now()  # before the frame leaves: a reply is never stamped earlier
        if self._slock is None:
            self.inner.send(msg, timeout)
        else:
            with self._slock:
                self.inner.send(msg, timeout)
        self.sent += 1
        if self.canlog is not None:
            self.canlog.record(msg, ts, False)

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        """Send a classic data frame (11-bit id, ``data`` bytes) without a ``can.Message``
        when the inner bus has a lean path (``send_raw``: the uds link); same stamping and
        logging as :meth:`send`."""
        raw = self._send_raw
        if raw is None:
            self.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
            return
        ts = self.clock.now()
        raw(arbitration_id, data)
        self.sent += 1
        if self.canlog is not None:
            self.canlog.record_raw(ts, arbitration_id, 0, len(data), data, False)

    def send_raw_many(self, frames) -> None:
        """Send classic data frames ``(id, data)`` as one burst (uds link: one system
        call, ``send_raw_many``; else one send each); stamped and logged like :meth:`send`."""
        many = self._send_many
        if many is None:
            for arb, data in frames:
                self.send_raw(arb, data)
            return
        ts = self.clock.now()
        many(frames)
        self.sent += len(frames)
        if self.canlog is not None:
            rec = self.canlog.record_raw
            for arb, data in frames:
                rec(ts, arb, 0, len(data), data, False)

    def side_reader(self):
        """A second reader of the inner bus (``UnixSocketBus.reader()``) for a thread that
        receives while the receive thread is held; None if the inner bus has none."""
        make = getattr(self.inner, "reader", None)
        return make() if make is not None and self._filters is None else None

    def wakeup(self) -> None:
        """End the receive thread's current wait (inner buses with ``wakeup``)."""
        w = getattr(self.inner, "wakeup", None)
        if w is not None:
            w()

    def recv_frames(self, timeout: float | None, reader=None) -> list[tuple[int, bytes, float]]:
        """The lean receive path: every frame waiting (the uds link drains its socket in one
        go; another bus gives one ``recv`` per call), stamped, logged and screened exactly
        like :meth:`recv`; returns the accepted data frames as ``(id, data, timestamp)``
        (remote and error frames are handled here and not returned: canopen ignores them).
        Classic 11-bit data frames on an id that is neither owned nor DLC-checked wrong
        take the short path; anything else goes through a ``can.Message`` and the same
        checks as :meth:`recv` (``screen``, ``on_error``)."""
        lean = self._recv_lean if reader is None else reader.recv_frames
        if lean is not None and self._filters is None:
            frames = lean(timeout)
        else:
            msg = self.inner.recv(timeout)
            if msg is None:
                return []
            frames = ((msg.timestamp, msg.arbitration_id, flags_of(msg), msg.dlc,
                       b"" if msg.is_remote_frame else bytes(msg.data)),)
        out = []
        clock, canlog, mono = self.clock, self.canlog, self._mono_stamps
        quick = self.quick_screen
        for ts, arb, flags, dlc, data in frames:
            t = clock.from_monotonic(ts) if mono and ts else clock.now()
            if canlog is not None:
                canlog.record_raw(t, arb, flags, dlc, data, True)
            if flags or quick is None or not quick(arb, dlc):
                msg = message_of((ts, arb, flags, dlc, data))
                if flags & F_ERR:
                    if self.on_error is not None:
                        self.on_error(msg)
                    continue
                if self.screen is not None and not self.screen(msg):
                    continue
                if flags & F_RTR:
                    if not self.is_known(arb):
                        self._count_unknown(arb)
                    continue
            if not self.is_known(arb):
                self._count_unknown(arb)
                continue
            out.append((arb, data, ts))
        return out

    def _count_unknown(self, arb: int) -> None:
        self.unknown_frames += 1
        self.unknown_ids[arb] = self.unknown_ids.get(arb, 0) + 1

    def force_send(self, msgs) -> int:
        """Send frames bypassing every lock (signal handler, second Ctrl-C); never raises.
        Returns the number of frames handed to the bus."""
        n = 0
        for m in msgs:
            ts = self.clock.now()
            try:
                self.inner.send(m, 0.01)
            except Exception:  # noqa: BLE001 - best effort, the drives' own timeouts follow
                continue
            n += 1
            if self.canlog is not None:
                self.canlog.record(m, ts, False)
        return n

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """``BusABC.recv`` without its per-frame debug-log call (the receive hot path);
        a screened or unknown frame does not end the wait early."""
        if self._filters is not None:
            return super().recv(timeout)
        if timeout is None:
            while True:
                msg = self._recv_internal(None)[0]
                if msg is not None:
                    return msg
        t_end = time.monotonic() + timeout
        while True:
            msg = self._recv_internal(timeout)[0]
            if msg is not None:
                return msg
            timeout = t_end - time.monotonic()
            if timeout <= 0:
                return None

    def _recv_internal(self, timeout):
        msg = self.inner.recv(timeout)
        if msg is None:
            return None, False
        ts = self.clock.from_monotonic(msg.timestamp) if self._mono_stamps and msg.timestamp \
            else self.clock.now()
        if self.canlog is not None:
            self.canlog.record(msg, ts, True)
        if msg.is_error_frame:
            if self.on_error is not None:
                self.on_error(msg)
            return None, False
        if self.screen is not None and not self.screen(msg):
            return None, False
        if not self.is_known(msg.arbitration_id):
            self._count_unknown(msg.arbitration_id)
            return None, False  # ignored: never reaches the protocol
        return msg, False

    def close_log(self) -> None:
        if self.canlog is not None:
            self.canlog.close()

    def shutdown(self) -> None:  # the caller owns ``inner``
        self.close_log()
        super().shutdown()


def describe_frame(msg: can.Message) -> str:
    """``0x181 [6] 27 02 00 00 00 00`` (id, DLC, data; ``RTR`` for a remote frame)."""
    body = "RTR" if msg.is_remote_frame else bytes(msg.data).hex(" ")
    return f"0x{msg.arbitration_id:03X} [{msg.dlc}] {body}".rstrip()


def describe_error_frame(msg: can.Message) -> str:
    """Decode the SocketCAN error-class bits of an error frame (linux/can/error.h)."""
    classes = {0x01: "TX timeout", 0x02: "lost arbitration", 0x04: "controller problem",
               0x08: "protocol violation", 0x10: "transceiver status", 0x20: "no ACK",
               0x40: "bus-off", 0x80: "bus error", 0x100: "controller restarted"}
    bits = [name for b, name in classes.items() if msg.arbitration_id & b]
    return ", ".join(bits) if bits else f"error frame id 0x{msg.arbitration_id:X}"


class _Heartbeat(threading.Thread):
    """Sends ``make()`` every ``period`` s while ``alive()``; a stalled control loop
    stops the heartbeat so the drives' consumer timeout trips (liveness-gated)."""

    def __init__(self, send, make, period: float, alive):
        super().__init__(daemon=True, name="mm-cosim-hil-heartbeat")
        self._send, self._make, self.period, self._alive = send, make, period, alive
        self._stop_ev = threading.Event()
        self.sent = 0

    #: longest single sleep: ``stop()`` returns within this (plain sleeps: an
    #: ``Event.wait(timeout)`` allocates a lock and runs ~10 Python calls per wake-up)
    MAX_SLEEP_S = 0.02

    def run(self) -> None:
        nxt = time.perf_counter()
        stopped, sleep, clock = self._stop_ev.is_set, time.sleep, time.perf_counter
        while not stopped():
            if self._alive():
                try:
                    self._send(self._make())
                    self.sent += 1
                except Exception:  # bus gone: drives will time out, which is the safe side
                    pass
            nxt += self.period
            while not stopped():
                left = nxt - clock()
                if left <= 0:
                    break
                sleep(left if left < self.MAX_SLEEP_S else self.MAX_SLEEP_S)

    def stop(self) -> None:
        self._stop_ev.set()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(1.0)


class FrameReceiver(threading.Thread):
    """The master's bus receive thread on the lean path (instead of a ``can.Notifier``):
    ``TappedBus.recv_frames`` in a loop, every accepted frame to ``deliver(id, data,
    timestamp)``. A failing bus latches ``on_failure(exc)`` once and ends the thread (the
    cycle then safe-stops); a failing handler is logged and the thread goes on, like
    canopen's ``MessageListener``.

    :meth:`hold` / :meth:`release` (the control loop, around its cycle's wait for
    feedback): while held, the thread stops reading and the holder receives with its own
    reader (``TappedBus.side_reader``), through the same ``recv_frames`` and ``deliver``
    -- no thread hand-off per frame. A frame this thread had already taken when the hold
    began is delivered as usual and the holder's reader is woken (``notify_holder``)."""

    def __init__(self, bus: TappedBus, deliver, on_failure, *, timeout: float = 0.1):
        super().__init__(daemon=True, name="mm-cosim-hil-rx")
        self.bus, self.deliver, self.on_failure, self.timeout = bus, deliver, on_failure, timeout
        self._stopped = False
        self._held = False
        self._cv = threading.Condition(threading.Lock())
        self.notify_holder = None  # set by the holder: wakes its reader
        #: ``quiet() -> bool`` (set by the protocol): True while the control loop cycles and
        #: reads every frame itself; the thread then only checks every QUIET_CHECK_S
        self.quiet = None
        self._polling = False
        self.exception: BaseException | None = None

    #: while ``quiet()`` holds, the thread checks again this often (s)
    QUIET_CHECK_S = 0.02

    def run(self) -> None:
        recv, deliver, timeout = self.bus.recv_frames, self.deliver, self.timeout
        cv = self._cv
        while not self._stopped:
            quiet = self.quiet
            if self._held or (quiet is not None and quiet()):
                # the control loop reads the bus in its cycles: no wake-up here per frame
                with cv:
                    if self._held and not self._stopped:
                        cv.wait(0.5)
                    elif not self._stopped:
                        cv.wait(self.QUIET_CHECK_S)
                continue
            self._polling = True
            if self._held:  # a hold that began just now (see hold)
                self._polling = False
                continue
            try:
                frames = recv(timeout)
            except Exception as e:  # noqa: BLE001 - the bus is gone: the cycle safe-stops
                self._polling = False
                if not self._stopped:
                    self.exception = e
                    self.on_failure(e)
                    wake = self.notify_holder
                    if wake is not None:
                        wake()
                return
            self._polling = False
            for arb, data, ts in frames:
                try:
                    deliver(arb, data, ts)
                except Exception:  # noqa: BLE001 - one bad handler must not stop reception
                    log.exception("handler of frame 0x%X failed", arb)
            if frames and self._held:
                wake = self.notify_holder  # it may be waiting for one of these
                if wake is not None:
                    wake()

    def hold(self) -> None:
        self._held = True
        if self._polling:  # only a thread waiting in poll needs the wake-up (a write)
            self.bus.wakeup()

    def release(self) -> None:
        with self._cv:
            self._held = False
            self._cv.notify_all()

    def stop(self, timeout: float = 0.5) -> None:
        self._stopped = True
        self.release()
        self.bus.wakeup()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout)


class DriveProtocol(ABC):
    """Base class of a drive protocol's master side. See the module docstring."""

    name: ClassVar[str] = ""
    #: default of ``[protocol] verify_every``: every this many cycles one arm-time setting
    #: of one drive is read again (round robin, answered asynchronously; 0: off)
    VERIFY_EVERY: ClassVar[int] = 5
    #: extra config keys ``[protocol]`` understood by this protocol (for error messages)
    KEYS: ClassVar[tuple[str, ...]] = ()

    def __init__(self, cfg: HILConfig, bus: can.BusABC, *, period_s: float,
                 can_log: str | Path | None = None, master_heartbeat: bool = True,
                 arm_timeout_s: float = 1.0):
        self.cfg = cfg
        self.user_bus = bus
        self.period_s = float(period_s)
        self.can_log_path = Path(can_log) if can_log else None
        self.master_heartbeat = master_heartbeat
        self.arm_timeout_s = arm_timeout_s
        self.drives = list(cfg.drives)
        self.node_ids = [d.node_id for d in self.drives]
        self.sign = np.array([d.sign for d in self.drives], dtype=float)
        self.n = len(self.drives)
        self.bus: TappedBus | None = None
        self.armed = False
        self.fault: str | None = None
        self._fault_lock = threading.Lock()
        self._stop_lock = threading.Lock()
        self._heartbeat: _Heartbeat | None = None
        self._last_cycle = self._cycle_end = time.perf_counter()
        self._in_cycle = False
        self.stall_timeout_s = max(0.25, 10 * self.period_s)
        self._closed = False
        self._stopped = False
        self._arming = False
        self._cycles = 0
        self.emcy_log: list[tuple[int, int, str]] = []  # (node_id, code, text)
        #: bus supervision: ids this master sends on (id -> what), expected DLC of the
        #: frames it receives (id -> DLC); filled by the protocol's __init__
        self.owned: dict[int, str] = {}
        self.expected_dlc: dict[int, int] = {}
        self.foreign_frames: list[str] = []
        self.speed_margin = float(getattr(cfg, "speed_margin", 0.10))
        self.limits = None
        self.clock = SessionClock()
        self.canlog: CanLog | None = None
        self._force_frames: list[can.Message] = []
        self.disabled_confirmed: bool | None = None
        common = ("name", "mode", "verify_every")
        for k in cfg.protocol:
            if k not in common + self.KEYS:
                from ...errors import ConfigError

                raise ConfigError(f"unknown key '{k}' for protocol {self.name}; valid: "
                                  + ", ".join(common + self.KEYS),
                                  source=cfg.source, element=f"[protocol] {k}")
        try:
            self.verify_every = int(cfg.protocol.get("verify_every", self.VERIFY_EVERY))
            if self.verify_every < 0:
                raise ValueError
        except (TypeError, ValueError):
            from ...errors import ConfigError

            raise ConfigError(f"verify_every must be a whole number of cycles >= 0 (0: off), got "
                              f"{cfg.protocol.get('verify_every')!r}", source=cfg.source,
                              element="[protocol] verify_every") from None
        #: settings re-read during the run (request sent, answer not yet seen)
        self.watch_reads = 0

    # -- helpers for subclasses ------------------------------------------------
    def drive_label(self, node_id: int) -> str:
        for d in self.drives:
            if d.node_id == node_id:
                return f"node {node_id} ({d.name})"
        return f"node {node_id}"

    def latch_fault(self, reason: str) -> None:
        """Record the first fault (called from bus threads); the next cycle safe-stops."""
        with self._fault_lock:
            if self.fault is None:
                self.fault = reason
                log.error("HIL fault: %s", reason)

    def _on_error_frame(self, msg: can.Message) -> None:
        self.latch_fault(f"CAN bus error on {self.cfg.bus.get('channel')}: {describe_error_frame(msg)}")

    @property
    def unknown_frames(self) -> int:
        return self.bus.unknown_frames if self.bus is not None else 0

    # -- life cycle --------------------------------------------------------------
    def open(self) -> None:
        if self.can_log_path is not None:
            self.canlog = CanLog(self.can_log_path, self.clock)
        self.bus = TappedBus(self.user_bus, canlog=self.canlog, clock=self.clock,
                             is_known=self.is_known_id, on_error=self._on_error_frame,
                             screen=self._screen)
        self._open()
        self.bus.quick_screen = self._quick_screen

    def _quick_screen(self, arbitration_id: int, dlc: int) -> bool:
        """True when a classic data frame passes :meth:`_screen` without a closer look:
        not an owned id and its DLC as expected (both dicts are read at every frame, so a
        protocol may fill ``expected_dlc`` later); False sends it through ``_screen``."""
        if arbitration_id in self.owned:
            return False
        e = self.expected_dlc.get(arbitration_id)
        return e is None or e == dlc

    # -- bus supervision (receive threads) -------------------------------------------
    def owned_kind(self, msg: can.Message) -> str | None:
        """What this master sends on ``msg``'s id (None: not an owned id); a protocol
        whose drives answer on an owned id (ODrive RTR) overrides this."""
        return self.owned.get(msg.arbitration_id)

    def _screen(self, msg: can.Message) -> bool:
        """False (and a latched fault) for a frame the master must not accept."""
        what = self.owned_kind(msg)
        if what is not None:
            text = (f"foreign frame on owned id 0x{msg.arbitration_id:03X} ({what}): "
                    f"{describe_frame(msg)} -- another node or process sends on an id of this master")
            if len(self.foreign_frames) < 100:  # a flood must not grow memory
                self.foreign_frames.append(text)
            self.latch_fault(text)
            return False
        dlc = self.expected_dlc.get(msg.arbitration_id)
        if dlc is not None and msg.dlc != dlc and not msg.is_remote_frame:
            text = (f"wrong DLC on 0x{msg.arbitration_id:03X} ({self.frame_name(msg.arbitration_id)}): "
                    f"{describe_frame(msg)}, expected DLC {dlc}")
            if len(self.foreign_frames) < 100:
                self.foreign_frames.append(text)
            self.latch_fault(text)
            return False
        return True

    def frame_name(self, arbitration_id: int) -> str:
        """Human name of a received frame id (for error messages)."""
        return f"id 0x{arbitration_id:03X}"

    def stop_frames(self) -> list[can.Message]:
        """Frames that quick-stop then disable every drive without any exchange (sent by
        :meth:`force_stop`); built at arm time. Default: none."""
        return []

    def force_stop(self) -> int:
        """Second Ctrl-C: push the stop frames out now, lock-free; never raises."""
        if self.bus is None or not self._force_frames:
            return 0
        return self.bus.force_send(self._force_frames)

    def arm(self) -> None:
        """Configure, start the heartbeat, enable; raise HILError if a drive refuses."""
        self._arming = True
        try:
            # the heartbeat runs before the drives learn to supervise it (consumer heartbeat
            # written in _configure): the SDO configuration and read-back of every drive can
            # take longer than the consumer timeout, and a drive must not trip on that
            if self.master_heartbeat and self.heartbeat_period_s() > 0:
                msg = self._heartbeat_message()
                if msg is not None:
                    self._heartbeat = _Heartbeat(self.bus.send, lambda: msg,
                                                 self.heartbeat_period_s(), self._loop_alive)
                    self._heartbeat.start()
            self._configure()
            self._verify()
            self._force_frames = self.stop_frames()
            self._last_cycle = time.perf_counter()
            self._enable()
            deadline = time.perf_counter() + self.arm_timeout_s
            while True:
                states = self._poll_states()
                if all(s == DriveState.ENABLED for s in states):
                    break
                if self.fault is not None or time.perf_counter() > deadline:
                    bad = [f"{self.drive_label(nid)}: {DriveState(s).name}"
                           for nid, s in zip(self.node_ids, states) if s != DriveState.ENABLED]
                    why = f" ({self.fault})" if self.fault else ""
                    raise HILTimeoutError(
                        f"drives refused to enter operation within {self.arm_timeout_s:.2f} s"
                        f"{why}: " + "; ".join(bad))
                time.sleep(0.002)
            self.armed = True
            self._last_cycle = self._cycle_end = time.perf_counter()
            self._arming = False
        except Exception as e:
            self._arming = False
            self.safe_stop(f"arm failed: {e}")
            if isinstance(e, HILError):
                raise
            raise HILError(f"arming failed: {e}") from e

    #: time allowed between arming and the first cycle (the master initializes the other
    #: units after the plant) before the liveness gate stops the heartbeat
    FIRST_CYCLE_GRACE_S = 5.0

    def _loop_alive(self) -> bool:
        """The heartbeat's liveness gate: the control loop is alive while it waits for
        the drives inside a cycle (bounded by ``feedback_timeout_s``: a slow drive or
        emulator is not a stalled master) and for ``stall_timeout_s`` after a cycle
        ended (``FIRST_CYCLE_GRACE_S`` before the first one)."""
        if self._arming:  # SDO configuration may take longer than the stall timeout
            return True
        now = time.perf_counter()
        if self._in_cycle:
            return now - self._last_cycle < self.cfg.feedback_timeout_s + self.stall_timeout_s
        limit = self.stall_timeout_s if self._cycles else self.FIRST_CYCLE_GRACE_S
        return (now - self._cycle_end) < limit

    def cycle(self, targets: np.ndarray) -> Feedback:
        """One step: write targets (SI, config order), trigger, wait for feedback."""
        if not self.armed:
            raise HILError("drives are not armed")
        self._last_cycle = time.perf_counter()
        self._cycles += 1
        self._in_cycle = True
        try:
            if self.fault is not None:
                raise HILError(self.fault)
            t0 = time.perf_counter()
            self._write(np.asarray(targets, dtype=float) * self.sign)
            missing = self._trigger_and_wait(self.cfg.feedback_timeout_s)
            bus_s = time.perf_counter() - t0
            if self.fault is not None:
                raise HILError(self.fault)
            if missing:
                raise HILTimeoutError(
                    f"no feedback within {self.cfg.feedback_timeout_s * 1e3:.0f} ms from "
                    + ", ".join(self.drive_label(n) for n in missing))
            fb = self._feedback()
            if self.verify_every and self._cycles % self.verify_every == 0:
                self._watch_settings()  # a request only; its answer is checked on receipt
                self.watch_reads += 1
            self._supervise(fb)
            if self.fault is not None:
                raise HILError(self.fault)
            fb.position *= self.sign
            fb.velocity *= self.sign
            fb.torque *= self.sign
            fb.bus_s = bus_s
            return fb
        except (can.CanError, OSError) as e:
            self.latch_fault(f"CAN bus failure on {self.cfg.bus.get('channel')}: {e}")
            self.safe_stop(self.fault)
            raise HILError(self.fault) from e
        except HILError as e:
            self.safe_stop(str(e))
            raise
        finally:
            self._cycle_end = time.perf_counter()
            self._in_cycle = False

    def set_period(self, period_s: float) -> None:
        """Tell the drives the cycle period (s) (before the first cycle, or if it changes)."""
        self.period_s = float(period_s)
        self.stall_timeout_s = max(0.25, 10 * self.period_s)
        self._set_period(self.period_s)

    def read_feedback(self) -> Feedback:
        """Encoder values without a cycle (arm time: start pose, wheel offsets)."""
        fb = self._read_feedback()
        fb.position *= self.sign
        fb.velocity *= self.sign
        fb.torque *= self.sign
        return fb

    def _supervise(self, fb: Feedback) -> None:
        bad = [f"{self.drive_label(nid)} in {DriveState(int(s)).name}"
               for nid, s in zip(self.node_ids, fb.state) if int(s) != DriveState.ENABLED]
        if bad:
            self.latch_fault("drive left operation: " + "; ".join(bad))
        lim = self.limits
        if lim is not None:
            over = np.flatnonzero(np.abs(fb.velocity) > lim.speed * (1 + self.speed_margin))
            if over.size:
                i = int(over[0])
                self.latch_fault(
                    f"{self.drive_label(self.node_ids[i])}: measured speed {abs(fb.velocity[i]):.3f} rad/s "
                    f"above its limit {lim.speed[i]:.3f} rad/s by more than {self.speed_margin:.0%}")
        self._check_heartbeats()

    def safe_stop(self, reason: str | None = None, *, normal: bool = False) -> None:
        """Quick stop to all drives, then disable. Idempotent; never raises.
        ``normal``: the end of a run (logged as "drives disabled", not as a safe stop)."""
        if self._stopped or self.bus is None or not self._stop_lock.acquire(blocking=False):
            return  # done, or another thread is running the stop sequence right now
        if self._stopped:
            self._stop_lock.release()
            return
        self._stopped = True
        self.armed = False
        if not normal:
            log.warning("HIL safe stop: %s", reason)
        for step in (self._quick_stop, self._disable):
            try:
                step()
            except Exception as e:  # the bus may be gone: keep going, drives time out
                log.error("safe stop step %s failed: %s", step.__name__, e)
        if normal and self.disabled_confirmed is not False:
            log.info("HIL: drives disabled")
        self._stop_lock.release()

    def shutdown(self) -> None:
        """Idempotent: safe stop (if not done), stop heartbeat, close hooks and the log."""
        if self._closed:
            return
        self._closed = True
        self.safe_stop("end of run", normal=True)
        if self._heartbeat is not None:
            self._heartbeat.stop()
        try:
            self._close()
        except Exception as e:
            log.error("closing protocol failed: %s", e)
        if self.bus is not None:
            self.bus.shutdown()  # closes the log; the caller's bus stays open

    def __enter__(self):
        self.open()
        return self

    @classmethod
    def estop(cls, cfg, bus) -> dict[int, str]:
        """Quick-stop every drive of ``cfg`` now, from any process (no session needed);
        node id -> outcome ("quick stop" when confirmed or sent). ``mm-cosim hil --estop``."""
        raise HILError(f"protocol {cls.name} has no e-stop command")

    def __exit__(self, *exc):
        self.shutdown()

    # -- hooks -----------------------------------------------------------------
    def heartbeat_period_s(self) -> float:
        return 0.0

    def _heartbeat_message(self) -> can.Message | None:
        return None

    @abstractmethod
    def is_known_id(self, arbitration_id: int) -> bool:
        """True for frames this protocol expects from the configured nodes."""

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _configure(self) -> None: ...

    def _verify(self) -> None:
        """Read back what ``_configure`` wrote (limits, mode); HILError on a difference."""

    @abstractmethod
    def _enable(self) -> None: ...

    @abstractmethod
    def _poll_states(self) -> list[DriveState]:
        """Current state of every drive (may trigger a feedback exchange)."""

    @abstractmethod
    def _write(self, targets: np.ndarray) -> None: ...

    @abstractmethod
    def _trigger_and_wait(self, timeout: float) -> list[int]:
        """Trigger the cycle, wait for feedback; return node ids that did not answer."""

    @abstractmethod
    def _feedback(self) -> Feedback: ...

    def _check_heartbeats(self) -> None:
        """Latch a fault for drives whose heartbeat is overdue (default: none)."""

    def _watch_settings(self) -> None:
        """Send the read request of the next arm-time setting (round robin over drives
        and settings) without waiting; the receive thread compares the answer with what
        was written and latches a fault naming drive, object and values when it differs
        (a limit or mode changed by a foreign node, even if that frame was missed).
        Default: nothing to re-read."""

    @abstractmethod
    def _set_period(self, period_s: float) -> None: ...

    @abstractmethod
    def _read_feedback(self) -> Feedback: ...

    @abstractmethod
    def _quick_stop(self) -> None: ...

    @abstractmethod
    def _disable(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...
