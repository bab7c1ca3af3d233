"""CANopen CiA 402 drives (``canopen``): master side, state machine, EMCY decoding.

Per drive (node id ``k``), at arm time: NMT reset node and wait for every boot-up
(``boot_timeout_ms``), then by SDO from the EDS (``[protocol] eds``, default
``hil/cia402_drive.eds``):

* 0x6060 modes of operation: 3 profile velocity (``mode = "velocity"``) or
  10 cyclic synchronous torque (``mode = "torque"``)
* 0x1006 communication cycle period = step size (µs); the emulator steps its plant by it
* 0x1017 producer heartbeat (``drive_heartbeat_ms``), supervised by the master
  (``drive_heartbeat_timeout_ms``); 0x1016:1 consumer heartbeat = master node id
  (``master_node_id``) and ``consumer_timeout_ms``: a drive that stops hearing the
  master quick-stops, and a drive that never heard it refuses to enable
* 0x608F:1 encoder increments per output revolution (``counts_per_rev``),
  0x6076 rated torque (mN m), 0x607F max profile velocity (inc/s) and 0x6072 max torque
  (per mille) from the limits: the drive clamps as a second line of defence
* RPDO1 (0x200+k, synchronous): controlword + target velocity (inc/s, INTEGER32) or
  target torque (per mille of 0x6076, INTEGER16)
* TPDO1 (0x180+k, every SYNC): statusword + position actual (inc);
  TPDO2 (0x280+k, every SYNC): velocity actual (inc/s) + torque actual (per mille)

A cycle is: RPDOs, SYNC (0x080), wait for both TPDOs of every drive. Arming uses SDO
only (no SYNC) so that an emulated plant does not advance while the drives enable.
"""
from __future__ import annotations

import enum
import logging
import math
import struct
import threading
import time
from pathlib import Path

import can
import canopen
import numpy as np

from ...errors import ConfigError, HILError
from . import ids
from .base import DriveProtocol, DriveState, Feedback, FrameReceiver

log = logging.getLogger(__name__)

DEFAULT_EDS = Path(__file__).resolve().parents[4] / "hil" / "cia402_drive.eds"
SYNC_ID = ids.SYNC
MODE_PROFILE_VELOCITY = ids.MODE_PROFILE_VELOCITY
MODE_CYCLIC_SYNC_TORQUE = ids.MODE_CYCLIC_SYNC_TORQUE
_TWO_PI = 2 * np.pi  # the numpy expression's constant (a Python float)


class PdoLayout:
    """Byte layout of one PDO: object-dictionary variables in mapping order.

    The master builds it from the objects it maps (``ids.RPDO1_*``, ``ids.TPDO1/2``), the
    emulated drive from the mapping parameters the master wrote (0x1600/0x1A00): both
    encode and decode with the same class and the EDS's data types."""

    def __init__(self, variables):
        self.vars = list(variables)
        self.index = [v.index for v in self.vars]
        self._spans = []
        off = 0
        fmt = "<"
        for v in self.vars:
            nb = len(v) // 8
            self._spans.append((off, off + nb))
            off += nb
            st = getattr(v, "STRUCT_TYPES", {}).get(getattr(v, "data_type", None))
            if fmt is not None and st is not None and st.size == nb:
                fmt += st.format.lstrip("<")
            else:
                fmt = None  # a type without a fixed struct layout: per variable (canopen)
        self.size = off
        #: one precompiled struct for the whole PDO (the cyclic path: 10-20 PDOs a cycle),
        #: the same bytes as canopen's per-variable encode_raw/decode_raw
        self._struct = struct.Struct(fmt) if fmt is not None and self.vars else None

    @classmethod
    def from_od(cls, od, indexes) -> "PdoLayout":
        return cls(od[i] for i in indexes)

    def decode(self, data) -> list[int]:
        data = bytes(data)
        if len(data) < self.size:
            raise ValueError(f"PDO of {len(data)} bytes, mapping needs {self.size}")
        if self._struct is not None:
            return list(self._struct.unpack_from(data))
        return [v.decode_raw(data[a:b]) for v, (a, b) in zip(self.vars, self._spans)]

    def encode(self, values) -> bytes:
        if self._struct is not None:
            try:
                return self._struct.pack(*(int(x) for x in values))
            except struct.error as e:
                raise ValueError(f"PDO value out of range for its mapping: {e}") from None
        return b"".join(v.encode_raw(int(x)) for v, x in zip(self.vars, values))


