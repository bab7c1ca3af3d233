/* mm_cosim FMU runtime: FMI 2.0 co-simulation on the Python C API (libmmfmu_python.so).
 *
 * Loaded by loader.c after libpython is in the process. One instance is one
 * mm_cosim.fmi.slave.BlockSlave object.
 *
 * Interpreter: if the process already runs Python (FMPy, the mm_cosim master) we attach
 * to it; otherwise the first fmi2Instantiate starts one (isolated config, the Python home
 * recorded at build time or MM_COSIM_PYTHONHOME, no signal handlers) and releases the
 * GIL. It is never finalised: not at fmi2FreeInstance, not at unload, not at exit.
 *
 * GIL: every FMI call is bracketed by mm_gil_enter/mm_gil_leave (PyGILState_Ensure /
 * Release). The first call on a thread keeps that thread's Python thread state for the
 * life of the process, so later calls on it only take and drop the GIL. Between FMI
 * calls the GIL is free, so other threads (and Exudyn's Python user functions, which
 * re-acquire it from C++) run.
 *
 * Values: the slave's real, integer and boolean values live in preallocated numpy arrays
 * (index = value reference - base); fmi2Get/Set{Real,Integer,Boolean} copy between the
 * host's arrays and those buffers in C without calling Python, except that a parameter
 * set after initialisation is applied through the slave (_mm_apply). fmi2DoStep calls the
 * block's do_step directly.
 *
 * Errors: a Python exception becomes fmi2Error (fmi2Fatal where the instance cannot go
 * on) and one message to the host's logger: "initialize failed: <Type>: <text> (at
 * file:line)", "do_step failed at t=<t>: ...", "<fmi2 function> failed: ...".
 * Nothing is printed to stdout.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "mmfmu.h"

#include <pthread.h>
#include <stdarg.h>
#include <stdlib.h>
#include <sys/stat.h>

#define MM_VERSION_PREFIX_LEN 8

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} mm_callbacks;

enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR };

typedef struct {
    char *name;
    char *resources;
    mm_callbacks cb;
    int logging_on;
    int visible;
    int state;
    PyObject *cls, *slave, *step_fn, *queue;
    Py_buffer rb, ib, bb;
    int have_rb, have_ib, have_bb;
    double *r;
    int *iv, *bv;
    size_t nr, ni, nb, ibase, bbase, p0;
    double t_last;
} mm_inst;

typedef struct {
    PyObject *obj;
    int cstate;
} mm_state;

static pthread_mutex_t mm_py_lock = PTHREAD_MUTEX_INITIALIZER;
static int mm_we_started;
static PyObject *mm_boot_load; /* the bootstrap's load(resources) */
static _Thread_local int mm_tstate_kept;

/* -- logging ------------------------------------------------------------------------- */
static void mm_logf(mm_inst *I, fmi2Status st, const char *cat, const char *fmt, ...) {
    char buf[8192];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (st < fmi2Warning && !I->logging_on) return;
    if (I->cb.logger)
        I->cb.logger(I->cb.componentEnvironment, I->name, st, cat, "%s", buf);
    else if (st >= fmi2Warning)
        fprintf(stderr, "[%s] %s\n", I->name, buf);
}

static const char *cat_of(fmi2Status st) {
    switch (st) {
    case fmi2OK: return "logAll";
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    default: return "logStatusFatal";
    }
}

/* -- GIL ---------------------------------------------------------------------------------- */
typedef struct {
    PyGILState_STATE g;
    int save;
} mm_gil;

static inline mm_gil mm_gil_enter(void) {
    mm_gil s;
    s.g = PyGILState_Ensure();
    s.save = 0;
    if (!mm_tstate_kept) {
        mm_tstate_kept = 1;
        if (s.g == PyGILState_UNLOCKED)
            s.save = 1; /* keep this Ensure's thread state: leave with SaveThread */
        else
            (void)PyGILState_Ensure(); /* the thread already held the GIL: one extra count */
    }
    return s;
}

static inline void mm_gil_leave(mm_gil s) {
    if (s.save)
        (void)PyEval_SaveThread();
    else
        PyGILState_Release(s.g);
}

