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
