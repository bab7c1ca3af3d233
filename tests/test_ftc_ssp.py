"""ssp/s5_ftc through the real master (pythonfmu FMUs via FMPy), and master-side faults."""
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.faults import FaultManipulator
from mm_cosim.faults.study import case_names, run_case, ssd_text, ssv_text

SSP = Path(__file__).resolve().parents[1] / "ssp" / "s5_ftc"


def _eta(res):
    return np.column_stack([res.columns[f"plant.eta[{i}]"] for i in (1, 2, 3)])


def test_committed_ssp_files_are_the_generated_ones():
    assert (SSP / "SystemStructure.ssd").read_text() == ssd_text("kinematic")
    for plant in ("dynamic", "hifi"):
        assert (SSP / plant / "SystemStructure.ssd").read_text() == ssd_text(plant)
    for n in case_names():
        for sub in (SSP, SSP / "dynamic", SSP / "hifi"):
            assert (sub / f"{n}.ssv").read_text() == ssv_text(n), (sub, n)


def test_master_run_equals_the_in_process_study(build):
    from mm_cosim.cosim import run_ssp

    for b in ("ftc_trajectory", "ftc_controller", "fault_injector", "ftc_platform_kinematic"):
        build(b)
    res = run_ssp(SSP, ssv="onefault_wpi_a1", stop_time=21.0, record=["plant.eta*", "inj.label_wheel_cmd*"])
    ref = run_case("onefault_wpi_a1", stop_time=21.0)
    assert res.status == "complete"
    np.testing.assert_allclose(_eta(res), ref["plant.eta"], rtol=0, atol=1e-12)
    lab = res.columns["inj.label_wheel_cmd[1]"]
    t = res.columns["time"]
    assert np.all(lab[t < 19.995] == 0) and np.all(lab[t > 20.005] == 1)


@pytest.mark.slow
def test_parameter_sets_carry_their_stop_time(build):
    """Every case's .ssv carries its stop time (40 s circle, 50 s set-point); mm-cosim run
    without --stop-time takes it, and gives the in-process study's numbers (docs/results_s5.md)."""
    from mm_cosim.cosim import run_ssp
    from mm_cosim.cosim.ssp import load_ssv
    from mm_cosim.faults.study import case

    for n in case_names():
        for sub in (SSP, SSP / "dynamic", SSP / "hifi"):
            assert load_ssv(sub / f"{n}.ssv").stop_time == case(n).stop_time == (50.0 if "setpoint" in n else 40.0)
    res = run_ssp(SSP, ssv="twofault_setpoint_c3_a14", record=["plant.eta*", "traj.eta_d*"])
    assert res.status == "complete" and res.manifest["stop_time"] == 50.0
    ref = run_case("twofault_setpoint_c3_a14")
    np.testing.assert_allclose(_eta(res)[-1], ref["plant.eta"][-1], rtol=0, atol=1e-9)
    # an explicit stop time still wins
    assert run_ssp(SSP, ssv="twofault_setpoint_c3_a14", stop_time=1.0, record=["plant.eta*"]).manifest[
        "stop_time"] == 1.0


def test_exudyn_plant_fmu_run_equals_the_in_process_study(build):
    from mm_cosim.cosim import run_ssp

    build("ftc_platform_plant")
    res = run_ssp(SSP / "dynamic", ssv="onefault_wpi_a1", stop_time=1.0, record=["plant.eta*"])
    ref = run_case("onefault_wpi_a1", plant="dynamic", stop_time=1.0)
    np.testing.assert_allclose(_eta(res), ref["plant.eta"], rtol=0, atol=1e-12)
    assert ref["plant.eta"][-1, 0] > 0.1  # it moved (0.157 m/s along +x at the start)


def test_hifi_plant_fmu_run_equals_the_in_process_study(build):
    """ssp/s5_ftc/hifi (the rolling-disc plant FMU) under the master gives the in-process numbers."""
    from mm_cosim.cosim import run_ssp

    build("ftc_platform_plant_hifi")
    res = run_ssp(SSP / "hifi", ssv="onefault_wpi_a1", stop_time=0.5, record=["plant.eta*"])
    ref = run_case("onefault_wpi_a1", plant="hifi", stop_time=0.5)
    assert res.status == "complete"
    np.testing.assert_allclose(_eta(res), ref["plant.eta"], rtol=0, atol=1e-12)
    assert ref["plant.eta"][-1, 0] > 0.03  # it moved (0.157 m/s along +x at the start)


