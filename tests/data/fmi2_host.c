/* Minimal FMI 2.0 co-simulation host in C (no Python): load, instantiate, initialise,
 * step with given inputs, free, unload, exit. Used by tests/test_export_runtime.py and
 * tools/chost_loop.py (after the shape of a minimal host: dlopen + FMI calls only).
 *
 * usage: fmi2_host DIR MODEL_ID GUID T0 H N IN.bin OUT.bin NIN NOUT VR_IN... VR_OUT...
 *   DIR      the unzipped FMU
 *   IN.bin   N*NIN float64 (row k: the inputs set before the step from t0+k*h), or "-"
 *   OUT.bin  N*NOUT float64 written (row k: the outputs after that step)
 * exit status: 0 ok; 2 usage; 3-4 load; 5 instantiate; 6-9 init; 10-12 step; 13 io
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status; /* 0 ok, 1 warning, 2 discard, 3 error, 4 fatal */
typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*InstantiateT)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *,
                                      int, int);
typedef fmi2Status (*SetupT)(fmi2Component, int, double, double, int, double);
typedef fmi2Status (*CallT)(fmi2Component);
typedef fmi2Status (*RealT)(fmi2Component, const fmi2ValueReference *, size_t, double *);
typedef fmi2Status (*StepT)(fmi2Component, double, double, int);
typedef void (*FreeT)(fmi2Component);

static void logger(void *env, const char *name, fmi2Status st, const char *cat, const char *msg, ...) {
    (void)env;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s %d %s] ", name, st, cat ? cat : "");
    vfprintf(stderr, msg, ap);
    fputc('\n', stderr);
    va_end(ap);
}

#define SYM(T, name)                                        \
    T name = (T)dlsym(h, #name);                            \
    if (!name) {                                            \
        fprintf(stderr, "missing symbol %s\n", #name);      \
        return 3;                                           \
    }

int main(int argc, char **argv) {
    if (argc < 11) {
        fprintf(stderr, "usage: %s DIR MODEL_ID GUID T0 H N IN.bin OUT.bin NIN NOUT VR...\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1], *id = argv[2], *guid = argv[3];
    double t0 = atof(argv[4]), step = atof(argv[5]);
    long n = atol(argv[6]);
    const char *inpath = argv[7], *outpath = argv[8];
    int nin = atoi(argv[9]), nout = atoi(argv[10]);
    if (argc != 11 + nin + nout) {
        fprintf(stderr, "expected %d value references\n", nin + nout);
        return 2;
    }
    fmi2ValueReference *vin = calloc((size_t)nin + 1, sizeof *vin), *vout = calloc((size_t)nout + 1, sizeof *vout);
    for (int i = 0; i < nin; i++) vin[i] = (fmi2ValueReference)strtoul(argv[11 + i], NULL, 10);
    for (int i = 0; i < nout; i++) vout[i] = (fmi2ValueReference)strtoul(argv[11 + nin + i], NULL, 10);
    double *u = calloc((size_t)(n * nin) + 1, sizeof *u), *y = calloc((size_t)(n * nout) + 1, sizeof *y);
    if (nin && strcmp(inpath, "-") != 0) {
        FILE *f = fopen(inpath, "rb");
        if (!f || fread(u, sizeof *u, (size_t)(n * nin), f) != (size_t)(n * nin)) {
            fprintf(stderr, "cannot read %s\n", inpath);
            return 13;
        }
        fclose(f);
    }
    char lib[4096], res[4096];
    snprintf(lib, sizeof lib, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(res, sizeof res, "file://%s/resources", dir);
    void *h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 4;
    }
    SYM(InstantiateT, fmi2Instantiate)
    SYM(SetupT, fmi2SetupExperiment)
    SYM(CallT, fmi2EnterInitializationMode)
    SYM(CallT, fmi2ExitInitializationMode)
    SYM(RealT, fmi2SetReal)
    SYM(RealT, fmi2GetReal)
    SYM(StepT, fmi2DoStep)
    SYM(CallT, fmi2Terminate)
    SYM(FreeT, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("chost", 1, guid, res, &cb, 0, 0);
    if (!c) {
        fprintf(stderr, "instantiate failed\n");
        return 5;
    }
    if (fmi2SetupExperiment(c, 0, 0.0, t0, 0, 0.0) > 1) return 6;
    if (fmi2EnterInitializationMode(c) > 1) return 7;
    if (nin && fmi2SetReal(c, vin, (size_t)nin, u) > 1) return 8;
    if (fmi2ExitInitializationMode(c) > 1) {
        fprintf(stderr, "init failed\n");
        return 9;
    }
    for (long k = 0; k < n; k++) {
        if (nin && fmi2SetReal(c, vin, (size_t)nin, u + k * nin) > 1) return 10;
        if (fmi2DoStep(c, t0 + k * step, step, 1) > 1) {
            fprintf(stderr, "doStep failed at step %ld\n", k);
            return 11;
        }
        if (nout && fmi2GetReal(c, vout, (size_t)nout, y + k * nout) > 1) return 12;
    }
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    dlclose(h);
    FILE *f = fopen(outpath, "wb");
    if (!f || fwrite(y, sizeof *y, (size_t)(n * nout), f) != (size_t)(n * nout)) return 13;
    fclose(f);
    free(u);
    free(y);
    free(vin);
    free(vout);
    printf("ok %ld steps\n", n);
    return 0;
}
