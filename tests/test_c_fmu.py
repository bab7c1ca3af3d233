"""A C FMU (not made by pythonfmu), compiled here with gcc against FMPy's FMI 2.0 headers
(on the shared FMI functions of :mod:`mm_cosim.cosim.testfmu`),
run in one master with pythonfmu FMUs: unit conversion (m -> mm), step rejection
(the C FMU returns fmi2Discard for steps longer than its ``hmax``) and get/setFMUstate."""
import shutil

import numpy as np
import pytest

from mm_cosim.cosim import run_ssp
from mm_cosim.cosim.testfmu import FMI2_COMMON, FMI2_HEADERS, build_c_fmu
from mm_cosim.cosim.writer import SsdWriter
from mm_cosim.errors import FMUCallError

C_SOURCE = FMI2_HEADERS + r"""
/* first-order lag y' = (u - y)/tau, exact ZOH step; u, y in mm. vr: 0 u, 1 y, 2 tau, 3 hmax, 4 fail_at */
typedef struct { double v[5]; double t; int init; int mode; int steps; } Inst;  /* Integer vr 0 mode (in), 1 count (out) */
#define HAVE_SETUP
#define HAVE_EXIT_INIT

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
        const fmi2CallbackFunctions* cb, fmi2Boolean visible, fmi2Boolean logging) {
    if (strcmp(guid, "{c-lag-0001}") != 0) return NULL;
    Inst* s = (Inst*)calloc(1, sizeof(Inst));
    s->v[2] = 0.1; s->v[3] = 1.0; s->v[4] = -1.0;
    return s;
}
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1) {
    ((Inst*)c)->t = t0; return fmi2OK; }
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) { ((Inst*)c)->init = 1; return fmi2OK; }
FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Inst* s = (Inst*)c;
    for (size_t i = 0; i < n; i++) { if (vr[i] > 4) return fmi2Error; v[i] = s->v[vr[i]]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Inst* s = (Inst*)c;
    for (size_t i = 0; i < n; i++) { if (vr[i] > 4 || vr[i] == 1) return fmi2Error; s->v[vr[i]] = v[i]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Inst* s = (Inst*)c;  /* count = steps done + 1000 * mode */
    for (size_t i = 0; i < n; i++) { if (vr[i] > 1) return fmi2Error; v[i] = vr[i] ? s->steps + 1000 * s->mode : s->mode; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) { if (vr[i] != 0) return fmi2Error; ((Inst*)c)->mode = v[i]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Inst* s = (Inst*)c;
    if (h > s->v[3] * (1.0 + 1e-12)) return fmi2Discard;   /* step too long: ask for a shorter one */
    if (s->v[4] >= 0 && t >= s->v[4] - 1e-12) return fmi2Error;  /* injected failure */
    double e = exp(-h / s->v[2]);
    s->v[1] = e * s->v[1] + (1.0 - e) * s->v[0];
    s->t = t + h;
    s->steps++;
    return fmi2OK; }
""" + FMI2_COMMON

MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="CLag" guid="{c-lag-0001}" generationTool="gcc (test)"
    variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="CLag" canHandleVariableCommunicationStepSize="true"
      canGetAndSetFMUstate="true"/>
  <UnitDefinitions><Unit name="mm"><BaseUnit m="1" factor="0.001"/></Unit><Unit name="s"><BaseUnit s="1"/></Unit></UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous" description="input">
      <Real unit="mm" start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous" initial="exact" description="lagged input">
      <Real unit="mm" start="0"/></ScalarVariable>
    <ScalarVariable name="tau" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="time constant">
      <Real unit="s" start="0.1"/></ScalarVariable>
    <ScalarVariable name="hmax" valueReference="3" causality="parameter" variability="tunable" initial="exact" description="longest accepted step">
      <Real unit="s" start="1.0"/></ScalarVariable>
    <ScalarVariable name="fail_at" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="doStep returns fmi2Error from this time (negative: never)">
      <Real unit="s" start="-1.0"/></ScalarVariable>
    <ScalarVariable name="mode" valueReference="0" causality="input" variability="discrete" description="unused mode">
      <Integer start="0"/></ScalarVariable>
    <ScalarVariable name="count" valueReference="1" causality="output" variability="discrete" initial="exact" description="steps done + 1000*mode">
      <Integer start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/><Unknown index="7"/></Outputs><InitialUnknowns><Unknown index="2"/><Unknown index="7"/></InitialUnknowns></ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def c_fmu(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.fail("gcc is required for the C FMU test (install build-essential)")
    return build_c_fmu(tmp_path_factory.mktemp("cfmu"), "CLag", C_SOURCE, MODEL_DESCRIPTION)


def _system(tmp_path, c_fmu, *, hmax=1.0, step=0.01, stop=0.5):
    """step reference (m) -> C lag (mm) ; plant.x is not needed: ref -> lag is the unit path."""
    res = tmp_path / "resources"
    res.mkdir(exist_ok=True)
    shutil.copy(c_fmu, res / "CLag.fmu")
    w = SsdWriter("clag", stop_time=stop, step=step)
    w.component("ref", "resources/step_reference.fmu", params={"final": 1.0, "t_step": 0.0})
    w.component("lag", "resources/CLag.fmu", params={"tau": 0.1, "hmax": hmax})
    w.component("lag2", "resources/first_order.fmu", params={"a": -10.0, "b": 10.0})
    w.connect("ref.r", "lag.u")  # m -> mm: the master converts (factor 1000)
    w.connect("ref.r", "lag2.u")
    w.write(tmp_path)
    return tmp_path


def test_c_fmu_with_pythonfmu_and_unit_conversion(tmp_path, c_fmu):
    r = run_ssp(_system(tmp_path, c_fmu))
    t = r.columns["time"]
    exact = 1.0 - np.exp(-t / 0.1)  # r = 1 m from t = 0, exact ZOH lag
    np.testing.assert_allclose(r.columns["lag.y"], 1000.0 * exact, rtol=0, atol=1e-9)  # in mm
    np.testing.assert_allclose(r.columns["lag2.y"], exact, rtol=0, atol=1e-12)


def test_step_rejection_redoes_discarded_steps(tmp_path, c_fmu):
    d = _system(tmp_path, c_fmu, hmax=0.004, step=0.01, stop=0.1)
    with pytest.raises(FMUCallError, match=r"unit 'lag': fmi2DoStep returned discard at t=0"):
        run_ssp(d)
    r = run_ssp(d, step_rejection=True)
    assert r.manifest["rejected_steps"] == 2 * 10  # each step: 1 -> 2 (discard) -> 4 substeps
    t = r.columns["time"]
    np.testing.assert_allclose(r.columns["lag.y"], 1000.0 * (1.0 - np.exp(-t / 0.1)), atol=1e-9)


def test_type_mismatch_is_config_error(tmp_path, c_fmu):
    from mm_cosim.errors import ConfigError

    d = _system(tmp_path, c_fmu)
    ssd = d / "SystemStructure.ssd"
    ssd.write_text(ssd.read_text().replace('endElement="lag2" endConnector="u"', 'endElement="lag" endConnector="mode"'))
    with pytest.raises(ConfigError, match=r"type mismatch ref.r is Real, lag.mode is Integer") as e:
        run_ssp(d)
    assert str(ssd) in str(e.value)
    # Integer parameters/inputs are set through the typed call
    (tmp_path / "ok").mkdir()
    r = run_ssp(_system(tmp_path / "ok", c_fmu), params={"lag.mode": 3}, stop_time=0.02)
    assert r.manifest["parameters_applied"]["lag.mode"]["value"] == 3


def test_integer_connection_is_routed(tmp_path, c_fmu):
    res = tmp_path / "resources"
    res.mkdir()
    shutil.copy(c_fmu, res / "CLag.fmu")
    w = SsdWriter("ints", stop_time=0.05, step=0.01)
    w.component("a", "resources/CLag.fmu")
    w.component("b", "resources/CLag.fmu")
    w.connect("a.count", "b.mode")
    w.write(tmp_path)
    for alg, lag in (("jacobi", 0), ("gauss-seidel", 1)):
        r = run_ssp(tmp_path, algorithm=alg)
        n = np.arange(6)
        np.testing.assert_array_equal(r.columns["a.count"], n)
        # b.mode = a.count at the step start (Jacobi) or after a's step (Gauss-Seidel)
        mode_b = np.r_[0, np.minimum(n[:-1] + lag, 5)]
        np.testing.assert_array_equal(r.columns["b.count"], n + 1000 * mode_b)


def test_do_step_error_stops_the_run_with_results(tmp_path, c_fmu):
    from mm_cosim.results import read_results

    d = _system(tmp_path / "s", c_fmu) if (tmp_path / "s").mkdir() is None else None
    with pytest.raises(FMUCallError, match=r"unit 'lag': fmi2DoStep returned error at t=0.2 s") as e:
        run_ssp(d, params={"lag.fail_at": 0.2}, out=tmp_path / "out")
    assert not e.value.recoverable
    back = read_results(tmp_path / "out")
    assert back.status == "incomplete" and back.manifest["steps_done"] == 20
    assert back.manifest["error"] == {"type": "FMUCallError", "unit": "lag", "time": 0.2,
                                      "function": "fmi2DoStep",
                                      "message": "unit 'lag': fmi2DoStep returned error at t=0.2 s"}


# -- FMI 3.0: the same lag as a C FMU 3.0 through FMPy's FMU3Slave -------------------------
C3_SOURCE = r"""
#include <math.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>
typedef void* Inst_;
typedef struct { double v[3]; } Inst;  /* vr 0 u [mm], 1 y [mm], 2 tau [s] */
#define EXPORT __attribute__((visibility("default")))
EXPORT const char* fmi3GetVersion(void) { return "3.0"; }
EXPORT int fmi3SetDebugLogging(void* c, bool on, size_t n, const char* const cat[]) { return 0; }
EXPORT void* fmi3InstantiateCoSimulation(const char* name, const char* token, const char* res, bool visible,
        bool logging, bool eventMode, bool early, const unsigned* req, size_t nreq, void* env, void* log, void* upd) {
    if (strcmp(token, "{lag3-0001}") != 0) return NULL;
    Inst* s = (Inst*)calloc(1, sizeof(Inst)); s->v[2] = 0.1; return s; }
EXPORT void fmi3FreeInstance(void* c) { free(c); }
EXPORT int fmi3EnterInitializationMode(void* c, bool td, double tol, double t0, bool sd, double t1) { return 0; }
EXPORT int fmi3ExitInitializationMode(void* c) { return 0; }
EXPORT int fmi3Terminate(void* c) { return 0; }
EXPORT int fmi3GetFloat64(void* c, const unsigned vr[], size_t n, double v[], size_t nv) {
    for (size_t i = 0; i < n; i++) { if (vr[i] > 2) return 3; v[i] = ((Inst*)c)->v[vr[i]]; } return 0; }
EXPORT int fmi3SetFloat64(void* c, const unsigned vr[], size_t n, const double v[], size_t nv) {
    for (size_t i = 0; i < n; i++) { if (vr[i] > 2 || vr[i] == 1) return 3; ((Inst*)c)->v[vr[i]] = v[i]; } return 0; }
EXPORT int fmi3DoStep(void* c, double t, double h, bool noSet, bool* ev, bool* term, bool* early, double* last) {
    Inst* s = (Inst*)c; double e = exp(-h / s->v[2]);
    s->v[1] = e * s->v[1] + (1.0 - e) * s->v[0];
    *ev = false; *term = false; *early = false; *last = t + h; return 0; }
"""

MODEL_DESCRIPTION3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Lag3" instantiationToken="{lag3-0001}" generationTool="gcc (test)">
  <CoSimulation modelIdentifier="Lag3" canHandleVariableCommunicationStepSize="true"/>
  <UnitDefinitions><Unit name="mm"><BaseUnit m="1" factor="0.001"/></Unit><Unit name="s"><BaseUnit s="1"/></Unit></UnitDefinitions>
  <ModelVariables>
    <Float64 name="u" valueReference="0" causality="input" start="0" unit="mm" description="input"/>
    <Float64 name="y" valueReference="1" causality="output" variability="continuous" initial="exact" start="0" unit="mm" description="lagged input"/>
    <Float64 name="tau" valueReference="2" causality="parameter" variability="fixed" start="0.1" unit="s" description="time constant"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="1"/><InitialUnknown valueReference="1"/></ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def c_fmu3(tmp_path_factory):
    import fmpy
    from fmpy.fmi3 import FMU3Slave

    d = tmp_path_factory.mktemp("cfmu3")
    done = {"fmi3GetVersion", "fmi3SetDebugLogging", "fmi3InstantiateCoSimulation", "fmi3FreeInstance",
            "fmi3EnterInitializationMode", "fmi3ExitInitializationMode", "fmi3Terminate", "fmi3GetFloat64",
            "fmi3SetFloat64", "fmi3DoStep"}
    # FMPy resolves every FMI 3 function at load time: the rest are stubs returning fmi3Error
    stubs = "".join(f'EXPORT int {n}(void) {{ return 3; }}\n' for n in dir(FMU3Slave)
                    if n.startswith("fmi3") and n not in done)
    return build_c_fmu(d, "Lag3", C3_SOURCE + stubs, MODEL_DESCRIPTION3, binaries=fmpy.platform_tuple)


def test_fmi3_fmu_in_the_master(tmp_path, c_fmu3):
    res = tmp_path / "resources"
    res.mkdir()
    shutil.copy(c_fmu3, res / "Lag3.fmu")
    w = SsdWriter("lag3", stop_time=0.3, step=0.01)
    w.component("ref", "resources/step_reference.fmu", params={"final": 1.0, "t_step": 0.0})
    w.component("lag", "resources/Lag3.fmu", params={"tau": 0.05})
    w.connect("ref.r", "lag.u")  # m -> mm
    w.write(tmp_path)
    r = run_ssp(tmp_path, algorithm="gauss-seidel")
    t = r.columns["time"]
    # r = 1 m from t0 on, so the exact ZOH lag in mm (Gauss-Seidel routing on an FMI 3 unit)
    np.testing.assert_allclose(r.columns["lag.y"], 1000.0 * (1.0 - np.exp(-t / 0.05)), atol=1e-9)
    assert r.manifest["units"]["lag"]["participant"] == "FMU3Participant"
    assert r.manifest["parameters_applied"]["lag.tau"]["value"] == 0.05
    # the same FMI 3.0 unit in a worker process (--isolate) gives the same values
    iso = run_ssp(tmp_path, algorithm="gauss-seidel", isolate=["lag"])
    assert iso.manifest["units"]["lag"]["participant"] == "IsolatedParticipant"
    for k, v in r.columns.items():
        np.testing.assert_array_equal(iso.columns[k], v)
