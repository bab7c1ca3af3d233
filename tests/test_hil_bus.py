"""Bus supervision (issue 15): a second python-can client on the same emulated bus.

The master owns NMT, SYNC, its heartbeat, the RPDOs and SDO requests of its drives
(ODrive: the command ids). A foreign frame on any of them, an EMCY/TPDO with a wrong
DLC, a drive whose read-back settings differ, or a measured speed above the limit by
the margin: safe stop (drives disabled) with a HILError naming id, node and frame.
Real parts: the CiA 402 emulator (canopen LocalNodes), the adapter, python-can virtual
buses; the spoofer is a third bus on the same channel.
"""
from __future__ import annotations

import threading
import time

import can
import canopen
from canopen.sdo.exceptions import SdoError
import numpy as np
import pytest

from mm_cosim.errors import HILError
from mm_cosim.hil.emulator import DriveEmulator
from mm_cosim.hil.protocols import ids
from mm_cosim.hil.protocols.cia402 import DEFAULT_EDS, CiA402State, Controlword

from test_hil import CFG, Session, _config, _chan  # noqa: F401 - shared fixtures/helpers
from test_hil import session  # noqa: F401 - pytest fixture


def _msg(cob, data):
    return can.Message(arbitration_id=cob, data=bytes(data), is_extended_id=False)


def _steps_until_error(s, n=2, **kw):
    """Step until HILError; returns (steps done, error). At most ``n`` steps allowed."""
    for k in range(n + 1):
        try:
            s.step(**kw)
        except HILError as e:
            return k, e
    pytest.fail(f"no safe stop within {n} cycles")


def _all_disabled(s):
    return all(st in (CiA402State.SWITCH_ON_DISABLED, CiA402State.FAULT) for st in s.emu.states())


@pytest.mark.parametrize("frame,pattern", [
    (_msg(ids.rpdo(1, 11), [0x0F, 0, 0, 0, 0x40, 0]),
     r"foreign frame on owned id 0x20B \(RPDO1 of node 11 \(shoulder\)\): 0x20B \[6\] 0f 00 00 00 40 00"),
    (_msg(ids.SYNC, []), r"foreign frame on owned id 0x080 \(SYNC\): 0x080 \[0\]"),
    (_msg(ids.NMT, [ids.NMT_START, 0]), r"foreign frame on owned id 0x000 \(NMT\)"),
    (_msg(ids.heartbeat(127), [0x05]), r"0x77F \(heartbeat of master node 127\)"),
    (_msg(ids.emcy(3), [0x10, 0x23, 0x01]), r"wrong DLC on 0x083 \(EMCY of node 3 \(wheel_rl\)\): "
                                             r"0x083 \[3\] 10 23 01, expected DLC 8"),
    (_msg(ids.tpdo(2, 14), [0] * 4), r"wrong DLC on 0x28E \(TPDO2 of node 14 \(wrist1\)\).*expected DLC 6"),
])
@pytest.mark.parametrize("link", ["virtual", "uds"])
def test_foreign_or_malformed_frame_safe_stops_within_two_cycles(session, frame, pattern, link):
    """On python-can's virtual bus (the generic receive path) and on the uds link (the
    lean path: no can.Message per frame, the same screening)."""
    s = session(link=link)
    for _ in range(3):
        s.step(wheels=(2, 2, 2, 2))
    s.xbus.send(frame)
    done, err = _steps_until_error(s, 2, wheels=(2, 2, 2, 2))
    assert done <= 2
    assert __import__("re").search(pattern, str(err)), str(err)
    assert _all_disabled(s)
    assert s.p.status()["foreign_frames"]


