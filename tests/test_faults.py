"""Fault scenarios, the injector block (in-process and as a real FMU through FMPy)."""
import json

import numpy as np
import pytest

from mm_cosim.blocks import run_block
from mm_cosim.errors import ConfigError
from mm_cosim.faults import LABEL_BIT, FaultInjector, load_scenario

H = 0.01


def _run(faults, n=10, seed=-1, cmd=(1.0, 2.0, 3.0, 4.0), **inputs):
    blk = FaultInjector(scenario=json.dumps(faults), seed=seed)

    def inp(t, b):
        # a command that changes every step, so stuck/delay/dropout are visible
        k = round(t / H)
        b.u["wheel_cmd_in"][:] = np.asarray(cmd) + k
        b.u["eta_meas_in"][:3] = [10.0 + k, 20.0, 0.5]
        for name, v in inputs.items():
            b.u[name][:] = v

    return run_block(blk, 0.0, H, n, inp)


def test_actuator_faults_exact_values():
    r = _run([{"kind": "dead", "target": "wheel_cmd[1]", "start": 0.05},
              {"kind": "stuck", "target": "wheel_cmd[2]", "start": 0.03, "end": 0.07},
              {"kind": "loss", "target": "wheel_cmd[3]", "start": 0.0, "k": 0.25},
              {"kind": "delay", "target": "wheel_cmd[4]", "start": 0.02, "steps": 3}])
    w = r["wheel_cmd"]
    # row i is valid at t = i*h and holds the (faulty) input of t = (i-1)*h
    clean = lambda i, ch: (1.0 + ch) + (i - 1)  # noqa: E731
    assert [w[i, 0] for i in (4, 5, 9)] == [clean(4, 0), 0.0, 0.0]
    # stuck from t = 0.03: holds the input before the fault (the one of row 3's previous step)
    assert w[3, 1] == w[4, 1] == w[6, 1] == clean(3, 1) - 1
    assert w[7, 1] == clean(7, 1)  # ended at t = 0.07
    np.testing.assert_allclose(w[1:, 2], 0.25 * np.array([clean(i, 2) for i in range(1, 11)]))
    assert w[1, 3] == clean(1, 3) and w[8, 3] == clean(5, 3) and w[5, 3] == clean(2, 3)  # 3 steps late
    assert w[2, 3] == 0.0  # before the first step the history holds the start value
    lab = r["label_wheel_cmd"]
    assert lab[5, 0] == 1 << LABEL_BIT["dead"] and lab[4, 0] == 0
    assert lab[5, 1] == 1 << LABEL_BIT["stuck"] and lab[8, 1] == 0
    np.testing.assert_array_equal(r["health"][5], [0.0, 0.0, 0.25, 1.0])
    np.testing.assert_array_equal(r["health"][8], [0.0, 1.0, 0.25, 1.0])


def test_sensor_payload_and_wrench_faults():
    r = _run([{"kind": "dropout", "target": "eta_meas[1]", "start": 0.04},
              {"kind": "bias", "target": "eta_meas", "value": [0.1, 0.2, 0.3, 0, 0, 0, 0, 0, 0], "start": 0.0},
              {"kind": "payload_step", "value": 2.0, "start": 0.05},
              {"kind": "wrench", "target": "wrench[2]", "mode": "sinusoid", "amplitude": 5.0,
               "omega": 10.0, "start": 0.02},
              {"kind": "wrench", "target": "wrench[6]", "mode": "constant", "amplitude": -1.5, "start": 0.0}],
             payload_mass_in=1.0)
    e = r["eta_meas"]
    assert e[3, 0] == 10.0 + 2 + 0.1 and e[4, 0] == e[9, 0] == 10.0 + 2 + 0.1  # held from t = 0.04
    np.testing.assert_allclose(e[5, 1:3], [20.2, 0.8])
    assert r["payload_mass"][4, 0] == 1.0 and r["payload_mass"][5, 0] == 3.0
    t = r["time"]
    np.testing.assert_allclose(r["wrench"][3:, 1], 5.0 * np.sin(10.0 * (t[3:] - 0.02)), atol=1e-12)
    assert r["wrench"][1, 1] == 0.0 and np.all(r["wrench"][:, 5] == -1.5)
    assert r["label_payload_mass"][5, 0] == 1 << LABEL_BIT["payload_step"]


