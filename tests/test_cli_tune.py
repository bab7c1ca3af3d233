"""``mm-cosim tune``: best.ssv/best.toml record the experiment, --stop-time, bound warnings."""
from __future__ import annotations

import json
import shlex
import tomllib

from mm_cosim.cli.main import main
from mm_cosim.cosim.ssp import load_ssv

from demo_specs import tune_spec

SPEC = tune_spec(stop_time=3.0, maxiter=1, popsize=2, seed=3, kp_bounds=(5.0, 12.0))


def test_tune_records_the_experiment_and_warns_at_bounds(tmp_path, capsys):
    spec = tmp_path / "t.toml"
    spec.write_text(SPEC, encoding="utf-8")
    out = tmp_path / "out"
    # tuned at 1.5 s (the CLI override), not the spec's 3 s
    assert main(["tune", str(spec), "-o", str(out), "-j", "2", "--stop-time", "1.5", "--metrics", "full"]) == 0
    cap = capsys.readouterr()
    # the summary: objective and wall, gains, the best run's metrics with units, the files
    assert any(ln.startswith("itae: ") and " evaluations, wall " in ln for ln in cap.out.splitlines())
    assert "best gains: pid.kp = " in cap.out and "best run (e_" in cap.out
    assert any(ln.split()[:2] == ["itae", "[m.s2]"] for ln in cap.out.splitlines()), cap.out
    res = json.loads((out / "tune.json").read_text())
    assert res["stop_time"] == 1.5 and res["step"] == 0.01
    best = tomllib.loads((out / "best.toml").read_text())
    assert best["stop_time"] == 1.5 and best["step"] == 0.01 and best["metric"] == "itae"
    assert best["gains"] == res["best_gains"]
    assert "--stop-time 1.5 --step 0.01" in best["command"] and best["command"] in cap.out
    # the annotation in best.ssv carries the same experiment; the set still loads
    text = (out / "best.ssv").read_text()
    assert 'type="org.mm-cosim.tune"' in text and 'stopTime="1.5"' in text and 'step="0.01"' in text
    assert {p.name for p in load_ssv(out / "best.ssv").parameters} >= {"pid.kp", "pid.kd", "pid.ki"}
    # every gain at a bound is listed in tune.json and warned about on stderr
    for b in res["at_bound"]:
        assert f"warning: {b['gain']}" in cap.err
    assert ("warning:" in cap.err) == bool(res["at_bound"])
    # the round trip: the exact command reproduces the best metric
    argv = shlex.split(best["command"])
    assert argv[:2] == ["mm-cosim", "run"]
    # -q: errors only (the evaluations are reused: nothing runs again)
    assert main(["tune", str(spec), "-o", str(out), "-j", "2", "--stop-time", "1.5", "-q"]) == 0
    assert capsys.readouterr() == ("", "")
    assert main([*argv[1:], "-o", str(tmp_path / "rt"), "-q"]) == 0
    m = json.loads((tmp_path / "rt" / "metrics.json").read_text())
    assert abs(m["itae"] - best["best_metric"]) <= 1e-12 * max(1.0, abs(best["best_metric"]))


def test_bound_optima_flags_gains_within_one_percent_of_a_bound(tmp_path):
    from mm_cosim.sweep.tune import bound_optima, load_tune_spec

    spec = tmp_path / "t.toml"
    spec.write_text(SPEC, encoding="utf-8")
    s = load_tune_spec(spec)
    # kp range 7 (1 % = 0.07), kd range 39.5 (1 % = 0.395)
    got = bound_optima(s, {"pid.kp": 11.95, "pid.kd": 0.8})
    assert [(b["gain"], b["bound"]) for b in got] == [("pid.kp", "high"), ("pid.kd", "low")]
    assert bound_optima(s, {"pid.kp": 11.9, "pid.kd": 1.0}) == []
