"""The loader's immutable plan, the SSD's algorithm annotation as run_ssp's default, and
the public Overrides.get / attach API the fault and replay manipulators use."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mm_cosim.cosim import load, run_ssp
from mm_cosim.cosim.testfmu import build_c_test_fmu, ring_ssp


@pytest.fixture(scope="module")
def cfmu(tmp_path_factory):
    return build_c_test_fmu(tmp_path_factory.mktemp("ctest"))


def test_plan_is_typed_and_immutable(tmp_path, cfmu):
    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.1, step=0.01, params={"a1": {"term_at": 5.0}},
                 algorithm="gauss-seidel")
    ex = load(d)
    try:
        plan = ex.plan(ex.check_parameters(ex.collect_parameters(params={"a0.crash_at": 9.0})))
    finally:
        ex.factory.close()
    assert plan.experiment.algorithm == "gauss-seidel" and plan.experiment.n_steps == 10
    assert {(r.src.unit, r.src.variable, r.dst.unit, r.dst.variable, r.dst.type) for r in plan.routes} >= {
        ("a0", "yi", "a1", "ui", "Integer"), ("a1", "yb", "a0", "ub", "Boolean")}
    srcs = {p.name: p.source for p in plan.parameters}
    assert srcs["a0.crash_at"] == "--param" and srcs["a1.term_at"].endswith("SystemStructure.ssd")
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.experiment.step = 1.0  # type: ignore[misc]


def test_run_ssp_takes_the_ssd_algorithm_by_default(tmp_path, cfmu):
    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.05, step=0.01, algorithm="gauss-seidel")
    assert run_ssp(d).manifest["algorithm"] == "gauss-seidel"
    assert run_ssp(d, algorithm="jacobi").manifest["algorithm"] == "jacobi"


def test_manipulator_reads_and_overrides_through_the_public_api(tmp_path, cfmu):
    """A manipulator with attach() and overrides.get/set (the pattern of faults and
    replay): it reads what the connection gives a1.u and forces twice that."""
    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.05, step=0.01)

    class Double:
        attached = None

        def attach(self, execution):
            self.attached = execution

        def before_step(self, n, t, overrides):
            self.seen = overrides.get("a1.u")
            overrides.set("a1.u", 2.0 * self.seen)

    m = Double()
    r = run_ssp(d, manipulators=[m])
    assert m.attached is not None and r.manifest["stepper"] == "python"
    y0, y1 = r.columns["a0.y"], r.columns["a1.y"]
    np.testing.assert_allclose(y1[1:], 0.5 * (2.0 * y0[:-1]) + 1.0)


def test_execution_is_built_from_the_plan_alone(tmp_path, cfmu):
    """The Execution takes a Plan and participants; it has no load-time methods, applies
    the plan's parameters, and its run equals run_ssp's."""
    from mm_cosim.cosim import Execution
    from mm_cosim.cosim.fmu_unit import make_fmu_participant

    d = ring_ssp(tmp_path / "r", cfmu, n=3, stop_time=0.05, step=0.01, params={"a1": {"term_at": 0.03}})
    ld = load(d)
    plan = ld.plan(ld.check_parameters(ld.collect_parameters()))
    ld.close()
    assert {p.unit for p in plan.parameters} == {"a1"} and plan.unit("a1").input_group("Integer").src
    fmu = d / "resources" / "CTest.fmu"
    ex = Execution(plan, {u.name: make_fmu_participant(u.name, fmu) for u in plan.units})
    for load_time in ("collect_parameters", "check_parameters", "select_record", "unconnected_inputs", "pkg"):
        assert not hasattr(ex, load_time)
    try:
        for u in ex.units:
            u.participant.instantiate()
        ex.initialize()
        rec = ex.run()
    finally:
        assert ex.shutdown() == []
    assert ex.applied["a1.term_at"]["value"] == 0.03
    assert ex.terminated_by["unit"] == "a1" and ex.t_end == pytest.approx(0.03)
    ref = run_ssp(d)
    got = rec.columns()
    assert set(got) == set(ref.columns)
    for k, v in ref.columns.items():
        np.testing.assert_array_equal(got[k], v)


def test_execution_refuses_a_plan_without_its_participants(tmp_path, cfmu):
    from mm_cosim.cosim import Execution
    from mm_cosim.errors import ConfigError

    ld = load(ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.05, step=0.01))
    plan = ld.plan()
    ld.close()
    with pytest.raises(ConfigError, match="a0, a1"):
        Execution(plan, {})


def test_manifest_says_why_a_run_left_the_native_loop(tmp_path, cfmu):
    from mm_cosim.cosim import native

    if native.kernel() is None:
        pytest.skip(f"native kernel unavailable: {native.unavailable()}")
    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.05, step=0.01)
    plain = run_ssp(d).manifest
    assert plain["stepper"] == "native" and plain["native_fallback"] is None

    class Nop:
        def before_step(self, n, t, overrides):
            pass

    m = run_ssp(d, manipulators=[Nop()]).manifest
    assert m["stepper"] == "python" and m["native_fallback"] == "manipulators"
    m = run_ssp(d, isolate=["a1"]).manifest
    assert m["stepper"] == "python"
    assert m["native_fallback"] == "unit 'a1' is a IsolatedParticipant (not an in-process FMI 2.0 FMU)"
    m = run_ssp(d, observers=[lambda t, v: None]).manifest
    assert m["native_fallback"] == "per-step observers (on_step)"


def test_cli_debug_prints_the_stepper_and_the_fallback_reason(tmp_path, cfmu):
    import os
    import subprocess
    import sys

    d = ring_ssp(tmp_path / "r", cfmu, n=2, stop_time=0.05, step=0.01)
    env = {**os.environ, "MM_COSIM_NATIVE": "0"}
    r = subprocess.run([sys.executable, "-m", "mm_cosim.cli.main", "--debug", "run", str(d), "-o", str(tmp_path / "o"),
                        "-q"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "stepper: python (MM_COSIM_NATIVE=0)" in r.stderr


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_multi_rate_on_the_native_loop_equals_the_python_loop(tmp_path, cfmu, algorithm):
    """Step multiples run in C too, bit for bit like the Python MultiRate wrapper (a no-op
    manipulator keeps the reference on the Python loop)."""
    from mm_cosim.cosim import native

    if native.kernel() is None:
        pytest.skip(f"native kernel unavailable: {native.unavailable()}")

    class Nop:
        def before_step(self, n, t, overrides):
            pass

    d = ring_ssp(tmp_path / "r", cfmu, n=3, stop_time=0.3, step=0.01, algorithm=algorithm)
    mults = {"a0": 3, "a2": 4}
    fast = run_ssp(d, step_multiples=mults)
    ref = run_ssp(d, step_multiples=mults, manipulators=[Nop()])
    assert fast.manifest["stepper"] == "native" and ref.manifest["stepper"] == "python"
    assert fast.manifest["step_multiples"] == mults
    for k, v in ref.columns.items():
        np.testing.assert_array_equal(fast.columns[k], v, err_msg=k)
    # a0 (k = 3) publishes after steps 2, 5, ...: its output is held between
    y = fast.columns["a0.y"]
    assert y[1] == y[2] == y[0] and y[3] != y[2]
