"""Gain tuning: differential evolution over the demo PID gains, real runs on the pool."""
from __future__ import annotations

import json
import textwrap

import pytest

from mm_cosim.cli.main import main
from mm_cosim.errors import ConfigError
from mm_cosim.sweep import read_table
from mm_cosim.sweep.tune import load_tune_spec, run_tune

from demo_specs import DEMO, ROOT, tune_spec

SPEC = tune_spec(stop_time=1.5, maxiter=2, popsize=3, seed=5)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune")
    spec_file = tmp / "tune.toml"
    spec_file.write_text(SPEC, encoding="utf-8")
    spec = load_tune_spec(spec_file)
    return spec, run_tune(spec, tmp / "out", workers=2), tmp / "out"


def test_tune_improves_on_the_starting_gains(tuned):
    spec, res, out = tuned
    # start kp=10, kd=2 is sluggish: a small DE budget must at least halve the ITAE
    assert res["baseline_metric"] > 0 and res["best_metric"] < 0.5 * res["baseline_metric"], res
    assert res["start_gains"] == {"pid.kp": 10.0, "pid.kd": 2.0}
    for name, (lo, hi) in zip(res["best_gains"], [(5.0, 200.0), (0.5, 40.0)]):
        assert lo <= res["best_gains"][name] <= hi
    # population 3 x 2 gains, initial + 2 generations, evaluated on the pool, one run each
    assert res["evaluations"] == 18 and len(res["generations"]) == 2
    assert res["generations"][-1]["best_metric"] == pytest.approx(res["best_metric"])
    evals = read_table(out / "evals.parquet")
    assert set(evals["status"]) == {"complete"} and len(evals["run_id"]) == res["runs"] >= 18
    assert min(evals["metric:itae"]) == pytest.approx(res["best_metric"])
    assert json.loads((out / "tune.json").read_text())["best_gains"] == res["best_gains"]


def test_best_ssv_reproduces_the_best_metric_through_the_master(tuned, tmp_path):
    from mm_cosim.cosim import run_ssp

    spec, res, out = tuned
    run = run_ssp(DEMO, stop_time=1.5, step=0.01, ssv=str(out / "best.ssv"), out=tmp_path / "best")
    assert run.status == "complete"
    assert run.metrics["itae"] == pytest.approx(res["best_metric"], rel=1e-12)
    assert run.manifest["parameters"]["pid.kp"] == pytest.approx(res["best_gains"]["pid.kp"], rel=1e-15)
    # the untuned gain of the base set (gains.ssv) is kept
    assert run.manifest["parameters"]["pid.ki"] == 20.0


def test_tune_spec_errors_name_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.replace("bounds = [5.0, 200.0]", "bounds = [200.0, 5.0]"), encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_tune_spec(bad)
    assert ei.value.element == 'gains."pid.kp".bounds'
    bad.write_text(SPEC.replace("start = 10.0", "start = 500.0"), encoding="utf-8")
    assert main(["tune", str(bad)]) == 2
    err = capsys.readouterr().err
    assert 'gains."pid.kp".start: 500.0 is outside the bounds' in err and "Traceback" not in err
    bad.write_text(textwrap.dedent(SPEC).replace('metric = "itae"\n', ""), encoding="utf-8")
    with pytest.raises(ConfigError, match="tune.metric"):
        load_tune_spec(bad)


def test_same_spec_and_seed_give_the_same_gains(tuned, tmp_path):
    """Tuning is reproducible from the spec and its seed (fresh output folder, no cached runs)."""
    spec, res, _ = tuned
    again = run_tune(spec, tmp_path / "again", workers=2)
    assert again["best_gains"] == res["best_gains"] and again["best_metric"] == res["best_metric"]
    assert [g["best_metric"] for g in again["generations"]] == [g["best_metric"] for g in res["generations"]]


SCENARIO_SPECS = sorted((ROOT / "ssp" / "sweeps").glob("tune_s[12]_*.toml"))


@pytest.mark.parametrize("spec_file", SCENARIO_SPECS, ids=lambda p: p.stem)
def test_scenario_tune_specs_and_the_shipped_gains(spec_file):
    """S1/S2 specs load (gains exist in the SSP, bounds valid, seeded, ITAE sum on the ideal
    condition); the shipped parameter sets carry ONE gain set per law for every condition, inside
    the spec's bounds; the thesis' gains are kept in the *_thesis / *_k3 sets."""
    from mm_cosim.cosim.ssp import load_ssv

    spec = load_tune_spec(spec_file)
    assert spec.metric == "tracking.position.itae" and spec.seed == 16
    conds = ("ideal", "uncertain") if spec_file.stem.startswith("tune_s2") else ("pickplace", "circle")
    thesis = "_k3" if conds[0] == "ideal" else "_thesis"
    assert spec.ssv == conds[0] + thesis
    sets = {c: {p.name: p.value for p in load_ssv(spec.ssp / f"{c}.ssv").parameters} for c in conds}
    for g in spec.gains:
        vals = {sets[c][g.variable] for c in conds}
        assert len(vals) == 1, (g.variable, vals)  # one gain set for both conditions
        assert g.low <= vals.pop() <= g.high
        ref = {p.name: p.value for p in load_ssv(spec.ssp / f"{conds[0]}{thesis}.ssv").parameters}
        assert ref[g.variable] == g.start  # the thesis' gain is the tuning's start
