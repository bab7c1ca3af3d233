"""Sweep workers keep their FMU instances between runs (fmi2Reset + the run's start values):
the results equal fresh loads bit for bit, on a process pool and on a Dask LocalCluster,
also around a failing run (its instances are dropped and the next run loads afresh)."""
from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from mm_cosim.sweep import load_spec, read_table, run_sweep

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "ssp" / "demo_pid"

# one worker, so every run after the first is served by reused instances; m = 0 makes the
# plant FMU fail on its first step (a real failing run in the middle)
SPEC = """
[sweep]
ssp = "{ssp}"
ssv = "gains"
stop_time = 0.5
step = 0.01
sampling = "grid"
[parameters."plant.m"]
values = [1.0, 2.0, 0.0, 0.5, 1.0]
[parameters."pid.kp"]
values = [20.0, 80.0]
"""
N_RUNS = 10


def _spec(tmp_path: Path):
    p = tmp_path / "reuse.toml"
    p.write_text(textwrap.dedent(SPEC).replace("{ssp}", str(DEMO)), encoding="utf-8")
    return load_spec(p)


def _same(a, b) -> bool:
    """Equal element by element, NaN equal to NaN (a failed run's metrics)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _assert_same_results(out_a: Path, out_b: Path) -> None:
    ta, tb = read_table(out_a), read_table(out_b)
    assert set(ta) == set(tb)
    for k in ta:
        if k != "wall_time_s":
            assert _same(ta[k], tb[k]), k
    for rel, status in zip(ta["out_dir"], ta["status"]):
        if status != "complete":
            continue
        a = pq.read_table(out_a / rel / "timeseries.parquet")
        b = pq.read_table(out_b / rel / "timeseries.parquet")
        assert a.column_names == b.column_names
        assert a.num_rows == b.num_rows == 51
        for name in a.column_names:  # bit for bit: equal float64 values, column by column
            assert a.column(name).to_pylist() == b.column(name).to_pylist(), (rel, name)


def _reused(out: Path, rel: str) -> dict[str, int]:
    man = json.loads((out / rel / "manifest.json").read_text(encoding="utf-8"))
    return {name: u.get("reused") for name, u in man["units"].items()}


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fresh")
    spec = _spec(tmp)
    res = run_sweep(spec, tmp / "out", workers=1, reuse=False, make_plots=False)
    assert res.manifest["worker_reuse"] is False
    return spec, res


def test_pool_worker_reuse_equals_fresh_runs_bit_for_bit(fresh, tmp_path):
    spec, ref = fresh
    res = run_sweep(spec, tmp_path / "reused", workers=1, make_plots=False)
    assert res.manifest["worker_reuse"] is True
    tab = read_table(res.out_dir)
    assert len(tab["status"]) == N_RUNS
    assert tab["status"].count("error") == 2 and tab["status"].count("complete") == 8
    _assert_same_results(ref.out_dir, res.out_dir)
    # the instances really were kept: run k (of one worker) was served by instances used k
    # times before, except after a failed run (runs 4 and 5 fail: m = 0), which drops them
    counts = [_reused(res.out_dir, rel) for rel in tab["out_dir"]]
    failed = [i for i, s in enumerate(tab["status"]) if s != "complete"]
    assert failed == [4, 5]
    assert counts[0] == {"ref": 0, "pid": 0, "plant": 0}
    assert counts[3] == {"ref": 3, "pid": 3, "plant": 3}
    assert counts[6] == {"ref": 0, "pid": 0, "plant": 0}
    assert counts[9] == {"ref": 3, "pid": 3, "plant": 3}
    # the fresh sweep's manifests name the same FMU files
    for rel in tab["out_dir"][:4]:
        a = json.loads((ref.out_dir / rel / "manifest.json").read_text())["units"]
        b = json.loads((res.out_dir / rel / "manifest.json").read_text())["units"]
        assert {k: v["fmu"] for k, v in a.items()} == {k: v["fmu"] for k, v in b.items()}


def test_two_pool_workers_with_reuse_equal_fresh_runs(fresh, tmp_path):
    spec, ref = fresh
    res = run_sweep(spec, tmp_path / "two", workers=2, make_plots=False)
    _assert_same_results(ref.out_dir, res.out_dir)
    assert max(max(_reused(res.out_dir, rel).values()) for rel in read_table(res.out_dir)["out_dir"]) >= 1


def test_spawned_pool_workers_equal_forked_ones_bit_for_bit(fresh, tmp_path):
    from mm_cosim.sweep.executors import PoolExecutor

    spec, ref = fresh  # forked workers (the default start method), fresh loads
    with PoolExecutor(2, start_method="spawn") as ex:
        res = run_sweep(spec, tmp_path / "spawn", executor=ex, make_plots=False)
        assert res.manifest["executor"]["start_method"] == "spawn"
    assert ref.manifest["executor"]["start_method"] == "forkserver"
    _assert_same_results(ref.out_dir, res.out_dir)


def test_dask_worker_reuse_equals_fresh_runs_bit_for_bit(fresh, tmp_path):
    spec, ref = fresh
    res = run_sweep(spec, tmp_path / "dask", workers=1, scheduler="local", make_plots=False)
    assert res.manifest["executor"]["kind"] == "dask"
    _assert_same_results(ref.out_dir, res.out_dir)
    tab = read_table(res.out_dir)
    assert _reused(res.out_dir, tab["out_dir"][3]) == {"ref": 3, "pid": 3, "plant": 3}


def _task(tmp_path: Path, i: int, kp: float) -> dict:
    return {"index": i, "run_id": f"r{i}", "point": {"pid.kp": kp}, "params": {"pid.kp": kp},
            "ssp": str(DEMO), "ssv": "gains", "stop_time": 0.3, "step": 0.01, "algorithm": None,
            "rel_dir": f"r{i}", "out_dir": str(tmp_path / f"r{i}"), "runner": None, "keep_timeseries": True}


def test_an_fmu_that_cannot_reset_gets_a_fresh_instance(tmp_path, monkeypatch):
    """In this process (as a worker would): the first run instantiates, the second resets;
    with fmi2Reset failing, the second run gets fresh instances and the same results."""
    from fmpy.fmi2 import FMU2Slave

    from mm_cosim.sweep import runner

    runner.release()
    try:
        a = runner.run_one(_task(tmp_path / "a", 0, 20.0))
        b = runner.run_one(_task(tmp_path / "a", 1, 80.0))
        assert a["status"] == b["status"] == "complete"
        assert _reused(tmp_path / "a", "r1") == {"ref": 1, "pid": 1, "plant": 1}

        def broken_reset(self):
            raise RuntimeError("fmi2Reset refused")

        monkeypatch.setattr(FMU2Slave, "reset", broken_reset)
        c = runner.run_one(_task(tmp_path / "b", 1, 80.0))
        assert c["status"] == "complete"
        assert _reused(tmp_path / "b", "r1") == {"ref": 0, "pid": 0, "plant": 0}
        assert {k: v for k, v in c.items() if k.startswith("metric:")} == \
            {k: v for k, v in b.items() if k.startswith("metric:")}
        ta = pq.read_table(tmp_path / "a" / "r1" / "timeseries.parquet")
        tc = pq.read_table(tmp_path / "b" / "r1" / "timeseries.parquet")
        assert ta.to_pylist() == tc.to_pylist()
    finally:
        runner.release()


def test_a_worker_that_outlives_a_sweep_sees_the_next_sweeps_system(tmp_path):
    """A worker of a running Dask cluster keeps its instances across sweeps: a later sweep
    whose SSD names another FMU file for a component runs that file (the others are reused),
    while runs of one sweep resolve the system once. In this process, as a worker would."""
    import shutil

    from mm_cosim.sweep import runner

    sys_dir = tmp_path / "sys"
    shutil.copytree(DEMO, sys_dir)

    def task(i: int, sweep: str) -> dict:
        return {**_task(tmp_path / sweep, i, 20.0), "ssp": str(sys_dir), "sweep_id": sweep}

    def unit_fmu(sweep: str, i: int, name: str) -> str:
        man = json.loads((tmp_path / sweep / f"r{i}" / "manifest.json").read_text(encoding="utf-8"))
        return man["units"][name]["fmu"]

    runner.release()
    try:
        assert runner.run_one(task(0, "s1"))["status"] == "complete"
        built = Path(unit_fmu("s1", 0, "pid"))
        copy = sys_dir / "resources" / "pid_copy.fmu"
        copy.parent.mkdir(exist_ok=True)
        shutil.copy2(built, copy)
        ssd = sys_dir / "SystemStructure.ssd"
        ssd.write_text(ssd.read_text(encoding="utf-8").replace("resources/pid_controller.fmu",
                                                               "resources/pid_copy.fmu"), encoding="utf-8")
        assert runner.run_one(task(1, "s1"))["status"] == "complete"  # same sweep: resolved once
        assert unit_fmu("s1", 1, "pid") == str(built)
        b = runner.run_one(task(2, "s2"))  # the next sweep: the SSD's new file
        assert b["status"] == "complete"
        assert Path(unit_fmu("s2", 2, "pid")).resolve() == copy.resolve()
        assert _reused(tmp_path / "s2", "r2") == {"ref": 2, "pid": 0, "plant": 2}
    finally:
        runner.release()
