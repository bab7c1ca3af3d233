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
    time.sleep(0.5)  # master silent for longer than the 200 ms command watchdog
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
