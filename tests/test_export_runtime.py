"""The project's FMU runtime in outside hosts: every block of ``export --list --all`` in a
C host compiled here under a clean environment and in libcosim, against FMPy.

The C host (tests/data/fmi2_host.c) loads the FMU, instantiates, initialises, steps 1 s
at 1 ms with non-zero inputs, frees the instance, unloads the library and exits; it runs
under ``env -i PATH=/usr/bin:/bin HOME=$HOME`` (no PYTHONPATH, no venv on PATH, no
LD_PRELOAD), so only the Python recorded in the FMU can serve it. The full 10-runs-per-
block loop is tools/chost_loop.py.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fmu_hosts as fh
from mm_cosim.fmi.build import build_fmu, registry

BLOCKS = sorted(registry())
N, H = 1000, 1e-3  # 1 s at 1 ms
REPEAT = 2  # process runs per block in the suite (tools/chost_loop.py: 10)


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    return fh.compile_host(tmp_path_factory.mktemp("host"))


def test_registry_lists_every_block_and_the_test_doubles_apart():
    user, every = registry(include_tests=False), registry()
    assert {"faulty", "ring_block", "wide_block", "first_order"} == set(every) - set(user)
    assert len(every) == 30 and all(e.description for e in every.values())


@pytest.mark.timeout(900)
@pytest.mark.parametrize("name", BLOCKS)
def test_block_runs_in_a_clean_c_host_like_fmpy(name, host, tmp_path):
    fmu = build_fmu(name)
    runs = []
    for i in range(REPEAT):
        r, y = fh.run_c_host(host, fmu, tmp_path / "c", N, H)
        assert r.returncode == 0, f"run {i}: exit {r.returncode}\n{r.stderr[-3000:]}"
        assert f"ok {N} steps" in r.stdout and "Traceback" not in r.stdout + r.stderr
        runs.append(y)
    ref = fh.run_fmpy(fmu, tmp_path, N, H)
    for y in runs:
        np.testing.assert_array_equal(y, ref, err_msg=f"{name}: C host and FMPy differ")
    ins = fh.describe(fmu)[1]
    if ins:  # sources without inputs may be constant (step_reference with t_step = 0)
        assert np.ptp(ref, axis=0).max() > 0, f"{name}: no output responds to its inputs in 1 s"


@pytest.mark.timeout(900)
@pytest.mark.parametrize("name", BLOCKS)
def test_block_runs_in_libcosim_like_fmpy(name, tmp_path):
    pytest.importorskip("libcosimpy")
    fmu = build_fmu(name)
    got = fh.run_libcosim(fmu, N, 1_000_000)
    # FMPy driven with libcosim's times: integer ns as doubles, t_k = k*1e6/1e9, and the
    # step as the difference t_(k+1) - t_k (not 1e-3: the plants amplify that last bit)
    ref = fh.run_fmpy(fmu, tmp_path, N, H, t0=0.0, constant=True, ns_step=1_000_000)
    np.testing.assert_array_equal(got, ref, err_msg=f"{name}: libcosim and FMPy differ")


@pytest.mark.timeout(300)
def test_ftc_platform_plant_does_not_hang_in_either_host(host, tmp_path):
    """Exudyn's Python user functions re-take the GIL from C++ inside fmi2DoStep: the
    runtime must not hold it across the call (pythonfmu's binary deadlocked here)."""
    fmu = build_fmu("ftc_platform_plant")
    r, y = fh.run_c_host(host, fmu, tmp_path, N, H, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    assert np.isfinite(y).all()
    pytest.importorskip("libcosimpy")
    assert np.isfinite(fh.run_libcosim(fmu, N, 1_000_000)).all()


def _edit_runtime_file(d: Path, key: str, value: str) -> None:
    f = d / "resources" / "mm_runtime.txt"
    lines = [f"{key}={value}" if ln.startswith(f"{key}=") else ln for ln in f.read_text().splitlines()]
    f.write_text("\n".join(lines) + "\n")


def test_missing_python_fails_instantiate_naming_the_path(host, tmp_path):
    fmu = build_fmu("pid_controller")
    d = fh.unzip(fmu, tmp_path / "c" / "fmu")
    _edit_runtime_file(d, "libpython", "/nonexistent/lib/libpython3.11.so.1.0")
    r, _ = fh.run_c_host(host, fmu, tmp_path / "c", 10, H)
    assert r.returncode == 5  # fmi2Instantiate returned NULL
    assert "/nonexistent/lib/libpython3.11.so.1.0" in r.stderr and "missing" in r.stderr
    # the environment override wins over the recorded path
    r, y = fh.run_c_host(host, fmu, tmp_path / "c", 10, H, env={"MM_COSIM_LIBPYTHON": _recorded(fmu, "libpython")})
    assert r.returncode == 0 and y is not None, r.stderr
    _edit_runtime_file(d, "libpython", _recorded(fmu, "libpython"))
    _edit_runtime_file(d, "home", "/nonexistent/python-home")
    r, _ = fh.run_c_host(host, fmu, tmp_path / "c", 10, H)
    assert r.returncode == 5 and "/nonexistent/python-home" in r.stderr


def _recorded(fmu: Path, key: str) -> str:
    import zipfile

    text = zipfile.ZipFile(fmu).read("resources/mm_runtime.txt").decode()
    return next(ln.split("=", 1)[1] for ln in text.splitlines() if ln.startswith(f"{key}="))


def test_runtime_records_the_build_python():
    fmu = build_fmu("pid_controller")
    assert _recorded(fmu, "prefix") == sys.prefix and _recorded(fmu, "home") == sys.base_prefix
    assert Path(_recorded(fmu, "libpython")).is_file()


def test_python_error_reaches_the_host_logger_not_stdout(host, tmp_path):
    fmu = build_fmu("faulty", params={"fail_at": 0.5})
    r, _ = fh.run_c_host(host, fmu, tmp_path, N, H)
    assert r.returncode == 11  # fmi2DoStep returned fmi2Error
    assert "do_step failed at t=0.5" in r.stderr and "RuntimeError" in r.stderr
    assert "Traceback" not in r.stdout + r.stderr and r.stdout == ""


def test_same_named_fmus_side_by_side_keep_their_own_code(tmp_path):
    """Two FMUs with the same modelIdentifier and slave module but different contents in
    one process: each instance runs its own parameters."""
    a = build_fmu("pid_controller", out=tmp_path / "a.fmu", params={"kp": "2.0", "ki": "0", "kd": "0"})
    b = build_fmu("pid_controller", out=tmp_path / "b.fmu", params={"kp": "5.0", "ki": "0", "kd": "0"})
    ya = fh.run_fmpy(a, tmp_path / "a", 5, H, instance="a")
    yb = fh.run_fmpy(b, tmp_path / "b", 5, H, instance="b")
    assert np.abs(ya).max() > 0
    np.testing.assert_allclose(yb, 2.5 * ya, rtol=1e-12)  # u = kp * e


@pytest.mark.timeout(900)
def test_script_running_three_systems_exits_normally():
    """tools/run_three_systems.py (three run_ssp systems, Exudyn and Pinocchio included)
    exits 0 through the normal interpreter teardown, several fresh processes in a row
    (the full 20-run loop: ``python tools/run_three_systems.py --runs 20``)."""
    script = Path(__file__).resolve().parents[1] / "tools" / "run_three_systems.py"
    for i in range(3):
        r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"run {i}: exit {r.returncode}\n{r.stderr[-3000:]}"
        assert "corrupted" not in r.stderr and "free()" not in r.stderr
        assert r.stdout.count(": complete") == 3
