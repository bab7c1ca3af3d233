/* Minimal FMI 2.0 co-simulation host (no Python): used by tests/test_export.py.
 * usage: c_host UNZIPPED_FMU_DIR MODEL_IDENTIFIER GUID N_STEPS H VR_IN VALUE_IN VR_OUT
 * prints one line per step: "t value_out". */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat,
                   fmi2String msg, ...) {
    va_list ap; va_start(ap, msg); fprintf(stderr, "[%s:%d:%s] ", name, st, cat);
    vfprintf(stderr, msg, ap); fprintf(stderr, "\n"); va_end(ap);
}

#define LOAD(T, name) T name = (T)dlsym(h, #name); if (!name) { fprintf(stderr, "no %s\n", #name); return 3; }

int main(int argc, char **argv) {
    if (argc != 9) { fprintf(stderr, "bad args\n"); return 2; }
    const char *dir = argv[1], *id = argv[2], *guid = argv[3];
    int n = atoi(argv[4]); double step = atof(argv[5]);
    fmi2ValueReference vin = (fmi2ValueReference)atoi(argv[6]); double uin = atof(argv[7]);
    fmi2ValueReference vout = (fmi2ValueReference)atoi(argv[8]);
    char lib[4096], res[4096];
    snprintf(lib, sizeof lib, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(res, sizeof res, "file://%s/resources", dir);
    void *h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen failed: %s\n", dlerror()); return 4; }
    LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
    LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    LOAD(fmi2SetRealTYPE *, fmi2SetReal)
    LOAD(fmi2GetRealTYPE *, fmi2GetReal)
    LOAD(fmi2DoStepTYPE *, fmi2DoStep)
    LOAD(fmi2TerminateTYPE *, fmi2Terminate)
    LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("c_host", fmi2CoSimulation, guid, res, &cb, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "instantiate failed\n"); return 5; }
    if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning) return 6;
    if (fmi2EnterInitializationMode(c) > fmi2Warning) return 7;
    if (fmi2SetReal(c, &vin, 1, &uin) > fmi2Warning) return 8;
    if (fmi2ExitInitializationMode(c) > fmi2Warning) return 9;
    for (int i = 0; i < n; i++) {
        double t = i * step, y;
        if (fmi2SetReal(c, &vin, 1, &uin) > fmi2Warning) return 10;
        if (fmi2DoStep(c, t, step, fmi2True) > fmi2Warning) { fprintf(stderr, "doStep failed\n"); return 11; }
        if (fmi2GetReal(c, &vout, 1, &y) > fmi2Warning) return 12;
        printf("%.17g %.17g\n", (i + 1) * step, y);
    }
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
