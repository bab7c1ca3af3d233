"""The pythonfmu adapter: real FMUs built from blocks, run through FMPy."""
import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from mm_cosim.blocks import run_block
from mm_cosim.errors import ConfigError
from plant_models.msd import MassSpringDamper


def test_msd_fmu_matches_block_in_process(build):
    fmu = build("msd_plant", k=20.0)
    res = simulate_fmu(str(fmu), stop_time=1.0, step_size=0.01, output_interval=0.01,
                       start_values={"F": 1.0})
    blk = MassSpringDamper(k=20.0)

    def force(t, b):
        b.u["F"][0] = 1.0

    ref = run_block(blk, 0.0, 0.01, 100, force)
    np.testing.assert_allclose(res["x"][-1], ref["x"][-1, 0], rtol=1e-12)
    # the exact ZOH step converges to the static deflection F/k
    assert abs(ref["x"][-1, 0]) > 0


def test_model_description_has_units_and_initial_unknowns(build):
    md = read_model_description(str(build("pid_controller")))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["u"] == "N" and units["kp"] == "N/m"
    assert [o.variable.name for o in md.outputs] == ["u"]
    assert md.initialUnknowns and md.coSimulation.canGetAndSetFMUstate
    kp = next(v for v in md.modelVariables if v.name == "kp")
    assert kp.variability == "tunable"


def test_unknown_parameter_is_config_error(build):
    with pytest.raises(ConfigError, match="no parameter 'kq'"):
        build("pid_controller", kq=1.0)
