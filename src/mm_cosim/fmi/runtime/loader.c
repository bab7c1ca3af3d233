/* mm_cosim FMU loader: the FMU's binaries/linux64/<modelIdentifier>.so.
 *
 * Pure C, no Python symbols, so any FMI host can dlopen it. fmi2Instantiate
 *   1. finds the Python the FMU was built with: the libpython recorded in
 *      resources/mm_runtime.txt (override: MM_COSIM_LIBPYTHON), unless the process already
 *      has an initialised Python (FMPy, our master: we attach to that one);
 *   2. loads it with RTLD_GLOBAL (extension modules such as numpy need its symbols);
 *   3. loads libmmfmu_python.so from this folder (the FMI functions implemented on the
 *      Python C API, pyrt.c), never unloaded, and forwards every FMI call to it.
 * A missing Python fails fmi2Instantiate with a logged message naming the path.
 * Nothing is finalised at unload: the interpreter lives until the process exits.
 */
#ifndef _GNU_SOURCE
#define _GNU_SOURCE
#endif
#include "mmfmu.h"

#include <dlfcn.h>
#include <pthread.h>
#include <stdlib.h>
#include <sys/stat.h>

#ifndef MM_RUNTIME_LIB
#define MM_RUNTIME_LIB "libmmfmu_python.so"
#endif

static pthread_mutex_t mm_lock = PTHREAD_MUTEX_INITIALIZER;
static mm_instantiate_fn p_Instantiate;
static mm_free_fn p_FreeInstance;
#define MM_DECL(ret, name, params, args) static ret(*p_##name) params;
MM_FMI_FUNCS(MM_DECL)

static void mm_log(const fmi2CallbackFunctions *cb, fmi2String name, const char *msg) {
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, name ? name : "?", fmi2Error, "logStatusError", "%s", msg);
    else
        fprintf(stderr, "%s: %s\n", name ? name : "mm_cosim FMU", msg);
}

static int hexval(char ch) {
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* file:///a/b, file:/a/b, file://localhost/a/b or a plain path -> /a/b (percent-decoded,
 * no trailing slash) */
static int uri_to_path(const char *uri, char *out, size_t outlen) {
    const char *p = uri;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
    size_t n = 0;
    while (*p && n + 1 < outlen) {
        if (p[0] == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
            out[n++] = (char)(hexval(p[1]) * 16 + hexval(p[2]));
            p += 3;
        } else {
            out[n++] = *p++;
        }
    }
    out[n] = 0;
    while (n > 1 && out[n - 1] == '/') out[--n] = 0;
    return *p == 0;
}

/* this library's folder (binaries/<platform>) */
static int own_dir(char *out, size_t outlen) {
    Dl_info info;
    if (!dladdr((void *)&own_dir, &info) || !info.dli_fname) return 0;
    const char *slash = strrchr(info.dli_fname, '/');
    if (!slash) return snprintf(out, outlen, ".") < (int)outlen;
    size_t n = (size_t)(slash - info.dli_fname);
    if (n + 1 > outlen) return 0;
    memcpy(out, info.dli_fname, n);
    out[n] = 0;
    return 1;
}

static int python_in_process(void) {
    int (*is_init)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    return is_init != NULL;
}

/* load libpython (unless present) and the runtime; 0 on success, else msg is set */
static int load_runtime(const char *resources, char *msg, size_t msglen) {
    char lib[4096], dir[4096], rt[4200];
    struct stat st;
    if (!python_in_process()) {
        const char *env = getenv("MM_COSIM_LIBPYTHON");
        if (env && *env) snprintf(lib, sizeof lib, "%s", env);
        else if (!mm_cfg_get(resources, "libpython", lib, sizeof lib)) {
            snprintf(msg, msglen, "no 'libpython' entry in %s/%s: the FMU was not built by mm_cosim's runtime builder",
                     resources, MM_RUNTIME_FILE);
            return -1;
        }
        if (stat(lib, &st) != 0) {
            snprintf(msg, msglen, "the Python library this FMU was built with is missing: %s (install the same "
                     "Python there, or set MM_COSIM_LIBPYTHON and MM_COSIM_PYTHONHOME)", lib);
            return -1;
        }
        if (!dlopen(lib, RTLD_NOW | RTLD_GLOBAL)) {
            snprintf(msg, msglen, "cannot load the Python library %s: %s", lib, dlerror());
            return -1;
        }
    }
    if (!own_dir(dir, sizeof dir)) {
        snprintf(msg, msglen, "cannot find the folder of the FMU binary (dladdr failed)");
        return -1;
    }
    snprintf(rt, sizeof rt, "%s/%s", dir, MM_RUNTIME_LIB);
    void *h = dlopen(rt, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (!h) {
        snprintf(msg, msglen, "cannot load the FMU runtime %s: %s", rt, dlerror());
        return -1;
    }
    p_Instantiate = (mm_instantiate_fn)dlsym(h, "mmrt_Instantiate");
    p_FreeInstance = (mm_free_fn)dlsym(h, "mmrt_FreeInstance");
    int missing = !p_Instantiate || !p_FreeInstance;
#define MM_RESOLVE(ret, name, params, args) \
    p_##name = (ret(*) params)dlsym(h, "mmrt_" #name); \
    missing |= (p_##name == NULL);
    MM_FMI_FUNCS(MM_RESOLVE)
    if (missing) {
        p_Instantiate = NULL;
        snprintf(msg, msglen, "the FMU runtime %s lacks FMI functions (stale build?)", rt);
        return -1;
    }
    return 0;
}

MM_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
MM_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

MM_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                                        fmi2String resourceLocation, const fmi2CallbackFunctions *cb,
                                        fmi2Boolean visible, fmi2Boolean loggingOn) {
    char resources[4096], msg[8192];
    if (fmuType != fmi2CoSimulation) {
        mm_log(cb, instanceName, "this FMU supports co-simulation only (fmuType must be fmi2CoSimulation)");
        return NULL;
    }
    if (!resourceLocation || !*resourceLocation) {
        mm_log(cb, instanceName, "fmi2Instantiate: no fmuResourceLocation given");
        return NULL;
    }
    if (!uri_to_path(resourceLocation, resources, sizeof resources)) {
        mm_log(cb, instanceName, "fmi2Instantiate: fmuResourceLocation too long");
        return NULL;
    }
    pthread_mutex_lock(&mm_lock);
    int rc = p_Instantiate ? 0 : load_runtime(resources, msg, sizeof msg);
    pthread_mutex_unlock(&mm_lock);
    if (rc) {
        mm_log(cb, instanceName, msg);
        return NULL;
    }
    return p_Instantiate(instanceName, guid, resources, cb, visible, loggingOn);
}

MM_EXPORT void fmi2FreeInstance(fmi2Component c) {
    if (c && p_FreeInstance) p_FreeInstance(c);
}

#define MM_FORWARD(ret, name, params, args) \
    MM_EXPORT ret fmi2##name params { return (c && p_##name) ? p_##name args : fmi2Error; }
MM_FMI_FUNCS(MM_FORWARD)