/* -- Python errors -> logger --------------------------------------------------------------- */
static fmi2Status mm_pyerr_at(mm_inst *I, fmi2Status st, const char *where, const char *at) {
    PyObject *t, *v, *tb;
    PyErr_Fetch(&t, &v, &tb);
    PyErr_NormalizeException(&t, &v, &tb);
    const char *tn = t ? ((PyTypeObject *)t)->tp_name : "error";
    const char *dot = strrchr(tn, '.');
    if (dot) tn = dot + 1;
    PyObject *s = v ? PyObject_Str(v) : NULL;
    const char *msg = s ? PyUnicode_AsUTF8(s) : NULL;
    if (!msg) {
        PyErr_Clear();
        msg = "(no message)";
    }
    char loc[1024] = "";
    /* the innermost frame of the traceback: file and line */
    PyObject *cur = tb ? (Py_INCREF(tb), tb) : NULL;
    while (cur) {
        PyObject *next = PyObject_GetAttrString(cur, "tb_next");
        if (!next || next == Py_None) {
            Py_XDECREF(next);
            PyErr_Clear();
            break;
        }
        Py_DECREF(cur);
        cur = next;
    }
    if (cur) {
        PyObject *line = PyObject_GetAttrString(cur, "tb_lineno");
        PyObject *frame = PyObject_GetAttrString(cur, "tb_frame");
        PyObject *code = frame ? PyObject_GetAttrString(frame, "f_code") : NULL;
        PyObject *fn = code ? PyObject_GetAttrString(code, "co_filename") : NULL;
        const char *f = fn ? PyUnicode_AsUTF8(fn) : NULL;
        if (f && line) {
            const char *b = strrchr(f, '/');
            snprintf(loc, sizeof loc, " (at %s:%ld)", b ? b + 1 : f, PyLong_AsLong(line));
        }
        Py_XDECREF(line);
        Py_XDECREF(frame);
        Py_XDECREF(code);
        Py_XDECREF(fn);
        Py_DECREF(cur);
        PyErr_Clear();
    }
    mm_logf(I, st, cat_of(st), "%s failed%s: %s: %s%s", where, at, tn, msg, loc);
    Py_XDECREF(s);
    Py_XDECREF(t);
    Py_XDECREF(v);
    Py_XDECREF(tb);
    return st;
}

static fmi2Status mm_pyerr(mm_inst *I, fmi2Status st, const char *where) { return mm_pyerr_at(I, st, where, ""); }

/* forward the slave's queued log messages (pythonfmu LogMsg: status, category, msg) */
static void mm_flush_log(mm_inst *I) {
    if (!I->queue || !PyList_Check(I->queue)) return;
    Py_ssize_t n = PyList_GET_SIZE(I->queue);
    if (n == 0) return;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *m = PyList_GET_ITEM(I->queue, i);
        PyObject *st = PyObject_GetAttrString(m, "status");
        PyObject *cat = PyObject_GetAttrString(m, "category");
        PyObject *txt = PyObject_GetAttrString(m, "msg");
        long s = st ? PyLong_AsLong(st) : 0;
        const char *c = (cat && PyUnicode_Check(cat)) ? PyUnicode_AsUTF8(cat) : NULL;
        PyObject *ts = txt ? PyObject_Str(txt) : NULL;
        const char *t = ts ? PyUnicode_AsUTF8(ts) : NULL;
        PyErr_Clear();
        if (s < 0 || s > fmi2Pending) s = fmi2OK;
        mm_logf(I, (fmi2Status)s, c ? c : cat_of((fmi2Status)s), "%s", t ? t : "");
        Py_XDECREF(st);
        Py_XDECREF(cat);
        Py_XDECREF(txt);
        Py_XDECREF(ts);
    }
    PyList_SetSlice(I->queue, 0, n, NULL);
    PyErr_Clear();
}

/* -- interpreter ---------------------------------------------------------------------------- */
static const char *MM_BOOT =
    "import os, sys\n"
    "def load(resources):\n"
    "    cfg, sites = {}, []\n"
    "    with open(os.path.join(resources, 'mm_runtime.txt'), encoding='utf-8') as f:\n"
    "        for line in f:\n"
    "            k, sep, v = line.rstrip('\\r\\n').partition('=')\n"
    "            if sep:\n"
    "                sites.append(v) if k == 'site' else cfg.setdefault(k, v)\n"
    "    env = os.environ.get('MM_COSIM_SITE')\n"
    "    if env:\n"
    "        sites = [p for p in env.split(os.pathsep) if p]\n"
    "    if sites:\n"
    "        import site\n"
    "        for p in sites:\n"
    "            if os.path.isdir(p) and p not in sys.path:\n"
    "                site.addsitedir(p)\n"
    "    # unzip folders of freed instances (the master removes them): drop them from the path\n"
    "    sys.path[:] = [p for p in sys.path if not (p.endswith('resources') and not os.path.isdir(p))]\n"
    "    if resources not in sys.path:\n"
    "        sys.path.insert(0, resources)\n"
    "    module, cls = cfg['module'], cfg['class']\n"
    "    path = os.path.join(resources, module + '.py')\n"
    "    import hashlib\n"
    "    with open(path, 'rb') as f:\n"
    "        dig = hashlib.sha256(f.read()).hexdigest()[:12]\n"
    "    m = sys.modules.get(module)\n"
    "    if m is None or getattr(m, '__mm_digest__', None) != dig:\n"
    "        name = module if m is None else module + '_mm' + dig\n"
    "        m = sys.modules.get(name)\n"
    "        if m is None:\n"
    "            import importlib.util\n"
    "            spec = importlib.util.spec_from_file_location(name, path)\n"
    "            m = importlib.util.module_from_spec(spec)\n"
    "            m.__mm_digest__ = dig\n"
    "            sys.modules[name] = m\n"
    "            try:\n"
    "                spec.loader.exec_module(m)\n"
    "            except BaseException:\n"
    "                sys.modules.pop(name, None)\n"
    "                raise\n"
    "    return getattr(m, cls)\n";

