"""Emulated ODrive axis (CAN Simple, frames from the same DBC as the master).

Behaviour: IDLE / CLOSED_LOOP_CONTROL axis states; velocity (clamped to Set_Limits) or
torque control; Heartbeat (Axis_Error, Axis_State) every ``[emulator] heartbeat_ms``
(default 100); command watchdog (timeout written by RxSdo to the watchdog endpoint) that
starts when the axis enters closed loop and is fed by every Set_Input_* frame — expiry
sets WATCHDOG_TIMER_EXPIRED and drops the axis to IDLE (braked here). Entering closed loop
without a configured watchdog is refused (INVALID_STATE). Estop -> ESTOP_REQUESTED, IDLE.
Reboot -> power-on state; once every axis rebooted, the plant restarts from its initial state.

Lock-step: the plant advances when every configured axis has asked for its encoder
estimate (remote frame) since the last step; the step size is ``[emulator] step_ms``
(CAN Simple has no cycle-period object).
"""
from __future__ import annotations

import logging
import time

import can
import numpy as np

from ..protocols.odrive import CLOSED_LOOP, DEFAULT_DBC, IDLE, WATCHDOG_ENDPOINT, load_dbc

log = logging.getLogger(__name__)
TWO_PI = 2 * np.pi
BRAKE_GAIN = 50.0


