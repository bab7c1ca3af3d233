"""Bad input: every case of issue 2 gives a clear error naming the file, element and value;
a unit failing mid-run stops the run with unit, variable and time, keeping the results."""
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from mm_cosim.cli.cmd_validate import validate_ssp
from mm_cosim.cosim import load, run_ssp
from mm_cosim.cosim.ssp import load_ssp
from mm_cosim.cosim.writer import SsdWriter, parameter_set_xml
from mm_cosim.errors import ConfigError, FMUCallError, SimulationError
from mm_cosim.results import read_results

DEMO = Path("ssp/demo_pid")


@pytest.fixture
def demo(tmp_path):
    d = tmp_path / "demo"
    shutil.copytree(DEMO, d)
    return d


def edit(d: Path, old: str, new: str, name="SystemStructure.ssd"):
    f = d / name
    text = f.read_text()
    assert old in text, old
    f.write_text(text.replace(old, new, 1))
    return f


def test_malformed_xml(demo):
    f = edit(demo, "</ssd:Elements>", "</ssd:Elementz>")
    with pytest.raises(ConfigError, match=r"malformed XML .*line \d+") as e:
        load_ssp(demo)
    assert str(f) in str(e.value)


def test_malformed_ssv(demo):
    edit(demo, "</ssv:Parameters>", "", name="gains.ssv")
    with pytest.raises(ConfigError, match=r"gains.ssv: malformed XML"):
        load_ssp(demo)


def test_missing_fmu_file(demo):
    edit(demo, 'source="resources/msd_plant.fmu"', 'source="resources/no_such_block.fmu"')
    with pytest.raises(ConfigError, match=r"FMU file 'resources/no_such_block.fmu' of component 'plant' "
                                          r"not found .*blocks: .*msd_plant"):
        load(demo)


def test_ssp_zip_escaping_the_folder_is_refused(tmp_path):
    bad = tmp_path / "evil.ssp"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("SystemStructure.ssd", (DEMO / "SystemStructure.ssd").read_text())
        zf.writestr("../../escaped.txt", "x")
    with pytest.raises(ConfigError, match=r"archive member '../../escaped.txt' would be extracted outside"):
        load_ssp(bad)
    assert not (tmp_path.parent / "escaped.txt").exists()


def test_ssp_zip_round_trip_and_not_a_zip(tmp_path):
    good = tmp_path / "demo.ssp"
    with zipfile.ZipFile(good, "w") as zf:
        for f in DEMO.iterdir():
            zf.write(f, f.name)
    r = run_ssp(good, stop_time=0.01)
    assert r.status == "complete" and r.manifest["parameters_applied"]["pid.kp"]["value"] == 40.0
    junk = tmp_path / "junk.ssp"
    junk.write_text("not a zip")
    with pytest.raises(ConfigError, match="not a valid SSP"):
        load_ssp(junk)


def test_connection_to_unknown_component_lists_valid(demo):
    edit(demo, 'startElement="plant" startConnector="x"', 'startElement="plnt" startConnector="x"')
    with pytest.raises(ConfigError, match=r"plnt.x -> pid.y \(line \d+\): no element 'plnt' in system "
                                          r"'demo_pid'; valid: ref, pid, plant"):
        load(demo)


def test_connection_to_unknown_connector_lists_valid(demo):
    edit(demo, 'startElement="plant" startConnector="x"', 'startElement="plant" startConnector="pos"')
    with pytest.raises(ConfigError, match=r"component 'plant' has no variable 'pos'; valid inputs/outputs: F, x, v"):
        load(demo)


def test_declared_connector_missing_in_fmu(demo):
    edit(demo, '<ssd:Connector name="v" kind="output">', '<ssd:Connector name="speed" kind="output">')
    with pytest.raises(ConfigError, match=r"component 'plant' declares connector 'speed' .* valid: F, x, v"):
        load(demo)


def test_output_to_output(demo):
    edit(demo, 'endElement="pid" endConnector="y"', 'endElement="pid" endConnector="u"')
    with pytest.raises(ConfigError, match=r"'pid.u' is output, the end of a connection must be an input"):
        load(demo)


def test_unit_mismatch(demo):
    edit(demo, 'startElement="pid" startConnector="u" endElement="plant" endConnector="F"',
         'startElement="plant" startConnector="v" endElement="plant" endConnector="F"')
    with pytest.raises(ConfigError, match=r"unit mismatch plant.v \[m/s\] -> plant.F \[N\]"):
        load(demo)


def test_input_with_two_drivers(demo):
    edit(demo, 'startElement="ref" startConnector="r" endElement="pid" endConnector="r"',
         'startElement="ref" startConnector="r" endElement="pid" endConnector="y"')
    with pytest.raises(ConfigError, match=r"'pid.y' already has a driver"):
        load(demo)


