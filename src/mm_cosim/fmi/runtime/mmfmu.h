/* mm_cosim FMU runtime: shared declarations of the loader (loader.c, the FMU's
 * binaries/<platform>/<modelIdentifier>.so) and the Python runtime (pyrt.c,
 * libmmfmu_python.so beside it).
 *
 * FMI 2.0 types are declared here with the ABI of the standard headers (fmi2TypesPlatform.h,
 * fmi2FunctionTypes.h) so that no FMI header is needed at build time.
 */
#ifndef MMFMU_H
#define MMFMU_H

#include <stddef.h>
#include <stdio.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);

typedef struct {
    const fmi2CallbackLogger logger;
    const fmi2CallbackAllocateMemory allocateMemory;
    const fmi2CallbackFreeMemory freeMemory;
    const fmi2StepFinished stepFinished;
    const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define fmi2True 1
#define fmi2False 0

#if defined(_WIN32)
#define MM_EXPORT __declspec(dllexport)
#else
#define MM_EXPORT __attribute__((visibility("default")))
#endif

/* The runtime configuration written at build time: resources/mm_runtime.txt, one
 * "key=value" per line (keys may repeat: site). */
#define MM_RUNTIME_FILE "mm_runtime.txt"

/* Every FMI function after fmi2Instantiate, forwarded by the loader to mmrt_<name>.
 * X(return type, name, parameter list, argument list) */
#define MM_FMI_FUNCS(X) \
    X(fmi2Status, SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]), (c, on, n, cats)) \
    X(fmi2Status, SetupExperiment, (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef, fmi2Real t1), (c, tolDef, tol, t0, stopDef, t1)) \
    X(fmi2Status, EnterInitializationMode, (fmi2Component c), (c)) \
    X(fmi2Status, ExitInitializationMode, (fmi2Component c), (c)) \
    X(fmi2Status, Terminate, (fmi2Component c), (c)) \
    X(fmi2Status, Reset, (fmi2Component c), (c)) \
    X(fmi2Status, GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v)) \
    X(fmi2Status, GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v)) \
    X(fmi2Status, GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v)) \
    X(fmi2Status, GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v)) \
    X(fmi2Status, SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (c, vr, n, v)) \
    X(fmi2Status, SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (c, vr, n, v)) \
    X(fmi2Status, SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (c, vr, n, v)) \
    X(fmi2Status, SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), (c, vr, n, v)) \
    X(fmi2Status, GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s)) \
    X(fmi2Status, SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s)) \
    X(fmi2Status, FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s)) \
    X(fmi2Status, SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size)) \
    X(fmi2Status, SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size)) \
    X(fmi2Status, DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (c, b, size, s)) \
    X(fmi2Status, GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]), (c, u, nu, z, nz, dv, dz)) \
    X(fmi2Status, SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], const fmi2Real v[]), (c, vr, n, order, v)) \
    X(fmi2Status, GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], fmi2Real v[]), (c, vr, n, order, v)) \
    X(fmi2Status, DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior)) \
    X(fmi2Status, CancelStep, (fmi2Component c), (c)) \
    X(fmi2Status, GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v)) \
    X(fmi2Status, GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v)) \
    X(fmi2Status, GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v)) \
    X(fmi2Status, GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v)) \
    X(fmi2Status, GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))

/* mmrt_Instantiate(instanceName, guid, resources folder, callbacks, visible, loggingOn) */
typedef fmi2Component (*mm_instantiate_fn)(fmi2String, fmi2String, const char *, const fmi2CallbackFunctions *,
                                           fmi2Boolean, fmi2Boolean);
typedef void (*mm_free_fn)(fmi2Component);

/* The value of the first line "key=..." of the runtime file into out (empty if none);
 * returns 1 if found. */
static inline int mm_cfg_get(const char *resources, const char *key, char *out, size_t outlen) {
    char path[4096], line[4096];
    size_t kl = strlen(key);
    int found = 0;
    out[0] = 0;
    if (snprintf(path, sizeof path, "%s/%s", resources, MM_RUNTIME_FILE) >= (int)sizeof path) return 0;
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    while (!found && fgets(line, sizeof line, f)) {
        size_t n = strlen(line);
        while (n && (line[n - 1] == '\n' || line[n - 1] == '\r')) line[--n] = 0;
        if (n > kl && strncmp(line, key, kl) == 0 && line[kl] == '=') {
            snprintf(out, outlen, "%s", line + kl + 1);
            found = 1;
        }
    }
    fclose(f);
    return found;
}

#endif
