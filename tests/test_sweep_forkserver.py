"""Sweep workers forked by a fork server with the run's modules preloaded (issue 13): the
server has one thread when it forks, a forked worker frees its FMU instances (and their
folders) at exit, and the parent extracts each FMU once for all local workers."""
from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
from pathlib import Path

import pytest

from demo_specs import DEMO, sweep_spec, tune_spec, write
from mm_cosim.sweep import load_spec, read_table, run_sweep
from mm_cosim.sweep.engine import _UNZIPPED, make_tasks
from mm_cosim.sweep.executors import PoolExecutor
from mm_cosim.sweep.runner import fmu_units, run_one


pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)")


def _spec(tmp_path: Path, n: int = 3):
    kp = [20.0 + 10 * i for i in range(n)]
    return load_spec(write(tmp_path / "s.toml", sweep_spec(
        f'sampling = "grid"\n[parameters."pid.kp"]\nvalues = {kp}', stop_time=0.3)))


def worker_facts(_: object = None) -> dict:
    """In a pool worker: what it inherited from the fork server (its parent process)."""
    ppid = os.getppid()
    preload = sys.modules.get("mm_cosim.sweep.preload")
    return {"pid": os.getpid(), "server_threads": len(os.listdir(f"/proc/{ppid}/task")),
            "server_cmdline": Path(f"/proc/{ppid}/cmdline").read_bytes().replace(b"\0", b" ").decode(),
            "preloaded": preload is not None, "threads_after_preload": getattr(preload, "THREADS", None),
            "has": {m: m in sys.modules for m in ("exudyn", "pyarrow", "fmpy.fmi2", "mm_cosim.cosim")},
            "env": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "JE_ARROW_MALLOC_CONF")},
            "exudyn_module": getattr(sys.modules.get("exudyn"), "_compiledModuleName", None)}


def test_fork_server_preloads_the_run_modules_and_forks_with_one_thread():
    with PoolExecutor(2) as ex:
        facts = [f.result() for f in [ex.submit(worker_facts, i) for i in range(4)]]
    for f in facts:
        assert "multiprocessing.forkserver" in f["server_cmdline"]
        assert f["preloaded"] and f["threads_after_preload"] == 1  # nothing but the main thread forked
        assert f["server_threads"] == 1
        assert all(f["has"].values()), f["has"]
        assert f["env"] == {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
                            "JE_ARROW_MALLOC_CONF": os.environ.get("JE_ARROW_MALLOC_CONF", "background_thread:false")}
    assert os.getpid() not in {f["pid"] for f in facts}
    # the preload imports Exudyn the way the plants do, so a forked worker's plants run on the
    # module a plain `mm-cosim run` gets (exudynCPPfast by default), not on exudynCPP
    import subprocess

    own = subprocess.run([sys.executable, "-c", "from plant_models.exudyn_module import module_name; "
                          "print(module_name())"], capture_output=True, text=True, check=True).stdout.split()[-1]
    assert {f["exudyn_module"] for f in facts} == {own}, (facts[0]["exudyn_module"], own)


def _own_folders(pid: int) -> list[str]:
    return [e for e in os.listdir(tempfile.gettempdir()) if e.startswith(f"mm_fmu_{pid}_")]


def test_a_forked_worker_frees_its_kept_fmus_and_their_folders_at_exit(tmp_path):
    spec = _spec(tmp_path, 2)
    tasks = make_tasks(spec, tmp_path / "out")
    fmus = fmu_units(str(DEMO), 0.3, 0.01)
    for t in tasks:
        t["fmus"] = fmus  # no "unzip": each kept instance extracts its own folder in the worker
    ex = PoolExecutor(1)
    try:
        rows = [ex.submit(run_one, t).result() for t in tasks]
        pid = ex.submit(worker_facts, None).result()["pid"]
        assert [r["status"] for r in rows] == ["complete", "complete"]
        assert len(_own_folders(pid)) == len(fmus)  # kept between runs, alive with the worker
    finally:
        ex.close()
    # a forked worker ends with os._exit (no atexit): multiprocessing's finalizer freed them
    assert _own_folders(pid) == []