/* start or attach to Python; 0 on success (called with mm_py_lock held, GIL not held) */
static int mm_python_up(mm_inst *I) {
    char want[64];
    snprintf(want, sizeof want, "%d.%d.", PY_MAJOR_VERSION, PY_MINOR_VERSION);
    if (!Py_IsInitialized()) {
        char home[4096];
        const char *env = getenv("MM_COSIM_PYTHONHOME");
        struct stat st;
        if (env && *env) snprintf(home, sizeof home, "%s", env);
        else if (!mm_cfg_get(I->resources, "home", home, sizeof home)) {
            mm_logf(I, fmi2Error, "logStatusError", "no 'home' entry in %s/%s", I->resources, MM_RUNTIME_FILE);
            return -1;
        }
        if (stat(home, &st) != 0) {
            mm_logf(I, fmi2Error, "logStatusError",
                    "the Python home this FMU was built with is missing: %s (set MM_COSIM_PYTHONHOME)", home);
            return -1;
        }
        PyConfig config;
        PyConfig_InitIsolatedConfig(&config);
        config.install_signal_handlers = 0;
        config.site_import = 1;
        config.parse_argv = 0;
        config.buffered_stdio = 1;
        PyStatus s = PyConfig_SetBytesString(&config, &config.home, home);
        if (!PyStatus_Exception(s)) s = PyConfig_SetBytesString(&config, &config.program_name, "mmfmu");
        if (!PyStatus_Exception(s)) s = Py_InitializeFromConfig(&config);
        PyConfig_Clear(&config);
        if (PyStatus_Exception(s)) {
            mm_logf(I, fmi2Error, "logStatusError", "starting Python (home %s) failed: %s%s%s", home,
                    s.func ? s.func : "", s.func ? ": " : "", s.err_msg ? s.err_msg : "?");
            return -1;
        }
        mm_we_started = 1;
        mm_tstate_kept = 1;       /* this thread keeps the main thread state */
        (void)PyEval_SaveThread(); /* the GIL is free between FMI calls */
    } else if (strncmp(Py_GetVersion(), want, strlen(want)) != 0) {
        mm_logf(I, fmi2Error, "logStatusError",
                "this FMU was built for Python %s x but the host runs Python %.20s", want, Py_GetVersion());
        return -1;
    }
    if (!mm_boot_load) {
        mm_gil g = mm_gil_enter();
        PyObject *d = PyDict_New();
        PyObject *r = d ? (PyDict_SetItemString(d, "__builtins__", PyEval_GetBuiltins()),
                           PyRun_String(MM_BOOT, Py_file_input, d, d))
                        : NULL;
        if (r) mm_boot_load = PyDict_GetItemString(d, "load");
        Py_XINCREF(mm_boot_load);
        if (!r) mm_pyerr(I, fmi2Error, "runtime bootstrap");
        Py_XDECREF(r);
        Py_XDECREF(d);
        mm_gil_leave(g);
        if (!mm_boot_load) return -1;
    }
    return 0;
}

/* -- buffers ---------------------------------------------------------------------------------- */
static void mm_release_buffers(mm_inst *I) {
    if (I->have_rb) PyBuffer_Release(&I->rb);
    if (I->have_ib) PyBuffer_Release(&I->ib);
    if (I->have_bb) PyBuffer_Release(&I->bb);
    I->have_rb = I->have_ib = I->have_bb = 0;
    I->r = NULL;
    I->iv = I->bv = NULL;
    I->nr = I->ni = I->nb = 0;
}