def test_manipulator_applies_the_same_faults_master_side(build):
    """The injector's scenario and the same scenario as input overrides give identical runs
    (dead needs no value; bias reads the connected value through the master's routes)."""
    from mm_cosim.cosim import run_ssp

    inj = ('[{"kind": "bias", "target": "wheel_cmd[2]", "value": 0.3, "start": 1.0, "end": 2.0},'
           ' {"kind": "dead", "target": "wheel_cmd[1]", "start": 2.5}]')
    common = {"ctrl.health_source": "detector", "ctrl.allocation": "wpi"}
    a = run_ssp(SSP, ssv="nofault", stop_time=4.0, params={**common, "inj.scenario": inj},
                record=["plant.eta*", "ctrl.mode"])
    man = FaultManipulator([{"kind": "bias", "target": "plant.wheel_cmd[2]", "value": 0.3, "start": 1.0, "end": 2.0},
                            {"kind": "dead", "target": "plant.wheel_cmd[1]", "start": 2.5}])
    b = run_ssp(SSP, ssv="nofault", stop_time=4.0, params=common, manipulators=[man],
                record=["plant.eta*", "ctrl.mode"])
    np.testing.assert_array_equal(_eta(a), _eta(b))
    assert a.columns["ctrl.mode"][-1] == 1  # the detector saw the dead wheel
    assert [e[1:] for e in man.events] == [("plant.wheel_cmd[2]", "bias", "start"),
                                           ("plant.wheel_cmd[2]", "bias", "end"),
                                           ("plant.wheel_cmd[1]", "dead", "start")]
    assert man.manifest()["fault_seed"] == 0


def test_manipulator_condition_on_an_output(build):
    from mm_cosim.cosim import run_ssp

    man = FaultManipulator([{"kind": "dead", "target": "plant.wheel_cmd[3]", "when": "plant.eta[1] > 0.3"}])
    res = run_ssp(SSP, ssv="nofault", stop_time=4.0, manipulators=[man], record=["plant.eta*", "plant.wheel_speed*"])
    t, x = res.columns["time"], res.columns["plant.eta[1]"]
    (t_on, target, kind, what), = man.events
    assert (target, kind, what) == ("plant.wheel_cmd[3]", "dead", "start")
    # latched at the first step whose start value passed 0.3; the wheel is 0 from the next sample on
    k = int(np.argmax(x > 0.3))
    assert t_on == pytest.approx(t[k]) and x[k - 1] <= 0.3
    assert np.all(res.columns["plant.wheel_speed[3]"][k + 1:] == 0.0) and res.columns["plant.wheel_speed[3]"][k] != 0


def test_manipulator_needs_component_targets():
    from mm_cosim.errors import ConfigError

    with pytest.raises(ConfigError, match="component.variable"):
        FaultManipulator([{"kind": "dead", "target": "wheel_cmd[1]", "start": 0}])


def test_exudyn_plant_state_roundtrip():
    """Block state save/restore of the Exudyn plant (used by the FMU for step rejection)."""
    from plant_models.ftc_platform import FTCPlatformDynamic

    b = FTCPlatformDynamic(noise_sigma=0.001)
    b.initialize(0.0)

    def run(n0, n):
        out = []
        for k in range(n0, n0 + n):
            b.u["wheel_cmd"][:] = [1 + 0.01 * k, 2.0, -1.0, 0.5]
            b.do_step(0.01 * k, 0.01)
            out.append(b.y["eta_meas"].copy())
        return np.array(out)

    run(0, 30)
    st = b.get_state()
    a = run(30, 15)
    b.set_state(st)
    c = run(30, 15)
    np.testing.assert_allclose(a, c, rtol=0, atol=1e-12)
    assert np.abs(a[-1] - a[0]).max() > 1e-3  # it moved in between
