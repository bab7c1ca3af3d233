"""The reduced plant's per-step arithmetic in C (drives, friction, allocation, outputs).

:class:`plant_models.mobile_manipulator.MobileManipulatorPlant` does, per internal step,
about 150 scalar operations on 10-element vectors (command saturation, drive PI loops,
stick-slip Coulomb and viscous friction, wheel torques to base forces) and, per
communication step, the body twist, wheel speeds and wheel-angle trapezoid. In Python
these cost about as much as the Exudyn step itself; here they are two C calls on
preallocated buffers (ctypes, pointers taken once).

The C code performs the same IEEE double operations in the same order as the Python loop
(``-ffp-contract=off``: no fused multiply-add), so both paths give bit-identical results
(tests/test_plants_kernel.py). It is compiled once (:mod:`mm_cosim.native_build`) into the user cache
(``plant/``); without a C compiler, or with
``MM_COSIM_PLANT_KERNEL=0``, the plant uses its Python loop.

Layout of the parameter/state vector ``S`` (m = 4 + n actuator coordinates, n arm joints)
is given in the C source; ``mm_forces`` and ``mm_outputs`` document their arguments. A
communication step with one internal step is two calls, ``mm_begin`` and ``mm_end``, on a
pointer table of the block's buffers and ports (:data:`PORTS`); ``mm_end`` also computes
the end-effector pose from the coordinates (``mm_fk``: the tree's frames composed in C in
the order Exudyn's sensors compose them, bit-identical to them, measured; two sensor reads
cost ~4 us per step) and adds the
sensor noise (standard normals drawn by the block in batches, the same stream as one
draw per step). When the Python headers are there, ``mm_step`` (:func:`step_library`, an
extension function) makes the whole 1 ms step one call: ``mm_begin``, the Exudyn step
through the block's bound Exudyn methods, the state read in place from Exudyn's coordinate
vectors, ``mm_end`` (docs/plants.md "Exudyn's fast module and one C call per step").
"""
from __future__ import annotations

import ctypes

from mm_cosim import native_build
from mm_cosim.errors import BuildError