def test_noise_is_seeded_recorded_and_independent_per_fault():
    f = [{"kind": "noise", "target": "wheel_cmd[1]", "sigma": 0.5, "start": 0.0}]
    a, b, c = _run(f, n=50, seed=3), _run(f, n=50, seed=3), _run(f, n=50, seed=4)
    np.testing.assert_array_equal(a["wheel_cmd"], b["wheel_cmd"])
    assert not np.allclose(a["wheel_cmd"][1:, 0], c["wheel_cmd"][1:, 0])
    assert a["seed_used"][-1, 0] == 3
    noise = a["wheel_cmd"][1:, 0] - (1.0 + np.arange(50))
    assert 0.3 < noise.std() < 0.7
    # a second fault does not change the first one's noise stream
    d = _run(f + [{"kind": "noise", "target": "wheel_cmd[2]", "sigma": 1.0, "start": 0.0}], n=50, seed=3)
    np.testing.assert_array_equal(a["wheel_cmd"][:, 0], d["wheel_cmd"][:, 0])
    w = _run([{"kind": "wrench", "target": "wrench[1]", "mode": "random", "sigma": 2.0, "start": 0.0}],
             n=400, seed=1)["wrench"][1:, 0]
    assert 1.7 < w.std() < 2.3 and abs(w.mean()) < 0.3


def test_condition_start_latches():
    r = _run([{"kind": "dead", "target": "wheel_cmd[2]", "when": "eta_meas_in[1] >= 15"}], n=10)
    w = r["wheel_cmd"][:, 1]
    # eta_meas_in[1] = 10 + k reaches 15 at k = 5; the fault then stays on
    assert w[5] != 0 and np.all(w[6:] == 0)


def test_scenario_files_toml_yaml_json(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('seed = 9\n[[fault]]\nkind = "dead"\ntarget = "wheel_cmd[1]"\nstart = 20.0\n')
    yml = tmp_path / "s.yaml"
    yml.write_text("seed: 9\nfault:\n  - kind: dead\n    target: wheel_cmd[1]\n    start: 20.0\n")
    js = tmp_path / "s.json"
    js.write_text(json.dumps({"seed": 9, "fault": [{"kind": "dead", "target": "wheel_cmd[1]", "start": 20.0}]}))
    scs = [load_scenario(p) for p in (toml, yml, js)]
    assert all(s.faults == scs[0].faults and s.seed == 9 for s in scs)
    assert scs[0].faults[0].channel == 1 and scs[0].source == str(toml)


@pytest.mark.parametrize("text,needle", [
    ('[[fault]]\nkind = "dead"\ntarget = "wheel_cmd[1]"\nstart = 1.0\n\n[[fault]]\nkind = "dead"\n'
     'target = "wheel_cmd[9]"\nstart = 2.0\n', r"fault\[2\]\.target: channel 9 out of range 1..4 for 'wheel_cmd' \(line 8\)"),
    ('[[fault]]\nkind = "jammed"\ntarget = "wheel_cmd[1]"\nstart = 1\n', r"fault\[1\]\.kind: unknown kind 'jammed'.*\(line 2\)"),
    ('[[fault]]\nkind = "loss"\ntarget = "wheel_cmd[1]"\nstart = 1\nk = 1.5\n', r"'k' = 1.5 out of range.*\(line 5\)"),
    ('[[fault]]\nkind = "dropout"\ntarget = "wheel_cmd[1]"\nstart = 1\n', r"does not apply to actuator"),
    ('[[fault]]\nkind = "dead"\ntarget = "wheel_cmd[1]"\n', r"give 'start' \(s\) or 'when'"),
    ('[[fault]]\nkind = "dead"\ntarget = "wheel_cmd[1]"\nstart = 3\nend = 2\n', r"'end' \(2.0\) must be after"),
    ('[[fault]]\nkind = "dead"\ntarget = "wheel_cmd[1]"\nstart = 1\nspeed = 2\n', r"unknown key 'speed'.*\(line 5\)"),
    ('[[fault]\nkind = "dead"\n', r"TOML syntax error"),
])
def test_scenario_errors_name_file_key_and_line(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=needle) as ei:
        load_scenario(p)
    assert str(p) in str(ei.value)


def test_yaml_and_json_syntax_errors_give_the_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("fault:\n  - kind: dead\n    target: [wheel\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: YAML syntax error at line \d"):
        load_scenario(p)
    q = tmp_path / "bad.json"
    q.write_text('{"fault": [\n {"kind": "dead",}\n]}')
    with pytest.raises(ConfigError, match=r"bad.json: JSON syntax error at line 2"):
        load_scenario(q)
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "missing.toml")


def test_injector_rejects_unknown_target_and_condition_signal():
    with pytest.raises(ConfigError, match="unknown target 'plant.wheel_cmd'"):
        FaultInjector(scenario='[{"kind": "dead", "target": "plant.wheel_cmd[1]", "start": 0}]').initialize(0.0)
    with pytest.raises(ConfigError, match="condition signal 'eta\\[1\\]' is not an injector input"):
        FaultInjector(scenario='[{"kind": "dead", "target": "wheel_cmd[1]", "when": "eta[1] > 1"}]').initialize(0.0)


