"""Issue 16's real-time row through the HIL path: S2 on the thesis prototype.

``hil/prototype_emulated.toml``: the prototype (mecanum base + 3R arm of Table 5.2) on 7
emulated CiA 402 drives in torque mode (440 counts/rev encoders, 100 Hz sample rate,
2 N m drives: assumptions documented in the config and docs/hil.md), the emulator
stepping the Exudyn ``prototype_plant``. Short lock-step runs of both S2 laws with their
prototype parameter sets (``ssp/s2_*_prototype``, ideal condition: gains tuned on the
prototype plant, the eight centred on the prototype's home, h = 10 ms); the full-length
runs, their ITAE beside the thesis' real-time row and the ratio are in docs/hil.md, the
claims on the full co-simulated runs in tests/test_s2_prototype.py.
"""
from __future__ import annotations

import os
import time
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


def _run_hil(tmp_path, law, stop=STOP):
    from mm_cosim.cosim import run_ssp
    from mm_cosim.cosim.ssp import load_ssp
    from mm_cosim.hil.session import make_replacement

    cfg = load_config(CFG)
    assert cfg.robot == "prototype" and cfg.mode == "torque" and len(cfg.drives) == 7
    ch = f"hil_proto_{os.getpid()}_{law}"
    ebus, mbus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    emu = DriveEmulator(cfg, ebus).start()
    pkg = load_ssp(ROOT / "ssp" / f"{law}_prototype")
    try:
        name, part = make_replacement(cfg, pkg.ssd, bus=mbus, out_dir=tmp_path / "hil", signals=False,
                                      step=0.01)
        res = run_ssp(pkg, ssv="ideal", stop_time=stop, step=0.01, replace={name: part}, real_time=None)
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
    sim = run_ssp(ROOT / "ssp" / f"{law}_prototype", ssv="ideal", stop_time=STOP)
    ee_sim = np.column_stack([sim.columns[f"plant.ee_pose[{i}]"] for i in range(1, 4)])
    n = min(len(ee), len(ee_sim))
    gap = np.abs(ee[:n] - ee_sim[:n]).max(axis=0)
    rms_sim = np.sqrt(np.mean((ee_sim - pd[:len(ee_sim)]) ** 2, axis=0))
    print(f"{law}: HIL position RMS {rms} m over {STOP} s (co-simulation {rms_sim}); largest "
          f"HIL - co-simulation gap {gap} m; peak joint speed {np.abs(qd).max():.3g} rad/s")
    assert np.all(gap < 0.01), f"HIL vs co-simulation EE gap {gap} m"


# -- Table 5.3's real-time row: both laws through the emulated drives, lock-step, the whole
# 32 s eight (the paced 100 Hz runs give the same numbers, docs/hil.md) -----------------------
#: thesis real-time row, ITAE x/y/z: conventional 279/272/88, adaptive 76/78/8.4
THESIS_RATIO = np.array([279 / 76, 272 / 78, 88 / 8.4])  # 3.7 / 3.5 / 10.5


@pytest.fixture(scope="module")
def row(tmp_path_factory):
    out = {}
    for law in ("s2_backstepping", "s2_adaptive_backstepping"):
        t0 = time.perf_counter()
        res, _ = _run_hil(tmp_path_factory.mktemp(law), law, stop=32.0)
        assert res.status == "complete", res.error
        out[law] = np.array(res.metrics["tracking"]["position"]["itae"])
        print(f"{law}: through --hil, 32 s lock-step: ITAE {out[law]} m s^2 ({time.perf_counter() - t0:.1f} s)")
    out["ratio"] = out["s2_backstepping"] / out["s2_adaptive_backstepping"]
    print(f"conventional / adaptive {out['ratio']} (thesis {THESIS_RATIO})")
    return out


@pytest.mark.slow
def test_real_time_row_z_gains_most(row):
    """Thesis real-time row: the adaptive law's gain is largest on z (10.5 vs 3.7 / 3.5)."""
    r = row["ratio"]
    assert r[2] > r[0] and r[2] > r[1], r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "through --hil (lock-step, 32 s, tuned gains) ITAE x/y/z conventional 0.1998 / 0.1700 / 0.554, adaptive "
    "0.2005 / 0.1022 / 0.2675 m s^2: conventional / adaptive 1.00 / 1.66 / 2.07, x not better (measured 2026-12-22)"))
def test_real_time_row_adaptive_beats_conventional(row):
    """Thesis real-time row: the adaptive law has the smaller ITAE on every axis."""
    assert np.all(row["ratio"] > 1.0), row["ratio"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "through --hil conventional / adaptive ITAE x/y/z 1.00 / 1.66 / 2.07 vs the thesis' 3.7 / 3.5 / 10.5 (co-simulated "
    "with the plant's exact EE pose instead of the one measured by the 440-count encoders: 12.7 / 47.2 / 535) "
    "(measured 2026-12-22)"))
def test_real_time_row_ratio_as_the_thesis(row):
    """Thesis real-time row: conventional / adaptive = 3.7 / 3.5 / 10.5, within a factor 2 per axis."""
    r = row["ratio"]
    assert np.all((r > THESIS_RATIO / 2) & (r < THESIS_RATIO * 2)), r
