"""S2 claims (thesis 4.2.2, 5.2, Table 5.3) on our JR2-3R Exudyn plant, through the master
with the real FMUs: conventional vs adaptive backstepping, ideal and uncertain parameter sets.

Gains as the thesis tuned them: by an evolutionary optimiser on the ideal condition, one set
per law for both conditions (``ideal``/``uncertain``; ssp/sweeps/tune_s2_*.toml); the Table 5.1
gains K1 = K2 = K3 = 3 I stay in ``ideal_k3``/``uncertain_k3`` and are measured beside them.

To keep the suite short the eight is run in 20 s (the .ssv: 30 s), stop 22 s, h = 2 ms (the
tuning's own horizon), payload 2 kg picked at 6 s and dropped at 16 s in the uncertain case.
The full-length 1 ms numbers are in docs/results_s1_s2.md.
"""
import json

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp

H = 0.002
REC = ["traj.pose_d*", "plant.ee_pose*", "ctrl.wheel_cmd*"]
SHORT = {"traj.duration": 20.0}
UNCERTAIN = {**SHORT, "traj.payload_t_on": 6.0, "traj.payload_t_off": 16.0}
LAWS = ("backstepping", "adaptive_backstepping")
#: Table 5.3, ITAE x/y/z
THESIS = {("ideal", "backstepping"): (3.388, 5.088, 0.285), ("ideal", "adaptive_backstepping"): (6.077, 5.598, 1.111),
          ("uncertain", "backstepping"): (175.973, 263.363, 533.306),
          ("uncertain", "adaptive_backstepping"): (6.352, 5.997, 3.977)}
#: the thesis' acceptability bound for the tuning ("both controllers give an acceptable control
#: performance under an ideal condition"): its largest ideal ITAE, per axis
ACCEPTABLE_ITAE = max(max(v) for (c, _), v in THESIS.items() if c == "ideal")


@pytest.fixture(scope="module")
def itae(build):
    out = {}
    for gains in ("", "_k3"):
        for cond, params in (("ideal", SHORT), ("uncertain", UNCERTAIN)):
            for law in LAWS:
                res = run_ssp(f"ssp/s2_{law}", ssv=cond + gains, step=H, stop_time=22.0, params=params, record=REC)
                assert res.status == "complete"
                out[gains, cond, law] = np.array(res.metrics["tracking"]["position"]["itae"])
    return out


def _ratio(itae, cond, gains=""):
    return itae[gains, cond, "backstepping"] / itae[gains, cond, "adaptive_backstepping"]


def _growth(itae, law, gains=""):
    return itae[gains, "uncertain", law] / itae[gains, "ideal", law]


@pytest.mark.slow
def test_tuned_gains_are_acceptable_at_the_ideal_condition(itae):
    """The tuning's bound: both tuned laws within the thesis' ideal ITAE on every axis."""
    for law in LAWS:
        assert np.all(itae["", "ideal", law] <= ACCEPTABLE_ITAE), (law, itae["", "ideal", law])


@pytest.mark.slow
def test_tuning_improves_on_table_5_1_gains_at_the_ideal_condition(itae):
    for law in LAWS:
        assert itae["", "ideal", law].sum() < 0.5 * itae["_k3", "ideal", law].sum(), law


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured with the tuned gains (20 s eight, h = 2 ms): ITAE x/y/z conventional "
    "0.0987/0.255/0.923, adaptive 0.0010/0.00015/0.0005 (ratio 99/1674/1853; Table 5.1 gains: "
    "31/115/143): tuning both laws on the ideal condition drives both to high gains (K1, K2 near the "
    "15 1/s bound), and the observer (K3 = 30) then removes the 10 % model error almost entirely while "
    "the conventional law, without integral action, keeps a steady gravity error"))
def test_ideal_both_laws_similar(itae):
    r = _ratio(itae, "ideal")
    assert np.all((r <= 3.0) & (r >= 1 / 3.0)), r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured with the tuned gains (20 s eight, h = 2 ms): ITAE x/y/z conventional "
    "0.540/0.157/1.002, adaptive 0.0369/0.0214/0.0360, ratio 14.6/7.3/27.8 (claim >= 10 on every "
    "axis: y misses; Table 5.1 gains: 2.6/2.8/2.0)"))
def test_uncertain_adaptive_ten_times_smaller(itae):
    assert np.all(_ratio(itae, "uncertain") >= 10.0), _ratio(itae, "uncertain")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured with the tuned gains (20 s eight, h = 2 ms): ideal -> uncertain ITAE growth "
    "conventional 5.5/0.61/1.09, adaptive 37/140/72 (Table 5.1 gains: 1.8/0.73/0.61 and 22/30/43); "
    "thesis 52-1871 and 1.05-3.6: inverted. The conventional error is dominated by the model error "
    "present in both conditions, the adaptive one starts from almost nothing at the ideal condition"))
def test_conventional_degrades_far_more_than_adaptive(itae):
    """Table 5.3: ideal -> uncertain the conventional ITAE grows 52-1871x, the adaptive 1.05-3.6x:
    conventional growth >= 10 and adaptive growth <= 4 on every axis."""
    g_c, g_a = _growth(itae, "backstepping"), _growth(itae, "adaptive_backstepping")
    assert np.all(g_c >= 10.0) and np.all(g_a <= 4.0), (g_c, g_a)


@pytest.mark.slow
def test_adaptive_beats_conventional_in_both_conditions(itae):
    """What does hold on our plant, with the tuned and with the Table 5.1 gains."""
    for gains in ("", "_k3"):
        for cond in ("ideal", "uncertain"):
            assert np.all(_ratio(itae, cond, gains) > 1.5), (gains, cond, _ratio(itae, cond, gains))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured ITAE x/y/z (20 s eight, h = 2 ms): conventional 2.74/2.88/15.0, adaptive "
    "0.088/0.025/0.105 (ratio 31/115/143): the 10 % nominal-model error of the ideal condition "
    "(gravity mis-compensated by 10 %) leaves the conventional law, which has no integral "
    "action, a steady error that the observer removes"))
def test_ideal_both_laws_similar_table_5_1_gains(itae):
    r = _ratio(itae, "ideal", "_k3")
    assert np.all((r <= 3.0) & (r >= 1 / 3.0)), r


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured ITAE x/y/z (20 s eight, h = 2 ms): conventional 4.86/2.11/9.18, adaptive "
    "1.90/0.76/4.51 (ratio 2.6/2.8/2.0, claim >= 10): with K3 = 3 the observer's 0.33 s time "
    "constant lags the Coulomb-friction reversals and the payload steps"))
def test_uncertain_adaptive_ten_times_smaller_table_5_1_gains(itae):
    assert np.all(_ratio(itae, "uncertain", "_k3") >= 10.0), _ratio(itae, "uncertain", "_k3")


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
    # which compiled Exudyn the in-process plant ran on (their last bits differ)
    assert res.manifest["versions"]["exudyn_module"] in ("exudynCPPfast", "exudynCPP")
    # thesis-style figure (3-D path, error norm, per-axis errors) from the results folder
    from mm_cosim.plots_tracking import plot_tracking

    png = plot_tracking([tmp_path / "run", tmp_path / "run"], tmp_path / "fig.png", labels=["a", "b"])
    assert png.stat().st_size > 10_000
