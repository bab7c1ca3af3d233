"""Issue 16's real-time row through the HIL path: S2 on the thesis prototype.

``hil/prototype_emulated.toml``: the prototype (mecanum base + 3R arm of Table 5.2) on 7
emulated CiA 402 drives in torque mode (440 counts/rev encoders, 100 Hz sample rate,
2 N m drives: assumptions documented in the config and docs/hil.md), the emulator
stepping the Exudyn ``prototype_plant``. Short lock-step runs of both S2 laws with the
controller's nominal model switched to the prototype (``ctrl.robot``) and the eight
centred on the prototype's home pose; the full-length paced runs and their ITAE beside
the thesis' real-time row are in docs/hil.md.
"""
from __future__ import annotations

import os
from pathlib import Path

import can
import numpy as np
import pytest

from mm_cosim.errors import HILError
from mm_cosim.hil.config import load_config
from mm_cosim.hil.emulator import DriveEmulator
from mm_cosim.hil.protocols.cia402 import CiA402State

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "hil" / "prototype_emulated.toml"
#: the prototype's end-effector home (FK of eta0 = [0, 0, 0, 0, -30 deg, 90 deg])
PROTOTYPE = {"ctrl.robot": "prototype", "traj.home[1]": 0.330933, "traj.home[2]": 0.09,
             "traj.home[3]": 0.261897}
STOP = 4.0


@pytest.mark.parametrize("law", [
    "s2_backstepping",
    pytest.param("s2_adaptive_backstepping", marks=pytest.mark.xfail(
        strict=True, raises=HILError,
        reason="the adaptive law (tuned on JR2-3R, and with the thesis' K = 3) drives the prototype's "
               "joint 1 past its 6 rad/s limit within 2-3 steps at h = 10 ms (9.1 rad/s tuned, 17.6 rad/s "
               "K = 3): the master's overspeed supervision stops the run (measured 2026-12-19)")),
])
def test_s2_on_the_prototype_through_emulated_drives(tmp_path, law):
    from mm_cosim.cosim import run_ssp
    from mm_cosim.cosim.ssp import load_ssp
    from mm_cosim.hil.session import make_replacement

    ssp = ROOT / "ssp" / law
    if not (ssp / "SystemStructure.ssd").exists():
        pytest.skip(f"ssp/{law} not present")
    cfg = load_config(CFG)
    assert cfg.robot == "prototype" and cfg.mode == "torque" and len(cfg.drives) == 7
    ch = f"hil_proto_{os.getpid()}_{law}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    pkg = load_ssp(ssp)
    try:
        name, part = make_replacement(cfg, pkg.ssd, bus=mbus, out_dir=tmp_path / "hil", signals=False,
                                      step=0.01)
        res = run_ssp(pkg, ssv="ideal", params=PROTOTYPE, stop_time=STOP, step=0.01, replace={name: part},
                      real_time=None)
    finally:
        emu.stop()
        ebus.shutdown()
        mbus.shutdown()
        pkg.close()
    assert res.status == "complete", res.error
    assert emu.plant_spec == "prototype_plant"
    assert all(st == CiA402State.SWITCH_ON_DISABLED for st in emu.states())
    ee = np.column_stack([res.columns[f"plant.ee_pose[{i}]"] for i in range(1, 4)])
    pd = np.column_stack([res.columns[f"traj.pose_d[{i}]"] for i in range(1, 4)])
    # it is the prototype's arm (home x 0.33 m; JR2-3R's is 0.75 m) and it tracks the eight
    np.testing.assert_allclose(ee[0], [0.330933, 0.09, 0.261897], atol=2e-3)
    assert np.ptp(pd, axis=0).max() > 0.01  # the reference moved (the eight starts at t = 1 s)
    assert np.ptp(ee, axis=0).max() > 0.01  # and so did the robot
    rms = np.sqrt(np.mean((ee - pd) ** 2, axis=0))
    assert np.all(rms < 0.02), f"position RMS {rms} m"
    print(f"{law}: position RMS {rms} m over {STOP} s")
