"""Exported FMUs: standard-clean, equal to the block in-process, state and instances.

The C-host, clean-environment and libcosim runs of every block are in
tests/test_export_runtime.py."""
from __future__ import annotations

import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave

from mm_cosim.blocks import run_block
from mm_cosim.export.checks import check_fmu
from mm_cosim.fmi.build import build_fmu, registry

BLOCKS = sorted(registry())
N_STEPS = 20


def _block_class(name):
    return registry()[name].block_class()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = build_fmu(name, out=out / f"{name}.fmu")
        return cache[name]

    return get


def _input_signal(cls, t0, h):
    """A smooth, deterministic excitation of every input: start value at t0, then a
    slow sine (so that routing or value-reference errors change the outputs)."""
    w = 2.0 / (N_STEPS * h)
    sig = {}
    for k, port in enumerate(cls.INPUTS):
        start = port.start_array()
        amp = 0.05 * (1.0 + np.abs(start))
        phase = 0.3 * np.arange(port.size)
        sig[port.name] = lambda t, s=start, a=amp, ph=phase, kk=k: s + a * np.sin(w * (t - t0) * (1 + 0.1 * kk) + ph) - a * np.sin(ph)
    return sig


@pytest.mark.parametrize("name", BLOCKS)
def test_block_exports_clean_and_matches_in_process(name, exported):
    fmu = exported(name)
    errors = [p for p in check_fmu(fmu) if p.severity == "error"]
    assert not errors, "\n".join(map(str, errors))
    md = read_model_description(str(fmu))
    cls = _block_class(name)
    t0, _, h = cls.DEFAULT_EXPERIMENT
    stop = t0 + N_STEPS * h
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    sig = _input_signal(cls, t0, h)
    times = t0 + h * np.arange(N_STEPS + 1)
    inp = None
    if cls.INPUTS:
        cols = [("time", np.float64)] + [(n, np.float64) for p in cls.INPUTS for n in p.names()]
        inp = np.zeros(len(times), dtype=cols)
        inp["time"] = times
        for p in cls.INPUTS:
            vals = np.array([sig[p.name](t) for t in times])
            for i, n in enumerate(p.names()):
                inp[n] = vals[:, i]
    res = simulate_fmu(str(fmu), start_time=t0, stop_time=stop, step_size=h, output_interval=h,
                       output=outputs, input=inp)

    def drive(t, b):
        for p in cls.INPUTS:
            b.u[p.name][:] = sig[p.name](t)

    ref = run_block(cls(), t0, h, N_STEPS, drive)
    # same code, same start values, same input samples at t0 + n*h on both sides: equal
    # up to float round-off (FMPy interpolates inputs linearly between our samples and
    # evaluates them exactly at the sample times)
    assert len(res) == N_STEPS + 1
    moved = False
    # an implicit plant stops Newton at its relative tolerance (newton_tolerance, 1e-5 for
    # the rolling-disc plant): FMPy's input samples (at its accumulated times) differ from
    # ours in the last bits, and the iterations then end within that tolerance, not to 1e-9
    tol = next((float(p.start) for p in cls.PARAMETERS if p.name == "newton_tolerance"), None)
    rtol, atol = (1e-9, 1e-12) if tol is None else (tol * 1e-1, tol * 1e-4)
    for port in cls.OUTPUTS:
        got = np.column_stack([res[n] for n in port.names()])
        np.testing.assert_allclose(got, ref[port.name], rtol=rtol, atol=atol, err_msg=f"{name}.{port.name}")
        moved |= bool(np.ptp(got) > 0)
    if cls.INPUTS:
        assert moved, f"{name}: no output responds to its inputs within {N_STEPS} steps"


def test_model_description_quality(exported):
    md = read_model_description(str(exported("pid_controller")))
    assert md.generationTool.startswith("PythonFMU") and md.defaultExperiment.stepSize
    assert all(v.description for v in md.modelVariables)
    assert {v.name: v.variability for v in md.modelVariables if v.causality == "parameter"} == {
        "kp": "tunable", "ki": "tunable", "kd": "tunable", "u_max": "fixed"}
    assert not check_fmu(exported("pid_controller"))


