"""S2 claims (thesis 4.2.2, 5.2, Table 5.3) on our JR2-3R Exudyn plant, through the master
with the real FMUs: conventional vs adaptive backstepping, K1 = K2 = K3 = 3 I, ideal and
uncertain parameter sets.

To keep the suite short the eight is run in 20 s (the .ssv: 30 s), stop 22 s, h = 2 ms,
payload 2 kg picked at 6 s and dropped at 16 s in the uncertain case. The full-length
1 ms numbers are in docs/results_s1_s2.md; the ratios below have the same order there.
"""
import json

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp

H = 0.002
REC = ["traj.pose_d*", "plant.ee_pose*", "ctrl.wheel_cmd*"]
SHORT = {"traj.duration": 20.0}
UNCERTAIN = {**SHORT, "traj.payload_t_on": 6.0, "traj.payload_t_off": 16.0}


@pytest.fixture(scope="module")
def itae(build):
    out = {}
    for cond, params in (("ideal", SHORT), ("uncertain", UNCERTAIN)):
        for law in ("backstepping", "adaptive_backstepping"):
            res = run_ssp(f"ssp/s2_{law}", ssv=cond, step=H, stop_time=22.0, params=params, record=REC)
            assert res.status == "complete"
            out[cond, law] = np.array(res.metrics["tracking"]["position"]["itae"])
    return out


def _ratio(itae, cond):
    return itae[cond, "backstepping"] / itae[cond, "adaptive_backstepping"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured ITAE x/y/z (20 s eight, h = 2 ms): conventional 2.74/2.88/15.0, adaptive "
    "0.088/0.025/0.105 (ratio 31/115/143): the 10 % nominal-model error of the ideal condition "
    "(gravity mis-compensated by 10 %) leaves the conventional law, which has no integral "
    "action, a steady error that the observer removes; the thesis' GA-tuned gains are unknown"))
def test_ideal_both_laws_similar(itae):
    r = _ratio(itae, "ideal")
    assert np.all((r <= 3.0) & (r >= 1 / 3.0)), r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured ITAE x/y/z (20 s eight, h = 2 ms): conventional 4.86/2.11/9.18, adaptive "
    "1.90/0.76/4.51 (ratio 2.6/2.8/2.0, claim >= 10): with K3 = 3 the observer's 0.33 s time "
    "constant lags the Coulomb-friction reversals and the payload steps"))
def test_uncertain_adaptive_ten_times_smaller(itae):
    assert np.all(_ratio(itae, "uncertain") >= 10.0), _ratio(itae, "uncertain")


@pytest.mark.slow
def test_adaptive_beats_conventional_in_both_conditions(itae):
    """What does hold on our plant: the observer wins on every axis in both conditions."""
    for cond in ("ideal", "uncertain"):
        assert np.all(_ratio(itae, cond) > 1.5), (cond, _ratio(itae, cond))


@pytest.mark.slow
def test_metrics_json_has_position_and_orientation_blocks(build, tmp_path):
    res = run_ssp("ssp/s2_adaptive_backstepping", ssv="uncertain", step=H, stop_time=2.0,
                  out=tmp_path / "run", record=REC)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    # the per-axis blocks, stored once (the SSD's mm:Metric kinds tracking_position/orientation
    # give the same numbers as the master's tracking block, so they are not repeated)
    for part in ("position", "orientation"):
        assert part not in m
        t = m["tracking"][part]
        assert len(t["rms"]) == 3 and len(t["itae"]) == 3
        assert t["max_norm"] > 0.0
    assert res.manifest["seeds"] == {"plant.noise_seed": 1}
    # thesis-style figure (3-D path, error norm, per-axis errors) from the results folder
    from mm_cosim.plots_tracking import plot_tracking

    png = plot_tracking([tmp_path / "run", tmp_path / "run"], tmp_path / "fig.png", labels=["a", "b"])
    assert png.stat().st_size > 10_000