static int mm_get_buffer(mm_inst *I, PyObject *arr, Py_buffer *b, int *have, size_t item, const char *what) {
    if (PyObject_GetBuffer(arr, b, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return -1;
    *have = 1;
    if ((size_t)b->itemsize != item) {
        PyErr_Format(PyExc_TypeError, "%s buffer has items of %zd bytes, expected %zu", what, b->itemsize, item);
        return -1;
    }
    (void)I;
    return 0;
}

/* slave._mm_layout() -> (real f8, int i4, int base, bool i4, bool base, first real param vr,
 * step function, log queue) */
static int mm_bind(mm_inst *I) {
    PyObject *lay = PyObject_CallMethod(I->slave, "_mm_layout", NULL);
    if (!lay) return -1;
    PyObject *rbuf, *ibuf, *bbuf, *step, *queue;
    Py_ssize_t ibase, bbase, p0;
    int ok = PyArg_ParseTuple(lay, "OOnOnnOO", &rbuf, &ibuf, &ibase, &bbuf, &bbase, &p0, &step, &queue);
    if (ok) {
        mm_release_buffers(I);
        if (mm_get_buffer(I, rbuf, &I->rb, &I->have_rb, sizeof(double), "Real") ||
            mm_get_buffer(I, ibuf, &I->ib, &I->have_ib, sizeof(int), "Integer") ||
            mm_get_buffer(I, bbuf, &I->bb, &I->have_bb, sizeof(int), "Boolean"))
            ok = 0;
    }
    if (ok) {
        I->r = (double *)I->rb.buf;
        I->nr = (size_t)(I->rb.len / (Py_ssize_t)sizeof(double));
        I->iv = (int *)I->ib.buf;
        I->ni = (size_t)(I->ib.len / (Py_ssize_t)sizeof(int));
        I->bv = (int *)I->bb.buf;
        I->nb = (size_t)(I->bb.len / (Py_ssize_t)sizeof(int));
        I->ibase = (size_t)ibase;
        I->bbase = (size_t)bbase;
        I->p0 = (size_t)p0;
        Py_XSETREF(I->step_fn, (Py_INCREF(step), step));
        Py_XSETREF(I->queue, (Py_INCREF(queue), queue));
    }
    Py_DECREF(lay);
    return ok ? 0 : -1;
}

static int mm_new_slave(mm_inst *I) {
    PyObject *args = PyTuple_New(0);
    PyObject *kw = Py_BuildValue("{s:s,s:s,s:O}", "instance_name", I->name, "resources", I->resources, "visible",
                                 I->visible ? Py_True : Py_False);
    PyObject *s = (args && kw) ? PyObject_Call(I->cls, args, kw) : NULL;
    Py_XDECREF(args);
    Py_XDECREF(kw);
    if (!s) return -1;
    Py_XSETREF(I->slave, s);
    return mm_bind(I);
}

/* -- life cycle ----------------------------------------------------------------------------------- */
static char *mm_strdup(const char *s) {
    size_t n = strlen(s ? s : "") + 1;
    char *d = malloc(n);
    if (d) memcpy(d, s ? s : "", n);
    return d;
}

static void mm_inst_free(mm_inst *I) {
    free(I->name);
    free(I->resources);
    free(I);
}

MM_EXPORT fmi2Component mmrt_Instantiate(fmi2String name, fmi2String guid, const char *resources,
                                         const fmi2CallbackFunctions *cb, fmi2Boolean visible,
                                         fmi2Boolean loggingOn) {
    mm_inst *I = calloc(1, sizeof *I);
    if (!I) return NULL;
    I->name = mm_strdup(name);
    I->resources = mm_strdup(resources);
    if (cb) memcpy(&I->cb, cb, sizeof I->cb);
    I->logging_on = loggingOn;
    I->visible = visible;
    if (!I->name || !I->resources) {
        mm_inst_free(I);
        return NULL;
    }
    char want[256];
    if (mm_cfg_get(resources, "guid", want, sizeof want) && guid && strcmp(want, guid) != 0) {
        mm_logf(I, fmi2Error, "logStatusError", "GUID mismatch: the host gave %s, the FMU is %s", guid, want);
        mm_inst_free(I);
        return NULL;
    }
    pthread_mutex_lock(&mm_py_lock);
    int rc = mm_python_up(I);
    pthread_mutex_unlock(&mm_py_lock);
    if (rc) {
        mm_inst_free(I);
        return NULL;
    }
    mm_gil g = mm_gil_enter();
    I->cls = PyObject_CallFunction(mm_boot_load, "s", I->resources);
    if (!I->cls || mm_new_slave(I)) {
        mm_pyerr(I, fmi2Error, "fmi2Instantiate");
        mm_release_buffers(I);
        Py_CLEAR(I->slave);
        Py_CLEAR(I->cls);
        Py_CLEAR(I->step_fn);
        Py_CLEAR(I->queue);
        mm_gil_leave(g);
        mm_inst_free(I);
        return NULL;
    }
    mm_flush_log(I);
    mm_gil_leave(g);
    I->state = ST_INSTANTIATED;
    return I;
}

MM_EXPORT void mmrt_FreeInstance(fmi2Component c) {
    mm_inst *I = c;
    if (!Py_IsInitialized() || _Py_IsFinalizing()) {
        /* a host freeing instances while (or after) its Python shuts down: taking the GIL
         * now would block or end this thread; leave the Python objects to the interpreter */
        mm_inst_free(I);
        return;
    }
    mm_gil g = mm_gil_enter();
    mm_release_buffers(I);
    Py_CLEAR(I->step_fn);
    Py_CLEAR(I->queue);
    Py_CLEAR(I->slave);
    Py_CLEAR(I->cls);
    mm_gil_leave(g);
    mm_inst_free(I);
}

MM_EXPORT fmi2Status mmrt_SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)n;
    (void)cats;
    ((mm_inst *)c)->logging_on = on;
    return fmi2OK;
}

