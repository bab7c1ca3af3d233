"""A native (C) FMI 2.0 co-simulation FMU for tests and benchmarks of the master.

``build_c_test_fmu(folder)`` compiles it with gcc against FMPy's FMI 2.0 headers and
returns ``folder/CTest.fmu``; :func:`build_c_fmu` builds any C FMU the tests define on
the shared FMI 2.0 functions :data:`FMI2_COMMON`. Ports (vr, all recorded by default):

* Real ``u`` (input 0) -> ``y`` (output 1) = 0.5*u + 1 after each step
* Integer ``ui`` (input 0) -> ``yi`` (output 1) = ui + 1
* Boolean ``ub`` (input 0) -> ``yb`` (output 1) = not ub

Fault parameters (Real, s; negative: never), acting in the ``doStep`` starting at
``t >= value``: ``crash_at`` (vr 2) dereferences NULL (SIGSEGV), ``abort_at`` (vr 3)
calls ``abort()`` (SIGABRT), ``block_at`` (vr 4) never returns, ``term_at`` (vr 5)
returns ``fmi2Discard`` with ``fmi2Terminated`` true (the FMU asks to end the run).
"""
from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

#: FMI 2.0 functions every test FMU shares; a model's source defines ``Inst`` (its
#: instance struct, copied whole for the FMU state) and its own Instantiate, Get/Set of
#: Real/Integer/Boolean and DoStep, then includes this. ``HAVE_SETUP``, ``HAVE_EXIT_INIT``
#: and ``HAVE_BOOLEAN_STATUS`` say it defines those too.
FMI2_COMMON = r"""
FMI2_Export const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char* fmi2GetVersion(void) { return fmi2Version; }
FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean l, size_t n, const fmi2String cat[]) { return fmi2OK; }
FMI2_Export void fmi2FreeInstance(fmi2Component c) { free(c); }
#ifndef HAVE_SETUP
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1) { return fmi2OK; }
#endif
FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
#ifndef HAVE_EXIT_INIT
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
#endif
FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2Reset(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* st) {
    Inst* copy = (Inst*)malloc(sizeof(Inst)); memcpy(copy, c, sizeof(Inst)); *st = copy; return fmi2OK; }
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { memcpy(c, st, sizeof(Inst)); return fmi2OK; }
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* st) { free(*st); *st = NULL; return fmi2OK; }
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t* n) { return fmi2Error; }
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) { return fmi2Error; }
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* st) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real d[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v) { return fmi2Discard; }
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) { return fmi2Discard; }
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v) { return fmi2Discard; }
#ifndef HAVE_BOOLEAN_STATUS
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) { return fmi2Discard; }
#endif
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v) { return fmi2Discard; }
"""

#: the headers a test FMU's source starts with (``fmi2Functions.h`` from FMPy's c-code)
FMI2_HEADERS = r"""
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "fmi2Functions.h"
"""

C_SOURCE = FMI2_HEADERS + r"""
typedef struct { double r[6]; int i[2]; int b[2]; int terminated; } Inst;
#define EPS 1e-9
#define HAVE_BOOLEAN_STATUS

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
        const fmi2CallbackFunctions* cb, fmi2Boolean visible, fmi2Boolean logging) {
    if (strcmp(guid, "{c-test-0002}") != 0) return NULL;
    Inst* s = (Inst*)calloc(1, sizeof(Inst));
    for (int k = 2; k < 6; k++) s->r[k] = -1.0;
    s->r[1] = 1.0; s->i[1] = 1; s->b[1] = 1;
    return s;
}
FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Inst* s = (Inst*)c;
    for (size_t k = 0; k < n; k++) { if (vr[k] > 5) return fmi2Error; v[k] = s->r[vr[k]]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Inst* s = (Inst*)c;
    for (size_t k = 0; k < n; k++) { if (vr[k] > 5 || vr[k] == 1) return fmi2Error; s->r[vr[k]] = v[k]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Inst* s = (Inst*)c;
    for (size_t k = 0; k < n; k++) { if (vr[k] > 1) return fmi2Error; v[k] = s->i[vr[k]]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Inst* s = (Inst*)c;
    for (size_t k = 0; k < n; k++) { if (vr[k] != 0) return fmi2Error; s->i[0] = v[k]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    Inst* s = (Inst*)c;
    for (size_t k = 0; k < n; k++) { if (vr[k] > 1) return fmi2Error; v[k] = s->b[vr[k]]; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    Inst* s = (Inst*)c;
    for (size_t k = 0; k < n; k++) { if (vr[k] != 0) return fmi2Error; s->b[0] = v[k] ? 1 : 0; }
    return fmi2OK; }
FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Inst* s = (Inst*)c;
    if (s->r[2] >= 0 && t >= s->r[2] - EPS) { volatile int* p = NULL; *p = 1; }
    if (s->r[3] >= 0 && t >= s->r[3] - EPS) abort();
    if (s->r[4] >= 0 && t >= s->r[4] - EPS) { for (;;) pause(); }
    if (s->r[5] >= 0 && t >= s->r[5] - EPS) { s->terminated = 1; return fmi2Discard; }
    s->r[1] = 0.5 * s->r[0] + 1.0;
    s->i[1] = s->i[0] + 1;
    s->b[1] = !s->b[0];
    return fmi2OK; }
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) {
    if (k != fmi2Terminated) return fmi2Discard;
    *v = ((Inst*)c)->terminated; return fmi2OK; }
""" + FMI2_COMMON

MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="CTest" guid="{c-test-0002}" generationTool="gcc (mm_cosim.cosim.testfmu)"
    variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="CTest" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true"/>
  <UnitDefinitions><Unit name="s"><BaseUnit s="1"/></Unit></UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="u" description="Real input" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" description="0.5*u + 1" valueReference="1" causality="output" variability="continuous" initial="exact"><Real start="1"/></ScalarVariable>
    <ScalarVariable name="crash_at" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="SIGSEGV in doStep from this time"><Real unit="s" start="-1"/></ScalarVariable>
    <ScalarVariable name="abort_at" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="abort() in doStep from this time"><Real unit="s" start="-1"/></ScalarVariable>
    <ScalarVariable name="block_at" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="doStep never returns from this time"><Real unit="s" start="-1"/></ScalarVariable>
    <ScalarVariable name="term_at" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="fmi2Discard + fmi2Terminated from this time"><Real unit="s" start="-1"/></ScalarVariable>
    <ScalarVariable name="ui" description="Integer input" valueReference="0" causality="input" variability="discrete"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="yi" description="ui + 1" valueReference="1" causality="output" variability="discrete" initial="exact"><Integer start="1"/></ScalarVariable>
    <ScalarVariable name="ub" description="Boolean input" valueReference="0" causality="input" variability="discrete"><Boolean start="false"/></ScalarVariable>
    <ScalarVariable name="yb" description="not ub" valueReference="1" causality="output" variability="discrete" initial="exact"><Boolean start="true"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/><Unknown index="8"/><Unknown index="10"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def build_c_fmu(folder: str | Path, model_identifier: str, source: str, model_description: str, *,
                binaries: str = "linux64") -> Path:
    """Compile ``source`` (C; for FMI 2.0 see :data:`FMI2_COMMON`) with gcc against FMPy's
    FMI 2.0 headers and zip it with ``model_description`` into
    ``folder/<model_identifier>.fmu`` (the library in ``binaries/<binaries>/``, FMI 3.0:
    ``x86_64-linux``); returns its path."""
    import fmpy

    from ..errors import BuildError

    if shutil.which("gcc") is None:
        raise BuildError(f"gcc is required to build the C FMU {model_identifier} (install build-essential)")
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    src, so = d / f"{model_identifier}.c", d / f"{model_identifier}.so"
    src.write_text(source)
    inc = Path(fmpy.__file__).parent / "c-code"
    r = subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-I", str(inc), "-o", str(so), str(src), "-lm"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"gcc failed on {src}: {r.stderr.strip()}")
    fmu = d / f"{model_identifier}.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", model_description)
        zf.write(so, f"binaries/{binaries}/{model_identifier}.so")
    return fmu


def build_c_test_fmu(folder: str | Path) -> Path:
    """Compile the C test FMU into ``folder/CTest.fmu`` (needs gcc) and return its path."""
    return build_c_fmu(folder, "CTest", C_SOURCE, MODEL_DESCRIPTION)


def ring_ssp(folder: str | Path, fmu: str | Path, n: int = 4, *, stop_time: float = 2.0, step: float = 1e-3,
             params: dict | None = None, algorithm: str | None = None) -> Path:
    """An SSP folder with a ring of ``n`` C test FMUs (a0 -> a1 -> ... -> a0, every type)."""
    from .writer import SsdWriter

    d = Path(folder)
    (d / "resources").mkdir(parents=True, exist_ok=True)
    shutil.copy(fmu, d / "resources" / "CTest.fmu")
    w = SsdWriter("cring", stop_time=stop_time, step=step, algorithm=algorithm)
    for k in range(n):
        w.component(f"a{k}", "resources/CTest.fmu", params=(params or {}).get(f"a{k}"),
                    inputs={"u": None, "ui": "Integer", "ub": "Boolean"},
                    outputs={"y": None, "yi": "Integer", "yb": "Boolean"})
    for k in range(n):
        nxt = f"a{(k + 1) % n}"
        for o, i in (("y", "u"), ("yi", "ui"), ("yb", "ub")):
            w.connect(f"a{k}.{o}", f"{nxt}.{i}")
    w.write(d)
    return d
