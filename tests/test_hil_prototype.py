"""Issue 16's real-time row through the HIL path: S2 on the thesis prototype.

``hil/prototype_emulated.toml``: the prototype (mecanum base + 3R arm of Table 5.2) on 7
emulated CiA 402 drives in torque mode (440 counts/rev encoders, 100 Hz sample rate,
2 N m drives: assumptions documented in the config and docs/hil.md), the emulator
stepping the Exudyn ``prototype_plant``. Short lock-step runs of both S2 laws with their
prototype parameter sets (``ssp/s2_*/prototype``, ideal condition: gains tuned on the
prototype plant, the eight centred on the prototype's home, h = 10 ms); the full-length
runs, their ITAE beside the thesis' real-time row and the ratio are in docs/hil.md, the
claims on the full co-simulated runs in tests/test_s2_prototype.py.
"""
from __future__ import annotations

import os
from pathlib import Path

import can
import numpy as np
import pytest

from mm_cosim.hil.config import load_config
from mm_cosim.hil.emulator import DriveEmulator
from mm_cosim.hil.protocols.cia402 import CiA402State

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "hil" / "prototype_emulated.toml"
#: the prototype's end-effector home (FK of eta0 = [0, 0, 0, 0, -30 deg, 90 deg])
HOME = [0.330933, 0.09, 0.261897]
STOP = 4.0
JOINT_SPEED = 6.0  # rad/s, the prototype's joint limit (overspeed trips 10 % above)


def _run_hil(tmp_path, law):
    from mm_cosim.cosim import run_ssp
    from mm_cosim.cosim.ssp import load_ssp
    from mm_cosim.hil.session import make_replacement

    cfg = load_config(CFG)
    assert cfg.robot == "prototype" and cfg.mode == "torque" and len(cfg.drives) == 7
    ch = f"hil_proto_{os.getpid()}_{law}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    pkg = load_ssp(ROOT / "ssp" / law / "prototype")
    try:
        name, part = make_replacement(cfg, pkg.ssd, bus=mbus, out_dir=tmp_path / "hil", signals=False,
                                      step=0.01)
        res = run_ssp(pkg, ssv="ideal", stop_time=STOP, step=0.01, replace={name: part}, real_time=None)
    finally:
        emu.stop()
        ebus.shutdown()
        mbus.shutdown()
        pkg.close()
    return res, emu


@pytest.mark.parametrize("law", ["s2_backstepping", "s2_adaptive_backstepping"])
def test_s2_on_the_prototype_through_emulated_drives(tmp_path, law):
    from mm_cosim.cosim import run_ssp

    res, emu = _run_hil(tmp_path, law)
    assert res.status == "complete", res.error
    assert emu.plant_spec == "prototype_plant"
    assert all(st == CiA402State.SWITCH_ON_DISABLED for st in emu.states())
    ee = np.column_stack([res.columns[f"plant.ee_pose[{i}]"] for i in range(1, 4)])
    pd = np.column_stack([res.columns[f"traj.pose_d[{i}]"] for i in range(1, 4)])
    # it is the prototype's arm (home x 0.33 m; JR2-3R's is 0.75 m) and it tracks the eight
    np.testing.assert_allclose(ee[0], HOME, atol=2e-3)
    assert np.ptp(pd, axis=0).max() > 0.01  # the reference moved (the eight starts at t = 1 s)
    assert np.ptp(ee, axis=0).max() > 0.01  # and so did the robot
    rms = np.sqrt(np.mean((ee - pd) ** 2, axis=0))
    assert np.all(rms < 0.01), f"position RMS {rms} m"
    qd = np.column_stack([res.columns[f"plant.xi[{i}]"] for i in range(4, 7)])
    assert np.abs(qd).max() < JOINT_SPEED, f"peak joint speeds {np.abs(qd).max(axis=0)} rad/s"
    # the same parameter set co-simulated with the Exudyn prototype plant: the HIL path adds
    # the 440-count encoders (14 mrad) and the drives' INTEGER16 torque resolution (2 mN m)
    sim = run_ssp(ROOT / "ssp" / law / "prototype", ssv="ideal", stop_time=STOP)
    ee_sim = np.column_stack([sim.columns[f"plant.ee_pose[{i}]"] for i in range(1, 4)])
    n = min(len(ee), len(ee_sim))
    gap = np.abs(ee[:n] - ee_sim[:n]).max(axis=0)
    rms_sim = np.sqrt(np.mean((ee_sim - pd[:len(ee_sim)]) ** 2, axis=0))
    print(f"{law}: HIL position RMS {rms} m over {STOP} s (co-simulation {rms_sim}); largest "
          f"HIL - co-simulation gap {gap} m; peak joint speed {np.abs(qd).max():.3g} rad/s")
    assert np.all(gap < 0.01), f"HIL vs co-simulation EE gap {gap} m"