@pytest.mark.parametrize("link", ["virtual", "uds"])
def test_sdo_clamp_change_during_run_safe_stops_naming_the_frame(session, link):
    """The issue's attack: raise the shoulder's 0x607F clamp by SDO, then command 6 rad/s."""
    s = session(link=link)
    for _ in range(3):
        s.step()
    net = canopen.Network(s.xbus)
    net.connect()
    node = canopen.RemoteNode(11, str(DEFAULT_EDS))
    node.sdo.RESPONSE_TIMEOUT = 0.2
    net.add_node(node)
    try:
        node.sdo[ids.MAX_PROFILE_VELOCITY].raw = int(6.0 * 524288 / (2 * np.pi))
    except SdoError:
        pass  # the write itself reached the drive (its answer may cross the master's periodic
        # read-back answer on the same SDO channel); the master's reaction is the claim
    finally:
        net.notifier.stop(0.5)
        net.bus = None
    done, err = _steps_until_error(s, 2, joints=(6.0, 0, 0, 0, 0, 0))
    assert done <= 2
    assert "foreign frame on owned id 0x60B (SDO request to node 11 (shoulder)): 0x60B [8] 23 7f 60" in str(err)
    assert _all_disabled(s)


def test_readback_difference_refuses_to_arm(session):
    s = session(arm=False)
    s.emu.inject_report(12, ids.MAX_PROFILE_VELOCITY, 123456)  # firmware keeps its own clamp
    with pytest.raises(HILError, match=r"node 12 \(upper_arm\): 0x607F reads 123456, wrote \d+"):
        s.p.exit_initialization()
    assert not any(st == CiA402State.OPERATION_ENABLED for st in s.emu.states())


def test_mode_readback_difference_refuses_to_arm(session):
    s = session(arm=False)
    s.emu.inject_report(1, ids.MODES_DISPLAY, ids.MODE_CYCLIC_SYNC_TORQUE)
    with pytest.raises(HILError, match=r"node 1 \(wheel_fl\): 0x6061 reads 10, wrote 3"):
        s.p.exit_initialization()


def test_measured_overspeed_safe_stops(session):
    """A drive whose own clamp is gone (raised inside the drive) runs past the limit:
    the master stops it once the measured speed exceeds the limit by the 10 % margin."""
    s = session()
    s.step()
    lim = float(s.p.limits.speed[4])
    s.emu.node(11).set_object(ids.MAX_PROFILE_VELOCITY, 0, int(10 * lim * 524288 / (2 * np.pi)))
    target = np.zeros(10)
    target[4] = 1.3 * lim  # bypasses the adapter's saturation, like a foreign RPDO would
    with pytest.raises(HILError, match=r"node 11 \(shoulder\): measured speed .* above its limit "
                                       rf"{lim:.3f} rad/s by more than 10%"):
        for _ in range(200):
            s.p.proto.cycle(target)
    assert _all_disabled(s)


