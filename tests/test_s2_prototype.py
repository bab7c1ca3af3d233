"""S2 on the thesis prototype (Table 5.3's real-time row, issue 16): the claims on the
co-simulated prototype parameter sets ``ssp/s2_*_prototype`` (Exudyn ``prototype_plant``,
h = 10 ms, gains tuned on this plant by ``ssp/sweeps/tune_s2_*_prototype.toml``, one set per
law for both conditions). The same ideal set runs through ``--hil`` in
tests/test_hil_prototype.py (4 s) and docs/hil.md (32 s, lock-step and paced 100 Hz).

Thesis real-time row, ITAE x/y/z: conventional 279/272/88, adaptive 76/78/8.4, so
conventional / adaptive = 3.7/3.5/10.5 (its units are not stated: the ratios compare); its
claims are tests on the HIL runs (tests/test_hil_prototype.py), these check the parameter
sets, the tuning's drive-limit constraint and the co-simulated comparison.
"""
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.cosim.ssp import load_ssp, load_ssv

ROOT = Path(__file__).resolve().parents[1] / "ssp"
LAWS = ("backstepping", "adaptive_backstepping")
JOINT_SPEED, TORQUE = 6.0, 2.0  # rad/s, N m: the prototype's joints and drives


@pytest.fixture(scope="module")
def runs(build):
    out = {}
    for law in LAWS:
        for cond in ("ideal", "uncertain"):
            res = run_ssp(ROOT / f"s2_{law}_prototype", ssv=cond, record=["plant.xi*"])
            assert res.status == "complete"
            out[cond, law] = res.metrics
    return out


def _itae(runs, cond, law):
    return np.array(runs[cond, law]["tracking"]["position"]["itae"])


def _ratio(runs, cond):
    return _itae(runs, cond, "backstepping") / _itae(runs, cond, "adaptive_backstepping")


def test_prototype_sets_are_the_prototype_at_100_hz():
    for law in LAWS:
        pkg = load_ssp(ROOT / f"s2_{law}_prototype")
        try:
            plant = next(c for c in pkg.ssd.system.elements if c.name == "plant")
            assert plant.source == "resources/prototype_plant.fmu"
            assert pkg.ssd.default_experiment.step == 0.01
        finally:
            pkg.close()
        for cond in ("ideal", "uncertain"):
            p = {x.name: x.value for x in load_ssv(ROOT / f"s2_{law}_prototype" / f"{cond}.ssv").parameters}
            assert p["ctrl.robot"] == "prototype" and p["ctrl.tau_wheel_max"] == TORQUE
            assert abs(p["traj.home[1]"] - 0.330933) < 1e-6  # the prototype's EE home
            assert p["ctrl.K1"] > 3.0  # the tuned gains, not Table 5.1's


@pytest.mark.slow
def test_tuned_laws_respect_the_drive_limits(runs):
    """The tuning's constraint: no run above the 6 rad/s joint speed (the HIL master's
    overspeed supervision trips 10 % above) or the 2 N m drive torque."""
    for (cond, law), m in runs.items():
        assert m["peak_joint_speed"] < JOINT_SPEED, (cond, law, m["peak_joint_speed"])
        assert max(m["peak_joint_torque"], m["peak_wheel_torque"]) <= TORQUE + 1e-9, (cond, law)


@pytest.mark.slow
def test_cosimulated_adaptive_beats_conventional_in_both_conditions(runs):
    """Without the drives' sensor path (co-simulation) the adaptive law has the smaller ITAE on
    every axis, both conditions, the ratio largest on z (ideal 12.7 / 47.2 / 535, uncertain
    7.75 / 2.77 / 19.2). The thesis' real-time claims are checked through the HIL path, where
    the ITAE is of the EE pose measured by the drives' 440-count encoders (FK of 14 mrad joint
    counts and wheel odometry) and both laws reach that floor on x: 1.00 / 1.66 / 2.07
    (tests/test_hil_prototype.py)."""
    for cond in ("ideal", "uncertain"):
        r = _ratio(runs, cond)
        assert np.all(r > 1.0) and r[2] == r.max(), (cond, r)
