"""--isolate: a unit in a worker process. A segfault or abort of native code, or a doStep
that never returns (with --step-timeout), ends the run with exit 1 naming unit, time and
signal, and the rows up to then are kept; isolated results equal in-process ones. Real
C FMUs (mm_cosim.cosim.testfmu), compiled with gcc here."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.cosim.testfmu import build_c_test_fmu, ring_ssp
from mm_cosim.errors import UnitCrashed
from mm_cosim.results import read_results

CLI = [sys.executable, "-m", "mm_cosim.cli.main"]


@pytest.fixture(scope="module")
def cfmu(tmp_path_factory):
    return build_c_test_fmu(tmp_path_factory.mktemp("ctest"))


def _cli(tmp: Path, *args, timeout=300):
    t = tmp / "tmpdir"
    t.mkdir(exist_ok=True)
    r = subprocess.run([*CLI, "run", *map(str, args)], env={**os.environ, "TMPDIR": str(t)},
                       capture_output=True, text=True, timeout=timeout)
    return r, sorted(os.listdir(t))


def test_isolated_ring_equals_in_process(tmp_path, cfmu):
    d = ring_ssp(tmp_path / "r", cfmu, n=3, stop_time=0.1, step=0.01)
    for alg in ("jacobi", "gauss-seidel"):
        a = run_ssp(d, algorithm=alg)
        b = run_ssp(d, algorithm=alg, isolate=True)
        assert b.manifest["units"]["a0"]["participant"] == "IsolatedParticipant"
        assert set(a.columns) == set(b.columns)
        for k in a.columns:
            np.testing.assert_array_equal(a.columns[k], b.columns[k], err_msg=k)


@pytest.mark.parametrize("param,sig", [("crash_at", "SIGSEGV"), ("abort_at", "SIGABRT")])
def test_native_crash_ends_the_run_with_results(tmp_path, cfmu, param, sig):
    d = ring_ssp(tmp_path / "r", cfmu, stop_time=1.0, step=0.01, params={"a1": {param: 0.5}})
    out = tmp_path / "out"
    r, left = _cli(tmp_path, d, "--isolate", "--out", out)
    assert r.returncode == 1, r.stderr
    assert f"unit 'a1' at t=0.5 s" in r.stderr and sig in r.stderr
    back = read_results(out)
    assert back.status == "incomplete"
    assert back.manifest["error"]["type"] == "UnitCrashed"
    assert back.manifest["error"]["signal"] == sig and back.manifest["error"]["time"] == 0.5
    assert back.columns["time"][-1] == pytest.approx(0.5) and len(back.columns["time"]) == 51
    assert left == []  # the parent removed the extracted FMU


def test_blocking_do_step_hits_the_step_timeout(tmp_path, cfmu):
    d = ring_ssp(tmp_path / "r", cfmu, stop_time=1.0, step=0.01, params={"a2": {"block_at": 0.2}})
    out = tmp_path / "out"
    r, left = _cli(tmp_path, d, "--isolate", "--step-timeout", "2", "--out", out, timeout=120)
    assert r.returncode == 1, r.stderr
    assert "unit 'a2' at t=0.2 s" in r.stderr and "within 2 s" in r.stderr
    back = read_results(out)
    assert back.status == "incomplete" and back.manifest["step_timeout_s"] == 2.0
    assert back.columns["time"][-1] == pytest.approx(0.2)
    assert left == []


def test_isolation_per_component_in_the_ssd(tmp_path, cfmu):
    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=1.0, step=0.01, params={"a1": {"crash_at": 0.3}})
    ssd = d / "SystemStructure.ssd"
    text = ssd.read_text()
    start = text.index('<ssd:Component name="a1"')
    end = text.index("</ssd:Component>", start)
    ssd.write_text(text[:end] + '<ssd:Annotations><ssc:Annotation type="org.mm-cosim.component">'
                   '<mm:Isolation enabled="true"/></ssc:Annotation></ssd:Annotations>' + text[end:])
    with pytest.raises(UnitCrashed, match=r"unit 'a1' at t=0.3 s: worker process killed by SIGSEGV") as e:
        run_ssp(d)
    res = e.value.result
    assert res.manifest["units"]["a1"]["participant"] == "IsolatedParticipant"
    assert res.manifest["units"]["a0"]["participant"] == "FMUParticipant"
    assert res.manifest["isolation"] == {"a0": "in-process: not selected for isolation", "a1": "worker process"}
    assert len(res.columns["time"]) == 31


def test_isolate_names_are_checked_and_replaced_units_stay_in_process(tmp_path, cfmu):
    """An unknown name is refused at load; a replace= participant (how a HIL adapter
    joins) stays in-process, and the manifest says so."""
    from mm_cosim.cosim.fmu_unit import make_fmu_participant
    from mm_cosim.errors import ConfigError

    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.05, step=0.01)
    with pytest.raises(ConfigError, match=r"isolate names unknown component\(s\) nope; components: a0, a1"):
        run_ssp(d, isolate=["nope"])
    other = make_fmu_participant("a0", d / "resources" / "CTest.fmu")
    with pytest.raises(ConfigError, match=r"a0 are given with replace="):
        run_ssp(d, isolate=["a0"], replace={"a0": other})
    ref = run_ssp(d)
    r = run_ssp(d, isolate=True, replace={"a0": make_fmu_participant("a0", d / "resources" / "CTest.fmu")})
    assert r.manifest["isolation"]["a1"] == "worker process"
    assert r.manifest["isolation"]["a0"].startswith("in-process: a replace= participant")
    assert ref.manifest["isolation"] is None
    for k, v in ref.columns.items():
        np.testing.assert_array_equal(r.columns[k], v)


def test_sigterm_while_an_isolated_unit_blocks(tmp_path, cfmu):
    """No --step-timeout: the blocked worker is killed on SIGTERM, the run ends with 143."""
    import json
    import signal
    import time

    d = ring_ssp(tmp_path / "r", cfmu, stop_time=1.0, step=0.01, params={"a2": {"block_at": 0.2}})
    out = tmp_path / "out"
    t = tmp_path / "tmpdir"
    t.mkdir()
    p = subprocess.Popen([*CLI, "run", str(d), "--isolate", "--out", str(out)], env={**os.environ, "TMPDIR": str(t)},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 120  # hang guard
        while time.monotonic() < t_end:
            try:
                if json.loads((out / "manifest.json").read_text()).get("status") == "running":
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.2)
        time.sleep(4)  # the 20 steps to the blocking one take a fraction of that
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 143, err
    back = read_results(out)
    assert back.manifest["error"]["signal"] == "SIGTERM" and back.status == "incomplete"
    assert 0.0 < back.columns["time"][-1] <= 0.2 + 1e-9
    assert os.listdir(t) == []