def test_spoofed_heartbeat_and_enable_without_master_keeps_drives_disabled(tmp_path):
    """A second process fakes the master's heartbeat, starts the network and sends the
    enable sequence (SDO and RPDO), once on a fresh bench and once after a master
    session ended: no drive enables and nothing moves."""
    cfg = _config(tmp_path)
    ch = f"hil_spoof_{next(_chan)}"
    ebus, xbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    mbus = None
    emu = DriveEmulator(cfg, ebus).start()
    stop = threading.Event()

    def fake_heartbeat():
        while not stop.wait(0.01):
            xbus.send(_msg(ids.heartbeat(127), [ids.HEARTBEAT_OPERATIONAL]))

    def attack():
        xbus.send(_msg(ids.NMT, [ids.NMT_START, 0]))
        net = canopen.Network(xbus)
        net.connect()
        try:
            for d in cfg.drives:
                node = canopen.RemoteNode(d.node_id, str(DEFAULT_EDS))
                node.sdo.RESPONSE_TIMEOUT = 0.1
                node.sdo.MAX_RETRIES = 1  # canopen counts attempts: 0 would retry forever
                net.add_node(node)
                for cw in (Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION):
                    try:
                        node.sdo[ids.CONTROLWORD].raw = int(cw)
                    except SdoError:
                        pass
        finally:
            net.notifier.stop(0.5)
            net.bus = None
        for _ in range(20):  # RPDO enable + 6 rad/s, then SYNCs to step the plant
            for d in cfg.drives:
                xbus.send(_msg(ids.rpdo(1, d.node_id), [0x0F, 0] + list(int(6 * 65536).to_bytes(4, "little"))))
            xbus.send(_msg(ids.SYNC, []))
            time.sleep(0.01)

    hb = threading.Thread(target=fake_heartbeat, daemon=True)
    hb.start()
    try:
        attack()  # fresh bench: consumer heartbeat not configured
        assert not any(st == CiA402State.OPERATION_ENABLED for st in emu.states()), emu.states()
        assert np.allclose(emu.plant.y["wheel_speed"], 0) and np.allclose(emu.plant.y["xi"], 0)
        # a master session arms, runs and ends (reset communication at the end) ...
        stop.set()
        hb.join()
        from mm_cosim.hil.adapter import HILParticipant

        mbus = can.Bus(interface="virtual", channel=ch)  # joins now: the attack is over
        p = HILParticipant(cfg, bus=mbus, log_dir=tmp_path / "logs", period_s=0.01, signals=False)
        p.instantiate()
        p.setup(0.0, None)
        p.exit_initialization()
        vr = [p.variables[f"wheel_cmd[{i}]"].value_reference for i in range(1, 5)]
        for n in range(5):
            p.set_real(vr, [1, 1, 1, 1])
            p.do_step(n * 0.01, 0.01)
        p.free()
        time.sleep(0.05)
        angle = emu.plant.y["wheel_angle"].copy()
        # ... then the spoofer tries again
        stop.clear()
        hb = threading.Thread(target=fake_heartbeat, daemon=True)
        hb.start()
        attack()
        assert not any(st == CiA402State.OPERATION_ENABLED for st in emu.states()), emu.states()
        np.testing.assert_allclose(emu.plant.y["wheel_angle"], angle, atol=1e-9)
    finally:
        stop.set()
        hb.join()
        emu.stop()
        for b in (ebus, xbus, mbus):
            if b is not None:
                b.shutdown()


def test_setting_changed_during_run_is_found_by_the_periodic_read_back(session):
    """A foreign node changed the shoulder's 0x607F clamp and the master missed that
    frame (injected inside the drive: nothing foreign on the bus). The settings written
    at arm are re-read round robin during the run (one object every ``verify_every``
    cycles, answered asynchronously): the difference safe-stops naming drive and object."""
    s = session(protocol={"verify_every": 1})
    s.step()
    n_objects = len(s.p.proto._watch_list)
    assert n_objects >= 10 * 6  # every verified setting of every drive is on the round
    s.emu.inject_report(11, ids.MAX_PROFILE_VELOCITY, 123456)
    with pytest.raises(HILError, match=r"drive setting changed during the run: node 11 \(shoulder\): "
                                       r"0x607F reads 123456, wrote \d+"):
        for _ in range(3 * n_objects):  # one full round is enough; hang guard: three
            s.step()
    assert _all_disabled(s)
    assert s.p.proto.watch_reads >= 1


def test_periodic_read_back_passes_when_nothing_changed(session):
    s = session(protocol={"verify_every": 1})
    n_objects = len(s.p.proto._watch_list)
    for _ in range(n_objects + 5):
        s.step(wheels=(1, 1, 1, 1))
    assert s.p.proto.fault is None and s.p.proto.watch_reads >= n_objects


def test_verify_every_must_be_a_cycle_count(tmp_path):
    from mm_cosim.errors import ConfigError
    from mm_cosim.hil.protocols.cia402 import CiA402Protocol

    cfg = _config(tmp_path, verify_every=-1)
    with pytest.raises(ConfigError, match=r"verify_every must be a whole number of cycles"):
        CiA402Protocol(cfg, None, period_s=0.01)
