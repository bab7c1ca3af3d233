"""HTML reports of real runs (S2 adaptive backstepping, demo PID) and a real sweep, opened in
a real headless Chromium (Debian package ``chromium``)."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from demo_specs import DEMO, ROOT, sweep_spec, write

from mm_cosim.cli.main import main

S2 = ROOT / "ssp" / "s2_adaptive_backstepping"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    from mm_cosim.cosim import run_ssp
    from mm_cosim.sweep import load_spec, run_sweep

    tmp = tmp_path_factory.mktemp("report")
    # short S2 horizon with the payload picked at 0.3 s: a 6-D pose path and one event
    s2 = run_ssp(S2, stop_time=0.6, ssv="uncertain", params={"traj.payload_t_on": 0.3}, out=tmp / "s2")
    d1 = run_ssp(DEMO, stop_time=1.5, step=0.01, ssv="gains", params={"pid.kp": 20.0}, out=tmp / "kp20")
    d2 = run_ssp(DEMO, stop_time=1.5, step=0.01, ssv="gains", params={"pid.kp": 80.0}, out=tmp / "kp80")
    spec = write(tmp / "sweep.toml", sweep_spec("""
[parameters."pid.kp"]
values = [20.0, 80.0]
[parameters."plant.m"]
values = [1.0, 2.0]
""", stop_time=1.0))
    sw = run_sweep(load_spec(spec), tmp / "sweep", workers=2, make_plots=False)
    assert {s2.status, d1.status, d2.status} == {"complete"}
    out = tmp / "report.html"
    assert main(["report", str(sw.out_dir), str(tmp / "s2"), str(tmp / "kp20"), str(tmp / "kp80"),
                 "-o", str(out)]) == 0
    return tmp, out


def figures(html: str) -> list[dict]:
    m = re.search(r"var FIGS=(\[.*?\]);\n", html, re.S)
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_is_self_contained_and_has_every_section(results):
    tmp, out = results
    html = out.read_text(encoding="utf-8")
    # nothing to fetch: no external scripts, styles or images
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)\s*=", html, re.I)
    assert "Plotly.newPlot" in html and len(html) > 1_000_000  # plotly.js inlined
    figs = figures(html)
    traces = [t for f in figs for t in f["data"]]
    path3d = [t for t in traces if t["type"] == "scatter3d"]
    assert [t["name"] for t in path3d] == ["s2 desired", "s2 actual (plant.ee_pose)"]
    assert len(path3d[0]["x"]) == 601  # 0.6 s at the SSP's 1 ms step
    norms = [t["name"] for t in traces if "error|" in t.get("name", "")]
    assert norms == ["s2 |position error|", "s2 |orientation error|", "kp20 |position error|",
                     "kp80 |position error|"]
    # actuator commands: one figure per command signal, the runs overlaid (colour by run)
    def text(x):
        return x.get("text") if isinstance(x, dict) else x

    act_figs = {text(f["layout"].get("title")): f for f in figs
                if text(f["layout"].get("title")) in ("ctrl.wheel_cmd", "ctrl.joint_cmd", "pid.u")}
    assert set(act_figs) == {"ctrl.wheel_cmd", "ctrl.joint_cmd", "pid.u"}
    pid = act_figs["pid.u"]["data"]
    assert [t["legendgroup"] for t in pid] == ["kp20", "kp80"] and pid[0]["line"]["color"] != pid[1]["line"]["color"]
    assert {"s2 [1]", "s2 [4]"} <= {t["name"] for t in act_figs["ctrl.wheel_cmd"]["data"]}
    assert text(act_figs["pid.u"]["layout"]["yaxis"]["title"]) == "pid.u (N)"
    # the 3-D path is framed (equal scale, no squashed axis) and no table shows None
    scene = next(f["layout"]["scene"] for f in figs if "scene" in f["layout"])
    assert scene["aspectmode"] == "manual" and min(scene["aspectratio"].values()) >= 0.25
    assert "<td>None</td>" not in html
    heat = [t for t in traces if t["type"] == "heatmap"]
    assert heat and heat[0]["x"] == ["20", "80"] and heat[0]["y"] == ["1", "2"]  # category axes
    assert all(v is not None and v > 0 for row in heat[0]["z"] for v in row)
    # the payload pick is labelled on the time plots
    notes = [a for f in figs for a in f["layout"].get("annotations", [])]
    assert any("traj.payload 0→2" in a["text"] and abs(a["x"] - 0.3) < 2e-3 for a in notes)
    for title in ("Sweep sweep", "Runs", "Metrics", "Path: desired vs actual", "Tracking errors",
                  "Actuator commands", "Events and fault labels", "Robustness maps"):
        assert title in html


def test_report_of_a_missing_folder_is_a_config_error(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope"), "-o", str(tmp_path / "r.html")]) == 2
    assert "nope: not a run folder" in capsys.readouterr().err


def _chromium_status(page: Path, profile: Path) -> str:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
           "--virtual-time-budget=20000", "--dump-dom", page.as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    m = re.search(r'<div id="mm-status">(MM-STATUS:[^<]*)</div>', res.stdout)
    assert m, f"no status marker in the DOM (rc {res.returncode}): {res.stderr[-2000:]}"
    return m.group(1)


@pytest.mark.skipif(CHROMIUM is None, reason="needs a headless browser: apt-get install chromium")
def test_report_renders_in_headless_chromium(results, tmp_path):
    tmp, out = results
    n = len(figures(out.read_text(encoding="utf-8")))
    assert _chromium_status(out, tmp_path / "profile") == f"MM-STATUS: ok plots={n}/{n} errors=0"
    # the marker does catch a broken page
    bad = tmp_path / "bad.html"
    bad.write_text(out.read_text(encoding="utf-8").replace("<body>", "<body><script>noSuchFunction();</script>", 1),
                   encoding="utf-8")
    status = _chromium_status(bad, tmp_path / "profile2")
    assert status.startswith("MM-STATUS: fail") and "errors=1" in status and "noSuchFunction" in status
