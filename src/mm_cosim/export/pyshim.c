/* mm_cosim libpython shim for pythonfmu FMUs in non-Python FMI hosts (Linux).
 *
 * The FMU binary gets this library and libpython as NEEDED entries. When a C host
 * dlopen()s the FMU (RTLD_LOCAL), libpython's symbols would stay local and Python
 * extension modules (math, numpy, ...) fail with "undefined symbol: PyFloat_Type".
 * This constructor runs before the FMU's own code and re-opens libpython with
 * RTLD_GLOBAL. In a process that already runs Python (FMPy), Py_IsInitialized is
 * visible globally and nothing is changed. MM_PYHOME is the Python home of the build
 * environment, used only when the host sets no PYTHONHOME itself.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdlib.h>
#include <sys/stat.h>

#ifndef MM_LIBPYTHON
#error "MM_LIBPYTHON must name the libpython shared object"
#endif

__attribute__((constructor)) static void mm_pyshim_init(void) {
    int (*is_init)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (is_init && is_init()) return; /* a Python host: leave it alone */
#ifdef MM_PYHOME
    struct stat st;
    if (!getenv("PYTHONHOME") && stat(MM_PYHOME, &st) == 0) setenv("PYTHONHOME", MM_PYHOME, 0);
#endif
    if (!dlopen(MM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD))
        dlopen(MM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL);
}
