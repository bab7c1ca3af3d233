"""Results that survive: a live results folder (spill + ``running`` manifest), SIGINT and
SIGTERM ending a run between steps (exit 130/143, status incomplete, the signal as the
reason), SIGKILL leaving readable rows (read by the CLI and the library, the folder
recovered to a finished one on the first read), the --out lock against a second run, --out
checked before loading, FMU termination ending a run ``complete``, and no temp folder
left behind. Runs are real: the C test FMU (mm_cosim.cosim.testfmu) in a ring, through
the CLI in a subprocess with its own TMPDIR."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.cosim.testfmu import build_c_test_fmu, ring_ssp
from mm_cosim.errors import ConfigError
from mm_cosim.results import MANIFEST, PARTS, SPILL, TIMESERIES, ResultsFolder, read_results

CLI = [sys.executable, "-m", "mm_cosim.cli.main"]


@pytest.fixture(scope="module")
def cfmu(tmp_path_factory):
    return build_c_test_fmu(tmp_path_factory.mktemp("ctest"))


def _env(tmp: Path) -> dict:
    t = tmp / "tmpdir"
    t.mkdir(exist_ok=True)
    return {**os.environ, "TMPDIR": str(t)}


def _temp_left(tmp: Path) -> list[str]:
    return sorted(p.name for p in (tmp / "tmpdir").iterdir())


def _wait_for(pred, timeout=60.0, what="condition"):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _manifest(out: Path) -> dict | None:
    try:
        return json.loads((out / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _start_paced(tmp: Path, cfmu: Path, out: Path, stop=20.0, step=0.02) -> subprocess.Popen:
    """A 20 s run paced to the wall clock (so it is mid-run when signalled)."""
    ssp = ring_ssp(tmp / "ring", cfmu, stop_time=stop, step=step)
    return subprocess.Popen([*CLI, "run", str(ssp), "--out", str(out), "--real-time"], env=_env(tmp),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _flushed(out: Path):
    """The manifest of a flush that wrote rows (status running, steps_done > 0)."""
    m = _manifest(out)
    if m and m.get("status") == "running" and m.get("steps_done", 0) > 0 and (out / SPILL).is_file():
        return m
    return None


def race_two_runs(ssp: Path, out: Path, env: dict) -> dict:
    """Start two CLI runs of ``ssp`` into ``out`` at once; their exit codes and whether
    the folder holds one run's consistent results (manifest, parquet run_id, rows)."""
    import pyarrow.parquet as pq

    ps = [subprocess.Popen([*CLI, "run", str(ssp), "--out", str(out)], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in ps]
    codes = [p.returncode for p in ps]
    m = json.loads((out / MANIFEST).read_text())
    t = pq.read_table(out / TIMESERIES)
    meta = t.schema.metadata or {}
    consistent = (m["status"] == "complete" and meta.get(b"mm_cosim.run_id", b"").decode() == m["run_id"]
                  and t.num_rows == m["steps_done"] + 1 == m["n_steps"] + 1
                  and not (out / SPILL).exists() and not (out / PARTS).exists()
                  and not list(out.glob(".*.tmp")))
    refused = [e for c, (_, e) in zip(codes, outs) if c == 2]
    consistent = consistent and all("in use by another run (pid " in e for e in refused)
    return {"codes": codes, "consistent": consistent, "stderr": [e for _, e in outs]}


def test_the_ring_routes_every_type(tmp_path, cfmu):
    """Jacobi and Gauss-Seidel on the 4-unit ring of C FMUs: Real, Integer and Boolean
    values follow y = 0.5*u + 1, yi = ui + 1, yb = not ub through the ring."""
    d = ring_ssp(tmp_path / "r", cfmu, stop_time=0.1, step=0.01)
    for alg in ("jacobi", "gauss-seidel"):
        r = run_ssp(d, algorithm=alg)
        y, yi, yb = np.ones(4), np.ones(4, int), np.ones(4, bool)
        rows = [(y.copy(), yi.copy(), yb.copy())]
        for _ in range(10):
            if alg == "jacobi":
                y, yi, yb = 0.5 * np.roll(y, 1) + 1, np.roll(yi, 1) + 1, ~np.roll(yb, 1)
            else:  # a0 reads a3's old value (declaration order breaks the cycle), the rest the new one
                for k in range(4):
                    y[k], yi[k], yb[k] = 0.5 * y[k - 1] + 1, yi[k - 1] + 1, not yb[k - 1]
            rows.append((y.copy(), yi.copy(), yb.copy()))
        for k in range(4):
            np.testing.assert_array_equal(r.columns[f"a{k}.y"], [row[0][k] for row in rows])
            np.testing.assert_array_equal(r.columns[f"a{k}.yi"], [row[1][k] for row in rows])
            np.testing.assert_array_equal(r.columns[f"a{k}.yb"], [float(row[2][k]) for row in rows])


def test_termination_request_ends_the_run_complete(tmp_path, cfmu):
    d = ring_ssp(tmp_path / "r", cfmu, stop_time=1.0, step=0.01, params={"a1": {"term_at": 0.3}})
    r = run_ssp(d, out=tmp_path / "out")
    assert r.status == "complete" and r.error is None
    m = read_results(tmp_path / "out").manifest
    assert m["status"] == "complete"
    assert m["terminated_by"]["unit"] == "a1" and m["terminated_by"]["time"] == pytest.approx(0.3)
    assert m["stop_time"] == pytest.approx(0.3) and m["steps_done"] == 30
    assert r.columns["time"][-1] == pytest.approx(0.3)


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_ends_the_run_between_steps(tmp_path, cfmu, sig, code):
    out = tmp_path / "out"
    p = _start_paced(tmp_path, cfmu, out)
    try:
        seen = _wait_for(lambda: _flushed(out), what="a flush of the running run")
        assert seen["pid"] == p.pid
        live = read_results(out)  # a live run: its spill read, the folder left alone
        assert live.manifest["status"] == "running" and not (out / TIMESERIES).exists()
        assert len(live.columns["time"]) >= seen["steps_done"] + 1
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == code, err
    assert signal.Signals(sig).name in err
    back = read_results(out)
    m = back.manifest
    assert m["status"] == "incomplete"
    assert m["error"]["type"] == "Interrupted" and m["error"]["signal"] == signal.Signals(sig).name
    assert seen["steps_done"] <= m["steps_done"] < m["n_steps"]
    assert len(back.columns["time"]) == m["steps_done"] + 1
    assert (out / TIMESERIES).is_file() and not (out / SPILL).exists()
    assert _temp_left(tmp_path) == []


def test_sigkill_leaves_readable_rows_up_to_the_last_flush(tmp_path, cfmu):
    out = tmp_path / "out"
    p = _start_paced(tmp_path, cfmu, out)
    try:
        _wait_for(lambda: _flushed(out), what="a flush")
        first = _flushed(out)["steps_done"]
        # wait for a later flush, so the parts hold more than one write
        seen = _wait_for(lambda: (m := _flushed(out)) and m["steps_done"] > first and m, what="a second flush")
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == -signal.SIGKILL
    assert (out / SPILL).is_file() and not (out / TIMESERIES).exists()
    # the library's table reader and the report recover the killed folder on their own
    import shutil

    from mm_cosim.api import load_results
    from mm_cosim.report.data import load_run

    for reader in (lambda d: load_results(d, kind="arrow").num_rows, lambda d: len(load_run(d).columns["time"])):
        copy = tmp_path / f"copy{len(list(tmp_path.glob('copy*')))}"
        shutil.copytree(out, copy)
        assert reader(copy) >= seen["steps_done"] + 1
        assert (copy / TIMESERIES).is_file() and not (copy / SPILL).exists()
    # the CLI reads the killed run's rows (plot goes through read_results, which recovers it)
    png = tmp_path / "killed.png"
    r = subprocess.run([*CLI, "plot", str(out), "-o", str(png), "--var", "a0.y"], env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and png.stat().st_size > 0, r.stderr
    back = read_results(out)
    assert back.manifest["status"] == "incomplete" and back.manifest["error"]["type"] == "Killed"
    rows = len(back.columns["time"])
    assert rows >= seen["steps_done"] + 1  # everything the last seen flush announced
    assert rows < back.manifest["n_steps"] + 1
    np.testing.assert_allclose(np.diff(back.columns["time"]), 0.02, rtol=1e-9)
    # recovered on disk: a finished folder every reader knows (load_results, report)
    assert (out / TIMESERIES).is_file() and not (out / SPILL).exists()
    on_disk = _manifest(out)
    assert on_disk["status"] == "incomplete" and on_disk["steps_done"] == rows - 1
    assert on_disk["pid"] == p.pid and on_disk["recovered_from"] == SPILL
    tab = load_results(out, kind="arrow")
    assert tab.num_rows == rows and tab.schema.metadata[b"mm_cosim.run_id"].decode() == on_disk["run_id"]
    np.testing.assert_array_equal(tab.column("a1.y").to_numpy(), back.columns["a1.y"])
    # the temp folder of the killed run is removed by the next run
    left = _temp_left(tmp_path)
    assert left and all(n.startswith(f"mm_fmu_{p.pid}_") for n in left)
    d = ring_ssp(tmp_path / "r2", cfmu, stop_time=0.05, step=0.01)
    r = subprocess.run([*CLI, "run", str(d), "--out", str(out)], env=_env(tmp_path), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert _temp_left(tmp_path) == []
    assert read_results(out).manifest["status"] == "complete" and not (out / SPILL).exists()


def test_second_run_into_a_locked_out_is_refused(tmp_path, cfmu):
    out = tmp_path / "out"
    p = _start_paced(tmp_path, cfmu, out)
    try:
        _wait_for(lambda: _flushed(out), what="the first run")
        d = ring_ssp(tmp_path / "r2", cfmu, stop_time=0.05, step=0.01)
        r = subprocess.run([*CLI, "run", str(d), "--out", str(out)], env=_env(tmp_path), capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2
        assert f"in use by another run (pid {p.pid})" in r.stderr and str(out) in r.stderr
        assert "Traceback" not in r.stderr
        assert _flushed(out)["pid"] == p.pid  # the first run's folder is untouched
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 143
    assert read_results(out).manifest["pid"] == p.pid


def test_library_lock_names_the_owner(tmp_path):
    with ResultsFolder.open(tmp_path / "o"):
        with pytest.raises(ConfigError, match=rf"in use by another run \(pid {os.getpid()}\)"):
            ResultsFolder.open(tmp_path / "o")
    ResultsFolder.open(tmp_path / "o").close()  # released


@pytest.mark.parametrize("kind", ["file", "under_file", "read_only"])
def test_unusable_out_is_refused_before_loading(tmp_path, kind):
    if kind == "read_only" and os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    if kind == "file":
        out = tmp_path / "f"
        out.write_text("x")
    elif kind == "under_file":
        (tmp_path / "f").write_text("x")
        out = tmp_path / "f" / "sub"
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o500)
    # the SSP does not exist: the --out error must come first (nothing is loaded)
    r = subprocess.run([*CLI, "run", str(tmp_path / "no_such.ssp"), "--out", str(out)], env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert str(out) in r.stderr and "--out" in r.stderr and "no such" not in r.stderr.lower()


def test_concurrent_runs_into_one_out(tmp_path, cfmu):
    """Two runs started together into one --out (3 times here; bench/bench_master_concurrency.py
    does 20): at most one runs at a time, a refused one exits 2, and the folder always
    holds one run's consistent results."""
    d = ring_ssp(tmp_path / "r", cfmu, stop_time=4.0, step=0.001)
    for i in range(3):
        res = race_two_runs(d, tmp_path / f"out{i}", env=_env(tmp_path))
        assert sorted(res["codes"]) in ([0, 2], [0, 0]), res
        assert res["consistent"], res
    assert _temp_left(tmp_path) == []


def test_sigterm_on_the_native_loop_with_pythonfmu_units(tmp_path):
    """The demo (pythonfmu FMUs) runs on the native kernel; SIGTERM still ends it between
    steps with its rows kept and exit 143."""
    from mm_cosim.cosim import load

    demo = Path(__file__).resolve().parent.parent / "ssp" / "demo_pid"
    load(demo).factory.close()  # build the FMUs into the session cache first
    out = tmp_path / "out"
    p = subprocess.Popen([*CLI, "run", str(demo), "--stop-time", "2000", "--out", str(out)], env=_env(tmp_path),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = _wait_for(lambda: _flushed(out), timeout=120, what="a flush")
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 143, err
    m = read_results(out).manifest
    assert m["stepper"] == "native" and m["status"] == "incomplete" and m["error"]["signal"] == "SIGTERM"
    assert seen["steps_done"] <= m["steps_done"] < m["n_steps"]
    assert _temp_left(tmp_path) == []