def test_the_parent_extracts_each_fmu_once_for_all_workers(tmp_path):
    spec = _spec(tmp_path, 4)
    res = run_sweep(spec, tmp_path / "out", workers=2, make_plots=False)
    tab = read_table(res.out_dir)
    assert tab["status"] == ["complete"] * 4
    shared = {str(d) for d in _UNZIPPED.values()}
    pids = set()
    for rel in tab["out_dir"]:
        man = json.loads((res.out_dir / rel / "manifest.json").read_text(encoding="utf-8"))
        assert all(u["shared_unzip"] for u in man["units"].values()), man["units"]
        pids.add(man["sweep_worker"]["pid"])
    assert len(shared) >= len(man["units"]) and all(Path(d, "modelDescription.xml").is_file() for d in shared)
    assert all(Path(d).name.startswith(f"mm_fmu_{os.getpid()}_") for d in shared)  # this process's
    for pid in pids:
        assert _own_folders(pid) == []  # no worker extracted anything


def test_tune_workers_use_the_fmus_the_parent_extracted(tmp_path):
    from mm_cosim.sweep.tune import load_tune_spec, run_tune

    spec_file = write(tmp_path / "tune.toml", tune_spec(stop_time=0.3, maxiter=1, popsize=2, seed=1))
    res = run_tune(load_tune_spec(spec_file), tmp_path / "out", workers=2)
    mans = [json.loads(m.read_text()) for m in sorted((tmp_path / "out" / "evals").glob("*/manifest.json"))]
    assert len(mans) == res["runs"] >= 3
    for man in mans:  # every evaluation's FMU instances loaded from the parent's folders
        assert man["units"] and all(u["shared_unzip"] for u in man["units"].values()), man["units"]


def _env_of_worker(keys: tuple) -> dict:
    return {k: os.environ.get(k) for k in keys}


def test_forked_workers_get_the_environment_of_when_the_pool_was_made(monkeypatch):
    keys = ("MM_COSIM_TEST_ENV_A", "MM_COSIM_TEST_ENV_B")
    monkeypatch.setenv("MM_COSIM_TEST_ENV_B", "old")
    with PoolExecutor(1) as ex:  # the fork server runs from here on (if it did not before)
        ex.submit(abs, 1).result()
    monkeypatch.setenv("MM_COSIM_TEST_ENV_A", "new")
    monkeypatch.delenv("MM_COSIM_TEST_ENV_B")
    with PoolExecutor(1) as ex:  # a spawned worker would see exactly this environment
        got = ex.submit(_env_of_worker, keys).result()
    assert got == {"MM_COSIM_TEST_ENV_A": "new", "MM_COSIM_TEST_ENV_B": None}


