"""ODrive CAN Simple (DBC + cantools) against the emulated axes on the virtual bus."""
from __future__ import annotations

import os
import time
from pathlib import Path

import can
import numpy as np
import pytest

from mm_cosim.errors import HILError
from mm_cosim.hil.adapter import HILParticipant
from mm_cosim.hil.config import load_config
from mm_cosim.hil.emulator import DriveEmulator
from mm_cosim.hil.protocols.odrive import CLOSED_LOOP, IDLE

CFG = Path(__file__).resolve().parents[1] / "hil" / "jr2_odrive_emulated.toml"


@pytest.fixture
def odrive(tmp_path):
    cfg = load_config(CFG)
    cfg.emulator["plant"] = "mm_cosim.hil.devplant:KinematicPlant"
    cfg.emulator["params"] = {"actuator_mode": "velocity"}
    ch = f"hil_odrive_{os.getpid()}_{tmp_path.name}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    p = HILParticipant(cfg, bus=mbus, log_dir=tmp_path, period_s=0.01, signals=False)
    p.instantiate()
    p.setup(0.0, None)
    p.exit_initialization()
    yield p, emu
    p.free()
    emu.stop()
    ebus.shutdown()
    mbus.shutdown()
    assert all(s == IDLE for s in emu.states())  # shutdown leaves every axis idle


def _vr(p, name, n):
    return [p.variables[f"{name}[{i}]"].value_reference for i in range(1, n + 1)]


def test_odrive_cycle_odometry_follows_plant(odrive, tmp_path):
    p, emu = odrive
    assert all(s == CLOSED_LOOP for s in emu.states())
    for n in range(50):
        p.set_real(_vr(p, "wheel_cmd", 4), [4.0, 6.0, 4.0, 6.0])  # forward + turning
        p.set_real(_vr(p, "joint_cmd", 6), [0.3, 0, 0, 0, 0, 0])
        p.do_step(n * 0.01, 0.01)
    eta = p.get_real(_vr(p, "eta", 9))
    plant = emu.plant.y["eta"]
    # float32 turns on the bus; odometry integrates wheel-angle increments, the dev plant
    # the trapezoidal twist (measured 0.26 mm apart after 0.3 m of curved travel)
    np.testing.assert_allclose(eta, plant, atol=1e-3)
    assert eta[0] > 0.2 and abs(eta[2]) > 0.05  # it drove and turned
    p.terminate()
    frames = list(can.BLFReader(str(tmp_path / "can_traffic.blf")))
    assert sum(1 for m in frames if m.is_remote_frame) >= 10 * 50


def test_odrive_watchdog_trips_and_master_reports(odrive):
    p, emu = odrive
    p.do_step(0.0, 0.01)
    # master silent for longer than the 200 ms command watchdog; the emulator restarts
    # its supervision clock after its own stalls, so wait for the trip (hang guard 20 s)
    t_end = time.monotonic() + 20.0
    while not all(s == IDLE for s in emu.states()) and time.monotonic() < t_end:
        time.sleep(0.02)
    assert all(s == IDLE for s in emu.states())
    assert all(n.error & 0x800 for n in emu.nodes)
    with pytest.raises(HILError, match="WATCHDOG_TIMER_EXPIRED"):
        p.do_step(0.01, 0.01)


def test_odrive_foreign_command_and_rtr_safe_stop(odrive, tmp_path):
    """A second client sends Set_Input_Vel to a configured axis, or asks for its encoder
    estimate: the master owns both ids and safe-stops naming the frame."""
    p, emu = odrive
    x = can.Bus(interface="virtual", channel=f"hil_odrive_{os.getpid()}_{tmp_path.name}")
    try:
        p.do_step(0.0, 0.01)
        vel = p.proto.msg["Set_Input_Vel"]
        x.send(can.Message(arbitration_id=(11 << 5) | vel.frame_id, is_extended_id=False,
                           data=vel.encode({"Input_Vel": 1.0, "Input_Torque_FF": 0.0})))
        with pytest.raises(HILError, match=r"foreign frame on owned id 0x16D \(Set_Input_Vel to node 11 "
                                           r"\(shoulder\)\): 0x16D \[8\]"):
            for n in range(1, 4):
                p.do_step(n * 0.01, 0.01)
    finally:
        x.shutdown()


