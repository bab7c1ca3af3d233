"""The native stepping kernel: the Jacobi / Gauss-Seidel loop in C for FMI 2.0 units.

When every unit is an in-process FMI 2.0 FMU (:class:`.fmu_unit.FMUParticipant`) and the
run needs nothing per step from Python (no manipulators, no per-step observers, no
pacing, no step rejection), :class:`NativeStepper` runs batches of steps in one C call:
per unit and step the typed ``fmi2Set*`` calls of its connected inputs (gathered from
the signal vector with the route's ``factor*x + offset``), one ``fmi2DoStep`` and the
typed ``fmi2Get*`` calls of its outputs straight into the signal vector, then the
recorded row. Step multiples follow :class:`~.algorithm.MultiRate` exactly (a unit with
multiple ``k`` steps at ``n % k == 0`` with ``k*h`` and publishes after ``(n+1) % k == 0``).
No allocation per step, no Python in the loop. The kernel is compiled once
(:mod:`mm_cosim.native_build`) into the user cache; without a C compiler the master uses its
Python loop (the manifest records which: ``stepper``). Between batches (256 steps) the
master checks stop requests and lets the recorder flush. A failing call stops the batch
and is reported by the unit as usual (status, time, log; discard + ``fmi2Terminated``
is a termination request).
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

from .. import native_build
from ..errors import BuildError

C_KERNEL = r"""
#include <stddef.h>
typedef int (*setr_t)(void*, const unsigned*, size_t, const double*);
typedef int (*getr_t)(void*, const unsigned*, size_t, double*);
typedef int (*seti_t)(void*, const unsigned*, size_t, const int*);
typedef int (*geti_t)(void*, const unsigned*, size_t, int*);
typedef int (*step_t)(void*, double, double, int);

/* fn[u*7 + k]: 0 setReal 1 setInteger 2 setBoolean 3 doStep 4 getReal 5 getInteger 6 getBoolean
   group g = u*3 + type (0 Real 1 Integer 2 Boolean): inputs vr_in[in_start[g] ..+n_in[g]] from
   sig[src[...]] (Real: *fac + off); outputs vr_out[out_start[g] ..+n_out[g]] to sig[out_off[g] ..] */
static int write_unit(int u, void** comp, void** fn, const long* n_in, const long* in_start,
                      const unsigned* vr_in, const long* src, const double* fac, const double* off,
                      const double* sig, double* dbuf, int* ibuf, int* fail_fn) {
    for (int k = 0; k < 3; k++) {
        long g = u * 3 + k, n = n_in[g], s = in_start[g];
        if (!n) continue;
        int st;
        if (k == 0) {
            for (long j = 0; j < n; j++) dbuf[j] = sig[src[s + j]] * fac[s + j] + off[s + j];
            st = ((setr_t)fn[u * 7])(comp[u], vr_in + s, (size_t)n, dbuf);
        } else {
            for (long j = 0; j < n; j++) {
                double x = sig[src[s + j]];
                ibuf[j] = k == 1 ? (int)x : (x != 0.0);
            }
            st = ((seti_t)fn[u * 7 + k])(comp[u], vr_in + s, (size_t)n, ibuf);
        }
        if (st > 1) { *fail_fn = k; return st; }
    }
    return 0;
}

static int read_unit(int u, void** comp, void** fn, const long* n_out, const long* out_start,
                     const unsigned* vr_out, const long* out_off, double* sig, int* ibuf, int* fail_fn) {
    for (int k = 0; k < 3; k++) {
        long g = u * 3 + k, n = n_out[g], s = out_start[g];
        if (!n) continue;
        int st;
        if (k == 0) {
            st = ((getr_t)fn[u * 7 + 4])(comp[u], vr_out + s, (size_t)n, sig + out_off[g]);
        } else {
            st = ((geti_t)fn[u * 7 + 4 + k])(comp[u], vr_out + s, (size_t)n, ibuf);
            if (st <= 1) for (long j = 0; j < n; j++)
                sig[out_off[g] + j] = k == 1 ? (double)ibuf[j] : (ibuf[j] != 0);
        }
        if (st > 1) { *fail_fn = 4 + k; return st; }
    }
    return 0;
}

/* returns 0 done, 1 a call failed (fail_*), 2 a Real output is not finite; *done = steps completed */
/* mult[u]: the unit's step multiple k: it steps at n % k == 0 with k*h and publishes its
   outputs after master step n with (n + 1) % k == 0 */