class ODriveAxisNode:
    """One emulated ODrive axis (see the module docstring)."""

    @staticmethod
    def listeners(host) -> list:
        cfg = host.cfg
        host.dbc = load_dbc(cfg.path("dbc") if "dbc" in cfg.protocol else DEFAULT_DBC)
        host._odrive_requested = set()
        host._odrive_rebooted = set()
        if host.step_s is None:
            host.step_s = float(cfg.emulator.get("step_ms", 10)) / 1e3
        return []

    def __init__(self, host, drive):
        self.host, self.drive = host, drive
        self.state = IDLE
        self.error = 0
        self.control_mode = 2
        self.vel_limit = np.inf  # rad/s
        self.target = 0.0
        self.watchdog_s = 0.0
        self.last_feed: float | None = None
        self.trip_time: float | None = None
        self.trip_reason: str | None = None
        self.emcy_sent: list[int] = []
        self.hb_period = float(host.cfg.emulator.get("heartbeat_ms", 100)) / 1e3
        self._next_hb = 0.0
        self.watchdog_ep = int(host.cfg.protocol.get("watchdog_endpoint", WATCHDOG_ENDPOINT))
        #: endpoint -> value answered instead of the stored one (fault injection)
        self.report_override: dict[int, float] = {}

    def _id(self, name: str) -> int:
        return (self.drive.node_id << 5) | self.host.dbc.get_message_by_name(name).frame_id

    def attach(self) -> None:
        h = self.host
        for name, fn in (("Set_Axis_State", self._on_state), ("Set_Controller_Mode", self._on_mode),
                         ("Set_Input_Vel", self._on_vel), ("Set_Input_Torque", self._on_torque),
                         ("Set_Limits", self._on_limits), ("RxSdo", self._on_sdo),
                         ("Clear_Errors", self._on_clear), ("Estop", self._on_estop),
                         ("Get_Encoder_Estimates", self._on_request), ("Reboot", self._on_reboot),
                         ("Get_Version", self._on_version)):
            try:
                h.subscribe(self._id(name), fn)
            except KeyError:
                pass  # a DBC without this message

    def detach(self) -> None:
        self.hb_period = float("inf")

    def _decode(self, name, msg):
        return self.host.dbc.get_message_by_name(name).decode(msg.data, decode_choices=False)

    def _send(self, name: str, signals: dict) -> None:
        m = self.host.dbc.get_message_by_name(name)
        self.host.send(can.Message(arbitration_id=self._id(name), data=m.encode(signals),
                                   is_extended_id=False))

    # -- handlers -----------------------------------------------------------------------
    def _on_state(self, msg) -> None:
        req = int(self._decode("Set_Axis_State", msg)["Axis_Requested_State"])
        if req == CLOSED_LOOP:
            if self.error:
                return
            if self.watchdog_s <= 0:
                self._fault(0x1, "closed loop refused: command watchdog not configured")
                return
            self.state = CLOSED_LOOP
            self.last_feed = time.monotonic()
        elif req == IDLE:
            self.state = IDLE

    def _on_mode(self, msg) -> None:
        self.control_mode = int(self._decode("Set_Controller_Mode", msg)["Control_Mode"])

    def _feed(self, msg) -> None:
        self.last_feed = self.host.frame_time(msg.timestamp)

    def _on_vel(self, msg) -> None:
        self.target = float(self._decode("Set_Input_Vel", msg)["Input_Vel"]) * TWO_PI
        self._feed(msg)

    def _on_torque(self, msg) -> None:
        self.target = float(self._decode("Set_Input_Torque", msg)["Input_Torque"])
        self._feed(msg)

    def _on_limits(self, msg) -> None:
        self.vel_limit = float(self._decode("Set_Limits", msg)["Velocity_Limit"]) * TWO_PI

    def _on_sdo(self, msg) -> None:
        d = self._decode("RxSdo", msg)
        ep, value = int(d["Endpoint_ID"]), float(d["Value"])
        if ep == self.watchdog_ep:
            if int(d["Opcode"]) == 1:
                self.watchdog_s = value
            value = self.report_override.get(ep, self.watchdog_s)  # a read answers the stored value
        self._send("TxSdo", {"Reserved0": 0, "Endpoint_ID": ep, "Reserved1": 0, "Value": value})

    def _on_reboot(self, msg) -> None:
        """Back to the power-on state (configuration not saved); when every axis has
        rebooted, the emulated plant restarts from its initial state."""
        self.state, self.error, self.control_mode = IDLE, 0, 2
        self.vel_limit, self.target, self.watchdog_s = np.inf, 0.0, 0.0
        self.last_feed = self.trip_time = self.trip_reason = None
        h = self.host
        h._odrive_rebooted.add(self.drive.node_id)
        if len(h._odrive_rebooted) == len(h.nodes):
            h._odrive_rebooted.clear()
            h._odrive_requested.clear()
            h.request_reset()
        self._heartbeat()

    #: what Get_Version reports (emulated firmware 0.6.9, hardware 3.6-56V)
    VERSION = {"Protocol_Version": 2, "Hw_Version_Major": 3, "Hw_Version_Minor": 6,
               "Hw_Version_Variant": 56, "Fw_Version_Major": 0, "Fw_Version_Minor": 6,
               "Fw_Version_Revision": 9, "Fw_Version_Unreleased": 0}

    def _on_version(self, msg) -> None:
        if msg.is_remote_frame:
            self._send("Get_Version", self.VERSION)

    def _on_clear(self, msg) -> None:
        self.error = 0

    def _on_estop(self, msg) -> None:
        self._fault(0x4000, "estop")

    def _fault(self, code: int, reason: str) -> None:
        self.error |= code
        if self.state == CLOSED_LOOP or self.trip_time is None:
            self.trip_time = time.time()
            self.trip_reason = reason
        self.state = IDLE
        self.emcy_sent.append(code)
        self._heartbeat()  # ODrive reports errors in the next heartbeat; send it now

    def fault(self, code: int) -> None:
        """Fault injection (``DriveEmulator.inject_emcy``)."""
        self._fault(code, f"fault 0x{code:X}")

    def _on_request(self, msg) -> None:
        if not msg.is_remote_frame:
            return
        h = self.host
        h._odrive_requested.add(self.drive.node_id)
        if len(h._odrive_requested) == len(h.nodes):
            h._odrive_requested.clear()
            h.cycle(h.step_s)

    # -- supervision ----------------------------------------------------------------------
    def _heartbeat(self) -> None:
        self._send("Heartbeat", {"Axis_Error": self.error, "Axis_State": self.state,
                                 "Procedure_Result": 0, "Trajectory_Done_Flag": 0})

    def tick(self, now: float) -> None:
        if self.state == CLOSED_LOOP and self.last_feed is not None and \
                now - max(self.last_feed, self.host.stall_end) > self.watchdog_s and \
                not self.host.rx_backlog():
            self._fault(0x800, f"watchdog expired ({(now - self.last_feed) * 1e3:.0f} ms)")
        if now >= self._next_hb:
            self._next_hb = now + self.hb_period
            self._heartbeat()

    # -- plant ---------------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self.state == CLOSED_LOOP and not self.error

    def plant_command(self, pos: float, vel: float, h: float) -> float:
        if self.control_mode == 1:  # torque
            if self.enabled:
                return self.target
            return -BRAKE_GAIN * vel
        if self.enabled:
            return float(np.clip(self.target, -self.vel_limit, self.vel_limit))
        return 0.0

    def publish(self, pos: float, vel: float) -> None:
        self._send("Get_Encoder_Estimates", {"Pos_Estimate": pos / TWO_PI, "Vel_Estimate": vel / TWO_PI})
