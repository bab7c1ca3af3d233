"""Sweeps: spec validation, sampling, real runs of the demo system through the master on a
process pool and on a real Dask LocalCluster, resume after an interruption, failed and
crashed runs recorded."""
from __future__ import annotations

import json
import math
import os
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cli.main import main
from mm_cosim.errors import ConfigError
from mm_cosim.sweep import load_spec, read_table, run_sweep
from mm_cosim.sweep.executors import PoolExecutor

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "ssp" / "demo_pid"
NON_DETERMINISTIC = {"wall_time_s"}

GRID = """
[sweep]
ssp = "{ssp}"
ssv = "gains"
stop_time = 1.5
step = 0.01
sampling = "grid"

[parameters."pid.kp"]
values = [20.0, 80.0]

[parameters."plant.m"]
range = [0.5, 2.0]
num = 2

[[plots]]
kind = "heatmap"
x = "pid.kp"
y = "plant.m"
metric = "itae"

[[plots]]
kind = "sensitivity"
"""


def write_spec(tmp_path: Path, body: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(body).replace("{ssp}", str(DEMO)), encoding="utf-8")
    return p


# -- spec validation -------------------------------------------------------------------

BAD = [
    ('[sweep]\nssp = "{ssp}"\nstop = 1\n[parameters."pid.kp"]\nvalues=[1.0]', "sweep.stop", "unknown key"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pid.kp"]\nrange=[3.0, 1.0]\nnum=2', 'parameters."pid.kp".range',
     "low < high"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pid.kp"]\nrange=[1.0, 3.0]', 'parameters."pid.kp".num', "needs 'num'"),
    ('[sweep]\nssp = "{ssp}"\nsampling="lhs"\n[parameters."pid.kp"]\nrange=[1.0, 3.0]', "sweep.samples",
     "needs 'samples'"),
    ('[sweep]\nssp = "{ssp}"\nsampling="sobol"\n[parameters."pid.kp"]\nvalues=[1.0]', "sweep.sampling", "sobol"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pdi.kp"]\nvalues=[1.0]', 'parameters."pdi.kp"',
     "component 'pdi' of 'pdi.kp' is not in demo_pid; valid: pid, plant, ref"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pid.kp"]\nvalues=[1.0]\nrange=[0.0, 1.0]', 'parameters."pid.kp"',
     "exactly one of"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pid.kp"]\nvalues=[1.0]\n[[plots]]\nkind="heatmap"\nx="pid.kd"\n'
     'y="pid.kp"\nmetric="itae"', "plots[1].x", "not a swept parameter"),
    ('[sweep]\nssp = "nowhere"\n[parameters."pid.kp"]\nvalues=[1.0]', "sweep.ssp", "no SSP system"),
    ('[sweep]\nssp = "{ssp}"\nsampling="oat"\n[parameters."pid.kp"]\nvalues=[1.0, 2.0]',
     'parameters."pid.kp".nominal', "nominal"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pid.kp"]\nvalues=[1.0]\n[fixed]\n"pid.kp" = 2.0',
     'parameters."pid.kp".targets', "also in [fixed]"),
    ('[sweep]\nssp = "{ssp}"\n[parameters."pid.kp"]\nvalues=[1.0]\n[gains."pid.kd"]\nbounds=[1, 2]', "gains",
     "unknown table"),
    ('[tune]\nssp = "{ssp}"', "sweep", "this is a tune spec: use mm-cosim tune"),
    ('[sweep]\nssp = "{ssp}"\n[parameters.payload]\nvalues=[1.0]', "parameters.\"payload\"",
     "map it with targets"),
    ('[sweep]\nssp = "{ssp}"\n[parameters.mode]\nvalues=["a"]\ntargets={"pid.kp"={scale=2.0}}',
     'parameters."mode".targets', "need numeric values"),
]


@pytest.mark.parametrize("body,element,text", BAD, ids=[b[1] for b in BAD])
def test_invalid_spec_names_the_key(tmp_path, body, element, text):
    spec = write_spec(tmp_path, body)
    with pytest.raises(ConfigError) as ei:
        load_spec(spec)
    assert ei.value.element == element and ei.value.source == str(spec)
    assert text in str(ei.value) and str(spec) in str(ei.value)


def test_cli_reports_spec_error_without_traceback(tmp_path, capsys):
    spec = write_spec(tmp_path, BAD[1][0])
    assert main(["sweep", str(spec)]) == 2
    err = capsys.readouterr().err
    assert f'{spec}: parameters."pid.kp".range: expected [low, high]' in err and "Traceback" not in err


# -- sampling ----------------------------------------------------------------------------

def test_grid_points_are_the_cartesian_product_in_order(tmp_path):
    spec = load_spec(write_spec(tmp_path, GRID))
    assert spec.points() == [{"pid.kp": 20.0, "plant.m": 0.5}, {"pid.kp": 20.0, "plant.m": 2.0},
                             {"pid.kp": 80.0, "plant.m": 0.5}, {"pid.kp": 80.0, "plant.m": 2.0}]


def test_lhs_is_stratified_and_seeded(tmp_path):
    body = """
    [sweep]
    ssp = "{ssp}"
    sampling = "lhs"
    samples = 8
    seed = SEED
    [parameters."pid.kp"]
    range = [10.0, 90.0]
    [parameters."pid.kd"]
    range = [0.0, 8.0]
    [parameters."ref.final"]
    choices = [0.5, 1.0]
    """
    a = load_spec(write_spec(tmp_path, body.replace("SEED", "3"))).points()
    b = load_spec(write_spec(tmp_path, body.replace("SEED", "3"), "b.toml")).points()
    c = load_spec(write_spec(tmp_path, body.replace("SEED", "4"), "c.toml")).points()
    assert a == b and a != c
    # one sample in each of the 8 equal strata of every continuous range
    kp = np.array([p["pid.kp"] for p in a])
    kd = np.array([p["pid.kd"] for p in a])
    assert sorted(((kp - 10) // 10).astype(int)) == list(range(8))
    assert sorted((kd // 1).astype(int)) == list(range(8))
    assert sorted(p["ref.final"] for p in a) == [0.5] * 4 + [1.0] * 4


def test_random_is_seeded_and_in_range_and_oat_varies_one_at_a_time(tmp_path):
    body = """
    [sweep]
    ssp = "{ssp}"
    sampling = "random"
    samples = 20
    seed = 11
    [parameters."pid.kp"]
    range = [10.0, 90.0]
    [parameters."fault.channel"]
    range = [1, 4]
    integer = true
    targets = ["pid.kd"]
    """
    pts = load_spec(write_spec(tmp_path, body)).points()
    assert pts == load_spec(write_spec(tmp_path, body, "again.toml")).points()
    assert all(10 <= p["pid.kp"] <= 90 and p["fault.channel"] in (1, 2, 3, 4) for p in pts)
    oat = load_spec(write_spec(tmp_path, """
    [sweep]
    ssp = "{ssp}"
    sampling = "oat"
    run_seed = "plant.x0"
    seed = 2
    [parameters."pid.kp"]
    values = [20.0, 40.0]
    nominal = 40.0
    [parameters."uncertainty"]
    values = [-10.0, 10.0]
    nominal = 0.0
    targets = {"plant.m" = {scale = 0.01, offset = 1.0}}
    """, "oat.toml"))
    assert oat.points() == [{"pid.kp": 20.0, "uncertainty": 0.0}, {"pid.kp": 40.0, "uncertainty": 0.0},
                            {"pid.kp": 40.0, "uncertainty": -10.0}, {"pid.kp": 40.0, "uncertainty": 10.0}]
    # affine targets and the per-run seed reach the master's parameter map
    assert oat.run_params(oat.points()[2], 2) == {"pid.kp": 40.0, "plant.m": pytest.approx(0.9),
                                                  "plant.x0": 2 * 1000003 + 2}


# -- real runs -------------------------------------------------------------------------

def _comparable(table: dict) -> dict:
    return {k: v for k, v in table.items() if k not in NON_DETERMINISTIC}


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pool")
    spec = load_spec(write_spec(tmp, GRID))
    res = run_sweep(spec, tmp / "out", workers=2)
    return spec, res


def test_pool_sweep_writes_table_manifest_and_run_folders(pool_sweep):
    spec, res = pool_sweep
    tab = read_table(res.out_dir)
    assert tab["status"] == ["complete"] * 4 and tab["run_id"] == [f"run_{i:04d}" for i in range(4)]
    assert tab["param:pid.kp"] == [20.0, 20.0, 80.0, 80.0] and tab["param:plant.m"] == [0.5, 2.0, 0.5, 2.0]
    assert all(w > 0 for w in tab["wall_time_s"])
    itae = tab["metric:itae"]
    assert all(math.isfinite(v) and v > 0 for v in itae)
    assert len(set(itae)) == 4  # every run really had its own parameters
    for rel in tab["out_dir"]:
        d = res.out_dir / rel
        assert (d / "timeseries.parquet").is_file() and (d / "manifest.json").is_file()
        applied = json.loads((d / "manifest.json").read_text())
        assert applied["status"] == "complete"
    man = json.loads((res.out_dir / "sweep_manifest.json").read_text())
    assert man["status"] == "complete" and man["counts"] == {"complete": 4} and man["n_runs"] == 4
    assert man["spec_digest"] == spec.digest() and man["executor"]["kind"] == "pool"
    # the run's manifest records the swept values (the master applied them)
    m3 = json.loads((res.out_dir / tab["out_dir"][3] / "manifest.json").read_text())
    assert m3["parameters"]["pid.kp"] == 80.0 and float(m3["parameters"]["plant.m"]) == 2.0


def test_sweep_plots_show_the_table(pool_sweep):
    from mm_cosim.sweep.plots import heatmap_grid, sensitivity_runs

    spec, res = pool_sweep
    assert res.manifest["plots"] == ["plots/01_heatmap_itae.png", "plots/02_sensitivity_position.png"]
    for p in res.manifest["plots"]:
        assert (res.out_dir / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    xs, ys, z = heatmap_grid(res.rows, "pid.kp", "plant.m", "itae")
    tab = read_table(res.out_dir)
    assert xs == [20.0, 80.0] and ys == [0.5, 2.0]
    assert z.T.ravel().tolist() == tab["metric:itae"]  # grid order: kp outer, m inner
    # sensitivity panel of kp: the runs at the most common (here: first) mass
    assert [r["run_id"] for r in sensitivity_runs(res.rows, "pid.kp", spec)] == ["run_0000", "run_0002"]


def test_shipped_specs_validate():
    specs = sorted((ROOT / "ssp" / "sweeps").glob("*.toml"))
    sweeps = [p for p in specs if "[sweep]" in p.read_text()]
    for p in sweeps:
        assert load_spec(p).points()
    s2 = load_spec(ROOT / "ssp" / "sweeps" / "s2_robustness.toml")
    assert s2.ssv == "uncertain" and s2.ssp.name == "s2_adaptive_backstepping" and len(s2.points()) == 16
    assert {p.key for p in s2.parameters} == {"traj.payload_mass", "uncertainty"}
    assert s2.run_params({"traj.payload_mass": 3.0, "uncertainty": -20.0}, 0) == {
        "traj.payload_mass": 3.0, "ctrl.param_error": pytest.approx(-0.2)}
    from mm_cosim.sweep.tune import load_tune_spec

    for p in set(specs) - set(sweeps):
        assert load_tune_spec(p).gains


def test_dask_local_cluster_gives_the_same_table(pool_sweep, tmp_path):
    spec, res = pool_sweep
    dres = run_sweep(spec, tmp_path / "dask", workers=2, scheduler="local")
    assert dres.manifest["executor"] == {"kind": "dask", "scheduler": "local", "workers": 2, "start_method": "forkserver"}
    assert _comparable(read_table(dres.out_dir)) == _comparable(read_table(res.out_dir))


def test_dask_scheduler_address_from_the_cli(pool_sweep, tmp_path):
    """Two sweeps on one running cluster: the same table as the pool's, and the worker keeps
    its loaded FMU instances for the second sweep (its first run already reuses them)."""
    from distributed import LocalCluster

    spec, res = pool_sweep
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as cluster:
        addr = cluster.scheduler_address
        for out in ("addr", "again"):
            assert main(["sweep", spec.source, "-o", str(tmp_path / out), "--scheduler", addr, "--no-progress",
                         "--no-plots"]) == 0
    man = json.loads((tmp_path / "addr" / "sweep_manifest.json").read_text())
    assert man["executor"] == {"kind": "dask", "scheduler": addr, "workers": 1}
    for out in ("addr", "again"):
        assert _comparable(read_table(tmp_path / out)) == _comparable(read_table(res.out_dir))

    def reused(out: str) -> list[int]:  # per run (in run order), how often its FMU instances served before
        tab = read_table(tmp_path / out)
        mans = [json.loads((tmp_path / out / rel / "manifest.json").read_text()) for rel in tab["out_dir"]]
        mans.sort(key=lambda m: m["sweep_worker"]["started"])
        return [min(u["reused"] for u in m["units"].values()) for m in mans]

    assert reused("addr") == [0, 1, 2, 3]
    assert reused("again") == [4, 5, 6, 7]


class InterruptingPool(PoolExecutor):
    """A real pool whose caller is interrupted (Ctrl-C) after ``after`` results."""

    def __init__(self, workers, after):
        super().__init__(workers)
        self.after = after

    def as_completed(self, futures):
        for i, f in enumerate(super().as_completed(futures)):
            if i == self.after:
                raise KeyboardInterrupt
            yield f


def test_resume_after_interruption_redoes_nothing_finished(pool_sweep, tmp_path):
    spec, full = pool_sweep
    out = tmp_path / "resumed"
    ex = InterruptingPool(1, after=1)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_sweep(spec, out, executor=ex)
    finally:
        ex.close()
    man = json.loads((out / "sweep_manifest.json").read_text())
    assert man["status"] == "interrupted"
    done = {d.name: (d / "row.json").stat().st_mtime_ns for d in (out / "runs").iterdir() if (d / "row.json").is_file()}
    assert 1 <= len(done) < 4
    with pytest.raises(ConfigError, match="--resume"):
        run_sweep(spec, out, workers=1)
    res = run_sweep(spec, out, workers=1, resume=True)
    assert res.manifest["reused_runs"] == len(done) and res.manifest["status"] == "complete"
    for name, mtime in done.items():
        assert (out / "runs" / name / "row.json").stat().st_mtime_ns == mtime
    assert _comparable(read_table(out)) == _comparable(read_table(full.out_dir))
    # a resume with another spec is refused
    other = load_spec(write_spec(tmp_path, GRID.replace("[20.0, 80.0]", "[20.0, 60.0]"), "other.toml"))
    with pytest.raises(ConfigError, match="different spec"):
        run_sweep(other, out, resume=True)


def crash_when_massless(ssp, **kw):
    """Stand-in runner for the crash test: the worker process dies on m = 0, the real
    master runs otherwise."""
    if kw["params"]["plant.m"] == 0.0:
        os._exit(3)
    from mm_cosim.cosim import run_ssp

    return run_ssp(ssp, **kw)


FAIL = """
[sweep]
ssp = "{ssp}"
ssv = "gains"
stop_time = 0.5
step = 0.01
[parameters."plant.m"]
values = [1.0, 0.0, 2.0]
"""


def test_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path, capsys):
    # m = 0: the plant FMU returns discard on its first step (a real failing run)
    spec = write_spec(tmp_path, FAIL)
    assert main(["sweep", str(spec), "-o", str(tmp_path / "f"), "-j", "2", "--no-progress", "--stop-time", "0.6"]) == 0
    man = json.loads((tmp_path / "f" / "sweep_manifest.json").read_text())
    assert man["stop_time"] == 0.6 and man["counts"] == {"complete": 2, "error": 1}
    assert json.loads((tmp_path / "f" / "runs" / "run_0002" / "manifest.json").read_text())["stop_time"] == 0.6
    tab = read_table(tmp_path / "f")
    assert tab["status"] == ["complete", "error", "complete"]
    assert "FMUCallError" in tab["error"][1] and "plant" in tab["error"][1]
    assert math.isnan(tab["metric:itae"][1]) and math.isfinite(tab["metric:itae"][2])
    assert (tmp_path / "f" / "runs" / "run_0001" / "error.txt").is_file()
    assert "1 error" in capsys.readouterr().out


def test_crashed_worker_is_recorded_and_the_sweep_goes_on(tmp_path):
    spec = load_spec(write_spec(tmp_path, FAIL))
    res = run_sweep(spec, tmp_path / "c", workers=2, runner=f"{__name__}:crash_when_massless")
    tab = read_table(res.out_dir)
    assert tab["status"] == ["complete", "crashed", "complete"]
    assert "worker process died" in tab["error"][1]
    assert res.manifest["counts"] == {"complete": 2, "crashed": 1}
    # --resume keeps the crashed row; --retry-failed runs it again (real master: a failed run)
    again = run_sweep(spec, tmp_path / "c", workers=1, resume=True, runner=f"{__name__}:crash_when_massless")
    assert again.manifest["reused_runs"] == 3 and again.counts == {"complete": 2, "crashed": 1}
    retried = run_sweep(spec, tmp_path / "c", workers=1, resume=True, retry_failed=True)
    assert retried.manifest["reused_runs"] == 2
    assert read_table(res.out_dir)["status"] == ["complete", "error", "complete"]