C_SOURCE = r"""
#include <float.h>
#include <math.h>
/* S layout (doubles): [0] m, [1] velocity mode (0/1), [2] c, [3] s (cos/sin of theta_v at the
   last forces call), the allocation B (4 x 3, row major) at 4, then per actuator (m each): cmd, kp, kidt,
   tmax, Md, fc, fb, vmax, and acc[4] (wheel-speed accumulator of the trapezoid). */
#define OFF_B 4
#define V(k) (S + 16 + (k) * m)

/* command saturation: cmd = min(max(x, -lim), lim) (NaN passes), lim = vmax (velocity) or tmax */
void mm_commands(double *S, const double *wc, const double *jc) {
    int m = (int)S[0];
    double *cmd = V(0), *lim = S[1] != 0.0 ? V(7) : V(3);
    for (int i = 0; i < m; i++) {
        double x = i < 4 ? wc[i] : jc[i - 4], l = lim[i];
        cmd[i] = x < -l ? -l : (x > l ? l : x);
    }
}

/* one internal step's generalized forces Q (3 + n) from the state q, qd; integ (m) is the
   drive integrator (velocity mode); first != 0 starts the wheel-speed accumulator */
void mm_forces(double *S, const double *q, const double *qd, double *integ, double *Q, int first) {
    int m = (int)S[0];
    const double *B = S + OFF_B;
    double *cmd = V(0), *kp = V(1), *kd = V(2), *tmax = V(3), *md = V(4), *fc = V(5), *fb = V(6);
    double *acc = S + 16 + 8 * m;
    double c = cos(q[2]), s = sin(q[2]);
    double x0 = qd[0], x1 = qd[1], x2 = qd[2];
    double u = c * x0 + s * x1, v = (-s) * x0 + c * x1;
    double tau[64];
    int vel = S[1] != 0.0;
    for (int i = 0; i < m; i++) {
        double ai;
        if (i < 4) {
            ai = B[3 * i] * u + B[3 * i + 1] * v + B[3 * i + 2] * x2;
            acc[i] = first ? ai : acc[i] + 2.0 * ai;
        } else {
            ai = qd[3 + i - 4];
        }
        double t;
        if (vel) {
            double e = cmd[i] - ai, tm = tmax[i];
            double ii = integ[i] + kd[i] * e;
            ii = ii > tm ? tm : (ii < -tm ? -tm : ii);
            integ[i] = ii;
            t = kp[i] * e + ii;
            t = t > tm ? tm : (t < -tm ? -tm : t);
        } else {
            t = cmd[i];
        }
        double f = md[i] * ai, cc = fc[i];
        f = f > cc ? cc : (f < -cc ? -cc : f);
        tau[i] = t - fb[i] * ai - f;
    }
    /* F_b = B^T tau_w; B^T row j = column j of B */
    double f0 = B[0] * tau[0] + B[3] * tau[1] + B[6] * tau[2] + B[9] * tau[3];
    double f1 = B[1] * tau[0] + B[4] * tau[1] + B[7] * tau[2] + B[10] * tau[3];
    double f2 = B[2] * tau[0] + B[5] * tau[1] + B[8] * tau[2] + B[11] * tau[3];
    Q[0] = c * f0 - s * f1;
    Q[1] = s * f0 + c * f1;
    Q[2] = f2;
    for (int i = 4; i < m; i++) Q[i - 1] = tau[i];
    S[2] = c;
    S[3] = s;
}

/* outputs from the state: eta = q, xi = body twist + joint rates, wheel speeds; the wheel
   angles wa (state) and wa_out advance by the trapezoid 0.5 dt (acc + w_end) when dt > 0 */
void mm_outputs(double *S, const double *q, const double *qd, double *eta, double *xi, double *ws,
                double *wa, double *wa_out, double dt) {
    int m = (int)S[0], nq = m - 1;
    const double *B = S + OFF_B;
    double *acc = S + 16 + 8 * m;
    double c = cos(q[2]), s = sin(q[2]);
    double x0 = qd[0], x1 = qd[1], x2 = qd[2];
    double u = c * x0 + s * x1, v = (-s) * x0 + c * x1;
    for (int i = 0; i < nq; i++) eta[i] = q[i];
    xi[0] = u;
    xi[1] = v;
    xi[2] = x2;
    for (int i = 3; i < nq; i++) xi[i] = qd[i];
    double hd = 0.5 * dt;
    for (int i = 0; i < 4; i++) {
        double w = B[3 * i] * u + B[3 * i + 1] * v + B[3 * i + 2] * x2;
        ws[i] = w;
        if (dt > 0.0) {
            wa[i] = wa[i] + hd * (acc[i] + w);
            wa_out[i] = wa[i];
        }
    }
}

/* the addresses of one plant's buffers and ports, in this order (PORTS in kernel.py) */
enum { P_WC, P_JC, P_Q, P_QD, P_INTEG, P_QF, P_ETA, P_XI, P_WS, P_WA, P_WA_OUT, P_EE, P_ETA_M, P_XI_M,
       P_EE_M, P_FK, P_VQ, P_VQD, P_N };

/* CPython's math.atan2 (Modules/mathmodule.c m_atan2: its own zero/infinity cases, then libm) */
static double py_atan2(double y, double x) {
    if (isnan(x) || isnan(y)) return NAN;
    if (isinf(y)) {
        if (isinf(x)) return copysign(copysign(1.0, x) == 1.0 ? 0.25 * M_PI : 0.75 * M_PI, y);
        return copysign(0.5 * M_PI, y);
    }
    if (isinf(x) || y == 0.0) return copysign(1.0, x) == 1.0 ? copysign(0.0, y) : copysign(M_PI, y);
    return atan2(y, x);
}

/* CPython's math.hypot of two numbers (mathmodule.c vector_norm: exact squares, compensated sum,
   corrected square root); libm's hypot differs in the last bit in ~0.6 % of cases */
typedef struct { double hi, lo; } mm_dl;
static mm_dl mm_fast_sum(double a, double b) { double x = a + b; mm_dl r = {x, (a - x) + b}; return r; }
static mm_dl mm_mul(double x, double y) { double z = x * y; mm_dl r = {z, fma(x, y, -z)}; return r; }
static double py_hypot(double a, double b) {
    double v[2] = {fabs(a), fabs(b)}, max = 0.0, x, h, scale, csum = 1.0, frac1 = 0.0, frac2 = 0.0;
    mm_dl pr, sm;
    int e;
    for (int i = 0; i < 2; i++) if (v[i] > max) max = v[i];
    if (isinf(max)) return max;
    if (isnan(a) || isnan(b)) return NAN;
    if (max == 0.0) return max;
    frexp(max, &e);
    if (e < -1023) return DBL_MIN * py_hypot(v[0] / DBL_MIN, v[1] / DBL_MIN);
    scale = ldexp(1.0, -e);
    for (int i = 0; i < 2; i++) {
        x = v[i] * scale;
        pr = mm_mul(x, x);
        sm = mm_fast_sum(csum, pr.hi);
        csum = sm.hi;
        frac1 += pr.lo;
        frac2 += sm.lo;
    }
    h = sqrt(csum - 1.0 + (frac1 + frac2));
    pr = mm_mul(-h, h);
    sm = mm_fast_sum(csum, pr.hi);
    csum = sm.hi;
    frac1 += pr.lo;
    frac2 += sm.lo;
    x = csum - 1.0 + (frac1 + frac2);
    h += x / (2.0 * h);
    return h / scale;
}

/* end-effector pose ee = [x, y, z, roll, pitch, yaw] (R = Rz Ry Rx) of the kinematic tree at q,
   as Exudyn's two sensors + TreeModel.tip_pose_rpy give it, bit for bit (measured): per
   coordinate k the local frame L = H_k J(q_k) (full 3 x 3 products, zeros included), then
   T = T L; the tip point t in the last frame: R t + p.
   K: [0] nq, [1..3] base offset, then per coordinate: joint type (0 prismatic x, 1 prismatic y,
   2 revolute z) and its joint frame H_k in the parent link frame at q = 0 as [R | p] (3 x 4, row
   major), then t (3). */
void mm_fk(const double *K, const double *q, double *ee) {
    int nq = (int)K[0];
    double R[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0}, p[3] = {K[1], K[2], K[3]};
    for (int k = 0; k < nq; k++) {
        const double *H = K + 4 + 13 * k + 1;
        int type = (int)K[4 + 13 * k];
        double J[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0}, Jp[3] = {0.0, 0.0, 0.0};
        if (type == 2) {
            double c = cos(q[k]), s = sin(q[k]);
            J[0] = c; J[1] = -s; J[3] = s; J[4] = c;
        } else {
            Jp[type] = q[k];
        }
        double L[9], Lp[3], R2[9], p2[3];
        for (int i = 0; i < 3; i++) {
            const double *h = H + 4 * i;
            for (int j = 0; j < 3; j++) L[3 * i + j] = h[0] * J[j] + h[1] * J[3 + j] + h[2] * J[6 + j];
            Lp[i] = (h[0] * Jp[0] + h[1] * Jp[1] + h[2] * Jp[2]) + h[3];
        }
        for (int i = 0; i < 3; i++) {
            const double *r = R + 3 * i;
            p2[i] = (r[0] * Lp[0] + r[1] * Lp[1] + r[2] * Lp[2]) + p[i];
            for (int j = 0; j < 3; j++) R2[3 * i + j] = r[0] * L[j] + r[1] * L[3 + j] + r[2] * L[6 + j];
        }
        for (int i = 0; i < 9; i++) R[i] = R2[i];
        for (int i = 0; i < 3; i++) p[i] = p2[i];
    }
    const double *t = K + 4 + 13 * nq;
    for (int i = 0; i < 3; i++) ee[i] = (R[3 * i] * t[0] + R[3 * i + 1] * t[1] + R[3 * i + 2] * t[2]) + p[i];
    ee[3] = py_atan2(R[7], R[8]);
    ee[4] = py_atan2(-R[6], py_hypot(R[0], R[3]));
    ee[5] = py_atan2(R[3], R[0]);
}

/* start of a communication step: command saturation, then the first internal step's forces */
void mm_begin(double *S, double **P) {
    mm_commands(S, P[P_WC], P[P_JC]);
    mm_forces(S, P[P_Q], P[P_QD], P[P_INTEG], P[P_QF], 1);
}

/* end of a communication step: the outputs of mm_outputs, ee_pose by mm_fk when P[P_FK] is not
   NULL (else the caller wrote it before), then the
   measured outputs eta_meas = eta + sig z[0:nq], xi_meas = xi + sig_xi z[nq:2nq],
   ee_pose_meas = ee_pose + sig z[2nq:2nq+6] (z: 2 nq + 6 standard normals), or plain copies
   when z is NULL (no noise) */
void mm_end(double *S, double **P, const double *z, double sig, double sig_xi, double dt) {
    int nq = (int)S[0] - 1;
    mm_outputs(S, P[P_Q], P[P_QD], P[P_ETA], P[P_XI], P[P_WS], P[P_WA], P[P_WA_OUT], dt);
    if (P[P_FK]) mm_fk(P[P_FK], P[P_Q], P[P_EE]);
    const double *eta = P[P_ETA], *xi = P[P_XI], *ee = P[P_EE];
    double *em = P[P_ETA_M], *xm = P[P_XI_M], *pm = P[P_EE_M];
    if (z) {
        for (int i = 0; i < nq; i++) em[i] = eta[i] + sig * z[i];
        for (int i = 0; i < nq; i++) xm[i] = xi[i] + sig_xi * z[nq + i];
        for (int i = 0; i < 6; i++) pm[i] = ee[i] + sig * z[2 * nq + i];
    } else {
        for (int i = 0; i < nq; i++) em[i] = eta[i];
        for (int i = 0; i < nq; i++) xm[i] = xi[i];
        for (int i = 0; i < 6; i++) pm[i] = ee[i];
    }
}
"""