def test_dask_forked_workers_get_the_environment_of_now(monkeypatch):
    pytest.importorskip("distributed")
    from mm_cosim.sweep.executors import DaskExecutor, _start_forkserver

    _start_forkserver(["mm_cosim.sweep.preload"])  # running before the variable is set
    monkeypatch.setenv("MM_COSIM_TEST_ENV_A", "dask")
    ex = DaskExecutor("local", 1)
    try:
        got = ex.submit(_env_of_worker, ("MM_COSIM_TEST_ENV_A", "OMP_NUM_THREADS")).result()
    finally:
        ex.close()
    assert got == {"MM_COSIM_TEST_ENV_A": "dask", "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}


def test_dask_runs_submitted_before_the_workers_start_get_the_start_error(tmp_path, monkeypatch):
    """The client takes runs before the LocalCluster's workers are up; if they cannot start,
    the sweep raises the start error instead of waiting for ever (and records no runs)."""
    pytest.importorskip("distributed")
    from distributed import nanny

    from mm_cosim.sweep.executors import DaskExecutor

    async def broken(self):
        raise RuntimeError("no worker process today")

    monkeypatch.setattr(nanny.WorkerProcess, "start", broken)
    ex = DaskExecutor("local", 2)
    got: list = []

    def sweep() -> None:
        try:
            run_sweep(_spec(tmp_path), tmp_path / "out", executor=ex, make_plots=False)
            got.append(None)
        except BaseException as e:  # noqa: BLE001 - checked below
            got.append(e)

    t = threading.Thread(target=sweep, daemon=True)
    t.start()
    t.join(timeout=60)  # a swallowed start error leaves the runs waiting for workers for ever
    alive = t.is_alive()
    if not alive:
        ex.close()
    assert not alive, "the sweep still waits for workers that failed to start"
    assert isinstance(got[0], RuntimeError) and "failed to start" in str(got[0])
    assert not list((tmp_path / "out").glob("runs/*/row.json"))


_DASK_SERVER_FACTS = """
import json, sys

def facts(_):
    p = sys.modules.get("mm_cosim.sweep.preload")
    return [getattr(p, "THREADS", None), "distributed" in sys.modules]

if __name__ == "__main__":
    from mm_cosim.sweep.executors import DaskExecutor

    ex = DaskExecutor("local", 1)
    try:
        print(json.dumps(ex.submit(facts, None).result()))
    finally:
        ex.close()
"""


def test_dask_fork_server_preloads_distributed_and_forks_with_one_thread(tmp_path):
    """A fresh process whose first executor is a LocalCluster: its fork server preloads
    distributed and our modules, and still has one thread when it forks a worker."""
    pytest.importorskip("distributed")
    import subprocess

    script = tmp_path / "facts.py"
    script.write_text(_DASK_SERVER_FACTS, encoding="utf-8")
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == [1, True]


PRESTART_PROBE = r"""
import json, sys
import multiprocessing.forkserver as fs
import mm_cosim.sweep as sw
import mm_cosim.sweep.tune as tu
from mm_cosim.cli.main import main

seen = {}
def spy(real, key):
    def f(path):
        seen[key] = fs._forkserver._forkserver_pid  # the server, if it runs, while the spec loads
        return real(path)
    return f
sw.load_spec = spy(sw.load_spec, "sweep")
tu.load_tune_spec = spy(tu.load_tune_spec, "tune")
cmd, spec, out = sys.argv[1:4]
rc = main([cmd, spec, "-j", "1", "-o", out, "-q", *sys.argv[4:]])
print("PROBE " + json.dumps({"rc": rc, "at_load": seen.get(cmd), "after": fs._forkserver._forkserver_pid}))
"""


@pytest.mark.parametrize("cmd", ["sweep", "tune"])
def test_the_commands_start_the_fork_server_before_loading_the_spec(cmd, tmp_path):
    """``mm-cosim sweep``/``tune`` start the workers' fork server first (its imports overlap
    with the command's own work); the pool made later uses that very server."""
    import subprocess

    spec = write(tmp_path / "s.toml", sweep_spec('sampling = "grid"\n[parameters."pid.kp"]\nvalues = [20.0, 40.0]',
                                                 stop_time=0.3) if cmd == "sweep" else
                 tune_spec(stop_time=0.3, maxiter=1, popsize=2, seed=1))
    extra = ["--no-plots"] if cmd == "sweep" else []
    p = subprocess.run([sys.executable, "-c", PRESTART_PROBE, cmd, str(spec), str(tmp_path / "out"), *extra],
                       capture_output=True, text=True, timeout=300)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("PROBE ")]
    assert p.returncode == 0 and line, p.stdout[-2000:] + p.stderr[-2000:]
    got = json.loads(line[-1][6:])
    assert got["rc"] == 0 and got["at_load"] is not None and got["at_load"] == got["after"], got