def test_param_start_values_baked_in(tmp_path):
    fmu = build_fmu("pid_controller", out=tmp_path / "pid.fmu", params={"kp": "12.5"})
    md = read_model_description(str(fmu))
    assert float(next(v for v in md.modelVariables if v.name == "kp").start) == 12.5
    res = simulate_fmu(str(fmu), stop_time=0.01, step_size=0.01, start_values={"r": 1.0, "ki": 0.0})
    assert res["u"][-1] == pytest.approx(12.5)


def test_two_instances_and_second_load_in_one_process(exported, tmp_path):
    fmu = exported("pid_controller")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    dirs = [extract(str(fmu), unzipdir=str(tmp_path / f"u{i}")) for i in range(2)]
    slaves = []
    for i, d in enumerate([dirs[0], dirs[0], dirs[1]]):
        s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"pid{i}")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setReal([vr["kp"]], [10.0 * (i + 1)])
        s.setReal([vr["ki"]], [0.0])
        s.exitInitializationMode()
        slaves.append(s)
    outs = []
    for s in slaves:
        s.setReal([vr["r"]], [1.0])
        s.doStep(0.0, 0.01)
        outs.append(s.getReal([vr["u"]])[0])
    for s in slaves:
        s.terminate()
        s.freeInstance()
    assert outs == pytest.approx([10.0, 20.0, 30.0])  # each instance keeps its own state


def test_fmu_state_get_set_serialize(exported, tmp_path):
    fmu = exported("msd_plant")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(fmu), unzipdir=str(tmp_path / "u"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="msd")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.setReal([vr["F"]], [1.0])
    s.doStep(0.0, 0.01)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    for n in range(1, 5):
        s.doStep(n * 0.01, 0.01)
    x_ref = s.getReal([vr["x"]])[0]
    s.setFMUstate(state)
    for n in range(1, 5):
        s.doStep(n * 0.01, 0.01)
    assert s.getReal([vr["x"]])[0] == x_ref
    s.setFMUstate(s.deSerializeFMUstate(blob))
    for n in range(1, 5):
        s.doStep(n * 0.01, 0.01)
    assert s.getReal([vr["x"]])[0] == x_ref
    s.freeFMUstate(state)
    s.terminate()
    s.freeInstance()


def test_fmu_is_self_contained(exported):
    names = zipfile.ZipFile(exported("pid_controller")).namelist()
    assert "resources/mm_cosim/control/pid.py" in names
    assert "resources/mmfmu_pid_controller.py" in names
    assert "binaries/linux64/libmmfmu_python.so" in names and "binaries/linux64/PidController.so" in names
    assert "resources/mm_runtime.txt" in names
    assert not [n for n in names if n.startswith("binaries/") and "linux64" not in n]  # no pythonfmu binaries


def test_validate_names_the_offending_variable(exported, tmp_path, capsys):
    """A tampered modelDescription (output dropped from InitialUnknowns, unit removed)."""
    from mm_cosim.cli.main import main

    src = exported("pid_controller")
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                start = text.index("<InitialUnknowns>")
                end = text.index("</InitialUnknowns>") + len("</InitialUnknowns>")
                text = text[:start] + text[end:]
                text = text.replace('<Real unit="N"/>', "<Real/>", 1)
                data = text.encode()
            zout.writestr(item, data)
    probs = check_fmu(bad)
    assert any(p.element == "u" and "InitialUnknowns" in p.message for p in probs)
    assert any(p.element == "u" and "without unit" in p.message for p in probs)
    rc = main(["validate", str(bad)])
    out = capsys.readouterr()
    assert rc != 0 and "u" in out.out + out.err


def test_outputs_declare_their_input_dependencies(exported):
    """ModelStructure/Outputs: controllers depend on all inputs, state-only plants on none,
    a per-port declaration (faulty: y_u = u, y = sine of time) is honoured."""
    def deps(name):
        md = read_model_description(str(exported(name)))
        return {o.variable.name: sorted(d.name for d in (o.dependencies or [])) for o in md.outputs}, md

    pid, md = deps("pid_controller")
    assert pid == {"u": ["r", "y"]}
    assert 'dependencies="1 2"' in zipfile.ZipFile(exported("pid_controller")).read("modelDescription.xml").decode()
    msd, _ = deps("msd_plant")
    assert msd == {"x": [], "v": []}
    faulty, _ = deps("faulty")
    assert faulty == {"y": [], "y_u": ["u"]}
    jr2, _ = deps("jr2_plant")
    assert jr2 and all(v == [] for v in jr2.values())
