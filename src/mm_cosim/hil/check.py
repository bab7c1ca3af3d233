"""``mm-cosim hil CONFIG --check``: bring-up check of a bench; moves nothing.

Finds the configured drives on the bus and lists found / configured / unexpected nodes:

* CiA 402: NMT state from each drive's heartbeat and the identity object 0x1018
  (vendor, product, revision, serial) by SDO; then the arm-time settings (mode, cycle
  period, encoder resolution, rated torque, 0x607F/0x6072 limits, heartbeats) are
  written and read back, and the drives are left pre-operational and disabled (NMT
  reset communication). No NMT start, no enable, no SYNC.
* ODrive: heartbeats (axis state, axis error) and Get_Version; the command watchdog
  is written and read back (RxSdo/TxSdo); every axis stays IDLE.

Then the bus round trip (an SDO read of the statusword / an encoder-estimate request,
``n`` times) and frames from ids the config does not expect (unexpected nodes) or on ids
the master owns (a second master). Exit 0 only when the bench matches the config.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import HILError
from .config import HILConfig, open_bus


@dataclass
class CheckReport:
    found: dict[int, str] = field(default_factory=dict)        # node -> description
    missing: list[int] = field(default_factory=list)
    unexpected: dict[int, int] = field(default_factory=dict)   # node id -> frames
    settings: list[str] = field(default_factory=list)          # differences / failures
    foreign: list[str] = field(default_factory=list)
    round_trip_s: list[float] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.settings or self.foreign)

    def lines(self, cfg: HILConfig) -> list[str]:
        out = [f"bench check of {cfg.source}: {cfg.protocol_name}, {len(cfg.drives)} drives configured, "
               f"bus {cfg.bus.get('interface')} {cfg.bus.get('channel')}"]
        for d in cfg.drives:
            st = self.found.get(d.node_id)
            out.append(f"  node {d.node_id:3d} {d.name:10s} {'found   ' + st if st else 'MISSING'}")
        for k, n in sorted(self.unexpected.items()):
            out.append(f"  node {k:3d} UNEXPECTED (not in the config): {n} frames")
        out.append(f"found {len(self.found)} of {len(cfg.drives)} configured, {len(self.unexpected)} unexpected")
        if self.settings:
            out.append("settings written and read back: DIFFERENCES")
            out += [f"  {s}" for s in self.settings]
        elif self.found and not self.missing:
            out.append("settings written and read back: all equal")
        for f in self.foreign:
            out.append(f"  FOREIGN: {f}")
        if self.round_trip_s:
            rt = np.asarray(self.round_trip_s) * 1e3
            out.append(f"bus round trip: p50 {np.percentile(rt, 50):.3f} ms, p99 {np.percentile(rt, 99):.3f} ms, "
                       f"max {rt.max():.3f} ms ({rt.size} exchanges)")
        out += self.notes
        out.append("bench matches the config" if self.ok else "bench does NOT match the config")
        return out


def check(cfg: HILConfig, *, bus=None, listen_s: float = 0.5, n_round_trips: int = 50,
          period_s: float = 0.01) -> CheckReport:
    """Run the bring-up check (module docstring); ``bus`` defaults to ``[bus]``."""
    from .adapter import HILParticipant

    own = bus is None
    bus = open_bus(cfg) if own else bus
    part = HILParticipant(cfg, bus=bus, period_s=period_s, signals=False, master_heartbeat=False)
    rep = CheckReport()
    try:
        part.instantiate()
        proto = part.proto
        time.sleep(listen_s)  # passive: heartbeats, anything else already on the bus
        if cfg.protocol_name == "cia402":
            _check_cia402(proto, rep, n_round_trips)
        elif cfg.protocol_name == "odrive":
            _check_odrive(proto, rep, n_round_trips)
        else:
            rep.notes.append(f"protocol {cfg.protocol_name}: only unexpected/foreign traffic is checked")
        for arb, n in proto.bus.unknown_ids.items():
            k = arb & 0x7F if cfg.protocol_name == "cia402" else arb >> 5
            if k not in proto.node_ids:
                rep.unexpected[k] = rep.unexpected.get(k, 0) + n
        rep.foreign = list(dict.fromkeys(proto.foreign_frames))
    finally:
        try:
            if part.proto is not None:
                part.proto._stopped = True  # nothing was enabled: no stop sequence
                part.proto.shutdown()
        finally:
            part._terminated = True
            part.free()
            if own:
                bus.shutdown()
    return rep


def _check_cia402(proto, rep: CheckReport, n: int) -> None:
    import canopen

    from .protocols import ids
    from .protocols.cia402 import CiA402State

    nmt_names = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
    # every node announces itself with a boot-up message (application settings and power
    # state untouched): configured nodes are found, the others show up as unexpected
    proto.network.nmt.send_command(ids.NMT_RESET_COMMUNICATION)
    time.sleep(0.3)
    info = {}
    for k, node in zip(proto.node_ids, proto.nodes):
        try:
            ident = [node.sdo[ids.IDENTITY][s].raw for s in (1, 2, 3, 4)]
            sw = node.sdo[ids.STATUSWORD].raw
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError):
            rep.missing.append(k)
            continue
        info[k] = (ident, sw)
    if not rep.missing:
        try:
            proto._configure()  # NMT reset node, SDO writes, PDO mapping; no start, no enable
            rep.settings += proto.read_back()
        except HILError as e:
            rep.settings.append(str(e))
    else:
        rep.notes.append("settings not written: not every configured drive answers")
    for i, k in enumerate(proto.node_ids):
        if k not in info:
            continue
        ident, sw = info[k]
        hb = proto._hb_state[i] if not np.isnan(proto._hb_seen[i]) else None
        nmt = nmt_names.get(int(hb), f"0x{int(hb):02X}") if hb is not None else "no heartbeat"
        rep.found[k] = (f"NMT {nmt}, {CiA402State.from_statusword(sw).value}, vendor 0x{ident[0]:08X} "
                        f"product 0x{ident[1]:08X} rev 0x{ident[2]:08X} serial {ident[3]}")
    if rep.missing:
        return
    node = proto.nodes[0]
    for _ in range(n):
        t0 = time.perf_counter()
        try:
            node.sdo[ids.STATUSWORD].raw
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError):
            continue
        rep.round_trip_s.append(time.perf_counter() - t0)
    rep.notes.append("round trip: SDO upload of 0x6041 from node "
                     f"{proto.node_ids[0]} (request + response)")
    try:
        proto.network.nmt.send_command(ids.NMT_RESET_COMMUNICATION)  # forget this check's settings
    except Exception:  # noqa: BLE001 - best effort
        pass


def _check_odrive(proto, rep: CheckReport, n: int) -> None:
    states = {1: "IDLE", 8: "CLOSED_LOOP_CONTROL"}
    if "Get_Version" in proto.msg:
        for k in proto.node_ids:
            proto.bus.send(proto._frame("Get_Version", k, remote=True))
    for k in proto.node_ids:
        proto.bus.send(proto._frame("RxSdo", k, {"Opcode": 1, "Endpoint_ID": proto.watchdog_ep,
                                                 "Reserved": 0, "Value": proto.consumer_s}))
    time.sleep(0.2)
    from .protocols.odrive import describe_axis_error

    for i, k in enumerate(proto.node_ids):
        if np.isnan(proto._hb_seen[i]):
            rep.missing.append(k)
            continue
        v = proto.versions.get(k)
        ver = (f"fw {v['Fw_Version_Major']}.{v['Fw_Version_Minor']}.{v['Fw_Version_Revision']} "
               f"hw {v['Hw_Version_Major']}.{v['Hw_Version_Minor']}-{v['Hw_Version_Variant']}V") if v else "no version"
        err = int(proto._err[i])
        rep.found[k] = (f"{states.get(int(proto._state[i]), proto._state[i])}, "
                        f"{'no error' if not err else 'ERROR ' + describe_axis_error(err)}, {ver}")
        got = proto.sdo_replies.get((k, proto.watchdog_ep))
        if got is None or abs(got - proto.consumer_s) > 1e-6:
            rep.settings.append(f"{proto.drive_label(k)}: watchdog endpoint {proto.watchdog_ep} reads {got}, "
                                f"wrote {proto.consumer_s}")
    rep.notes.append("Set_Limits / Set_Controller_Mode cannot be read back over CAN Simple")
    if rep.missing:
        return
    for _ in range(n):
        with proto._cond:
            proto._rx[:] = False
        t0 = time.perf_counter()
        if not proto._trigger_and_wait(0.2):
            rep.round_trip_s.append(time.perf_counter() - t0)
    rep.notes.append(f"round trip: Get_Encoder_Estimates of all {len(proto.node_ids)} axes (RTR + answers)")