def test_unconnected_input_is_allowed_and_reported(demo):
    edit(demo, '<ssd:Connection startElement="ref" startConnector="r" endElement="pid" endConnector="r"/>', "")
    r = run_ssp(demo, stop_time=0.5)
    assert r.status == "complete"
    assert np.allclose(r.columns["plant.x"], 0.0)  # pid.r keeps its start value 0
    probs = validate_ssp(demo)
    assert ("warning", "input pid.r is not connected (uses its start value)") in probs
    assert not [p for p in probs if p[0] == "error"], probs


@pytest.mark.parametrize("kw, msg", [
    ({"stop_time": 0.0}, r"stop time 0.0 must be greater than start time 0.0"),
    ({"stop_time": 1.0, "start_time": 2.0}, r"stop time 1.0 must be greater than start time 2.0"),
    ({"step": 0.0}, r"step must be > 0, got 0.0"),
    ({"step": -1e-3}, r"step must be > 0, got -0.001"),
    ({"step": 0.3, "stop_time": 1.0}, r"not a multiple of the step 0.3"),
    ({"algorithm": "runge-kutta"}, r"unknown algorithm 'runge-kutta'; valid: jacobi, gauss-seidel"),
])
def test_bad_experiment(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        run_ssp(DEMO, **kw)


def test_unknown_parameter_in_ssv_names_the_file(demo):
    (demo / "typo.ssv").write_text(parameter_set_xml({"pid.kpp": 1.0}, standalone=True))
    with pytest.raises(ConfigError, match=r"typo.ssv: pid.kpp: .*component 'pid' has no variable 'kpp'; "
                                          r"parameters/inputs: r, y, kp, ki, kd, u_max"):
        run_ssp(demo, ssv="typo")
    with pytest.raises(ConfigError, match=r"no parameter set 'nope'; sets in the SSP: gains, soft, typo"):
        run_ssp(demo, ssv="nope")


def test_unknown_parameter_and_component_from_api():
    with pytest.raises(ConfigError, match=r"--param: pid.kq: .*no variable 'kq'"):
        run_ssp(DEMO, params={"pid.kq": 1.0})
    with pytest.raises(ConfigError, match=r"no component of that name; components: ref, pid, plant"):
        run_ssp(DEMO, params={"pidd.kp": 1.0})
    with pytest.raises(ConfigError, match=r"value 'abc' does not fit type Real"):
        run_ssp(DEMO, params={"pid.kp": "abc"})
    with pytest.raises(ConfigError, match=r"'plant.x' is continuous output, not a settable parameter"):
        run_ssp(DEMO, params={"plant.x": 1.0})


def faulty_system(tmp_path, **params):
    w = SsdWriter("faulty", stop_time=1.0, step=0.01)
    w.component("ref", "resources/step_reference.fmu")
    w.component("src", "resources/faulty.fmu", params=params)
    w.component("lag", "resources/first_order.fmu")
    w.connect("src.y", "lag.u")
    w.connect("ref.r", "src.u")
    w.write(tmp_path)
    return tmp_path


def test_failing_do_step_stops_with_unit_and_time_and_keeps_results(tmp_path):
    d = faulty_system(tmp_path / "ssp", fail_at=0.5)
    out = tmp_path / "out"
    # an exception in a block's do_step is fmi2Error from the project's FMU runtime, with
    # its message (type, text, place) in the FMU's log, which is part of the error
    with pytest.raises(FMUCallError, match=r"unit 'src': fmi2DoStep returned error at t=0.5 s.*"
                                           r"RuntimeError: injected failure") as e:
        run_ssp(d, out=out)
    res = e.value.result
    assert res.status == "incomplete"
    back = read_results(out)
    assert back.status == "incomplete" and back.manifest["error"]["unit"] == "src"
    assert back.manifest["error"]["time"] == 0.5
    # every completed step is there: t = 0 .. 0.49 (50 steps)
    np.testing.assert_allclose(back.columns["time"], np.arange(51) * 0.01)
    assert back.manifest["steps_done"] == 50


def test_nan_output_stops_naming_unit_variable_time(tmp_path):
    d = faulty_system(tmp_path / "ssp", nan_at=0.25)
    with pytest.raises(SimulationError, match=r"unit 'src': output 'y' became nan at t=0.25 s") as e:
        run_ssp(d, out=tmp_path / "out")
    assert (e.value.unit, e.value.variable, e.value.time) == ("src", "y", 0.25)
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert man["status"] == "incomplete" and man["error"]["variable"] == "y"
    assert man["steps_done"] == 24  # the step that produced NaN is not recorded
    r = run_ssp(d, raise_on_error=False)
    assert r.status == "incomplete" and isinstance(r.error, SimulationError)
