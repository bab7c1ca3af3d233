"""ODrive "CAN Simple" drives, frames from a DBC file encoded by signal name (cantools).

Frame id = ``node_id << 5 | cmd_id`` (the DBC ``hil/odrive-cansimple.dbc`` describes node 0).
Units on the bus: turns and turns/s of the output shaft, N m; converted to rad here.

Arm (``[protocol]`` keys in brackets):

* Clear_Errors, Set_Controller_Mode (2 velocity / 1 torque, input mode 1 passthrough),
  Set_Limits (velocity limit from the limits, ``current_limit`` A);
* the drive's command watchdog by RxSdo write of ``watchdog_endpoint`` = consumer
  timeout in s (``consumer_timeout_ms``; endpoint ids are firmware-specific, take them
  from your firmware's ``flat_endpoints.json``): an axis that stops receiving commands
  disarms with WATCHDOG_TIMER_EXPIRED. The watchdog runs from the moment the axis enters
  closed loop, so a master that never sends trips it too;
* optionally (``reboot_at_arm``) Reboot every axis first (the emulator restarts its plant);
* every axis' Heartbeat must be seen (supervised: ``drive_heartbeat_timeout_ms``), then
  Set_Axis_State CLOSED_LOOP_CONTROL.

Cycle: Set_Input_Vel / Set_Input_Torque per axis, then a remote request of
Get_Encoder_Estimates per axis; wait for every answer. Heartbeat ``Axis_Error`` != 0 is a
fault (decoded by name). Quick stop: zero command, then Set_Axis_State IDLE; ``estop``
sends the Estop message.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np

from ...errors import ConfigError
from .base import DriveProtocol, DriveState, Feedback

DEFAULT_DBC = Path(__file__).resolve().parents[4] / "hil" / "odrive-cansimple.dbc"
TWO_PI = 2 * np.pi

AXIS_ERRORS = {0x1: "INVALID_STATE", 0x40: "MOTOR_FAILED", 0x80: "SENSORLESS_ESTIMATOR_FAILED",
               0x100: "ENCODER_FAILED", 0x200: "CONTROLLER_FAILED", 0x800: "WATCHDOG_TIMER_EXPIRED",
               0x1000: "MIN_ENDSTOP_PRESSED", 0x2000: "MAX_ENDSTOP_PRESSED",
               0x4000: "ESTOP_REQUESTED", 0x40000: "OVER_TEMP"}
IDLE, CLOSED_LOOP = 1, 8
#: emulator defaults of the firmware endpoint ids (configurable: [protocol] watchdog_endpoint)
WATCHDOG_ENDPOINT = 400


def describe_axis_error(code: int) -> str:
    names = [n for b, n in AXIS_ERRORS.items() if code & b]
    return " | ".join(names) if names else f"0x{code:X}"


def load_dbc(path) -> cantools.database.can.Database:
    try:
        return cantools.database.load_file(str(path))
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as e:
        raise ConfigError(f"cannot read DBC: {e}", source=str(path)) from e


class ODriveProtocol(DriveProtocol):
    """ODrive CAN Simple master (see the module docstring)."""

    name = "odrive"
    EMULATOR = "mm_cosim.hil.emulator.odrive:ODriveAxisNode"
    KEYS = ("dbc", "consumer_timeout_ms", "drive_heartbeat_timeout_ms", "current_limit",
            "watchdog_endpoint", "heartbeat_period_ms", "reboot_at_arm")

    def __init__(self, cfg, bus, *, period_s, limits=None, **kw):
        super().__init__(cfg, bus, period_s=period_s, **kw)
        p = cfg.protocol
        self.dbc_path = cfg.path("dbc") if "dbc" in p else DEFAULT_DBC
        self.db = load_dbc(self.dbc_path)
        self.msg = {m.name: m for m in self.db.messages}
        for need in ("Heartbeat", "Set_Axis_State", "Get_Encoder_Estimates", "Set_Input_Vel",
                     "Set_Input_Torque", "Set_Controller_Mode", "Clear_Errors", "RxSdo", "Estop"):
            if need not in self.msg:
                raise ConfigError(f"DBC has no message {need}", source=str(self.dbc_path))
        if any(d.node_id > 63 for d in self.drives):
            raise ConfigError("ODrive node ids are 0..63", source=cfg.source, element="[[drives]] node_id")
        self.consumer_s = float(p.get("consumer_timeout_ms", 50)) / 1e3
        self.hb_timeout = float(p.get("drive_heartbeat_timeout_ms", 500)) / 1e3
        self.current_limit = float(p.get("current_limit", 60.0))
        self.watchdog_ep = int(p.get("watchdog_endpoint", WATCHDOG_ENDPOINT))
        self.reboot_at_arm = bool(p.get("reboot_at_arm", False))
        self.limits = limits
        self.velocity_mode = cfg.mode == "velocity"
        self._index = {k: i for i, k in enumerate(self.node_ids)}
        self._known = {(k << 5) | self.msg[m].frame_id for k in self.node_ids
                       for m in ("Heartbeat", "Get_Encoder_Estimates", "TxSdo", "Get_Torques", "Get_Version")
                       if m in self.msg}
        # bus supervision: the command ids this master sends; the drives' frame lengths
        sent = ("Set_Axis_State", "Set_Input_Vel", "Set_Input_Torque", "Set_Controller_Mode",
                "Clear_Errors", "RxSdo", "Set_Limits", "Estop", "Reboot")
        for k in self.node_ids:
            for m in sent:
                if m in self.msg:
                    self.owned[(k << 5) | self.msg[m].frame_id] = f"{m} to {self.drive_label(k)}"
            for m in ("Heartbeat", "Get_Encoder_Estimates"):
                self.expected_dlc[(k << 5) | self.msg[m].frame_id] = self.msg[m].length
        self._enc_ids = {(k << 5) | self.msg["Get_Encoder_Estimates"].frame_id for k in self.node_ids}
        self._cond = threading.Condition()
        self._rx = np.zeros(self.n, dtype=bool)
        self._pos = np.zeros(self.n)
        self._vel = np.zeros(self.n)
        self._state = np.zeros(self.n, dtype=np.int64)
        self._err = np.zeros(self.n, dtype=np.int64)
        self._hb_seen = np.full(self.n, np.nan)
        self.versions: dict[int, dict] = {}      # node -> Get_Version signals (bring-up)
        self.sdo_replies: dict[tuple[int, int], float] = {}  # (node, endpoint) -> TxSdo value
        self._notifier: can.Notifier | None = None
        self._closed_loop = False
        self._last_feed = 0.0
        self._watch_i = 0
        self._watch_node: int | None = None  # node whose watchdog read is outstanding

    def is_known_id(self, arbitration_id: int) -> bool:
        return arbitration_id in self._known

    def owned_kind(self, msg: can.Message) -> str | None:
        # the encoder request (RTR) is the master's, the answer on the same id the drive's
        if msg.arbitration_id in self._enc_ids and msg.is_remote_frame:
            return f"Get_Encoder_Estimates request to {self.drive_label(msg.arbitration_id >> 5)}"
        return self.owned.get(msg.arbitration_id)

    def frame_name(self, arbitration_id: int) -> str:
        cmd = arbitration_id & 0x1F
        names = {m.frame_id: m.name for m in self.db.messages}
        return f"{names.get(cmd, 'frame')} of {self.drive_label(arbitration_id >> 5)}"

    def stop_frames(self) -> list[can.Message]:
        zero = [self._frame("Set_Input_Vel" if self.velocity_mode else "Set_Input_Torque", k,
                            {"Input_Vel": 0.0, "Input_Torque_FF": 0.0} if self.velocity_mode
                            else {"Input_Torque": 0.0}) for k in self.node_ids]
        idle = [self._frame("Set_Axis_State", k, {"Axis_Requested_State": IDLE}) for k in self.node_ids]
        return zero + idle

    def _frame(self, name: str, node: int, signals: dict | None = None, remote=False) -> can.Message:
        m = self.msg[name]
        data = b"" if remote or not m.signals else m.encode(signals or {})
        return can.Message(arbitration_id=(node << 5) | m.frame_id, data=data, is_extended_id=False,
                           is_remote_frame=remote, dlc=m.length if remote else len(data))

    # -- receive ---------------------------------------------------------------------
    def _open(self) -> None:
        self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.1)

    def _on_message(self, msg: can.Message) -> None:
        try:
            self._handle(msg)
        except Exception as e:  # a malformed frame must not kill the receive thread
            self.latch_fault(f"undecodable frame 0x{msg.arbitration_id:X} {msg.data.hex()}: {e}")

    def _handle(self, msg: can.Message) -> None:
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        i = self._index.get(node)
        if i is None or msg.is_remote_frame:
            return
        if cmd == self.msg["Heartbeat"].frame_id:
            d = self.msg["Heartbeat"].decode(msg.data, decode_choices=False)
            self._hb_seen[i] = time.perf_counter()
            self._state[i] = int(d["Axis_State"])
            err = int(d["Axis_Error"])
            if err and not self._err[i]:
                self.emcy_log.append((node, err, describe_axis_error(err)))
                self.latch_fault(f"ODrive {self.drive_label(node)}: axis error 0x{err:X} "
                                 f"({describe_axis_error(err)})")
            self._err[i] = err
        elif "Get_Version" in self.msg and cmd == self.msg["Get_Version"].frame_id:
            self.versions[node] = self.msg["Get_Version"].decode(msg.data, decode_choices=False)
        elif "TxSdo" in self.msg and cmd == self.msg["TxSdo"].frame_id:
            d = self.msg["TxSdo"].decode(msg.data, decode_choices=False)
            ep, value = int(d["Endpoint_ID"]), float(d["Value"])
            self.sdo_replies[(node, ep)] = value
            if node == self._watch_node and ep == self.watchdog_ep:
                self._watch_node = None
                if abs(value - self.consumer_s) > 1e-6 * max(1.0, self.consumer_s):
                    self.latch_fault(f"drive setting changed during the run: ODrive {self.drive_label(node)}: "
                                     f"command watchdog (endpoint {ep}) reads {value:g} s, wrote "
                                     f"{self.consumer_s:g} s (another node or tool changed it)")
        elif cmd == self.msg["Get_Encoder_Estimates"].frame_id:
            d = self.msg["Get_Encoder_Estimates"].decode(msg.data, decode_choices=False)
            self._pos[i] = d["Pos_Estimate"] * TWO_PI
            self._vel[i] = d["Vel_Estimate"] * TWO_PI
            with self._cond:
                self._rx[i] = True
                if self._rx.all():
                    self._cond.notify_all()

    # -- hooks ---------------------------------------------------------------------------
    def _configure(self) -> None:
        send = self.bus.send
        if self.reboot_at_arm and "Reboot" in self.msg:
            # a clean start (the emulator also restarts its plant); real ODrives take ~1 s
            for k in self.node_ids:
                send(self._frame("Reboot", k))
            time.sleep(0.05)
            self._hb_seen[:] = np.nan
        for i, d in enumerate(self.drives):
            k = d.node_id
            send(self._frame("Set_Axis_State", k, {"Axis_Requested_State": IDLE}))
            send(self._frame("Clear_Errors", k, {"Identify": 0}))
            send(self._frame("Set_Controller_Mode", k, {"Control_Mode": 2 if self.velocity_mode else 1,
                                                        "Input_Mode": 1}))
            vlim = float(self.limits.speed[i]) / TWO_PI if self.limits is not None and \
                np.isfinite(self.limits.speed[i]) else 1e3
            if "Set_Limits" in self.msg:
                send(self._frame("Set_Limits", k, {"Velocity_Limit": vlim,
                                                   "Current_Limit": self.current_limit}))
            send(self._frame("RxSdo", k, {"Opcode": 1, "Endpoint_ID": self.watchdog_ep, "Reserved": 0,
                                          "Value": self.consumer_s}))
        # errors reported before this arm belong to the previous session (Clear_Errors was
        # sent): forget them; a persisting error comes back in the next heartbeat
        self._err[:] = 0
        self._hb_seen[:] = np.nan
        with self._fault_lock:
            self.fault = None
        self.emcy_log.clear()
        t_end = time.perf_counter() + max(0.5, 3 * self.hb_timeout)
        while np.isnan(self._hb_seen).any() and time.perf_counter() < t_end:
            time.sleep(0.002)
        missing = [self.drive_label(n) for n, s in zip(self.node_ids, self._hb_seen) if np.isnan(s)]
        if missing:
            from ...errors import HILError

            raise HILError("no ODrive heartbeat from " + ", ".join(missing))

    def _enable(self) -> None:
        # a first zero command right away: the watchdog starts with closed loop
        self._write(np.zeros(self.n))
        for k in self.node_ids:
            self.bus.send(self._frame("Set_Axis_State", k, {"Axis_Requested_State": CLOSED_LOOP}))
        self._closed_loop = True
        self._write(np.zeros(self.n))

    def _poll_states(self) -> list[DriveState]:
        # feed the watchdog while we wait for the heartbeats, at ~100 Hz (not at the poll
        # rate: a flood backs up a slow link and the drives would see the feed late)
        now = time.perf_counter()
        if now - self._last_feed >= 0.01:
            self._last_feed = now
            self._write(np.zeros(self.n))
        return [self._neutral(s, e) for s, e in zip(self._state, self._err)]

    @staticmethod
    def _neutral(state: int, err: int) -> DriveState:
        if err:
            return DriveState.FAULT
        return {CLOSED_LOOP: DriveState.ENABLED, IDLE: DriveState.DISABLED}.get(int(state), DriveState.UNKNOWN)

    def _set_period(self, period_s: float) -> None:
        pass  # the emulator steps on each request cycle; real ODrives run their own loop

    def _write(self, targets: np.ndarray) -> None:
        with self._cond:
            self._rx[:] = False
        send = self.bus.send
        turns = targets / TWO_PI
        for k, v, t in zip(self.node_ids, turns, targets):
            if self.velocity_mode:
                send(self._frame("Set_Input_Vel", k, {"Input_Vel": float(v), "Input_Torque_FF": 0.0}))
            else:
                send(self._frame("Set_Input_Torque", k, {"Input_Torque": float(t)}))

    def _trigger_and_wait(self, timeout: float) -> list[int]:
        for k in self.node_ids:
            self.bus.send(self._frame("Get_Encoder_Estimates", k, remote=True))
        with self._cond:
            if not self._cond.wait_for(lambda: self._rx.all(), timeout):
                return [k for k, r in zip(self.node_ids, self._rx) if not r]
        return []

    def _feedback(self) -> Feedback:
        st = np.array([self._neutral(s, e) for s, e in zip(self._state, self._err)], dtype=float)
        return Feedback(self._pos.copy(), self._vel.copy(), np.zeros(self.n), st)

    def _read_feedback(self) -> Feedback:
        self._write(np.zeros(self.n))
        missing = self._trigger_and_wait(self.cfg.feedback_timeout_s)
        if missing:
            from ...errors import HILTimeoutError

            raise HILTimeoutError("no encoder estimate from " + ", ".join(self.drive_label(k) for k in missing))
        return self._feedback()

    def _watch_settings(self) -> None:
        """Read the next axis' command watchdog back (RxSdo read; the TxSdo answer is
        compared in the receive thread). CAN Simple cannot read Set_Limits back."""
        k = self.node_ids[self._watch_i % self.n]
        self._watch_i += 1
        self._watch_node = k
        self.bus.send(self._frame("RxSdo", k, {"Opcode": 0, "Endpoint_ID": self.watchdog_ep, "Reserved": 0,
                                               "Value": 0.0}))

    def _check_heartbeats(self) -> None:
        age = time.perf_counter() - self._hb_seen
        for k, a in zip(self.node_ids, age):
            if not a <= self.hb_timeout:
                self.latch_fault(f"heartbeat of ODrive {self.drive_label(k)} lost "
                                 f"(last seen {a * 1e3:.0f} ms ago)")

    def _quick_stop(self) -> None:
        if self._closed_loop:
            self._write(np.zeros(self.n))
            self._trigger_and_wait(min(0.05, self.cfg.feedback_timeout_s))

    def _disable(self) -> None:
        for k in self.node_ids:
            self.bus.send(self._frame("Set_Axis_State", k, {"Axis_Requested_State": IDLE}))
        if self._closed_loop:
            # the session's command watchdog goes with it (timeout 0): an axis that does
            # not hold a watchdog refuses closed loop (the emulator; on a real ODrive keep
            # enable_watchdog required by your firmware), so a process that later sends
            # Set_Axis_State CLOSED_LOOP without the full arming sequence moves nothing
            for k in self.node_ids:
                self.bus.send(self._frame("RxSdo", k, {"Opcode": 1, "Endpoint_ID": self.watchdog_ep,
                                                       "Reserved": 0, "Value": 0.0}))
        self._closed_loop = False

    def _close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(0.5)
            self._notifier = None

    @classmethod
    def estop(cls, cfg, bus) -> dict[int, str]:
        """Send the Estop message to every axis (``mm-cosim hil CONFIG --estop``)."""
        db = load_dbc(cfg.path("dbc") if "dbc" in cfg.protocol else DEFAULT_DBC)
        m = db.get_message_by_name("Estop")
        out = {}
        for d in cfg.drives:
            bus.send(can.Message(arbitration_id=(d.node_id << 5) | m.frame_id, data=b"",
                                 is_extended_id=False))
            out[d.node_id] = "quick stop"
        return out