int mm_steps(int n_units, const int* order, int gauss, const long* mult, void** comp, void** fn,
             const long* n_in, const long* in_start, const unsigned* vr_in, const long* src,
             const double* fac, const double* off,
             const long* n_out, const long* out_start, const unsigned* vr_out, const long* out_off,
             double* sig, long n_real, double* dbuf, int* ibuf,
             double t0, double h, long n0, long n_steps,
             long n_rec, const long* rec_idx, double* rec,
             long* done, int* fail_unit, int* fail_fn, int* fail_status) {
    for (long i = 0; i < n_steps; i++) {
        long n = n0 + i;
        double t = t0 + (double)n * h;
        int st;
        *done = i;
        if (gauss) {
            for (int q = 0; q < n_units; q++) {
                int u = order[q];
                long k = mult[u];
                if (n % k == 0) {
                    st = write_unit(u, comp, fn, n_in, in_start, vr_in, src, fac, off, sig, dbuf, ibuf, fail_fn);
                    if (st) { *fail_unit = u; *fail_status = st; return 1; }
                    st = ((step_t)fn[u * 7 + 3])(comp[u], t, (double)k * h, 1);
                    if (st > 1) { *fail_unit = u; *fail_fn = 3; *fail_status = st; return 1; }
                }
                if ((n + 1) % k == 0) {
                    st = read_unit(u, comp, fn, n_out, out_start, vr_out, out_off, sig, ibuf, fail_fn);
                    if (st) { *fail_unit = u; *fail_status = st; return 1; }
                }
            }
        } else {
            for (int q = 0; q < n_units; q++) {
                int u = order[q];
                if (n % mult[u]) continue;
                st = write_unit(u, comp, fn, n_in, in_start, vr_in, src, fac, off, sig, dbuf, ibuf, fail_fn);
                if (st) { *fail_unit = u; *fail_status = st; return 1; }
            }
            for (int q = 0; q < n_units; q++) {
                int u = order[q];
                if (n % mult[u]) continue;
                st = ((step_t)fn[u * 7 + 3])(comp[u], t, (double)mult[u] * h, 1);
                if (st > 1) { *fail_unit = u; *fail_fn = 3; *fail_status = st; return 1; }
            }
            for (int q = 0; q < n_units; q++) {
                int u = order[q];
                if ((n + 1) % mult[u]) continue;
                st = read_unit(u, comp, fn, n_out, out_start, vr_out, out_off, sig, ibuf, fail_fn);
                if (st) { *fail_unit = u; *fail_status = st; return 1; }
            }
        }
        for (long j = 0; j < n_real; j++) {
            double x = sig[j];
            if (!(x - x == 0.0)) { *done = i; return 2; }
        }
        double* row = rec + i * n_rec;
        for (long j = 0; j < n_rec; j++) row[j] = sig[rec_idx[j]];
    }
    *done = n_steps;
    return 0;
}
"""

_LIB = None
_WHY = None  # why the kernel is not available (after kernel() returned None)
_FN_NAMES = ("fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2DoStep",
             "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean")


def unavailable() -> str | None:
    """Why :func:`kernel` returns None (``MM_COSIM_NATIVE=0``, no C compiler, build failed), or None."""
    if os.environ.get("MM_COSIM_NATIVE", "1") == "0":
        return "MM_COSIM_NATIVE=0"
    return _WHY if _LIB is False else None


def kernel():
    """The compiled kernel (ctypes function), or None when it cannot be built here."""
    global _LIB, _WHY
    if os.environ.get("MM_COSIM_NATIVE", "1") == "0":
        return None
    if _LIB is not None:
        return _LIB or None
    try:
        lib = native_build.load(C_KERNEL, "mm_kernel", libs=())
    except BuildError as e:
        _LIB, _WHY = False, f"the native kernel is not available: {e}"
        return None
    fn = lib.mm_steps
    fn.restype = ctypes.c_int
    _LIB = fn
    return fn


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.c_void_p)


class NativeStepper:
    """Runs the loop of ``ex`` (an initialized :class:`~.master.Execution`) in C."""

    BATCH = 256

    def __init__(self, ex, fn, gauss: bool):
        self.ex, self.fn = ex, fn
        units = ex.units
        self.index = {u.name: i for i, u in enumerate(units)}
        seq = ex.order if gauss else [u.name for u in units]
        self.order = np.array([self.index[n] for n in seq], dtype=np.intc)
        self.gauss = int(gauss)
        comps, fns = [], []
        n_in, in_start, n_out, out_start, out_off = [], [], [], [], []
        vr_in, src, fac, off, vr_out = [], [], [], [], []
        biggest = 1
        for u in units:
            c, f = u.participant.native_handles()
            comps.append(c)
            fns += [f[n] for n in _FN_NAMES]
            for typ in ("Real", "Integer", "Boolean"):
                g = u.plan.input_group(typ)
                in_start.append(len(vr_in))
                n_in.append(0 if g is None else len(g.value_references))
                if g is not None:
                    vr_in += list(g.value_references)
                    src += list(g.src)
                    fac += list(g.factor)
                    off += list(g.offset)
                    biggest = max(biggest, len(g.value_references))
            for typ in ("Real", "Integer", "Boolean"):
                g = u.plan.output_group(typ)
                out_start.append(len(vr_out))
                n_out.append(0 if g is None else len(g.value_references))
                out_off.append(0 if g is None else g.start)
                if g is not None:
                    vr_out += list(g.value_references)
                    biggest = max(biggest, len(g.value_references))
        L = np.int_ if np.dtype(np.int_).itemsize == ctypes.sizeof(ctypes.c_long) else np.int64
        self.arrays = {
            "comp": (ctypes.c_void_p * len(comps))(*comps),
            "fn": (ctypes.c_void_p * len(fns))(*fns),
            "n_in": np.array(n_in, dtype=L), "in_start": np.array(in_start, dtype=L),
            "vr_in": np.array(vr_in or [0], dtype=np.uintc), "src": np.array(src or [0], dtype=L),
            "fac": np.array(fac or [1.0]), "off": np.array(off or [0.0]),
            "n_out": np.array(n_out, dtype=L), "out_start": np.array(out_start, dtype=L),
            "vr_out": np.array(vr_out or [0], dtype=np.uintc), "out_off": np.array(out_off, dtype=L),
            "dbuf": np.zeros(biggest), "ibuf": np.zeros(biggest, dtype=np.intc),
            "rec_idx": np.array(ex.plan.record_index or [0], dtype=L),
            "mult": np.array([u.step_multiple for u in units], dtype=L),
        }
        self.n_real = sum(len(g.value_references) for u in units for g in u.plan.outputs if g.type == "Real")
        self.n_rec = len(ex.plan.record_index)
        self.rows = np.zeros((self.BATCH, self.n_rec))
        self._done = ctypes.c_long(0)
        self._fu, self._ff, self._fs = ctypes.c_int(0), ctypes.c_int(0), ctypes.c_int(0)

    def run(self, n0: int, n_steps: int) -> tuple[int, int]:
        """Step ``n0 .. n0+n_steps-1`` (at most BATCH); rows land in ``self.rows``.
        Returns (steps done, code: 0 ok, 1 call failed, 2 not finite)."""
        a, ex = self.arrays, self.ex
        code = self.fn(ctypes.c_int(len(ex.units)), _ptr(self.order), ctypes.c_int(self.gauss), _ptr(a["mult"]),
                       a["comp"], a["fn"],
                       _ptr(a["n_in"]), _ptr(a["in_start"]), _ptr(a["vr_in"]), _ptr(a["src"]), _ptr(a["fac"]),
                       _ptr(a["off"]), _ptr(a["n_out"]), _ptr(a["out_start"]), _ptr(a["vr_out"]),
                       _ptr(a["out_off"]), _ptr(ex.signals), ctypes.c_long(self.n_real), _ptr(a["dbuf"]),
                       _ptr(a["ibuf"]), ctypes.c_double(ex.t0), ctypes.c_double(ex.h), ctypes.c_long(n0),
                       ctypes.c_long(n_steps), ctypes.c_long(self.n_rec), _ptr(a["rec_idx"]),
                       _ptr(self.rows), ctypes.byref(self._done), ctypes.byref(self._fu), ctypes.byref(self._ff),
                       ctypes.byref(self._fs))
        return self._done.value, code

    def failure(self, n: int):
        """The error of the failed call at master step ``n`` (raised by the unit's own check)."""
        u = self.ex.units[self._fu.value]
        u.participant.raise_status(_FN_NAMES[self._ff.value], self._fs.value, self.ex.t0 + n * self.ex.h)
        raise AssertionError("unreachable: a failed FMI call passed its check")