#: the addresses in the pointer table ``P`` of ``mm_begin``/``mm_end``, in order: the
#: block's ports by name, or a kernel buffer (``q``, ``qd``, ``integ``, ``Q``, ``wa``: the
#: wheel-angle state; ``fk``: the tree data of ``mm_fk``, or 0 when the block reads the pose
#: from Exudyn's sensors; ``vq``, ``vqd``: Exudyn's current coordinates and rates, read in place
#: by ``mm_step``)
PORTS = ("wheel_cmd", "joint_cmd", "q", "qd", "integ", "Q", "eta", "xi", "wheel_speed", "wa", "wheel_angle",
         "ee_pose", "eta_meas", "xi_meas", "ee_pose_meas", "fk", "vq", "vqd")

#: the per-actuator vectors of S, in order: vector k starts at 16 + k m (then acc[4])
VECTORS = ("cmd", "kp", "kidt", "tmax", "Md", "fc", "fb", "vmax")

#: the one-call communication step (``mm_step``): the kernel's C source with the Exudyn step
#: driven from C through the block's bound Exudyn methods (CPython C API), built as the
#: extension module ``mm_plant_step`` (its ``step`` function runs with the GIL held, as any)
STEP_SOURCE = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
""" + C_SOURCE + r"""
/* one communication step of one internal step dt, as MobileManipulatorPlant._kernel_step does it in
   Python: mm_begin; set_param(kt, name, Q); it.endTime = it.currentTime + dt; solve(mbs, ss);
   q, qd read from Exudyn's current coordinates (P[P_VQ], P[P_VQD]: views into its own vectors, fixed
   after Assemble); mm_end(S, P, z, sig, sig_xi, dt).
   X = (set_param, kt, name, Q, it, "currentTime", "endTime", solve, mbs, ss).
   Returns 0, 1 when solve returned False (state read, outputs not written), -1 on a Python error. */
