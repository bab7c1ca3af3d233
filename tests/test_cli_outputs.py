"""``-o/--out`` and ``--format json`` wherever a subcommand produces a report
(inspect, validate, faults summary/check), ``--metrics`` wherever a summary is printed,
and plot warnings that name the option of the command the user typed."""
from __future__ import annotations

import json
import shutil

from mm_cosim.cli.main import build_parser, main

DEMO = "ssp/demo_pid"


def _options(parser):
    return {s for a in parser._actions for s in a.option_strings}


def _sub(parser, *names):
    p = parser._mm_sub.choices[names[0]]
    for n in names[1:]:
        p = next(a for a in p._actions if getattr(a, "choices", None) and n in a.choices).choices[n]
    return p


def test_out_format_jobs_and_metrics_where_they_apply():
    parser = build_parser()
    writers = [("run",), ("sweep",), ("tune",), ("plot",), ("report",), ("pack",), ("export",), ("inspect",),
               ("validate",), ("faults", "summary"), ("faults", "check")]
    for names in writers:
        assert {"-o", "--out"} <= _options(_sub(parser, *names)), names
    for names in (("inspect",), ("validate",), ("faults", "check")):
        assert "--format" in _options(_sub(parser, *names)), names
    for names in (("sweep",), ("tune",), ("faults", "summary")):
        assert {"-j", "--jobs", "--workers"} <= _options(_sub(parser, *names)), names
    for names in (("run",), ("sweep",), ("tune",)):
        assert "--metrics" in _options(_sub(parser, *names)), names
    # the old export spelling still parses, hidden
    a = parser.parse_args(["export", "pid_controller", "--output", "x.fmu"])
    assert a.out == "x.fmu" and "--output" not in _sub(parser, "export").format_help()


