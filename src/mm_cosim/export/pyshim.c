/* mm_cosim libpython shim for pythonfmu FMUs in non-Python FMI hosts (Linux).
 *
 * The FMU binary gets this library and libpython as NEEDED entries. When a C host
 * dlopen()s the FMU (RTLD_LOCAL), libpython's symbols would stay local and Python
 * extension modules (math, numpy, ...) fail with "undefined symbol: PyFloat_Type".
 * This constructor runs before the FMU's own code and re-opens libpython with
 * RTLD_GLOBAL. In a process that already runs Python (FMPy), Py_IsInitialized is
 * visible globally and nothing is changed. MM_PYHOME is the Python home of the build
 * environment, used only when the host sets no PYTHONHOME itself.
 *
 * It also marks the FMU binary beside it RTLD_NODELETE: pythonfmu leaves Python objects
 * behind that refer to the binary, and a Python host (FMPy unloads the library in
 * fmi2FreeInstance) then crashes in a later garbage collection or in the next
 * instantiation of the same FMU kind.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <link.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

static char mm_dir[4096];
static size_t mm_dir_len;

static int mm_pin(struct dl_phdr_info *info, size_t size, void *self) {
    (void)size;
    const char *n = info->dlpi_name;
    if (!n || strncmp(n, mm_dir, mm_dir_len) != 0 || strchr(n + mm_dir_len, '/')) return 0;
    if (strcmp(n, (const char *)self) == 0) return 0;
    dlopen(n, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE); /* reference kept on purpose */
    return 0;
}

static void mm_pin_siblings(void) {
    Dl_info me;
    if (!dladdr((void *)&mm_pin_siblings, &me) || !me.dli_fname) return;
    const char *slash = strrchr(me.dli_fname, '/');
    if (!slash || (size_t)(slash - me.dli_fname + 1) >= sizeof mm_dir) return;
    mm_dir_len = (size_t)(slash - me.dli_fname + 1);
    memcpy(mm_dir, me.dli_fname, mm_dir_len);
    mm_dir[mm_dir_len] = 0;
    dl_iterate_phdr(mm_pin, (void *)me.dli_fname);
}

#ifndef MM_LIBPYTHON
#error "MM_LIBPYTHON must name the libpython shared object"
#endif

__attribute__((constructor)) static void mm_pyshim_init(void) {
    mm_pin_siblings();
    int (*is_init)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (is_init && is_init()) return; /* a Python host: leave it alone */
#ifdef MM_PYHOME
    struct stat st;
    if (!getenv("PYTHONHOME") && stat(MM_PYHOME, &st) == 0) setenv("PYTHONHOME", MM_PYHOME, 0);
#endif
    if (!dlopen(MM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD))
        dlopen(MM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL);
}