/* call slave.<method>(*args) under the GIL; errors -> logger */
static fmi2Status mm_call(mm_inst *I, const char *method, const char *where, PyObject *args) {
    mm_gil g = mm_gil_enter();
    fmi2Status st = fmi2OK;
    PyObject *f = PyObject_GetAttrString(I->slave, method);
    PyObject *r = f ? PyObject_CallObject(f, args) : NULL;
    if (!r) st = mm_pyerr(I, fmi2Error, where);
    Py_XDECREF(r);
    Py_XDECREF(f);
    Py_XDECREF(args);
    mm_flush_log(I);
    mm_gil_leave(g);
    return st;
}

MM_EXPORT fmi2Status mmrt_SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                                          fmi2Boolean stopDef, fmi2Real t1) {
    mm_inst *I = c;
    mm_gil g = mm_gil_enter();
    PyObject *a = Py_BuildValue("(dNN)", t0, stopDef ? PyFloat_FromDouble(t1) : (Py_INCREF(Py_None), Py_None),
                                tolDef ? PyFloat_FromDouble(tol) : (Py_INCREF(Py_None), Py_None));
    mm_gil_leave(g);
    I->t_last = t0;
    return mm_call(I, "setup_experiment", "fmi2SetupExperiment", a);
}

MM_EXPORT fmi2Status mmrt_EnterInitializationMode(fmi2Component c) {
    mm_inst *I = c;
    if (I->state != ST_INSTANTIATED) {
        mm_logf(I, fmi2Error, "logStatusError", "fmi2EnterInitializationMode: not allowed in this state");
        return fmi2Error;
    }
    fmi2Status st = mm_call(I, "enter_initialization_mode", "fmi2EnterInitializationMode", NULL);
    if (st <= fmi2Warning) I->state = ST_INIT;
    return st;
}

MM_EXPORT fmi2Status mmrt_ExitInitializationMode(fmi2Component c) {
    mm_inst *I = c;
    if (I->state != ST_INIT) {
        mm_logf(I, fmi2Error, "logStatusError", "fmi2ExitInitializationMode: not in initialization mode");
        return fmi2Error;
    }
    fmi2Status st = mm_call(I, "exit_initialization_mode", "initialize", NULL);
    I->state = st <= fmi2Warning ? ST_STEP : ST_ERROR;
    return st;
}

MM_EXPORT fmi2Status mmrt_DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    mm_inst *I = c;
    (void)noSetPrior;
    if (I->state != ST_STEP) {
        mm_logf(I, fmi2Error, "logStatusError", "fmi2DoStep at t=%.17g: not initialized (or after an error)", t);
        return fmi2Error;
    }
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    PyObject *args[2] = {PyFloat_FromDouble(t), PyFloat_FromDouble(h)};
    PyObject *r = (args[0] && args[1]) ? PyObject_Vectorcall(I->step_fn, args, 2, NULL) : NULL;
    if (!r) {
        char at[64];
        snprintf(at, sizeof at, " at t=%.17g", t);
        st = mm_pyerr_at(I, fmi2Error, "do_step", at);
    }
    Py_XDECREF(r);
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    mm_flush_log(I);
    mm_gil_leave(g);
    if (st == fmi2OK) I->t_last = t + h;
    return st;
}