class CiA402State(enum.Enum):
    """CiA 402 power state machine states, decoded from the statusword."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"

    @classmethod
    def from_statusword(cls, sw: int) -> "CiA402State":
        if sw & 0x4F == 0x00:
            return cls.NOT_READY_TO_SWITCH_ON
        if sw & 0x4F == 0x40:
            return cls.SWITCH_ON_DISABLED
        if sw & 0x6F == 0x21:
            return cls.READY_TO_SWITCH_ON
        if sw & 0x6F == 0x23:
            return cls.SWITCHED_ON
        if sw & 0x6F == 0x27:
            return cls.OPERATION_ENABLED
        if sw & 0x6F == 0x07:
            return cls.QUICK_STOP_ACTIVE
        if sw & 0x4F == 0x0F:
            return cls.FAULT_REACTION_ACTIVE
        if sw & 0x4F == 0x08:
            return cls.FAULT
        return cls.NOT_READY_TO_SWITCH_ON

    @property
    def statusword(self) -> int:
        """The statusword bits 0-6 a drive reports in this state (bit 9 'remote' added)."""
        return self._sw  # set once below: the emulator asks 20 times a cycle

    @property
    def neutral(self) -> DriveState:
        return {CiA402State.OPERATION_ENABLED: DriveState.ENABLED,
                CiA402State.SWITCHED_ON: DriveState.READY,
                CiA402State.READY_TO_SWITCH_ON: DriveState.READY,
                CiA402State.SWITCH_ON_DISABLED: DriveState.DISABLED,
                CiA402State.NOT_READY_TO_SWITCH_ON: DriveState.DISABLED,
                CiA402State.QUICK_STOP_ACTIVE: DriveState.QUICK_STOP,
                CiA402State.FAULT_REACTION_ACTIVE: DriveState.FAULT,
                CiA402State.FAULT: DriveState.FAULT}[self]


for _st, _bits in ((CiA402State.NOT_READY_TO_SWITCH_ON, 0x00), (CiA402State.SWITCH_ON_DISABLED, 0x40),
                   (CiA402State.READY_TO_SWITCH_ON, 0x21), (CiA402State.SWITCHED_ON, 0x23),
                   (CiA402State.OPERATION_ENABLED, 0x27), (CiA402State.QUICK_STOP_ACTIVE, 0x07),
                   (CiA402State.FAULT_REACTION_ACTIVE, 0x0F), (CiA402State.FAULT, 0x08)):
    _st._sw = _bits | 0x0200
del _st, _bits

_NEUTRAL: dict[int, DriveState] = {}


def _neutral_of(statusword: int) -> DriveState:
    """``CiA402State.from_statusword(sw).neutral``, memoised (the cyclic path)."""
    v = _NEUTRAL.get(statusword)
    if v is None:
        v = _NEUTRAL[statusword] = CiA402State.from_statusword(statusword).neutral
    return v


class Controlword(enum.IntEnum):
    """CiA 402 controlword commands (bits 0-3, 7)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


#: EMCY error codes (CiA 301 / CiA 402) the emulator uses, with their meaning
EMCY_CODES = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x3210: "DC link over-voltage",
    0x4310: "drive over-temperature",
    0x5441: "drive enable input inactive",
    0x7305: "incremental sensor 1 fault",
    0x8130: "life guard / heartbeat error",
    0x8140: "recovered from bus-off",
    0x8611: "following error",
    0xFF00: "manufacturer specific",
}


def describe_emcy(code: int) -> str:
    if code in EMCY_CODES:
        return EMCY_CODES[code]
    return {0x1: "generic", 0x2: "current", 0x3: "voltage", 0x4: "temperature", 0x5: "hardware",
            0x6: "software", 0x7: "additional modules", 0x8: "monitoring / communication",
            0x9: "external", 0xF: "additional functions"}.get(code >> 12, "unknown") + " error"


