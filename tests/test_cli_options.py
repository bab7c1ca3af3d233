"""One CLI convention: shared options, FMPy aliases, subcommand usage, close matches, progress."""
from __future__ import annotations

import csv
import io

import pytest

from demo_specs import sweep_spec, write

from mm_cosim.cli.main import build_parser, main

DEMO = "ssp/demo_pid"


def _options(parser):
    return {s for a in parser._actions for s in a.option_strings}


def test_every_subcommand_has_quiet_and_debug():
    parser = build_parser()
    sub = parser._mm_sub
    assert set(sub.choices) >= {"run", "sweep", "tune", "plot", "report", "pack", "export", "inspect",
                                "validate", "faults", "hil", "emulate-drives"}
    for name, p in sub.choices.items():
        opts = _options(p)
        assert {"-q", "--debug"} <= opts, name
    for name in ("run", "sweep", "tune", "plot", "report", "pack", "export"):
        assert {"-o", "--out"} <= _options(sub.choices[name]), name
    for name in ("sweep", "tune"):
        assert {"-j", "--jobs", "--workers"} <= _options(sub.choices[name]), name
    faults = next(a for a in sub.choices["faults"]._actions if hasattr(a, "choices") and a.choices)
    assert {"-j", "--jobs", "-q"} <= _options(faults.choices["summary"])


def test_old_spellings_still_parse_and_are_hidden():
    parser = build_parser()
    a = parser.parse_args(["plot", "r1", "--output", "x.png"])
    assert a.out == "x.png"
    a = parser.parse_args(["sweep", "spec.toml", "--workers", "3"])
    assert a.jobs == 3
    a = parser.parse_args(["sweep", "spec.toml", "-j", "2", "-o", "d"])
    assert (a.jobs, a.out) == (2, "d")
    help_text = parser._mm_sub.choices["plot"].format_help()
    assert "--output" not in help_text and "-o OUT, --out OUT" in help_text.replace("FILE.png", "OUT")


def test_unknown_option_shows_subcommand_usage_and_suggestion(capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", DEMO, "--stop-tme", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "usage: mm-cosim run" in err and "did you mean --stop-time" in err
    with pytest.raises(SystemExit):
        main(["sweep", "x.toml", "--job", "2", "--bogus-flag"])
    err = capsys.readouterr().err
    assert "usage: mm-cosim sweep" in err


def test_param_name_close_match(tmp_path, capsys):
    rc = main(["run", DEMO, "--param", "pid.KP=3", "--stop-time", "0.01", "-o", str(tmp_path / "r")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "did you mean pid.kp?" in err and "Traceback" not in err


def test_fmpy_aliases(tmp_path, capsys):
    out_csv = tmp_path / "out.csv"
    rc = main(["run", DEMO, "--step-size", "0.001", "--stop-time", "0.05", "--start-values", "pid.kp", "7",
               "--output-file", str(out_csv), "--output-interval", "0.01", "-o", str(tmp_path / "r"),
               "--metrics", "none", "-q"])
    assert rc == 0
    assert capsys.readouterr().out == ""  # -q: errors only
    rows = list(csv.reader(io.StringIO(out_csv.read_text())))
    assert rows[0][0] == "time" and "plant.x" in rows[0]
    assert [float(r[0]) for r in rows[1:]] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04, 0.05])
    import json

    m = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert m["step"] == 0.001 and m["parameters_applied"]["pid.kp"]["value"] == 7
    rc = main(["run", DEMO, "--stop-time", "0.05", "--output-file", str(out_csv), "--output-interval",
               "0.0015", "-o", str(tmp_path / "r2")])
    assert rc == 2
    assert "not a positive multiple" in capsys.readouterr().err
    assert main(["run", DEMO, "--start-values", "pid.kp"]) == 2  # a name without its value
    assert "NAME VALUE pairs" in capsys.readouterr().err


def test_progress_lines_without_terminal():
    import numpy as np

    from mm_cosim.cli.progress import RunProgress

    class Ex:
        n_steps, t_stop = 100, 1.0

    buf = io.StringIO()
    p = RunProgress("demo", stream=buf, tty=False, delay_s=0.0)
    p.on_start(Ex)
    for n in range(100):
        p.on_progress(n + 1, (n + 1) * 0.01, Ex)
    lines = buf.getvalue().splitlines()
    assert [int(ln.split(":")[1].split("%")[0]) for ln in lines] == list(np.arange(10, 101, 10))
    # short runs stay silent: nothing before the delay
    buf = io.StringIO()
    p = RunProgress("demo", stream=buf, tty=False, delay_s=3600.0)
    p.on_start(Ex)
    for n in range(100):
        p.on_progress(n + 1, (n + 1) * 0.01, Ex)
    assert buf.getvalue() == ""


def test_sweep_without_terminal_prints_percent_lines(tmp_path, capsys):
    spec = write(tmp_path / "s.toml", sweep_spec('[parameters."pid.kp"]\nvalues = [10.0, 20.0, 40.0, 80.0]',
                                                stop_time=0.2))
    assert main(["sweep", str(spec), "-o", str(tmp_path / "sw"), "-j", "2", "--no-plots"]) == 0
    out, err = capsys.readouterr()
    # the summary: status and wall, then min/median/max of each metric with its unit
    lines = out.splitlines()
    assert "sweep.parquet: 4 runs (4 complete); 0 reused, wall " in lines[0]
    assert lines[1].split()[:5] == ["metrics", "over", "4", "complete", "runs"]
    assert lines[1].split()[-3:] == ["min", "median", "max"]
    # (rms_error starts at t = 0.5 s, after these runs end: no value, no row)
    assert [ln.split()[:2] for ln in lines[2:]] == [["final_position", "[m]"], ["peak_force", "[N]"]]
    assert [ln for ln in err.splitlines() if ln.startswith("sweep: ")] == [
        "sweep: 25% (1/4 runs, 0 failed)", "sweep: 50% (2/4 runs, 0 failed)",
        "sweep: 75% (3/4 runs, 0 failed)", "sweep: 100% (4/4 runs, 0 failed)"]
    assert main(["sweep", str(spec), "-o", str(tmp_path / "sw2"), "-q", "--no-plots"]) == 0
    assert capsys.readouterr() == ("", "")
    # --metrics on the finished sweep (resumed: nothing runs again)
    again = ["sweep", str(spec), "-o", str(tmp_path / "sw"), "--resume", "--no-plots", "--metrics"]
    assert main([*again, "none"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 1
    assert main([*again, "full"]) == 0
    full = capsys.readouterr().out.splitlines()
    assert len(full) > 2 and all(len(ln.split()) >= 4 for ln in full[2:])
