"""The end-of-run summary: short, each quantity once, units, x/y/z on one row."""
from __future__ import annotations

import re

import pytest

from mm_cosim.cli.main import main


@pytest.mark.slow
def test_s3_eight_summary_is_short_with_units(tmp_path, capsys):
    assert main(["run", "ssp/s3_resolved", "--ssv", "eight", "-o", str(tmp_path / "r"), "--no-progress"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) <= 20, out
    text = "\n".join(out)
    assert out[0].startswith("s3_resolved: complete, 2700 steps of 0.01 s") and "sim/wall" in text
    # one row per quantity with x, y, z (and the max of the norm), units in brackets
    assert re.search(r"tracking plant\.ee_pose vs traj\.pose_d\s+x\s+y\s+z", text)
    pos = [ln for ln in out if "position" in ln and "RMS" in ln and "[m]" in ln]
    assert len(pos) >= 1 and len(pos[0].split("[m]")[1].split()) == 4
    assert any("ITAE [m.s2]" in ln for ln in out) and any("orientation RMS  [rad]" in ln for ln in out)
    assert "peak_wheel_speed" in text and "rad/s" in text
    # no repeated families, no long reprs
    assert text.count("position    RMS") == 1
    assert not re.search(r"\d\.\d{8,}", text)
    assert out[-1].startswith("results: ")


def test_summary_modes(tmp_path, capsys):
    args = ["run", "ssp/s3_resolved", "--ssv", "eight", "--stop-time", "0.3", "--no-progress"]
    assert main([*args, "-o", str(tmp_path / "a"), "--metrics", "none"]) == 0
    none = capsys.readouterr().out.strip().splitlines()
    assert len(none) == 2 and none[1].startswith("results:")
    assert main([*args, "-o", str(tmp_path / "b"), "--metrics", "full"]) == 0
    full = capsys.readouterr().out.strip().splitlines()
    assert any("norm: RMS" in ln for ln in full)
    assert main([*args, "-o", str(tmp_path / "c")]) == 0
    brief = capsys.readouterr().out.strip().splitlines()
    assert len(none) < len(brief) < len(full)


def test_real_time_figures_line():
    from mm_cosim.cli.summary import real_time_line

    line = real_time_line({"factor": 1.0, "steps": 500, "misses": 3, "lateness_s_p99": 0.00021,
                           "lateness_s_max": 0.0023, "compute_s_p99": 0.0008})
    assert line == ("real time x1: 3 missed deadlines in 500 steps, lateness p99 0.21 ms (max 2.3), "
                    "compute p99 0.8 ms")


def test_after_transient_from_the_start_is_not_repeated(tmp_path, capsys):
    # S2 measures "after the transient" from t = 0: the same numbers as the whole run
    assert main(["run", "ssp/s2_backstepping", "--stop-time", "0.05", "-o", str(tmp_path / "r"),
                 "--no-progress", "--metrics", "full"]) == 0
    import json

    tr = json.loads((tmp_path / "r" / "metrics.json").read_text())["tracking"]
    assert tr["after_transient"]["t_from"] == 0 and tr["after_transient"]["position"] == tr["position"]
    text = capsys.readouterr().out
    assert text.count("position    RMS") == 1 and "after t =" not in text


def test_sweep_summary_order_units_and_vectors():
    """Rows as sweep.parquet holds them: the scenario's metrics, then the tracking norms,
    a vector summed over its axes (and labelled so), no window start, failed runs left out."""
    from mm_cosim.cli.summary import sweep_metric_lines

    def row(i, status="complete"):
        return {"run_id": f"run_{i:04d}", "status": status, "metric:peak_wheel_speed": 4.0 + i,
                "metric:tracking.after_transient.t_from": 3.0,
                "metric:tracking.position.rms_norm": 0.01 * (i + 1),
                "metric:tracking.position.itae[1]": 1.0, "metric:tracking.position.itae[2]": 2.0,
                "metric:tracking.position.itae[3]": float(i)}

    rows = [row(0), row(1), row(2), row(9, "failed")]
    specs = {"peak_wheel_speed": ("peak_abs", {"signal": "ctrl.wheel_cmd"})}
    lines = sweep_metric_lines(rows, "brief", specs=specs, units={"ctrl.wheel_cmd[1]": "rad/s"})
    assert lines[0].split() == ["metrics", "over", "3", "complete", "runs", "min", "median", "max"]
    assert [ln.split()[0] for ln in lines[1:]] == ["peak_wheel_speed", "tracking.position.rms_norm",
                                                   "tracking.position.itae"]
    assert lines[1].split()[1:] == ["[rad/s]", "4", "5", "6"]
    assert lines[3].split()[1:] == ["(x+y+z)", "[m.s2]", "3", "4", "5"]
    assert sweep_metric_lines(rows, "brief", brief_rows=1)[-1] == "  (+2 more metrics: --metrics full)"
    assert sweep_metric_lines(rows, "none") == []
