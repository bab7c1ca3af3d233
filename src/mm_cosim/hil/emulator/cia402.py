"""Emulated CiA 402 drive node: ``canopen.LocalNode`` (object dictionary from the EDS,
SDO server, NMT slave, heartbeat producer, EMCY producer) plus the parts canopen
does not provide for a local node: RPDO/TPDO processing from the mapping the master
wrote, the CiA 402 power state machine, the velocity/torque command path, and the
consumer heartbeat (canopen 2.4: ``LocalNode`` cannot consume heartbeats).

Safety behaviour (what the HIL tests rely on):

* consumer heartbeat (0x1016:1) supervised every tick (2 ms): a lost master heartbeat
  in OPERATION ENABLED -> EMCY 0x8130 and QUICK STOP ACTIVE (0x6007 = 3, quick stop);
* a drive refuses *enable operation* (stays SWITCHED ON, EMCY 0x8130) unless the
  consumer heartbeat is configured and the master heartbeat was heard within that time
  — so a master whose first heartbeat never arrives cannot enable it;
* NMT stop / pre-operational while enabled -> quick stop (0x6007 = 3);
* 0x607F max profile velocity, 0x6072 max torque and 0x6083 profile acceleration clamp
  every command, whatever the master sends.

Quick stop: velocity mode ramps the command to 0 at 0x6085; torque mode brakes with
``-k v`` clamped to 0x6072. Disabled axes are held by a brake (velocity 0 / brake torque).
"""
from __future__ import annotations

import logging
import math
import time

import can
import canopen
from canopen.network import MessageListener
from canopen.objectdictionary import ODVariable

from ..protocols import ids
from ..protocols.cia402 import (DEFAULT_EDS, MODE_CYCLIC_SYNC_TORQUE, CiA402State,
                                Controlword, PdoLayout)

log = logging.getLogger(__name__)

S = CiA402State


def _clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for floats (NaN passes through)."""
    y = lo if x < lo else x
    return hi if y > hi else y
BRAKE_GAIN = 50.0  # N m s/rad: quick-stop / holding brake of a torque-mode axis


class _GatedBus:
    """What canopen's Network sends through: nothing leaves a silent (bus-off) emulator."""

    def __init__(self, host):
        self.host = host

    def send(self, msg, timeout=None):
        if not self.host.silent:
            self.host.bus.send(msg, timeout)

    def send_periodic(self, *a, **kw):
        return self.host.bus.send_periodic(*a, **kw)