MM_EXPORT fmi2Status mmrt_Terminate(fmi2Component c) {
    mm_inst *I = c;
    fmi2Status st = mm_call(I, "terminate", "fmi2Terminate", NULL);
    I->state = ST_TERMINATED;
    return st;
}

MM_EXPORT fmi2Status mmrt_Reset(fmi2Component c) {
    mm_inst *I = c;
    mm_gil g = mm_gil_enter();
    fmi2Status st = fmi2OK;
    if (mm_new_slave(I)) st = mm_pyerr(I, fmi2Fatal, "fmi2Reset");
    mm_flush_log(I);
    mm_gil_leave(g);
    I->state = st == fmi2OK ? ST_INSTANTIATED : ST_ERROR;
    return st;
}

/* -- values ------------------------------------------------------------------------------------------- */
static fmi2Status mm_bad_vr(mm_inst *I, const char *fn, fmi2ValueReference vr, const char *type) {
    mm_logf(I, fmi2Error, "logStatusError", "%s: value reference %u is not a %s variable", fn, vr, type);
    return fmi2Error;
}

/* apply parameters set after initialisation: slave._mm_apply(kind, (vr, ...)) */
static fmi2Status mm_apply(mm_inst *I, int kind, const fmi2ValueReference vr[], size_t n, size_t lo, const char *fn) {
    size_t k = 0;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= lo) k++;
    PyObject *t = PyTuple_New((Py_ssize_t)k);
    if (!t) return mm_pyerr(I, fmi2Error, fn);
    k = 0;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= lo) PyTuple_SET_ITEM(t, (Py_ssize_t)k++, PyLong_FromUnsignedLong(vr[i]));
    PyObject *r = PyObject_CallMethod(I->slave, "_mm_apply", "(iN)", kind, t);
    fmi2Status st = r ? fmi2OK : mm_pyerr(I, fmi2Error, fn);
    Py_XDECREF(r);
    mm_flush_log(I);
    return st;
}

MM_EXPORT fmi2Status mmrt_GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    mm_inst *I = c;
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= I->nr) {
            st = mm_bad_vr(I, "fmi2GetReal", vr[i], "Real");
            break;
        }
        v[i] = I->r[vr[i]];
    }
    mm_gil_leave(g);
    return st;
}

MM_EXPORT fmi2Status mmrt_SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    mm_inst *I = c;
    fmi2Status st = fmi2OK;
    int param = 0;
    mm_gil g = mm_gil_enter();
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= I->nr) {
            st = mm_bad_vr(I, "fmi2SetReal", vr[i], "Real");
            break;
        }
        I->r[vr[i]] = v[i];
        param |= vr[i] >= I->p0;
    }
    if (st == fmi2OK && param && I->state == ST_STEP) st = mm_apply(I, 0, vr, n, I->p0, "fmi2SetReal");
    mm_gil_leave(g);
    return st;
}