int mm_step(double *S, double **P, PyObject *X, const double *z, double sig, double sig_xi, double dt) {
    int nq = (int)S[0] - 1;
    PyObject **x = &PyTuple_GET_ITEM(X, 0);
    mm_begin(S, P);
    PyObject *r = PyObject_CallFunctionObjArgs(x[0], x[1], x[2], x[3], NULL);
    if (!r) return -1;
    Py_DECREF(r);
    PyObject *t = PyObject_GetAttr(x[4], x[5]);
    if (!t) return -1;
    double te = PyFloat_AsDouble(t) + dt;
    Py_DECREF(t);
    if (PyErr_Occurred()) return -1;
    t = PyFloat_FromDouble(te);
    if (!t) return -1;
    int rc = PyObject_SetAttr(x[4], x[6], t);
    Py_DECREF(t);
    if (rc) return -1;
    r = PyObject_CallFunctionObjArgs(x[7], x[8], x[9], NULL);
    if (!r) return -1;
    int ok = PyObject_IsTrue(r);
    Py_DECREF(r);
    if (ok < 0) return -1;
    memcpy(P[P_Q], P[P_VQ], (size_t)nq * 8);
    memcpy(P[P_QD], P[P_VQD], (size_t)nq * 8);
    if (!ok) return 1;
    mm_end(S, P, z, sig, sig_xi, dt);
    return 0;
}

/* step(S, P, X, z, sig, sig_xi, dt) -> mm_step's 0 or 1 (addresses as Python ints, z 0: no noise);
   an extension function (METH_FASTCALL): a ctypes call costs ~8 k instructions of conversions */
