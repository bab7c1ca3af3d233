"""The CLI of the master: run/inspect/validate/pack/plot, exit codes 0/2/1, no traceback
unless --debug. The installed ``mm-cosim`` script is run as a subprocess once per code."""
import json
import os
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from mm_cosim.cli.main import main
from mm_cosim.cosim.writer import SsdWriter
from mm_cosim.results import read_results

DEMO = "ssp/demo_pid"


def cli(*args, env=None):
    exe = shutil.which("mm-cosim")
    cmd = [exe] if exe else [sys.executable, "-m", "mm_cosim.cli.main"]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, env={**os.environ, **(env or {})})


def test_subprocess_exit_codes(tmp_path):
    ok = cli("run", DEMO, "--stop-time", "0.6", "--out", str(tmp_path / "ok"), "--plot", "--csv")
    assert ok.returncode == 0, ok.stderr
    assert "rms_error" in ok.stdout and "peak_force" in ok.stdout and (tmp_path / "ok" / "plot.png").stat().st_size > 10_000
    csv = np.loadtxt(tmp_path / "ok" / "timeseries.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(csv[:, 3], read_results(tmp_path / "ok").columns["plant.x"])
    bad = cli("run", DEMO, "--step", "-1")
    assert bad.returncode == 2 and "step must be > 0" in bad.stderr and "Traceback" not in bad.stderr
    d = tmp_path / "faulty"
    w = SsdWriter("faulty", stop_time=0.1, step=0.01)
    w.component("src", "resources/faulty.fmu", params={"nan_at": 0.05})
    w.write(d)
    fail = cli("run", str(d), "--out", str(tmp_path / "fail"))
    assert fail.returncode == 1, fail.stderr
    assert "run failed: unit 'src': output 'y' became nan at t=0.05 s" in fail.stderr
    assert "Traceback" not in fail.stderr
    assert json.loads((tmp_path / "fail" / "manifest.json").read_text())["status"] == "incomplete"


def test_main_exit_codes_and_debug(tmp_path, capsys):
    assert main(["run", DEMO, "--stop-time", "0.05", "--out", str(tmp_path / "a"), "--param", "pid.kp=12",
                 "--algorithm", "gauss-seidel", "--ssv", "soft"]) == 0
    man = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert man["algorithm"] == "gauss-seidel" and man["parameters_applied"]["pid.kp"]["value"] == 12
    assert man["parameters_applied"]["plant.m"]["value"] == 2.0
    assert main(["run", DEMO, "--param", "pid.kp"]) == 2
    assert "expected COMP.VAR=VALUE" in capsys.readouterr().err
    assert main(["run", "ssp/no_such_system"]) == 2
    assert "no such SSP file or folder" in capsys.readouterr().err
    from mm_cosim.errors import ConfigError

    with pytest.raises(ConfigError):
        main(["run", DEMO, "--stop-time", "-1", "--debug"])
    with pytest.raises(ConfigError):
        main(["--debug", "run", DEMO, "--stop-time", "-1"])


def test_inspect_validate_pack_and_plot(tmp_path, capsys):
    assert main(["inspect", DEMO]) == 0
    out = capsys.readouterr().out
    assert "plant.x" in out and "pid.y" in out and "gains.ssv" in out
    assert main(["validate", DEMO]) == 0
    assert "valid" in capsys.readouterr().out
    ssp = tmp_path / "demo.ssp"
    assert main(["pack", DEMO, "-o", str(ssp)]) == 0
    names = set(zipfile.ZipFile(ssp).namelist())
    # one FMU per component (its start values are that component's applied parameters)
    assert {"SystemStructure.ssd", "gains.ssv", "soft.ssv", "resources/pid.fmu",
            "resources/plant.fmu", "resources/ref.fmu"} <= names
    assert main(["inspect", str(ssp)]) == 0
    capsys.readouterr()
    # the packed archive runs without the build cache, and FMPy reads its FMUs
    from fmpy import read_model_description

    with zipfile.ZipFile(ssp) as zf:
        zf.extract("resources/pid.fmu", tmp_path)
    assert main(["inspect", str(tmp_path / "resources/pid.fmu")]) == 0
    assert "kp" in capsys.readouterr().out
    assert main(["validate", str(tmp_path / "resources/pid.fmu")]) == 0
    assert read_model_description(str(tmp_path / "resources/pid.fmu")).modelName == "PidController"
    assert main(["run", str(ssp), "--stop-time", "0.1", "--out", str(tmp_path / "r1")]) == 0
    assert main(["run", DEMO, "--stop-time", "0.1", "--ssv", "soft", "--out", str(tmp_path / "r2")]) == 0
    png = tmp_path / "cmp.png"
    assert main(["plot", str(tmp_path / "r1"), str(tmp_path / "r2"), "-o", str(png), "--label", "default",
                 "--label", "soft", "--var", "plant.x"]) == 0
    assert png.stat().st_size > 10_000
    assert main(["plot", str(tmp_path / "r1"), "-o", str(png), "--var", "plant.nope"]) == 2
    assert main(["plot", str(tmp_path / "nothing"), "-o", str(png)]) == 2


def test_validate_reports_schema_and_wiring_errors(tmp_path, capsys):
    d = tmp_path / "bad"
    shutil.copytree(DEMO, d)
    ssd = d / "SystemStructure.ssd"
    ssd.write_text(ssd.read_text().replace('kind="output"><ssc:Real unit="m/s"/>', 'kind="sideways"><ssc:Real unit="m/s"/>'))
    assert main(["validate", str(d)]) == 2
    err = capsys.readouterr().err
    assert "connector 'v' has invalid kind 'sideways'" in err


def test_validate_reports_schema_order(tmp_path, capsys):
    d = tmp_path / "order"
    shutil.copytree(DEMO, d)
    ssd = d / "SystemStructure.ssd"
    text = ssd.read_text()
    block = text[text.index("    <ssd:ParameterBindings>"):text.index("    <ssd:Elements>")]
    text = text.replace(block, "").replace("    </ssd:Connections>\n", "    </ssd:Connections>\n" + block)
    ssd.write_text(text)
    assert main(["run", str(d), "--stop-time", "0.01", "--out", str(tmp_path / "r")]) == 0  # lenient
    capsys.readouterr()
    assert main(["validate", str(d)]) == 2
    out = capsys.readouterr()
    assert "schema: ERROR (line" in out.out and "Element 'ssd:ParameterBindings': This element is not expected" in out.out