#define MM_INT_ACCESS(Name, Type, buf, cnt, base, kind)                                                         \
    MM_EXPORT fmi2Status mmrt_Get##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, Type v[]) {     \
        mm_inst *I = c;                                                                                           \
        fmi2Status st = fmi2OK;                                                                                   \
        mm_gil g = mm_gil_enter();                                                                                \
        for (size_t i = 0; i < n; i++) {                                                                          \
            if (vr[i] < I->base || vr[i] - I->base >= I->cnt) {                                                   \
                st = mm_bad_vr(I, "fmi2Get" #Name, vr[i], #Name);                                                 \
                break;                                                                                            \
            }                                                                                                     \
            v[i] = I->buf[vr[i] - I->base];                                                                       \
        }                                                                                                         \
        mm_gil_leave(g);                                                                                          \
        return st;                                                                                                \
    }                                                                                                             \
    MM_EXPORT fmi2Status mmrt_Set##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, const Type v[]) { \
        mm_inst *I = c;                                                                                           \
        fmi2Status st = fmi2OK;                                                                                   \
        mm_gil g = mm_gil_enter();                                                                                \
        for (size_t i = 0; i < n; i++) {                                                                          \
            if (vr[i] < I->base || vr[i] - I->base >= I->cnt) {                                                   \
                st = mm_bad_vr(I, "fmi2Set" #Name, vr[i], #Name);                                                 \
                break;                                                                                            \
            }                                                                                                     \
            I->buf[vr[i] - I->base] = kind == 2 ? (v[i] != 0) : v[i];                                             \
        }                                                                                                         \
        if (st == fmi2OK && n && I->state == ST_STEP) st = mm_apply(I, kind, vr, n, 0, "fmi2Set" #Name);         \
        mm_gil_leave(g);                                                                                          \
        return st;                                                                                                \
    }

MM_INT_ACCESS(Integer, fmi2Integer, iv, ni, ibase, 1)
MM_INT_ACCESS(Boolean, fmi2Boolean, bv, nb, bbase, 2)

/* strings: rare (parameters), through the slave's list API */
MM_EXPORT fmi2Status mmrt_GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    mm_inst *I = c;
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    PyObject *l = PyList_New((Py_ssize_t)n);
    for (size_t i = 0; l && i < n; i++) PyList_SET_ITEM(l, (Py_ssize_t)i, PyLong_FromUnsignedLong(vr[i]));
    PyObject *r = l ? PyObject_CallMethod(I->slave, "_mm_get_strings", "(O)", l) : NULL;
    if (!r || !PyList_Check(r) || (size_t)PyList_GET_SIZE(r) != n) {
        if (r && !PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "_mm_get_strings must return a list");
        st = mm_pyerr(I, fmi2Error, "fmi2GetString");
    } else {
        /* the strings stay valid while the slave holds them (its _mm_strings cache) */
        for (size_t i = 0; i < n; i++) {
            const char *s = PyUnicode_AsUTF8(PyList_GET_ITEM(r, (Py_ssize_t)i));
            if (!s) {
                st = mm_pyerr(I, fmi2Error, "fmi2GetString");
                break;
            }
            v[i] = s;
        }
    }
    Py_XDECREF(l);
    Py_XDECREF(r);
    mm_flush_log(I);
    mm_gil_leave(g);
    return st;
}

MM_EXPORT fmi2Status mmrt_SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    mm_inst *I = c;
    mm_gil g = mm_gil_enter();
    PyObject *a = PyList_New((Py_ssize_t)n), *b = PyList_New((Py_ssize_t)n);
    for (size_t i = 0; a && b && i < n; i++) {
        PyList_SET_ITEM(a, (Py_ssize_t)i, PyLong_FromUnsignedLong(vr[i]));
        PyList_SET_ITEM(b, (Py_ssize_t)i, PyUnicode_FromString(v[i] ? v[i] : ""));
    }
    PyObject *args = (a && b) ? Py_BuildValue("(OO)", a, b) : NULL;
    Py_XDECREF(a);
    Py_XDECREF(b);
    mm_gil_leave(g);
    return mm_call(I, "_mm_set_strings", "fmi2SetString", args);
}

/* -- FMU state ------------------------------------------------------------------------------------------ */
MM_EXPORT fmi2Status mmrt_GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    mm_inst *I = c;
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    PyObject *r = PyObject_CallMethod(I->slave, "_get_fmu_state", NULL);
    mm_state *ms = r ? malloc(sizeof *ms) : NULL;
    if (!r) st = mm_pyerr(I, fmi2Error, "fmi2GetFMUstate");
    else if (!ms) {
        Py_DECREF(r);
        mm_logf(I, fmi2Error, "logStatusError", "fmi2GetFMUstate: out of memory");
        st = fmi2Error;
    } else {
        if (*s) { /* reuse: the host passes a previous state to overwrite */
            mm_state *old = *s;
            Py_XDECREF(old->obj);
            free(old);
        }
        ms->obj = r;
        ms->cstate = I->state;
        *s = ms;
    }
    mm_flush_log(I);
    mm_gil_leave(g);
    return st;
}

MM_EXPORT fmi2Status mmrt_SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    mm_inst *I = c;
    mm_state *ms = s;
    if (!ms) return fmi2Error;
    mm_gil g = mm_gil_enter();
    PyObject *args = Py_BuildValue("(O)", ms->obj);
    mm_gil_leave(g);
    fmi2Status st = mm_call(I, "_set_fmu_state", "fmi2SetFMUstate", args);
    if (st == fmi2OK) I->state = ms->cstate;
    return st;
}

MM_EXPORT fmi2Status mmrt_FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)c;
    if (!s || !*s) return fmi2OK;
    mm_state *ms = *s;
    mm_gil g = mm_gil_enter();
    Py_XDECREF(ms->obj);
    mm_gil_leave(g);
    free(ms);
    *s = NULL;
    return fmi2OK;
}

#define MM_MAGIC "MMS1"

static PyObject *mm_state_bytes(mm_inst *I, mm_state *ms) {
    return PyObject_CallMethod(I->slave, "_fmu_state_to_bytes", "(O)", ms->obj);
}