def test_inspect_json_and_text_files(tmp_path, capsys, build):
    assert main(["inspect", DEMO, "-o", str(tmp_path / "d.json")]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'd.json'}"
    d = json.loads((tmp_path / "d.json").read_text())
    assert d["kind"] == "ssp" and d["name"] == "demo_pid" and d["experiment"]["step"] == 0.001
    assert {c["name"] for c in d["components"]} == {"ref", "pid", "plant"}
    assert {"from": "pid.u", "to": "plant.F", "factor": None, "offset": None} in d["connections"]
    assert "gains.ssv" in d["parameter_sets"]
    plant = next(c for c in d["components"] if c["name"] == "plant")
    assert {"name": "v", "kind": "output", "unit": "m/s"} in plant["connectors"]
    # --format json to stdout: the same object
    assert main(["inspect", DEMO, "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == d
    # text to a file: the tables, wide (names not cut at 80 columns), no colour codes
    assert main(["inspect", DEMO, "-o", str(tmp_path / "d.txt"), "-q"]) == 0
    assert capsys.readouterr().out == ""
    text = (tmp_path / "d.txt").read_text()
    assert "resources/pid_controller.fmu" in text and "\x1b[" not in text
    # an FMU: its modelDescription, no FMU code run
    assert main(["inspect", str(build("pid_controller")), "--format", "json"]) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["kind"] == "fmu" and f["model_name"] == "PidController" and f["fmi_version"] == "2.0"
    kp = next(v for v in f["variables"] if v["name"] == "kp")
    assert kp["causality"] == "parameter" and kp["type"] == "Real"


def test_validate_writes_a_machine_readable_verdict(tmp_path, capsys):
    assert main(["validate", DEMO, "-o", str(tmp_path / "ok.json")]) == 0
    v = json.loads((tmp_path / "ok.json").read_text())
    assert v == {"path": DEMO, "valid": True, "errors": 0, "warnings": 0, "problems": []}
    capsys.readouterr()
    # a schema error: the verdict lists it, and the command still ends with exit 2
    d = tmp_path / "order"
    shutil.copytree(DEMO, d)
    ssd = d / "SystemStructure.ssd"
    text = ssd.read_text()
    block = text[text.index("    <ssd:ParameterBindings>"):text.index("    <ssd:Elements>")]
    ssd.write_text(text.replace(block, "").replace("    </ssd:Connections>\n", "    </ssd:Connections>\n" + block))
    assert main(["validate", str(d), "--format", "json"]) == 2
    cap = capsys.readouterr()
    v = json.loads(cap.out)
    assert v["valid"] is False and v["errors"] >= 1 and "1 error(s) found" in cap.err
    assert any("ParameterBindings" in p["message"] for p in v["problems"] if p["severity"] == "error")
    # a structural error (the SSP does not load): the verdict file says so, exit 2
    ssd.write_text(text.replace('kind="output"><ssc:Real unit="m/s"/>', 'kind="sideways"><ssc:Real unit="m/s"/>'))
    assert main(["validate", str(d), "-o", str(tmp_path / "bad.json")]) == 2
    v = json.loads((tmp_path / "bad.json").read_text())
    assert v["valid"] is False and "invalid kind 'sideways'" in v["problems"][0]["message"]
    assert "invalid kind 'sideways'" in capsys.readouterr().err


def test_faults_summary_and_check_write_files(tmp_path, capsys):
    rows = tmp_path / "one.json"
    assert main(["faults", "summary", "--cases", "onefault_wpi_a1", "-o", str(rows), "-j", "1"]) == 0
    out = capsys.readouterr().out
    assert "onefault_wpi_a1" in out and f"wrote {rows}" in out
    (r,) = json.loads(rows.read_text())
    assert r["case"] == "onefault_wpi_a1" and r["failed"] == [1] and r["rms_x"] > 0
    md = tmp_path / "one.md"
    assert main(["faults", "summary", "--cases", "onefault_wpi_a1", "--out", str(md), "-q"]) == 0
    assert capsys.readouterr().out == ""
    lines = md.read_text().splitlines()
    assert lines[0].startswith("| case |") and lines[2].startswith("| onefault_wpi_a1 | 3 | FL | wpi |")
    sc = '[{"kind": "dead", "target": "wheel_cmd[1]", "start": 20.0}]'
    assert main(["faults", "check", sc, "-o", str(tmp_path / "f.json")]) == 0
    f = json.loads((tmp_path / "f.json").read_text())
    assert f["faults"] == [{"index": 1, "kind": "dead", "target": "wheel_cmd[1]", "start_s": 20.0,
                            "when": None, "end_s": None, "fields": ""}]


def test_run_plot_warning_names_plot_var(tmp_path, capsys):
    args = ["run", "ssp/s3_resolved", "--ssv", "eight", "--stop-time", "0.05", "--plot", "--metrics", "none"]
    assert main([*args, "-o", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "mm-cosim: warning: not shown: " in err and "(choose with --plot-var)" in err
    assert "--var)" not in err
    # the panel list names each signal once (a signal in m and rad is two panels, one name)
    listed = err.split("more panels (", 1)[1].split(")", 1)[0].split(", ")
    assert len(listed) == len(set(listed))
    assert main([*args, "-o", str(tmp_path / "b"), "--plot-var", "plant.ee_pose"]) == 0
    assert "warning" not in capsys.readouterr().err and (tmp_path / "b" / "plot.png").stat().st_size > 10_000
    # plot: the same figure, its own option
    assert main(["plot", str(tmp_path / "a"), "-o", str(tmp_path / "p.png")]) == 0
    assert "(choose with --var)" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "a"), "-o", str(tmp_path / "p.png"), "-q"]) == 0
    assert capsys.readouterr() == ("", "")
    # -q: errors only, also for the commands that only say what they wrote
    assert main(["report", str(tmp_path / "a"), "-o", str(tmp_path / "r.html"), "-q"]) == 0
    assert main(["pack", DEMO, "-o", str(tmp_path / "d.ssp"), "-q"]) == 0
    assert capsys.readouterr() == ("", "") and (tmp_path / "r.html").is_file() and (tmp_path / "d.ssp").is_file()


def test_closed_pipe_ends_quietly():
    """``mm-cosim ... | head -1``: the reader leaves before the output; no "internal error"."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "mm_cosim.cli.main", "export", "--list", "--all"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # closed long before the CLI has imported anything and prints
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 141, err
    assert err == ""