def test_injector_fmu_matches_block(build):
    """The real pythonfmu FMU through FMPy gives the block's values (seeded noise included)."""
    from fmpy import simulate_fmu

    sc = json.dumps({"seed": 5, "fault": [
        {"kind": "noise", "target": "wheel_cmd[2]", "sigma": 0.1, "start": 0.0},
        {"kind": "dead", "target": "wheel_cmd[1]", "start": 0.25}]})
    fmu = build("fault_injector")
    res = simulate_fmu(str(fmu), stop_time=0.5, step_size=0.05, output_interval=0.05,
                       start_values={"scenario": sc, "wheel_cmd_in[1]": 2.0, "wheel_cmd_in[2]": 3.0},
                       output=["wheel_cmd[1]", "wheel_cmd[2]", "label_wheel_cmd[1]", "health[1]", "seed_used"])
    blk = FaultInjector(scenario=sc)

    def inp(t, b):
        b.u["wheel_cmd_in"][:2] = [2.0, 3.0]

    ref = run_block(blk, 0.0, 0.05, 10, inp)
    # run_block sets its inputs after initialize: row 0 saw 0 instead of the FMU's start value 3
    np.testing.assert_allclose(res["wheel_cmd[2]"][1:], ref["wheel_cmd"][1:, 1], rtol=0, atol=1e-12)
    assert abs(res["wheel_cmd[2]"][0] - 3.0 - ref["wheel_cmd"][0, 1]) < 1e-12
    np.testing.assert_array_equal(res["wheel_cmd[1]"][1:], ref["wheel_cmd"][1:, 0])
    assert res["wheel_cmd[1]"][4] == 2.0 and res["wheel_cmd[1]"][5] == 0.0
    assert res["label_wheel_cmd[1]"][5] == 1 and res["health[1]"][5] == 0.0 and res["seed_used"][0] == 5


def test_cli_faults_check_summary_and_errors(tmp_path, capsys):
    from mm_cosim.cli.main import main

    good = tmp_path / "ok.yaml"
    good.write_text("seed: 2\nfault:\n  - {kind: loss, target: 'wheel_cmd[3]', k: 0.5, start: 1.0, end: 2.0}\n")
    assert main(["faults", "check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "loss" in out and "wheel_cmd[3]" in out and "k=0.5" in out
    bad = tmp_path / "bad.toml"
    bad.write_text('[[fault]]\nkind = "dead"\ntarget = "wheel_cmd[1]"\nstart = -1\n')
    assert main(["faults", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: fault[1].start: 'start' must be >= 0" in err and "Traceback" not in err
    assert main(["faults", "summary", "--cases", "no_such_case*"]) == 2
    js = tmp_path / "rows.json"
    assert main(["faults", "summary", "--cases", "onefault_*_a2", "--json", str(js), "--step", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "onefault_pi_a2" in out and "onefault_wpi_a2" in out and "0.111" in out  # thesis value beside ours
    rows = {r["case"]: r for r in json.loads(js.read_text())}
    assert rows["onefault_wpi_a2"]["rms_x"] < rows["onefault_pi_a2"]["rms_x"]


def test_injector_fmu_state_roundtrip_replays_noise_and_latches(build):
    """get/setFMUstate (step rejection): a restored injector repeats its noise and fault latches."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = str(build("fault_injector"))
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="inj")
    s.instantiate()
    try:
        s.setString([vr["scenario"]], [json.dumps([
            {"kind": "noise", "target": "wheel_cmd[1]", "sigma": 1.0, "start": 0.0},
            {"kind": "stuck", "target": "wheel_cmd[2]", "when": "wheel_cmd_in[2] > 3"}])])
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        outs = [vr["wheel_cmd[1]"], vr["wheel_cmd[2]"]]

        def run(n0, n):
            got = []
            for k in range(n0, n0 + n):
                s.setReal([vr["wheel_cmd_in[2]"]], [0.5 * k])
                s.doStep(0.01 * k, 0.01)
                got.append(s.getReal(outs))
            return np.array(got)

        run(0, 5)
        st = s.getFMUstate()
        a = run(5, 10)
        s.setFMUstate(st)
        b = run(5, 10)
        s.freeFMUstate(st)
        np.testing.assert_array_equal(a, b)
        assert np.all(a[2:, 1] == a[2, 1])  # stuck once wheel_cmd_in[2] passed 3
    finally:
        s.terminate()
        s.freeInstance()