MM_EXPORT fmi2Status mmrt_SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    mm_inst *I = c;
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    PyObject *b = s ? mm_state_bytes(I, s) : NULL;
    if (!b || !PyBytes_Check(b)) st = mm_pyerr(I, fmi2Error, "fmi2SerializedFMUstateSize");
    else *size = 5 + (size_t)PyBytes_GET_SIZE(b);
    Py_XDECREF(b);
    mm_gil_leave(g);
    return st;
}

MM_EXPORT fmi2Status mmrt_SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte out[], size_t size) {
    mm_inst *I = c;
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    PyObject *b = s ? mm_state_bytes(I, s) : NULL;
    if (!b || !PyBytes_Check(b)) st = mm_pyerr(I, fmi2Error, "fmi2SerializeFMUstate");
    else if (size < 5 + (size_t)PyBytes_GET_SIZE(b)) {
        mm_logf(I, fmi2Error, "logStatusError", "fmi2SerializeFMUstate: buffer of %zu bytes too small", size);
        st = fmi2Error;
    } else {
        memcpy(out, MM_MAGIC, 4);
        out[4] = (fmi2Byte)((mm_state *)s)->cstate;
        memcpy(out + 5, PyBytes_AS_STRING(b), (size_t)PyBytes_GET_SIZE(b));
    }
    Py_XDECREF(b);
    mm_gil_leave(g);
    return st;
}

MM_EXPORT fmi2Status mmrt_DeSerializeFMUstate(fmi2Component c, const fmi2Byte in[], size_t size, fmi2FMUstate *s) {
    mm_inst *I = c;
    if (size < 5 || memcmp(in, MM_MAGIC, 4) != 0) {
        mm_logf(I, fmi2Error, "logStatusError", "fmi2DeSerializeFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    fmi2Status st = fmi2OK;
    mm_gil g = mm_gil_enter();
    PyObject *r = PyObject_CallMethod(I->slave, "_fmu_state_from_bytes", "(y#)", in + 5, (Py_ssize_t)(size - 5));
    mm_state *ms = r ? malloc(sizeof *ms) : NULL;
    if (!ms) {
        Py_XDECREF(r);
        st = mm_pyerr(I, fmi2Error, "fmi2DeSerializeFMUstate");
    } else {
        ms->obj = r;
        ms->cstate = in[4];
        *s = ms;
    }
    mm_gil_leave(g);
    return st;
}

/* -- not supported ------------------------------------------------------------------------------------------ */
static fmi2Status mm_unsupported(mm_inst *I, const char *fn) {
    mm_logf(I, fmi2Error, "logStatusError", "%s is not supported by this FMU", fn);
    return fmi2Error;
}

MM_EXPORT fmi2Status mmrt_GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                                   const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                                   fmi2Real dz[]) {
    (void)u, (void)nu, (void)z, (void)nz, (void)dv, (void)dz;
    return mm_unsupported(c, "fmi2GetDirectionalDerivative");
}

MM_EXPORT fmi2Status mmrt_SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                  const fmi2Integer order[], const fmi2Real v[]) {
    (void)vr, (void)n, (void)order, (void)v;
    return mm_unsupported(c, "fmi2SetRealInputDerivatives");
}

MM_EXPORT fmi2Status mmrt_GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                   const fmi2Integer order[], fmi2Real v[]) {
    (void)vr, (void)n, (void)order, (void)v;
    return mm_unsupported(c, "fmi2GetRealOutputDerivatives");
}

MM_EXPORT fmi2Status mmrt_CancelStep(fmi2Component c) { return mm_unsupported(c, "fmi2CancelStep"); }

MM_EXPORT fmi2Status mmrt_GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)k, (void)v;
    return mm_unsupported(c, "fmi2GetStatus");
}

MM_EXPORT fmi2Status mmrt_GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    if (k == fmi2LastSuccessfulTime) {
        *v = ((mm_inst *)c)->t_last;
        return fmi2OK;
    }
    return mm_unsupported(c, "fmi2GetRealStatus");
}

MM_EXPORT fmi2Status mmrt_GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)k, (void)v;
    return mm_unsupported(c, "fmi2GetIntegerStatus");
}

MM_EXPORT fmi2Status mmrt_GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    if (k == fmi2Terminated) {
        *v = fmi2False;
        return fmi2OK;
    }
    return mm_unsupported(c, "fmi2GetBooleanStatus");
}

MM_EXPORT fmi2Status mmrt_GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)k, (void)v;
    return mm_unsupported(c, "fmi2GetStringStatus");
}