static PyObject *mm_py_step(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    (void)self;
    if (n != 7 || !PyTuple_CheckExact(a[2]) || PyTuple_GET_SIZE(a[2]) != 10) {
        PyErr_SetString(PyExc_TypeError, "step(S, P, X, z, sig, sig_xi, dt): X a tuple of 10");
        return NULL;
    }
    double *S = PyLong_AsVoidPtr(a[0]);
    double **P = PyLong_AsVoidPtr(a[1]);
    const double *z = PyLong_AsVoidPtr(a[3]);
    double sig = PyFloat_AsDouble(a[4]), sig_xi = PyFloat_AsDouble(a[5]), dt = PyFloat_AsDouble(a[6]);
    if (PyErr_Occurred()) return NULL;
    if (!S || !P) {
        PyErr_SetString(PyExc_ValueError, "step: NULL S or P");
        return NULL;
    }
    int rc = mm_step(S, P, a[2], z, sig, sig_xi, dt);
    return rc < 0 ? NULL : PyLong_FromLong(rc);
}

static PyMethodDef mm_methods[] = {
    {"step", (PyCFunction)(void (*)(void))mm_py_step, METH_FASTCALL, "one communication step (mm_step)"},
    {NULL, NULL, 0, NULL}};
static struct PyModuleDef mm_module = {PyModuleDef_HEAD_INIT, "mm_plant_step", NULL, -1, mm_methods,
                                       NULL, NULL, NULL, NULL};
PyMODINIT_FUNC PyInit_mm_plant_step(void) { return PyModule_Create(&mm_module); }
"""

_LIB = None
_STEP = None


def library():
    """The compiled kernel (a ctypes CDLL with argument types set), or None when it cannot
    be built here (no C compiler) or ``MM_COSIM_PLANT_KERNEL=0``."""
    global _LIB
    if _LIB is None:
        vp, ci, cd = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        # None (no compiler, or MM_COSIM_PLANT_KERNEL=0): the plant's Python loop serves
        _LIB = native_build.load_optional(C_SOURCE, "mm_plant", subdir="plant", switch="MM_COSIM_PLANT_KERNEL",
                                          signatures=(
            ("mm_commands", (vp, vp, vp), None), ("mm_forces", (vp, vp, vp, vp, vp, ci), None),
            ("mm_outputs", (vp,) * 8 + (cd,), None), ("mm_fk", (vp, vp, vp), None),
            ("mm_begin", (vp, vp), None), ("mm_end", (vp, vp, vp, cd, cd, cd), None))) or False
    return _LIB or None


def fk_data(model) -> "np.ndarray | None":
    """The ``K`` vector of ``mm_fk`` for a built :class:`plant_models.tree.TreeModel`, or None
    when the end-effector frame has a tool rotation (the block then reads Exudyn's sensors)."""
    import numpy as np

    if model._tool_rot is not None:
        return None
    s = model.spec
    nq = model.nq
    hts = [np.eye(4)] * 3 + [lk.joint_ht for lk in s.links]
    types = [0.0, 1.0] + [2.0] * (nq - 2)
    K = [float(nq), *model._base_offset.tolist()]
    for t, H in zip(types, hts):
        K.append(t)
        K += np.asarray(H, dtype=float)[:3, :4].ravel().tolist()
    K += s.tool_ht[:3, 3].astype(float).tolist()
    return np.array(K)


def step_library():
    """The extension module of :data:`STEP_SOURCE` (built against this Python's headers; its
    ``step`` is ``mm_step``), or None (no headers or compiler, or :func:`library` is off): the
    block then makes the same calls from Python."""
    global _STEP
    if _STEP is not None:
        return _STEP or None
    if library() is None:
        return None
    import importlib.machinery
    import importlib.util
    import sysconfig

    try:
        inc = sysconfig.get_paths()["include"]
        path = native_build.shared_library(STEP_SOURCE, "mm_plant_step", subdir="plant",
                                           flags=(*native_build.STRICT_FLAGS, f"-I{inc}"))
        loader = importlib.machinery.ExtensionFileLoader("mm_plant_step", str(path))
        spec = importlib.util.spec_from_loader("mm_plant_step", loader)
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
    except (BuildError, ImportError, OSError, KeyError):
        _STEP = False
        return None
    _STEP = mod
    return mod