class CiA402Protocol(DriveProtocol):
    """CiA 402 master over ``canopen`` (see the module docstring)."""

    name = "cia402"
    EMULATOR = "mm_cosim.hil.emulator.cia402:CiA402DriveNode"
    KEYS = ("eds", "master_node_id", "heartbeat_period_ms", "consumer_timeout_ms",
            "drive_heartbeat_ms", "drive_heartbeat_timeout_ms", "sdo_timeout_ms", "boot_timeout_ms")

    def __init__(self, cfg, bus, *, period_s, limits=None, **kw):
        super().__init__(cfg, bus, period_s=period_s, **kw)
        p = cfg.protocol
        self.eds = cfg.path("eds") if "eds" in p else DEFAULT_EDS
        self.master_id = int(p.get("master_node_id", 127))
        if not 1 <= self.master_id <= 127 or self.master_id in self.node_ids:
            raise ConfigError(f"master_node_id must be 1..127 and not a drive id, got {self.master_id}",
                              source=cfg.source, element="[protocol] master_node_id")
        self.hb_period = float(p.get("heartbeat_period_ms", 10)) / 1e3
        self.consumer_ms = int(p.get("consumer_timeout_ms", 50))
        self.drive_hb_ms = int(p.get("drive_heartbeat_ms", 10))
        self.drive_hb_timeout = float(p.get("drive_heartbeat_timeout_ms", 5 * self.drive_hb_ms)) / 1e3
        self.sdo_timeout = float(p.get("sdo_timeout_ms", 300)) / 1e3
        self.boot_timeout = float(p.get("boot_timeout_ms", 5000)) / 1e3
        self._booted = np.zeros(len(self.drives), dtype=bool)
        if self.consumer_ms <= 0 or self.hb_period <= 0 or self.hb_period * 1e3 >= self.consumer_ms:
            raise ConfigError("need 0 < heartbeat_period_ms < consumer_timeout_ms "
                              f"(got {self.hb_period * 1e3:g}, {self.consumer_ms})",
                              source=cfg.source, element="[protocol] consumer_timeout_ms")
        self.limits = limits
        self.velocity_mode = cfg.mode == "velocity"
        self._cpr = np.array([d.counts_per_rev for d in self.drives], dtype=float)
        self._rated = np.array([d.rated_torque for d in self.drives], dtype=float)
        self._cpr_f = self._cpr.tolist()
        self._rated_f = self._rated.tolist()
        self._no_rx = [False] * (2 * self.n)
        self._index = {nid: i for i, nid in enumerate(self.node_ids)}
        self._rpdo_ids = [ids.rpdo(1, k) for k in self.node_ids]
        self._receiver: FrameReceiver | None = None
        self._side = None  # the loop's own reader of the bus (uds link), see _trigger_and_wait
        self._side_lock = threading.Lock()
        self._out: list[tuple[int, bytes]] = []  # RPDOs of the cycle, sent with the SYNC
        self._known: set[int] = set()
        for k in self.node_ids:
            self._known |= {ids.tpdo(1, k), ids.tpdo(2, k), ids.sdo_tx(k), ids.heartbeat(k), ids.emcy(k)}
        # bus supervision: what this master sends, what its drives' frames must look like
        self.owned = {ids.NMT: "NMT", ids.SYNC: "SYNC",
                      ids.heartbeat(self.master_id): f"heartbeat of master node {self.master_id}"}
        for k in self.node_ids:
            for n in range(1, 5):
                self.owned[ids.rpdo(n, k)] = f"RPDO{n} of {self.drive_label(k)}"
            self.owned[ids.sdo_rx(k)] = f"SDO request to {self.drive_label(k)}"
            self.expected_dlc[ids.emcy(k)] = 8
            self.expected_dlc[ids.heartbeat(k)] = 1
            # TPDO lengths from the mapping (set once the EDS is read, see _open)
        self._cw = int(Controlword.SHUTDOWN)
        self._cond = threading.Condition()
        # the receive path's state as plain Python lists (a numpy element access costs
        # more than the rest of a frame's handling): TPDO k of drive i seen -> _rx[2 i + k]
        self._rx = [False] * (2 * self.n)
        self._nrx = 0  # how many entries of _rx are set (no reduction per frame)
        self._sw = [0] * self.n
        self._pos = [0.0] * self.n
        self._vel = [0.0] * self.n
        self._trq = [0.0] * self.n
        self._slot = {}  # TPDO cob-id -> drive index
        self._hb_seen = np.full(self.n, np.nan)  # perf_counter of the last drive heartbeat
        self._hb_state = np.zeros(self.n, dtype=np.int64)
        self.network: canopen.Network | None = None
        self.nodes: list[canopen.RemoteNode] = []
        self._nmt_started = False
        self._watch_list: list[tuple[int, int, int, int]] = []  # (drive, index, sub, value)
        self._watch_i = 0
        self._watch_pending: tuple[int, int, int, int] | None = None

    # -- ids -----------------------------------------------------------------
    def is_known_id(self, arbitration_id: int) -> bool:
        return arbitration_id in self._known

    def heartbeat_period_s(self) -> float:
        return self.hb_period

    def _heartbeat_message(self) -> can.Message:
        return can.Message(arbitration_id=ids.heartbeat(self.master_id), data=[ids.HEARTBEAT_OPERATIONAL],
                           is_extended_id=False)

    # -- hooks ---------------------------------------------------------------
    def frame_name(self, arbitration_id: int) -> str:
        k = ids.node_of(arbitration_id)
        kind = {ids.emcy(k): "EMCY", ids.tpdo(1, k): "TPDO1", ids.tpdo(2, k): "TPDO2",
                ids.heartbeat(k): "heartbeat", ids.sdo_tx(k): "SDO response"}.get(arbitration_id, "frame")
        return f"{kind} of {self.drive_label(k)}"

    def _open(self) -> None:
        self.network = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.1
        # no canopen Notifier (connect()): the lean receive thread feeds canopen's
        # network (SDO, EMCY, heartbeats) and decodes the TPDOs itself (_fast)
        self.network.bus = self.bus
        self._fast: dict = {}
        od_cache = None
        for d in self.drives:
            try:
                node = canopen.RemoteNode(d.node_id, str(self.eds))
            except Exception as e:
                raise ConfigError(f"cannot read EDS: {e}", source=str(self.eds)) from e
            node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
            node.sdo.MAX_RETRIES = 1  # canopen counts attempts: 0 would retry forever
            self.network.add_node(node)
            node.emcy.add_callback(self._make_emcy_cb(d.node_id))
            self.network.subscribe(ids.heartbeat(d.node_id), self._on_heartbeat)
            self.network.subscribe(ids.tpdo(1, d.node_id), self._on_tpdo1)
            self.network.subscribe(ids.tpdo(2, d.node_id), self._on_tpdo2)
            self.network.subscribe(ids.sdo_tx(d.node_id), self._on_watch_answer)
            self.nodes.append(node)
        del od_cache
        od = self.nodes[0].object_dictionary
        self._rpdo = PdoLayout.from_od(od, ids.RPDO1_VELOCITY if self.velocity_mode else ids.RPDO1_TORQUE)
        self._tpdo1 = PdoLayout.from_od(od, ids.TPDO1)
        self._tpdo2 = PdoLayout.from_od(od, ids.TPDO2)
        for k in self.node_ids:
            self.expected_dlc[ids.tpdo(1, k)] = self._tpdo1.size
            self.expected_dlc[ids.tpdo(2, k)] = self._tpdo2.size
            self._fast[ids.tpdo(1, k)] = self._on_tpdo1
            self._fast[ids.tpdo(2, k)] = self._on_tpdo2
            self._slot[ids.tpdo(1, k)] = self._slot[ids.tpdo(2, k)] = self._index[k]
        self._receiver = FrameReceiver(self.bus, self._deliver, self._on_bus_failure,
                                       timeout=self.network.NOTIFIER_CYCLE)
        self._side = self.bus.side_reader()
        if self._side is not None:
            self._receiver.notify_holder = self._side.wakeup
            self._receiver.quiet = self._loop_reads
        self._receiver.start()

    def _loop_reads(self) -> bool:
        """True while armed and cycling (a cycle running, or the last one ended less than
        two periods / 20 ms ago): the control loop reads every frame in its cycles."""
        if not self.armed or self._side is None:
            return False
        return self._in_cycle or time.perf_counter() - self._cycle_end < max(2 * self.period_s, 0.02)

    def _deliver(self, can_id: int, data: bytes, timestamp: float) -> None:
        """Receive thread: a screened frame to its handler (TPDOs directly, the rest
        through canopen's network: SDO responses, EMCY, heartbeats)."""
        h = self._fast.get(can_id)
        if h is not None:
            h(can_id, data, timestamp)
        else:
            self.network.notify(can_id, data, timestamp)

    def _on_bus_failure(self, e: Exception) -> None:
        self.latch_fault(f"CAN bus failure on {self.cfg.bus.get('channel')}: {e}")

    def _make_emcy_cb(self, node_id: int):
        def cb(err):
            if err.code == 0:
                return
            text = describe_emcy(err.code)
            self.emcy_log.append((node_id, err.code, text))
            self.latch_fault(f"EMCY from {self.drive_label(node_id)}: code 0x{err.code:04X} "
                             f"({text}), error register 0x{err.register:02X}")
        return cb

    def _on_heartbeat(self, can_id, data, timestamp) -> None:
        i = self._index.get(ids.node_of(can_id))
        if i is not None and data and data[0] == ids.HEARTBEAT_BOOTUP:  # boot-up message
            self._booted[i] = True
        elif i is not None and data:
            self._hb_seen[i] = time.perf_counter()
            self._hb_state[i] = data[0]

    def _on_tpdo1(self, can_id, data, timestamp) -> None:
        i = self._slot[can_id]
        self._sw[i], self._pos[i] = self._tpdo1.decode(data)
        self._mark(2 * i)

    def _on_tpdo2(self, can_id, data, timestamp) -> None:
        i = self._slot[can_id]
        self._vel[i], self._trq[i] = self._tpdo2.decode(data)
        self._mark(2 * i + 1)

    def _mark(self, j: int) -> None:
        with self._cond:
            rx = self._rx
            if not rx[j]:
                rx[j] = True
                self._nrx += 1
                if self._nrx == 2 * self.n:
                    self._cond.notify_all()

    def _answered(self) -> list[bool]:
        """Per drive: both TPDOs of the current exchange seen."""
        rx = self._rx
        return [rx[2 * i] and rx[2 * i + 1] for i in range(self.n)]

    def _sdo_write(self, node, index, sub, value) -> None:
        try:
            var = node.sdo[index] if sub is None else node.sdo[index][sub]
            var.raw = value
        except canopen.SdoCommunicationError as e:
            raise HILError(f"{self.drive_label(node.id)} does not answer SDO "
                           f"(write 0x{index:04X}): {e}") from e
        except canopen.SdoAbortedError as e:
            raise HILError(f"{self.drive_label(node.id)} rejected SDO write 0x{index:04X}"
                           f"{'' if sub is None else f':{sub}'} = {value}: {e}") from e

    def _configure(self) -> None:
        lim = self.limits
        # reset node: drives restart from their EDS defaults and boot up pre-operational
        self._booted = np.zeros(self.n, dtype=bool)
        self.network.nmt.send_command(ids.NMT_RESET_NODE)
        t_end = time.perf_counter() + self.boot_timeout
        while not self._booted.all() and time.perf_counter() < t_end:
            time.sleep(0.002)
        if not self._booted.all():
            raise HILError("no boot-up after NMT reset within "
                           f"{self.boot_timeout:.1f} s from " + ", ".join(
                               self.drive_label(k) for k, b in zip(self.node_ids, self._booted) if not b))
        self._written = []
        for i, (d, node) in enumerate(zip(self.drives, self.nodes)):
            for index, sub, value in self.settings(i):
                self._sdo_write(node, index, sub, value)
            rp = node.rpdo[1]
            rp.clear()
            rp.cob_id = rp.predefined_cob_id
            for o in self._rpdo.index:
                rp.add_variable(o)
            rp.trans_type = 1
            rp.enabled = True
            tp1, tp2 = node.tpdo[1], node.tpdo[2]
            for tp, objs in ((tp1, ids.TPDO1), (tp2, ids.TPDO2)):
                tp.clear()
                tp.cob_id = tp.predefined_cob_id
                for o in objs:
                    tp.add_variable(o)
                tp.trans_type = 1
                tp.enabled = True
            try:
                rp.save()
                tp1.save()
                tp2.save()
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                raise HILError(f"{self.drive_label(d.node_id)}: PDO mapping failed: {e}") from e
            # save() subscribes canopen's own PDO decoding (a lock, a condition and a callback
            # per frame, 20 frames a cycle): this protocol decodes the PDOs itself
            for pm in (rp, tp1, tp2):
                try:
                    self.network.unsubscribe(pm.cob_id, pm.on_message)
                except (KeyError, ValueError):
                    pass
        # the drives' own heartbeats must be seen before arming
        t_end = time.perf_counter() + max(0.2, 5 * self.drive_hb_ms / 1e3)
        while np.isnan(self._hb_seen).any() and time.perf_counter() < t_end:
            time.sleep(0.002)
        missing = [self.drive_label(n) for n, s in zip(self.node_ids, self._hb_seen) if np.isnan(s)]
        if missing:
            raise HILError("no heartbeat from " + ", ".join(missing))

    def settings(self, i: int) -> list[tuple[int, int | None, int]]:
        """(index, subindex, value) written to drive ``i`` at arm (and read back)."""
        d, lim = self.drives[i], self.limits
        out = [(ids.CONTROLWORD, None, int(Controlword.DISABLE_VOLTAGE)),
               (ids.MODES_OF_OPERATION, None,
                MODE_PROFILE_VELOCITY if self.velocity_mode else MODE_CYCLIC_SYNC_TORQUE),
               (ids.COMM_CYCLE_PERIOD, None, int(round(self.period_s * 1e6))),
               (ids.POSITION_ENCODER_RESOLUTION, 1, int(d.counts_per_rev)),
               (ids.RATED_TORQUE, None, int(round(d.rated_torque * 1e3)))]
        if lim is not None and np.isfinite(lim.speed[i]):
            out.append((ids.MAX_PROFILE_VELOCITY, None, int(lim.speed[i] * d.counts_per_rev / (2 * np.pi))))
        if lim is not None and np.isfinite(lim.torque[i]):
            out.append((ids.MAX_TORQUE, None, int(min(65535, round(lim.torque[i] / d.rated_torque * 1e3)))))
        # consumer heartbeat: master node id in bits 16-23, time (ms) in bits 0-15
        out.append((ids.CONSUMER_HEARTBEAT, 1, (self.master_id << 16) | self.consumer_ms))
        out.append((ids.PRODUCER_HEARTBEAT, None, self.drive_hb_ms))
        return out

    #: objects whose read-back must equal what was written (the controlword is not a setting)
    VERIFIED = (ids.MODES_OF_OPERATION, ids.COMM_CYCLE_PERIOD, ids.POSITION_ENCODER_RESOLUTION,
                ids.RATED_TORQUE, ids.MAX_PROFILE_VELOCITY, ids.MAX_TORQUE, ids.CONSUMER_HEARTBEAT,
                ids.PRODUCER_HEARTBEAT)

    def read_back(self) -> list[str]:
        """Read every verified setting back by SDO (mode through 0x6061 modes display);
        returns the differences, each naming drive, object, written and read value."""
        bad = []
        for i, node in enumerate(self.nodes):
            for index, sub, value in self.settings(i):
                if index not in self.VERIFIED:
                    continue
                rd = ids.MODES_DISPLAY if index == ids.MODES_OF_OPERATION else index
                try:
                    var = node.sdo[rd] if sub is None else node.sdo[rd][sub]
                    got = var.raw
                except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                    bad.append(f"{self.drive_label(node.id)}: read 0x{rd:04X} failed: {e}")
                    continue
                if got != value:
                    bad.append(f"{self.drive_label(node.id)}: 0x{rd:04X}{'' if sub is None else f':{sub}'} "
                               f"reads {got}, wrote {value}")
        return bad

    def _verify(self) -> None:
        bad = self.read_back()
        if bad:
            raise HILError("drive settings differ from what was written: " + "; ".join(bad))
        self._watch_list = [(i, ids.MODES_DISPLAY if index == ids.MODES_OF_OPERATION else index,
                             sub or 0, value)
                            for i in range(self.n) for index, sub, value in self.settings(i)
                            if index in self.VERIFIED]
        self._watch_i = 0
        self._watch_pending = None

    def _watch_settings(self) -> None:
        if not self._watch_list:
            return
        item = self._watch_list[self._watch_i % len(self._watch_list)]
        self._watch_i += 1
        i, index, sub, _ = item
        self._watch_pending = item
        # expedited upload request (CiA 301): 0x40, index (LE), subindex, 4 reserved bytes
        self.bus.send(can.Message(arbitration_id=ids.sdo_rx(self.node_ids[i]), is_extended_id=False,
                                  data=bytes((0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0))))

    def _on_watch_answer(self, can_id, data, timestamp) -> None:
        """Receive thread: the answer to :meth:`_watch_settings` (canopen's own SDO client
        sees it too and drops it as stale before its next request)."""
        item = self._watch_pending
        if item is None or len(data) < 8:
            return
        i, index, sub, value = item
        if ids.node_of(can_id) != self.node_ids[i] or data[1] | (data[2] << 8) != index or data[3] != sub:
            return
        self._watch_pending = None
        label = f"{self.drive_label(self.node_ids[i])}: 0x{index:04X}{f':{sub}' if sub else ''}"
        cmd = data[0]
        if cmd == 0x80:
            code = int.from_bytes(bytes(data[4:8]), "little")
            self.latch_fault(f"drive setting re-read during the run failed: {label} aborted "
                             f"(code 0x{code:08X})")
            return
        if cmd & 0xE2 != 0x42:  # not an expedited upload response: nothing to compare
            return
        var = self.nodes[i].object_dictionary[index]
        if sub or isinstance(var, (canopen.objectdictionary.ODRecord, canopen.objectdictionary.ODArray)):
            var = var[sub]
        n = 4 - ((cmd >> 2) & 3) if cmd & 1 else max(1, min(4, len(var) // 8))
        try:
            got = var.decode_raw(bytes(data[4:4 + n]))
        except Exception:  # noqa: BLE001 - a malformed answer is a difference too
            got = bytes(data[4:4 + n]).hex()
        if got != value:
            self.latch_fault(f"drive setting changed during the run: {label} reads {got}, wrote {value} "
                             "(another node or tool changed it; its frame may have been missed)")

    def stop_frames(self) -> list[can.Message]:
        out = []
        zero = [0] * (len(self._rpdo.index) - 1)
        for cw in (Controlword.QUICK_STOP, Controlword.DISABLE_VOLTAGE):
            for k in self.node_ids:
                out.append(can.Message(arbitration_id=ids.rpdo(1, k), is_extended_id=False,
                                       data=self._rpdo.encode([int(cw)] + zero)))
            out.append(can.Message(arbitration_id=ids.SYNC, data=b"", is_extended_id=False))
        return out

    def _enable(self) -> None:
        self.network.nmt.state = "OPERATIONAL"  # broadcast NMT start
        self._nmt_started = True
        for cw in (Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION):
            for node in self.nodes:
                self._sdo_write(node, ids.CONTROLWORD, None, int(cw))
        self._cw = int(Controlword.ENABLE_OPERATION)

    def _poll_states(self) -> list[DriveState]:
        out = []
        for node in self.nodes:
            try:
                sw = node.sdo[ids.STATUSWORD].raw
                out.append(CiA402State.from_statusword(sw).neutral)
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError):
                out.append(DriveState.UNKNOWN)
        return out

    def _set_period(self, period_s: float) -> None:
        for node in self.nodes:
            self._sdo_write(node, ids.COMM_CYCLE_PERIOD, None, int(round(period_s * 1e6)))

    def _read_feedback(self) -> Feedback:
        sw, pos, vel = [], [], []
        for node in self.nodes:
            try:
                sw.append(node.sdo[ids.STATUSWORD].raw)
                pos.append(node.sdo[ids.POSITION_ACTUAL].raw)
                vel.append(node.sdo[ids.VELOCITY_ACTUAL].raw)
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                raise HILError(f"{self.drive_label(node.id)}: encoder read failed: {e}") from e
        states = np.array([CiA402State.from_statusword(s).neutral for s in sw], dtype=float)
        return Feedback(position=np.array(pos, float) * 2 * np.pi / self._cpr,
                        velocity=np.array(vel, float) * 2 * np.pi / self._cpr,
                        torque=np.zeros(self.n), state=states)

    def _write(self, targets: np.ndarray) -> None:
        # plain floats, the same IEEE operations as numpy's rint(t * cpr / 2pi) and clip
        # (round() rounds half to even like rint; clipping first to integer bounds is the
        # same); 10 drives: a fraction of the cost of 4 small-array ufunc calls
        if self.velocity_mode:
            lo, hi = -(2 ** 31), 2 ** 31 - 1
            scaled = [t * c / _TWO_PI for t, c in zip(targets.tolist(), self._cpr_f)]
        else:
            lo, hi = -(2 ** 15), 2 ** 15 - 1
            scaled = [t / r * 1e3 for t, r in zip(targets.tolist(), self._rated_f)]
        counts = [round(lo if x < lo else hi if x > hi else x) for x in scaled]
        with self._cond:
            self._rx[:] = self._no_rx
            self._nrx = 0
        enc, cw = self._rpdo.encode, self._cw
        # sent with the SYNC as one burst (_trigger_and_wait): the drives act on SYNC only
        self._out = [(cob, enc((cw, c))) for cob, c in zip(self._rpdo_ids, counts)]

    def _send_cycle(self) -> None:
        """The cycle's RPDOs (from ``_write``) and the SYNC, in this order, as one burst."""
        out, self._out = self._out, []
        out.append((ids.SYNC, b""))
        self.bus.send_raw_many(out)

    #: on the lean path, once the first feedback frames of a cycle arrived: wait this long
    #: before draining the rest (s; 0: a wake-up per frame). Each wake-up of a thread cost
    #: ~20-50 us of CPU on the test machine; the emulator's 20 TPDOs come within ~0.1 ms
    COALESCE_S = 60e-6
    #: ... only while at least this many frames are still expected: a short burst (4 drives)
    #: arrives within a few us, and the timer wake-up would only add latency (measured: 4
    #: drives +50-75 us bus round trip, 10 drives the same round trip and 30-50 us less CPU)
    COALESCE_MIN_FRAMES = 10

    def _trigger_and_wait(self, timeout: float) -> list[int]:
        side = self._side
        if side is not None and self._receiver is not None and self._side_lock.acquire(blocking=False):
            # the lean path (uds link): this thread reads its cycle's TPDOs itself while
            # the receive thread is held -- no thread hand-off per frame; every frame still
            # goes through the tap's screening and the same handlers (_deliver)
            rcv = self._receiver
            rcv.hold()
            try:
                self._send_cycle()
                want = 2 * self.n
                t_end = time.perf_counter() + timeout
                recv, deliver = self.bus.recv_frames, self._deliver
                coalesce = self.COALESCE_S
                while self._nrx < want:
                    left = t_end - time.perf_counter()
                    if left <= 0:
                        break
                    got = self._nrx
                    if 0 < got and coalesce and want - got >= self.COALESCE_MIN_FRAMES:
                        # the drives' answers are on their way (a burst of frames): one
                        # short sleep, then one drain, instead of a wake-up per frame
                        time.sleep(min(coalesce, left))
                    for arb, data, ts in recv(left, side):
                        try:
                            deliver(arb, data, ts)
                        except Exception:  # noqa: BLE001 - as in the receive thread
                            log.exception("handler of frame 0x%X failed", arb)
                    if rcv.exception is not None:
                        break  # the bus failed (latched)
            except (can.CanError, OSError) as e:
                self._on_bus_failure(e)
            finally:
                rcv.release()
                self._side_lock.release()
        else:
            self._send_cycle()
            with self._cond:
                self._cond.wait_for(lambda: self._nrx == 2 * self.n, timeout)
        if self._nrx == 2 * self.n:
            return []
        return [k for k, r in zip(self.node_ids, self._answered()) if not r]

    def _feedback(self) -> Feedback:
        # plain floats: the same operations, in the same order, as the numpy expressions
        # pos * 2 * pi / cpr and trq * rated / 1e3 on float64 arrays
        pi, cpr = math.pi, self._cpr_f
        return Feedback(position=np.array([p * 2 * pi / c for p, c in zip(self._pos, cpr)]),
                        velocity=np.array([v * 2 * pi / c for v, c in zip(self._vel, cpr)]),
                        torque=np.array([t * r / 1e3 for t, r in zip(self._trq, self._rated_f)]),
                        state=np.array([_neutral_of(int(s)) for s in self._sw], dtype=float))

    def statewords(self) -> list[CiA402State]:
        return [CiA402State.from_statusword(int(s)) for s in self._sw]

    def _check_heartbeats(self) -> None:
        now = time.perf_counter()
        age = now - self._hb_seen
        for nid, a in zip(self.node_ids, age):
            if not a <= self.drive_hb_timeout:
                self.latch_fault(f"heartbeat of {self.drive_label(nid)} lost "
                                 f"(last seen {a * 1e3:.0f} ms ago, timeout "
                                 f"{self.drive_hb_timeout * 1e3:.0f} ms)")

    def _exchange(self, cw: int) -> None:
        self._cw = cw
        self._write(np.zeros(self.n))
        self._trigger_and_wait(max(0.05, self.cfg.feedback_timeout_s))

    def _quick_stop(self) -> None:
        if not self._nmt_started:
            return
        self._exchange(int(Controlword.QUICK_STOP))

    def _disable(self) -> None:
        if not self._nmt_started:
            return
        # confirmed by the statuswords of the same exchange; a few retries on a slow bus
        ok = (CiA402State.SWITCH_ON_DISABLED, CiA402State.FAULT, CiA402State.NOT_READY_TO_SWITCH_ON)
        for attempt in range(3):
            self._exchange(int(Controlword.DISABLE_VOLTAGE))
            bad = [self.drive_label(k) for k, r, st in zip(self.node_ids, self._answered(),
                                                           self.statewords()) if not r or st not in ok]
            if not bad:
                break
        else:
            log.error("drives not confirmed disabled: %s", ", ".join(bad))
            self.disabled_confirmed = False
        if self.disabled_confirmed is None:
            self.disabled_confirmed = True
        try:
            # reset communication: the drives forget this session's consumer heartbeat and
            # PDO mapping, so a process spoofing the master's heartbeat later cannot
            # enable them without the full arming sequence
            self.network.nmt.send_command(ids.NMT_RESET_COMMUNICATION)
        except Exception:
            pass

    @classmethod
    def estop(cls, cfg, bus) -> dict[int, str]:
        """Quick stop (controlword by SDO) to every drive (``mm-cosim hil CONFIG --estop``)."""
        eds = cfg.path("eds") if "eds" in cfg.protocol else DEFAULT_EDS
        return estop(bus, [d.node_id for d in cfg.drives], eds)

    def _close(self) -> None:
        if self._receiver is not None:
            self._receiver.stop(0.5)
            self._receiver = None
        if self._side is not None:
            self._side.close()
            self._side = None
        if self.network is not None:
            if self.network.notifier is not None:
                self.network.notifier.stop(0.5)
            self.network.bus = None
            self.network = None


def estop(bus: can.BusABC, node_ids, eds: Path | str = DEFAULT_EDS, timeout_s: float = 0.1) -> dict[int, str]:
    """Send quick stop (controlword 0x0002, SDO) to every node; return node -> outcome.

    Used by ``mm-cosim hil --estop``: works from a second process while a session runs.
    """
    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.1
    net.connect()
    out: dict[int, str] = {}
    try:
        for k in node_ids:
            node = canopen.RemoteNode(int(k), str(eds))
            node.sdo.RESPONSE_TIMEOUT = timeout_s
            node.sdo.MAX_RETRIES = 1  # canopen counts attempts: 0 would retry forever
            net.add_node(node)
            # a few attempts: during a session the master's own read-back answers share the
            # drive's SDO response id, and one may arrive while this client waits
            for attempt in range(3):
                try:
                    node.sdo[ids.CONTROLWORD].raw = int(Controlword.QUICK_STOP)
                    out[k] = "quick stop"
                    break
                except Exception as e:
                    out[k] = f"no answer ({e})"
    finally:
        net.notifier.stop(0.5)
        net.bus = None
    return out