def test_odrive_spoofed_enable_without_master_stays_idle(tmp_path):
    """A second process plays the master with no master running: Clear_Errors, velocity
    mode, Set_Axis_State CLOSED_LOOP, 6 rad/s commands and encoder requests (which step
    the emulated plant) -- on a fresh bench and again after a master session ended (the
    master drops the session's command watchdog at the end): no axis enters closed loop
    and nothing moves."""
    import threading

    from mm_cosim.hil.protocols.odrive import load_dbc

    cfg = load_config(CFG)
    cfg.emulator["plant"] = "mm_cosim.hil.devplant:KinematicPlant"
    cfg.emulator["params"] = {"actuator_mode": "velocity"}
    ch = f"hil_odrive_spoof_{os.getpid()}_{tmp_path.name}"
    ebus, xbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    db = load_dbc(Path(CFG).parent / "odrive-cansimple.dbc")

    def frame(name, node, signals=None, remote=False):
        m = db.get_message_by_name(name)
        data = b"" if remote or not m.signals else m.encode(signals or {})
        return can.Message(arbitration_id=(node << 5) | m.frame_id, data=data, is_extended_id=False,
                           is_remote_frame=remote, dlc=m.length if remote else len(data))

    def attack():
        for d in cfg.drives:
            xbus.send(frame("Clear_Errors", d.node_id, {"Identify": 0}))
            xbus.send(frame("Set_Controller_Mode", d.node_id, {"Control_Mode": 2, "Input_Mode": 1}))
            xbus.send(frame("Set_Axis_State", d.node_id, {"Axis_Requested_State": CLOSED_LOOP}))
        for _ in range(20):
            for d in cfg.drives:
                xbus.send(frame("Set_Input_Vel", d.node_id, {"Input_Vel": 6.0, "Input_Torque_FF": 0.0}))
            for d in cfg.drives:
                xbus.send(frame("Get_Encoder_Estimates", d.node_id, remote=True))
            time.sleep(0.01)
        # every frame handled (the emulator's receive queue drained), hang guard 20 s
        t_end = time.monotonic() + 20.0
        while emu.rx_backlog() and time.monotonic() < t_end:
            time.sleep(0.01)
        time.sleep(0.05)

    mbus = None
    try:
        attack()  # fresh bench: no command watchdog configured
        assert not any(st == CLOSED_LOOP for st in emu.states()), emu.states()
        assert emu.n_steps >= 1  # the encoder requests did step the plant ...
        assert np.allclose(emu.plant.y["wheel_speed"], 0) and np.allclose(emu.plant.y["xi"], 0)  # ... at rest
        mbus = can.Bus(interface="virtual", channel=ch)  # a master session arms, runs, ends
        p = HILParticipant(cfg, bus=mbus, log_dir=tmp_path / "logs", period_s=0.01, signals=False)
        p.instantiate()
        p.setup(0.0, None)
        p.exit_initialization()
        assert all(st == CLOSED_LOOP for st in emu.states())
        for n in range(5):
            p.set_real(_vr(p, "wheel_cmd", 4), [1, 1, 1, 1])
            p.do_step(n * 0.01, 0.01)
        p.free()
        time.sleep(0.05)
        angle = emu.plant.y["wheel_angle"].copy()
        assert all(st == IDLE for st in emu.states())
        attack()  # ... then the spoofer tries again
        assert not any(st == CLOSED_LOOP for st in emu.states()), emu.states()
        # the wheels coast down from the session's 1 rad/s (braked, ~0.01 rad); the
        # spoofed 6 rad/s for 20 plant steps would turn them 1.2 rad
        assert np.abs(emu.plant.y["wheel_angle"] - angle).max() < 0.05
        assert np.abs(emu.plant.y["wheel_speed"]).max() < 1e-3
    finally:
        emu.stop()
        for b in (ebus, xbus, mbus):
            if b is not None:
                b.shutdown()


def test_odrive_watchdog_changed_during_run_is_found(tmp_path):
    """The command watchdog is re-read (RxSdo read, TxSdo answer) during the run: an
    axis whose watchdog was changed behind the master's back safe-stops the run."""
    cfg = load_config(CFG)
    cfg.emulator["plant"] = "mm_cosim.hil.devplant:KinematicPlant"
    cfg.emulator["params"] = {"actuator_mode": "velocity"}
    cfg.protocol["verify_every"] = 1
    ch = f"hil_odrive_watch_{os.getpid()}_{tmp_path.name}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    p = HILParticipant(cfg, bus=mbus, log_dir=tmp_path, period_s=0.01, signals=False)
    try:
        p.instantiate()
        p.setup(0.0, None)
        p.exit_initialization()
        for n in range(12):  # every axis read once: nothing changed
            p.do_step(n * 0.01, 0.01)
        assert p.proto.fault is None
        emu.inject_report(13, p.proto.watchdog_ep, 5.0)
        with pytest.raises(HILError, match=r"node 13 \(fore_arm\): command watchdog \(endpoint 400\) "
                                           r"reads 5 s, wrote 0.2 s"):
            for n in range(12, 12 + 40):
                p.do_step(n * 0.01, 0.01)
        t_end = time.monotonic() + 20.0  # the IDLE requests are handled asynchronously
        while not all(s == IDLE for s in emu.states()) and time.monotonic() < t_end:
            time.sleep(0.01)
        assert all(s == IDLE for s in emu.states())
    finally:
        p.free()
        emu.stop()
        ebus.shutdown()
        mbus.shutdown()
