"""S2 on the thesis prototype (Table 5.3's real-time row, issue 16): the claims on the
co-simulated prototype parameter sets ``ssp/s2_*/prototype`` (Exudyn ``prototype_plant``,
h = 10 ms, gains tuned on this plant by ``ssp/sweeps/tune_s2_*_prototype.toml``, one set per
law for both conditions). The same ideal set runs through ``--hil`` in
tests/test_hil_prototype.py (4 s) and docs/hil.md (32 s, lock-step and paced 100 Hz).

Thesis real-time row, ITAE x/y/z: conventional 279/272/88, adaptive 76/78/8.4, so
conventional / adaptive = 3.7/3.5/10.5 (its units are not stated: the ratios compare).
"""
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.cosim.ssp import load_ssp, load_ssv

ROOT = Path(__file__).resolve().parents[1] / "ssp"
LAWS = ("backstepping", "adaptive_backstepping")
THESIS_RATIO = np.array([279 / 76, 272 / 78, 88 / 8.4])  # 3.7 / 3.5 / 10.5
JOINT_SPEED, TORQUE = 6.0, 2.0  # rad/s, N m: the prototype's joints and drives


@pytest.fixture(scope="module")
def runs(build):
    out = {}
    for law in LAWS:
        for cond in ("ideal", "uncertain"):
            res = run_ssp(ROOT / f"s2_{law}" / "prototype", ssv=cond, record=["plant.xi*"])
            assert res.status == "complete"
            out[cond, law] = res.metrics
    return out


def _itae(runs, cond, law):
    return np.array(runs[cond, law]["tracking"]["position"]["itae"])


def _ratio(runs, cond):
    return _itae(runs, cond, "backstepping") / _itae(runs, cond, "adaptive_backstepping")


def test_prototype_sets_are_the_prototype_at_100_hz():
    for law in LAWS:
        pkg = load_ssp(ROOT / f"s2_{law}" / "prototype")
        try:
            plant = next(c for c in pkg.ssd.system.elements if c.name == "plant")
            assert plant.source == "resources/prototype_plant.fmu"
            assert pkg.ssd.default_experiment.step == 0.01
        finally:
            pkg.close()
        for cond in ("ideal", "uncertain"):
            p = {x.name: x.value for x in load_ssv(ROOT / f"s2_{law}" / "prototype" / f"{cond}.ssv").parameters}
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
def test_real_time_row_adaptive_beats_conventional(runs):
    """Thesis real-time row: the adaptive law has the smaller ITAE on every axis."""
    for cond in ("ideal", "uncertain"):
        assert np.all(_ratio(runs, cond) > 1.0), (cond, _ratio(runs, cond))


@pytest.mark.slow
def test_real_time_row_z_gains_most(runs):
    """Thesis real-time row: the ratio is largest on z (10.5 vs 3.7 / 3.5)."""
    for cond in ("ideal", "uncertain"):
        r = _ratio(runs, cond)
        assert r[2] > r[0] and r[2] > r[1], (cond, r)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "conventional / adaptive ITAE x/y/z on the prototype (tuned gains, h = 10 ms, 32 s): ideal "
    "12.7 / 47.2 / 535, uncertain 7.75 / 2.77 / 19.2, vs the thesis' real-time 3.7 / 3.5 / 10.5; "
    "through --hil (ideal, lock-step) as the ideal co-simulation (docs/hil.md) (measured 2026-12-22)"))
def test_real_time_row_ratio_as_the_thesis(runs):
    """Thesis real-time row: conventional / adaptive = 3.7 / 3.5 / 10.5, within a factor 2
    per axis, at the condition the HIL path runs (ideal)."""
    r = _ratio(runs, "ideal")
    assert np.all((r > THESIS_RATIO / 2) & (r < THESIS_RATIO * 2)), r