class CiA402DriveNode:
    """One emulated drive (see the module docstring)."""

    @staticmethod
    def listeners(host) -> list:
        host.network = canopen.Network(host.bus)  # no connect(): the host owns the notifier
        host.network.bus = _GatedBus(host)
        ml = MessageListener(host.network)

        def gated(msg):  # a silent (bus-off) emulator hears nothing
            if not host.silent:
                ml.on_message_received(msg)
        return [gated]

    @staticmethod
    def raw_listener(host):
        """The lean receive path's handler (``host`` calls it for every data frame while
        not silent): canopen's network directly, as ``MessageListener`` would."""
        return host.network.notify

    def __init__(self, host, drive):
        self.host, self.drive = host, drive
        eds = host.cfg.path("eds") if "eds" in host.cfg.protocol else DEFAULT_EDS
        self.node = canopen.LocalNode(drive.node_id, str(eds))
        self.od = self.node.object_dictionary
        self.state = S.SWITCH_ON_DISABLED
        self.cw = 0
        self.target = 0.0          # latched target, SI (rad/s or N m)
        self._pending: bytes | None = None
        self.v_cmd = 0.0           # ramped velocity command
        self.last_master_hb: float | None = None
        self.trip_time: float | None = None
        self.trip_reason: str | None = None
        self.emcy_sent: list[int] = []
        self._refused = False
        self._rpdo_map = None
        self._tpdo_maps = None
        self._prev_nmt = "INITIALISING"
        #: (index, subindex) -> value an SDO read reports instead of the stored one
        self.report_override: dict[tuple[int, int], int] = {}
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        #: decoded parameters the cycle reads (mode, limits, mapping, cycle period), cleared
        #: after every object write (SDO server or :meth:`set_object`) and reset
        self._cache: dict[tuple[int, int], float] = {}
        store = self.node.set_data

        def set_data(*a, **kw):  # the SDO server stores through here, after _on_write
            try:
                return store(*a, **kw)
            finally:
                self._cache.clear()
        self.node.set_data = set_data

    def set_object(self, index: int, sub: int, value) -> None:
        """Write an object inside the drive (no bus frame): a test or demo changing a
        setting behind the master's back."""
        self.node.set_data(index, sub, self._var(index, sub).encode_raw(value), check_writable=False)

    # -- wiring ----------------------------------------------------------------
    def attach(self) -> None:
        net = self.host.network
        net.add_node(self.node)
        self.node.nmt.state = "PRE-OPERATIONAL"  # boot-up message, heartbeat (0x1017) starts
        net.subscribe(ids.rpdo(1, self.drive.node_id), self._on_rpdo)
        net.subscribe(ids.SYNC, self._on_sync_node)
        net.subscribe(ids.NMT, self._on_nmt)
        self._sub_master_hb()

    def _on_nmt(self, can_id, data, timestamp) -> None:
        """NMT reset node (0x81) / reset communication (0x82) for this node or all."""
        if len(data) < 2 or data[0] not in (ids.NMT_RESET_NODE, ids.NMT_RESET_COMMUNICATION) or \
                data[1] not in (0, self.drive.node_id):
            return
        with self.host.lock:
            if data[0] == ids.NMT_RESET_NODE:
                self.node.data_store.clear()  # application parameters back to the EDS defaults
                self.state = S.SWITCH_ON_DISABLED
                self.host.request_reset()
            else:
                for k in [k for k in self.node.data_store if 0x1000 <= k < 0x2000]:
                    del self.node.data_store[k]
            self.cw, self.target, self.v_cmd, self._pending = 0, 0.0, 0.0, None
            self.last_master_hb = None
            self._refused = False
            self._rpdo_map = self._tpdo_maps = None
            self._cache.clear()
        self.node.nmt.stop_heartbeat()
        if self is self.host.nodes[-1]:
            # the last node of the broadcast restarts the plant now (no heartbeat is
            # supervised yet), then every node boots up: the master waits for the boot-ups
            self.host.ensure_initialized()
            for n in self.host.nodes:
                n.node.nmt.send_command(0x81)          # INITIALISING: sends the boot-up message
                n.node.nmt.state = "PRE-OPERATIONAL"

    def detach(self) -> None:
        """Stop producing (heartbeat); used on stop and when the emulator goes bus-off."""
        self.node.nmt.stop_heartbeat()

    def _sub_master_hb(self) -> None:
        master, ms = self.consumer()
        if master:
            self.host.network.subscribe(ids.heartbeat(master), self._on_master_hb)

    def consumer(self) -> tuple[int, int]:
        """(master node id, consumer time ms) from 0x1016:1 (0, 0 if not configured)."""
        v = self._u32(ids.CONSUMER_HEARTBEAT, 1)
        return (v >> 16) & 0x7F, v & 0xFFFF

    def _var(self, index: int, sub: int = 0):
        obj = self.od[index]
        return obj if isinstance(obj, ODVariable) else obj[sub]

    def _u32(self, index: int, sub: int = 0) -> int:
        key = (index, sub)
        v = self._cache.get(key)
        if v is None:
            try:
                v = int(self._var(index, sub).decode_raw(self.node.get_data(index, sub)))
            except Exception:
                return 0
            self._cache[key] = v
        return v

    def _param(self, index: int) -> float:
        key = (index, -1)
        v = self._cache.get(key)
        if v is None:
            v = self._cache[key] = float(self.od[index].decode_raw(self.node.get_data(index, 0)))
        return v

    # -- SDO callbacks -----------------------------------------------------------
    def _on_read(self, index, subindex, od):
        fake = self.report_override.get((index, subindex))
        if fake is not None:  # fault injection: firmware reports something else
            return fake
        if index == ids.STATUSWORD:
            return self.state.statusword
        if index == ids.MODES_DISPLAY:
            return self._mode()
        if index in (ids.POSITION_ACTUAL, ids.VELOCITY_ACTUAL, ids.TORQUE_ACTUAL):
            self.host.ensure_initialized()
            pos, vel = self.host.axis_state(self.drive)
            return self._encode_feedback(pos, vel)[index]
        return None

    def _on_write(self, index, subindex, od, data):
        if index == ids.CONTROLWORD:
            self._controlword(int(od.decode_raw(data)))
        elif index == ids.CONSUMER_HEARTBEAT:
            value = int(od.decode_raw(data))
            master = (value >> 16) & 0x7F
            if master:
                self.host.network.subscribe(ids.heartbeat(master), self._on_master_hb)
        elif ids.RPDO_COMM <= index <= ids.TPDO_MAP + 0x1FF:
            self._rpdo_map = self._tpdo_maps = None  # remap on next use

    # -- heartbeat ---------------------------------------------------------------
    def _on_master_hb(self, can_id, data, timestamp) -> None:
        master, _ = self.consumer()
        if can_id == ids.heartbeat(master):
            # the frame's own time stamp: a busy emulator that handles the frame late must
            # not see a heartbeat gap that was not on the bus
            self.last_master_hb = self.host.frame_time(timestamp)

    def heartbeat_alive(self, now: float | None = None) -> bool:
        master, ms = self.consumer()
        if not master or not ms or self.last_master_hb is None:
            return False
        now = time.monotonic() if now is None else now
        return (now - self.last_master_hb) <= ms / 1e3

    def tick(self, now: float) -> None:
        """Supervision: consumer heartbeat and NMT state changes (every host tick)."""
        nmt = self.node.nmt.state
        if nmt != self._prev_nmt:
            if self._prev_nmt == "OPERATIONAL" and self.state is S.OPERATION_ENABLED:
                self._trip(f"NMT {nmt} while enabled", emcy=None)
            self._prev_nmt = nmt
        if self.state is not S.OPERATION_ENABLED or self.last_master_hb is None:
            return  # nothing supervised (500 ticks/s x 10 drives: the cheap test first)
        master, ms = self.consumer()
        if ms:
            heard = max(self.last_master_hb, self.host.stall_end)  # see DriveEmulator._ticker
            if now - heard > ms / 1e3 and not self.host.rx_backlog():
                self._trip(f"master heartbeat lost ({(now - self.last_master_hb) * 1e3:.0f} ms "
                           f"> {ms} ms)", emcy=0x8130)

    def _trip(self, reason: str, emcy: int | None) -> None:
        with self.host.lock:
            if self.state != S.OPERATION_ENABLED:
                return
            self.state = S.QUICK_STOP_ACTIVE
            self.trip_time = time.time()
            self.trip_reason = reason
            self.v_cmd = self.host.axis_state(self.drive)[1] if self.host._initialized else 0.0
        log.warning("emulated %s: quick stop: %s", self.drive.name, reason)
        if emcy is not None:
            self._emcy(emcy)

    def _emcy(self, code: int) -> None:
        self.emcy_sent.append(code)
        try:
            self.node.emcy.send(code, register=0x11 if code == 0x8130 else 0x01)
        except Exception:
            log.exception("EMCY send failed")

    def fault(self, code: int) -> None:
        """Enter FAULT with EMCY ``code`` (fault injection)."""
        with self.host.lock:
            self.state = S.FAULT
            self.trip_time = time.time()
            self.trip_reason = f"fault 0x{code:04X}"
            self.node.data_store.setdefault(ids.ERROR_CODE, {})[0] = self.od[ids.ERROR_CODE].encode_raw(code)
            self._cache.clear()
        self._emcy(code)

    # -- state machine -------------------------------------------------------------
    def _controlword(self, cw: int) -> None:
        prev, self.cw = self.cw, cw
        st = self.state
        if st == S.FAULT:
            if cw & 0x80 and not prev & 0x80:
                self.state = S.SWITCH_ON_DISABLED
            return
        if st in (S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON):
            return
        if not cw & 0x02:                                   # disable voltage
            self.state = S.SWITCH_ON_DISABLED
            return
        if not cw & 0x04:                                   # quick stop (bit 2 low)
            if st == S.OPERATION_ENABLED:
                self._trip("quick stop command", emcy=None)
            elif st != S.QUICK_STOP_ACTIVE:
                self.state = S.SWITCH_ON_DISABLED
            return
        if st == S.QUICK_STOP_ACTIVE:                       # 0x605A = 6: stay until disabled
            return
        c = cw & 0x8F
        if c == Controlword.SHUTDOWN:
            if st in (S.SWITCH_ON_DISABLED, S.SWITCHED_ON, S.OPERATION_ENABLED):
                self.state = S.READY_TO_SWITCH_ON
        elif c == Controlword.SWITCH_ON:
            if st in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED):
                self.state = S.SWITCHED_ON
        elif c == Controlword.ENABLE_OPERATION:
            if st in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON):
                self.state = S.SWITCHED_ON
                if self.heartbeat_alive():
                    self.state = S.OPERATION_ENABLED
                    self._refused = False
                    self.v_cmd = self.host.axis_state(self.drive)[1] if self.host._initialized else 0.0
                elif not self._refused:
                    self._refused = True  # one EMCY, not one per retry
                    master, ms = self.consumer()
                    why = ("consumer heartbeat not configured" if not ms
                           else f"no heartbeat from master node {master} within {ms} ms")
                    log.warning("emulated %s refuses enable: %s", self.drive.name, why)
                    self._emcy(0x8130)

    # -- PDOs --------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> PdoLayout:
        """The PDO layout the master wrote to mapping object ``map_index``."""
        out = []
        for sub in range(1, self._u32(map_index, 0) + 1):
            e = self._u32(map_index, sub)
            out.append(self._var(e >> 16, (e >> 8) & 0xFF))
        return PdoLayout(out)

    def _on_rpdo(self, can_id, data, timestamp) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        cob = self._u32(ids.RPDO_COMM, 1)
        if cob & 0x80000000 or (cob & 0x7FF) != can_id:
            return
        self._pending = bytes(data)  # synchronous RPDO: applied at the next SYNC

    def _apply_rpdo(self) -> None:
        data, self._pending = self._pending, None
        if data is None:
            return
        if self._rpdo_map is None:
            self._rpdo_map = self._mapping(ids.RPDO_MAP)
        try:
            values = self._rpdo_map.decode(data)
        except ValueError:
            return  # a short RPDO is ignored (CiA 301: length error)
        for index, val in zip(self._rpdo_map.index, values):
            if index == ids.CONTROLWORD:
                if val != self.cw:
                    self._controlword(int(val))
            elif index == ids.TARGET_VELOCITY:
                self.target = val * 2 * math.pi / self.drive.counts_per_rev
            elif index == ids.TARGET_TORQUE:
                self.target = val / 1e3 * self._param(ids.RATED_TORQUE) / 1e3

    def _on_sync_node(self, can_id, data, timestamp) -> None:
        self._apply_rpdo()
        # the last node's SYNC handler runs the plant step (one step per SYNC for all)
        if self is self.host.nodes[-1] and self.host.network is not None:
            period_us = self._u32(ids.COMM_CYCLE_PERIOD, 0)
            self.host.cycle(period_us / 1e6 if period_us else None)

    def _mode(self) -> int:
        return self._u32(ids.MODES_OF_OPERATION, 0)

    def plant_command(self, pos: float, vel: float, h: float) -> float:
        """SI command for the plant this step (drive frame). Plain floats, not numpy
        scalars: the same IEEE results at a fraction of the cost (10 drives a cycle)."""
        cpr = self.drive.counts_per_rev
        torque_mode = self._mode() == MODE_CYCLIC_SYNC_TORQUE
        vmax = self._param(ids.MAX_PROFILE_VELOCITY) * 2 * math.pi / cpr
        tmax = self._param(ids.MAX_TORQUE) / 1e3 * self._param(ids.RATED_TORQUE) / 1e3
        st = self.state
        if torque_mode:
            if st is S.OPERATION_ENABLED:
                return _clip(self.target, -tmax, tmax)
            return _clip(-BRAKE_GAIN * vel, -tmax, tmax)
        if st is S.OPERATION_ENABLED:
            acc = self._param(ids.PROFILE_ACCELERATION) * 2 * math.pi / cpr
            goal = _clip(self.target, -vmax, vmax)
        elif st is S.QUICK_STOP_ACTIVE:
            acc = self._param(ids.QUICK_STOP_DECELERATION) * 2 * math.pi / cpr
            goal = 0.0
        else:
            self.v_cmd = 0.0
            return 0.0
        self.v_cmd += _clip(goal - self.v_cmd, -acc * h, acc * h)
        return self.v_cmd

    def _encode_feedback(self, pos: float, vel: float) -> dict[int, int]:
        cpr = self.drive.counts_per_rev
        p = round(pos * cpr / (2 * math.pi))  # round half to even, as np.rint
        p = (p + 2 ** 31) % 2 ** 32 - 2 ** 31  # INTEGER32 wraps like a real encoder counter
        v = min(max(round(vel * cpr / (2 * math.pi)), -(2 ** 31)), 2 ** 31 - 1)
        return {ids.POSITION_ACTUAL: p, ids.VELOCITY_ACTUAL: v, ids.TORQUE_ACTUAL: 0}

    def publish(self, pos: float, vel: float) -> None:
        """Send TPDO1/TPDO2 per the mapping (after the plant step of this SYNC)."""
        if self.node.nmt.state != "OPERATIONAL":
            return
        plan = self._cache.get("tpdo")  # cleared with the parameters (any object write)
        if plan is None:
            if self._tpdo_maps is None:
                self._tpdo_maps = [(ids.TPDO_COMM + k, self._mapping(ids.TPDO_MAP + k)) for k in range(2)]
            plan = self._cache["tpdo"] = [
                (self._u32(com, 1) & 0x7FF, mapping, mapping.index) for com, mapping in self._tpdo_maps
                if not self._u32(com, 1) & 0x80000000 and mapping.vars]
        fb = self._encode_feedback(pos, vel)
        fb[ids.STATUSWORD] = self.state.statusword
        fb[ids.MODES_DISPLAY] = self._mode()
        get, send = fb.get, self.host.send_raw
        for cob, mapping, index in plan:
            send(cob, mapping.encode([get(i, 0) for i in index]))
