"""C kernels of the control laws and trajectories (compiled once, cached; ctypes).

One C call per control step replaces the Python of a law's fast path; the kernels hold
no Python objects and allocate nothing (argument blocks of pointers, :class:`Ctx`, set up
once per law and refreshed only when a port array is rebound):

* ``mm_jplus_step``, ``mm_rm_target`` + ``mm_rm_finish`` (S3 J⁺ and resolved motion): the
  serial-arm FK and geometric Jacobian (the chain of fixed placements read from
  :class:`~mm_cosim.kinematics.fast.PinKinematics`, so the same model), the whole-body pose
  and J of the planar base, the SO(3) error, the warm damped-Newton IK steps, the damped
  solve of :func:`~mm_cosim.control.jplus.damped_solve` (Cholesky certificate of
  ``J Jᵀ - ε² I``, smallest eigenvalue by Jacobi rotations, Cholesky solve), the outputs;
* ``mm_bs_step`` (S2 backstepping + observer), ``mm_ct_step`` (S1 CTC / LPID / NPID),
  ``mm_dl_step`` (S4 double loop): the law's algebra on the Pinocchio terms of
  :class:`~mm_cosim.dynamics.FastTerms` (Pinocchio stays for M, n + g, J, J̇), the
  allocation with saturation and the observer / integrator update;
* ``mm_shape_sample``, ``mm_eight_sample``: the shape paths and the S2 eight.

The rare cases return a code and stay in Python (closed-form IK, the SO(3) error near π,
a singular system), so each law keeps one behaviour. The operations follow the Python fast
paths (same libm calls, ``pow`` where Python writes ``**``); sums may be ordered
differently, so results agree to rounding, not bit for bit.

``MM_COSIM_NATIVE_LAWS=0`` (or no C compiler) turns the kernels off: :func:`lib` returns
None and the laws use their Python fast paths. The kernels are compiled by
:mod:`mm_cosim.native_build` with ``-O2 -ffp-contract=off`` (no fused multiply-add) into
``<cache>/native``, keyed by a hash of the source. Kernel, fast path and numpy
reference agree to 1e-9 (tests/test_fastpath_s3.py, tests/test_fastpath_dyn.py).
"""
from __future__ import annotations

import ctypes
import threading

import numpy as np

from .. import native_build

C_SOURCE = r"""
#include <math.h>
#include <string.h>

#define NMAX 8

/* Python's float modulo (floored; sign of the divisor) */
static double pymod(double a, double m) {
    double r = fmod(a, m);
    if (r != 0.0) { if ((m < 0) != (r < 0)) r += m; }
    else r = copysign(0.0, m);
    return r;
}
static double wrap_pi(double a) { return pymod(a + M_PI, 2 * M_PI) - M_PI; }

/* chain: ch[0] = n; then n placements and the tool, 12 doubles each (R row-major, p). */
static void tf_mul(const double* A, const double* B, double* C) {
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 3; c++)
            C[r * 3 + c] = A[r * 3] * B[c] + A[r * 3 + 1] * B[3 + c] + A[r * 3 + 2] * B[6 + c];
        C[9 + r] = A[r * 3] * B[9] + A[r * 3 + 1] * B[10] + A[r * 3 + 2] * B[11] + A[9 + r];
    }
}

/* tool rotation R (9), position p (3) and, if J, the geometric Jacobian (6 x n, row-major) */
static void arm_fkj(const double* ch, const double* q, double* R, double* p, double* J) {
    int n = (int)ch[0];
    double F[12] = {1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0}, G[12], T[12];
    double z[NMAX][3], o[NMAX][3];
    for (int i = 0; i < n; i++) {
        tf_mul(F, ch + 1 + 12 * i, G);
        double c = cos(q[i]), s = sin(q[i]);
        for (int r = 0; r < 3; r++) {
            double a = G[r * 3], b = G[r * 3 + 1];
            G[r * 3] = c * a + s * b;
            G[r * 3 + 1] = -s * a + c * b;
        }
        memcpy(F, G, sizeof F);
        z[i][0] = F[2]; z[i][1] = F[5]; z[i][2] = F[8];
        o[i][0] = F[9]; o[i][1] = F[10]; o[i][2] = F[11];
    }
    tf_mul(F, ch + 1 + 12 * n, T);
    memcpy(R, T, 9 * sizeof(double));
    memcpy(p, T + 9, 3 * sizeof(double));
    if (!J) return;
    for (int i = 0; i < n; i++) {
        double dx = p[0] - o[i][0], dy = p[1] - o[i][1], dz = p[2] - o[i][2];
        J[0 * n + i] = z[i][1] * dz - z[i][2] * dy;
        J[1 * n + i] = z[i][2] * dx - z[i][0] * dz;
        J[2 * n + i] = z[i][0] * dy - z[i][1] * dx;
        J[3 * n + i] = z[i][0];
        J[4 * n + i] = z[i][1];
        J[5 * n + i] = z[i][2];
    }
}

/* whole body: geo = [L_v, d_1, d_v, mount_yaw]; eta = [x, y, psi, q]; J 6 x (3+n) or NULL */
static void wb_fkj(const double* ch, const double* geo, const double* eta, double* R, double* p, double* J) {
    int n = (int)ch[0], nc = 3 + n;
    double Ra[9], pa[3], Ja[6 * NMAX];
    arm_fkj(ch, eta + 3, Ra, pa, J ? Ja : 0);
    double cv = cos(eta[2]), sv = sin(eta[2]);
    double ca = cos(eta[2] + geo[3]), sa = sin(eta[2] + geo[3]);
    double ab[3] = {eta[0] + cv * geo[0], eta[1] + sv * geo[0], geo[2] + geo[1]};
    double Rab[9] = {ca, -sa, 0, sa, ca, 0, 0, 0, 1};
    for (int r = 0; r < 3; r++) {
        p[r] = ab[r] + Rab[r * 3] * pa[0] + Rab[r * 3 + 1] * pa[1] + Rab[r * 3 + 2] * pa[2];
        for (int c = 0; c < 3; c++)
            R[r * 3 + c] = Rab[r * 3] * Ra[c] + Rab[r * 3 + 1] * Ra[3 + c] + Rab[r * 3 + 2] * Ra[6 + c];
    }
    if (!J) return;
    memset(J, 0, 6 * nc * sizeof(double));
    J[0] = cv; J[nc] = sv;
    J[1] = -sv; J[nc + 1] = cv;
    J[2] = -(p[1] - eta[1]); J[nc + 2] = p[0] - eta[0];
    J[5 * nc + 2] = 1.0;
    for (int i = 0; i < n; i++)
        for (int r = 0; r < 3; r++) {
            J[r * nc + 3 + i] = Rab[r * 3] * Ja[i] + Rab[r * 3 + 1] * Ja[n + i] + Rab[r * 3 + 2] * Ja[2 * n + i];
            J[(3 + r) * nc + 3 + i] = Rab[r * 3] * Ja[3 * n + i] + Rab[r * 3 + 1] * Ja[4 * n + i]
                                      + Rab[r * 3 + 2] * Ja[5 * n + i];
        }
}

static void rpy_mat(double ro, double pi, double ya, double* M) {
    double cr = cos(ro), sr = sin(ro), cp = cos(pi), sp = sin(pi), cy = cos(ya), sy = sin(ya);
    M[0] = cy * cp; M[1] = cy * sp * sr - sy * cr; M[2] = cy * sp * cr + sy * sr;
    M[3] = sy * cp; M[4] = sy * sp * sr + cy * cr; M[5] = sy * sp * cr - cy * sr;
    M[6] = -sp;     M[7] = cp * sr;                M[8] = cp * cr;
}

/* rotation vector of Rd R^T (so3_error_scalar); -1 near pi (Python decides) */
static int so3_err(const double* a, const double* b, double* w) {
    double e00 = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    double e11 = a[3] * b[3] + a[4] * b[4] + a[5] * b[5];
    double e22 = a[6] * b[6] + a[7] * b[7] + a[8] * b[8];
    double e21 = a[6] * b[3] + a[7] * b[4] + a[8] * b[5];
    double e12 = a[3] * b[6] + a[4] * b[7] + a[5] * b[8];
    double e02 = a[0] * b[6] + a[1] * b[7] + a[2] * b[8];
    double e20 = a[6] * b[0] + a[7] * b[1] + a[8] * b[2];
    double e10 = a[3] * b[0] + a[4] * b[1] + a[5] * b[2];
    double e01 = a[0] * b[3] + a[1] * b[4] + a[2] * b[5];
    double c = 0.5 * (e00 + e11 + e22 - 1.0), f;
    if (c > 1.0 - 1e-8) f = 1.0 + (1.0 - c) / 3.0;
    else if (c > -0.99) { double th = acos(fmax(-1.0, fmin(1.0, c))); f = th / sin(th); }
    else return -1;
    w[0] = 0.5 * (e21 - e12) * f; w[1] = 0.5 * (e02 - e20) * f; w[2] = 0.5 * (e10 - e01) * f;
    return 0;
}

/* in-place Cholesky (lower) of the m x m matrix A; 0 ok, else the failing pivot (LAPACK potrf) */
static int chol(double* A, int m) {
    for (int j = 0; j < m; j++) {
        double d = A[j * m + j];
        for (int k = 0; k < j; k++) d -= A[j * m + k] * A[j * m + k];
        if (!(d > 0.0)) return j + 1;
        d = sqrt(d);
        A[j * m + j] = d;
        for (int i = j + 1; i < m; i++) {
            double s = A[i * m + j];
            for (int k = 0; k < j; k++) s -= A[i * m + k] * A[j * m + k];
            A[i * m + j] = s / d;
        }
    }
    return 0;
}

static double min_eig(const double* A0, int m) {  /* cyclic Jacobi, symmetric m x m */
    double A[36];
    memcpy(A, A0, m * m * sizeof(double));
    for (int sweep = 0; sweep < 60; sweep++) {
        double off = 0.0, dia = 0.0;
        for (int i = 0; i < m; i++) {
            dia += A[i * m + i] * A[i * m + i];
            for (int j = i + 1; j < m; j++) off += A[i * m + j] * A[i * m + j];
        }
        if (off <= 1e-32 * dia || off == 0.0) break;
        for (int p = 0; p < m; p++)
            for (int q = p + 1; q < m; q++) {
                double apq = A[p * m + q];
                if (apq == 0.0) continue;
                double theta = (A[q * m + q] - A[p * m + p]) / (2.0 * apq);
                double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < m; k++) {
                    double akp = A[k * m + p], akq = A[k * m + q];
                    A[k * m + p] = c * akp - s * akq;
                    A[k * m + q] = s * akp + c * akq;
                }
                for (int k = 0; k < m; k++) {
                    double apk = A[p * m + k], aqk = A[q * m + k];
                    A[p * m + k] = c * apk - s * aqk;
                    A[q * m + k] = s * apk + c * aqk;
                }
            }
    }
    double w = A[0];
    for (int i = 1; i < m; i++) if (A[i * m + i] < w) w = A[i * m + i];
    return w;
}

/* x = J^+_lambda b (damped_solve), J 6 x nc row-major; 0 ok, 1 singular (Python decides) */
static int dsolve(const double* J, int nc, const double* b, double eps, double lam_max, double* x, double* lam) {
    double A[36], L[36], y[6];
    for (int i = 0; i < 6; i++)
        for (int j = 0; j <= i; j++) {
            double s = 0.0;
            for (int k = 0; k < nc; k++) s += J[i * nc + k] * J[j * nc + k];
            A[i * 6 + j] = A[j * 6 + i] = s;
        }
    memcpy(L, A, sizeof L);
    for (int i = 0; i < 6; i++) L[i * 6 + i] -= eps * eps;
    double lam2 = 0.0;
    if (chol(L, 6)) {
        double w = min_eig(A, 6);
        double smin = sqrt(w > 0.0 ? w : 0.0);
        lam2 = smin < eps ? lam_max * lam_max * (1.0 - (smin / eps) * (smin / eps)) : 0.0;
        if (lam2 > 0.0) for (int i = 0; i < 6; i++) A[i * 6 + i] += lam2;
    }
    memcpy(L, A, sizeof L);
    if (chol(L, 6)) return 1;
    for (int i = 0; i < 6; i++) {      /* L y = b, then L^T y = y */
        double s = b[i];
        for (int k = 0; k < i; k++) s -= L[i * 6 + k] * y[k];
        y[i] = s / L[i * 6 + i];
    }
    for (int i = 5; i >= 0; i--) {
        double s = y[i];
        for (int k = i + 1; k < 6; k++) s -= L[k * 6 + i] * y[k];
        y[i] = s / L[i * 6 + i];
    }
    for (int k = 0; k < nc; k++) {
        double s = 0.0;
        for (int i = 0; i < 6; i++) s += y[i] * J[i * nc + k];
        x[k] = s;
    }
    *lam = sqrt(lam2);
    return 0;
}

/* solve the n x n system A x = b by LU with partial pivoting (LAPACK gesv); 1 if singular */
static int lu_solve(const double* A0, const double* b0, int n, double* x) {
    double A[NMAX * NMAX], b[NMAX];
    memcpy(A, A0, n * n * sizeof(double));
    memcpy(b, b0, n * sizeof(double));
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++) if (fabs(A[i * n + k]) > fabs(A[p * n + k])) p = i;
        if (A[p * n + k] == 0.0) return 1;
        if (p != k) {
            for (int j = 0; j < n; j++) { double t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t; }
            double t = b[k]; b[k] = b[p]; b[p] = t;
        }
        for (int i = k + 1; i < n; i++) {
            double f = A[i * n + k] / A[k * n + k];
            for (int j = k + 1; j < n; j++) A[i * n + j] -= f * A[k * n + j];
            b[i] -= f * b[k];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (int j = i + 1; j < n; j++) s -= A[i * n + j] * x[j];
        x[i] = s / A[i * n + i];
    }
    return 0;
}

/* ---------------------------------------------------------------- J+ law
   c: 0 chain, 1 prm [L_v d_1 d_v mount_yaw k eps lam_max], 2 pose_d, 3 vel_d, 4 eta,
      5 xi (3+n), 6 wheel (4), 7 joint (n), 8 dist (1), 9 B (4x3), 10 wk [p 3, lam 1, R 9, J 6(3+n)]
   returns 0 done, 1 the SO(3) error is near pi or the damped system singular (Python decides) */
int mm_jplus_step(void** c) {
    const double* ch = c[0]; const double* prm = c[1];
    const double* pd = c[2]; const double* vd = c[3]; const double* eta = c[4];
    double* xi = c[5]; double* wh = c[6]; double* jo = c[7]; double* dist = c[8];
    const double* B = c[9]; double* wk = c[10];
    int n = (int)ch[0], nc = 3 + n;
    double *p = wk, *R = wk + 4, *J = wk + 13;
    wb_fkj(ch, prm, eta, R, p, J);
    double Rd[9], w[3], b[6], x[3 + NMAX], lam;
    rpy_mat(pd[3], pd[4], pd[5], Rd);
    if (so3_err(Rd, R, w)) return 1;
    double k = prm[4];
    b[0] = vd[0] + k * (pd[0] - p[0]); b[1] = vd[1] + k * (pd[1] - p[1]); b[2] = vd[2] + k * (pd[2] - p[2]);
    b[3] = vd[3] + k * w[0]; b[4] = vd[4] + k * w[1]; b[5] = vd[5] + k * w[2];
    if (dsolve(J, nc, b, prm[5], prm[6], x, &lam)) return 1;
    wk[3] = lam;
    for (int i = 0; i < nc; i++) xi[i] = x[i];
    for (int i = 0; i < n; i++) jo[i] = x[3 + i];
    for (int r = 0; r < 4; r++) wh[r] = B[r * 3] * x[0] + B[r * 3 + 1] * x[1] + B[r * 3 + 2] * x[2];
    dist[0] = hypot(p[0] - eta[0], p[1] - eta[1]);
    return 0;
}

/* ---------------------------------------------------------------- resolved-motion law
   c: 0 chain, 1 prm [L_v d_1 d_v mount_yaw R_min lam eps lam_max max_branch_step V_REST lo(n) hi(n)],
      2 st [pv 2, th, qd n, qd_dot n, moved], 3 pose_d, 4 vel_d, 5 eta, 6 xi (3+n), 7 wheel (4),
      8 joint (n), 9 eta_d (3+n), 10 dist (1), 11 B (4x3),
      12 wk [last 6 (pvx pvy th pvdx pvdy th_dot), Rt 9, pt 3, v 6, J 6n]               */
#define WK_RT 6
#define WK_PT 15
#define WK_V 18
#define WK_J 24

/* heading, arm target and the warm Newton IK. Returns 0: IK accepted (J in wk), 4: accepted
   outside the joint limits (Python counts it), 1: Python solves the IK (closed form), 2: not
   started (Python: cold closed form). */
int mm_rm_target(void** c, double h, int heading, int started) {
    const double* ch = c[0]; const double* prm = c[1]; double* st = c[2];
    const double* pd = c[3]; const double* vd = c[4]; double* wk = c[12];
    int n = (int)ch[0];
    double L = prm[0], d1 = prm[1], dv = prm[2], my = prm[3], Rm = prm[4];
    double pdx = pd[0], pdy = pd[1], pdz = pd[2], vdx = vd[0], vdy = vd[1], vdz = vd[2];
    double pvx, pvy, th, pvdx, pvdy, th_dot;
    if (heading == 0) {
        double lx = pdx - st[0], ly = pdy - st[1], ux, uy;
        double dd = sqrt(lx * lx + ly * ly);
        if (dd > 1e-9) { ux = lx / dd; uy = ly / dd; } else { ux = cos(st[2]); uy = sin(st[2]); }
        th = st[2] + (pymod(atan2(uy, ux) - st[2] + M_PI, 2 * M_PI) - M_PI);
        double a = vdx * ux + vdy * uy;
        pvx = pdx - Rm * ux; pvy = pdy - Rm * uy; pvdx = a * ux; pvdy = a * uy;
        th_dot = (-vdx * uy + vdy * ux) / Rm;
    } else {
        double th0 = st[2];
        th = th0; th_dot = 0.0;
        if (hypot(vdx, vdy) >= prm[9]) {
            double cand = atan2(vdy, vdx);
            double dth = pymod(cand - th0 + M_PI, 2 * M_PI) - M_PI;
            int moved = st[3 + 2 * n] != 0.0;
            if (moved && fabs(dth) > 0.5 * M_PI) dth = pymod(dth + 2 * M_PI, 2 * M_PI) - M_PI;
            th = th0 + dth;
            th_dot = (moved && h > 0) ? dth / h : 0.0;
            st[3 + 2 * n] = 1.0;
        }
        double cc = cos(th), ss = sin(th);
        pvx = pdx - Rm * cc; pvy = pdy - Rm * ss;
        pvdx = vdx + Rm * th_dot * ss; pvdy = vdy - Rm * th_dot * cc;
    }
    st[0] = pvx; st[1] = pvy; st[2] = th;
    wk[0] = pvx; wk[1] = pvy; wk[2] = th; wk[3] = pvdx; wk[4] = pvdy; wk[5] = th_dot;
    double cv = cos(th), sv = sin(th);
    double abx = pvx + cv * L, aby = pvy + sv * L, abz = dv + d1;
    double ca = cos(th + my), sa = sin(th + my);
    double Rd[9];
    rpy_mat(pd[3], pd[4], pd[5], Rd);
    double* Rt = wk + WK_RT; double* pt = wk + WK_PT; double* v = wk + WK_V;
    for (int j = 0; j < 3; j++) {
        Rt[j] = ca * Rd[j] + sa * Rd[3 + j];
        Rt[3 + j] = -sa * Rd[j] + ca * Rd[3 + j];
        Rt[6 + j] = Rd[6 + j];
    }
    double dx = pdx - abx, dy = pdy - aby, dz = pdz - abz;
    pt[0] = ca * dx + sa * dy; pt[1] = -sa * dx + ca * dy; pt[2] = dz;
    double rx = abx - pvx, ry = aby - pvy;
    double pabx = pvdx - th_dot * ry, paby = pvdy + th_dot * rx;
    double ax = vdx - pabx + th_dot * dy, ay = vdy - paby - th_dot * dx;
    v[0] = ca * ax + sa * ay; v[1] = -sa * ax + ca * ay; v[2] = vdz;
    v[3] = ca * vd[3] + sa * vd[4]; v[4] = -sa * vd[3] + ca * vd[4]; v[5] = vd[5] - th_dot;
    if (!started) return 2;
    /* warm Newton steps from the previous q (ArmKinematics.ik_warm_fast) */
    double* qd = st + 3; double* J = wk + WK_J;
    double q[NMAX], R[9], p[3], e[6], x[NMAX], ee = INFINITY;
    for (int i = 0; i < n; i++) q[i] = qd[i];
    for (int it = 0; it < 4; it++) {
        arm_fkj(ch, q, R, p, J);
        e[0] = pt[0] - p[0]; e[1] = pt[1] - p[1]; e[2] = pt[2] - p[2];
        if (so3_err(Rt, R, e + 3)) return 1;
        ee = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3] + e[4] * e[4] + e[5] * e[5];
        if (ee < 1e-20) break;
        if (n != 6 || lu_solve(J, e, 6, x)) break;
        for (int i = 0; i < n; i++) q[i] = q[i] + x[i];
    }
    if (!(ee < 1e-20)) return 1;
    int inside = 1;
    for (int i = 0; i < n; i++) {
        if (fabs(q[i] - qd[i]) > prm[8]) return 1;
        inside = inside && prm[10 + i] <= q[i] && q[i] <= prm[10 + n + i];
    }
    for (int i = 0; i < n; i++) qd[i] = q[i];
    return inside ? 0 : 4;
}

/* the rest of the step: J at qd (unless have_j), qd_dot = J^+ v (unless have_qdot), xi, the
   outputs. Returns 0, or 1 when the damped system is singular (Python solves, have_qdot = 1). */
int mm_rm_finish(void** c, int have_j, int have_qdot) {
    const double* ch = c[0]; const double* prm = c[1]; double* st = c[2];
    const double* eta = c[5]; double* xi = c[6]; double* wh = c[7]; double* jo = c[8];
    double* eta_d = c[9]; double* dist = c[10]; const double* B = c[11]; double* wk = c[12];
    int n = (int)ch[0];
    double* qd = st + 3; double* qdd = st + 3 + n; double* J = wk + WK_J;
    double R[9], p[3], lam_used;
    if (!have_j) arm_fkj(ch, qd, R, p, J);
    if (!have_qdot && dsolve(J, n, wk + WK_V, prm[6], prm[7], qdd, &lam_used)) return 1;
    double lam = prm[5];
    double pvx = wk[0], pvy = wk[1], th = wk[2], pvdx = wk[3], pvdy = wk[4], th_dot = wk[5];
    double psi = eta[2];
    double bx = pvdx + lam * (pvx - eta[0]), by = pvdy + lam * (pvy - eta[1]);
    double epsi = pymod(th - psi + M_PI, 2 * M_PI) - M_PI;
    double cc = cos(psi), ss = sin(psi);
    xi[0] = cc * bx + ss * by; xi[1] = -ss * bx + cc * by; xi[2] = th_dot + lam * epsi;
    for (int i = 0; i < n; i++) { xi[3 + i] = qdd[i] + lam * (qd[i] - eta[3 + i]); jo[i] = xi[3 + i]; }
    for (int r = 0; r < 4; r++) wh[r] = B[r * 3] * xi[0] + B[r * 3 + 1] * xi[1] + B[r * 3 + 2] * xi[2];
    eta_d[0] = pvx; eta_d[1] = pvy; eta_d[2] = th;
    for (int i = 0; i < n; i++) eta_d[3 + i] = qd[i];
    wb_fkj(ch, prm, eta, R, p, 0);
    dist[0] = hypot(p[0] - eta[0], p[1] - eta[1]);
    return 0;
}

/* ---------------------------------------------------------------- S2 backstepping (+ observer)
   c: 0 G (7 x nv: J, Jd position rows, qd), 1 M (nv x nv), 2 hv = n + g (nv),
      3 prm [K1 K2 K3 tau_wheel_max use_e2 nv], 4 x_d, 5 v_d, 6 a_d, 7 mu (3 each used),
      8 obs [have, x3 (nv), M_prev (nv x nv)], 9 Bt_pinv (4x3), 10 Bt (3x4), 11 joint limits (nv-3),
      12 wheel (4), 13 joint (nv-3). BacksteppingLaw.sigma_list + the allocation + applied_list in
   one call. Returns 0, 1 when J J^T is singular, 2 when M_hat is not positive definite (nothing
   written: Python decides). */
static double clampd(double x, double l) { return x > l ? l : (x < -l ? -l : x); }

/* P = G_6 G^T (rows 0-5 of G times all 7 rows), G = [J; J-dot; qd^T] (7 x nv, row-major) */
static void gram67(const double* G, int nv, double P[6][7]) {
    for (int i = 0; i < 6; i++)
        for (int j = 0; j < 7; j++) {
            double s = 0.0;
            for (int k = 0; k < nv; k++) s += G[i * nv + k] * G[j * nv + k];
            P[i][j] = s;
        }
}

/* The inverse of the upper-left 3 x 3 block of P (J J^T) by cofactors; 1 when it is singular. */
static int inv3(double P[6][7], double I[3][3]) {
    double a = P[0][0], b = P[0][1], cc = P[0][2], d = P[1][0], e = P[1][1], f = P[1][2];
    double g = P[2][0], hh = P[2][1], k = P[2][2];
    double A = e * k - f * hh, B = f * g - d * k, C = d * hh - e * g;
    double det = a * A + b * B + cc * C;
    if (det == 0.0) return 1;
    double q = 1.0 / det;
    I[0][0] = A * q; I[0][1] = (cc * hh - b * k) * q; I[0][2] = (b * f - cc * e) * q;
    I[1][0] = B * q; I[1][1] = (a * k - cc * g) * q; I[1][2] = (cc * d - a * f) * q;
    I[2][0] = C * q; I[2][1] = (b * g - a * hh) * q; I[2][2] = (a * e - b * d) * q;
    return 0;
}

int mm_bs_step(void** c, double h) {
    const double* G = c[0]; const double* M = c[1]; const double* hv = c[2]; const double* prm = c[3];
    const double* xd = c[4]; const double* vd = c[5]; const double* ad = c[6]; const double* mu = c[7];
    double* obs = c[8]; const double* Btp = c[9]; const double* Bt = c[10]; const double* lj = c[11];
    double* wh = c[12]; double* jo = c[13];
    double K1 = prm[0], K2 = prm[1], K3 = prm[2], lw = prm[3];
    int use_e2 = prm[4] != 0.0, nv = (int)prm[5], na = nv - 3;
    if (nv > 3 + NMAX) return 2;
    double P[6][7];
    gram67(G, nv, P);
    double I[3][3];
    if (inv3(P, I)) return 1;
    double i00 = I[0][0], i01 = I[0][1], i02 = I[0][2];
    double i10 = I[1][0], i11 = I[1][1], i12 = I[1][2];
    double i20 = I[2][0], i21 = I[2][1], i22 = I[2][2];
    double e10 = xd[0] - mu[0], e11 = xd[1] - mu[1], e12 = xd[2] - mu[2];
    double w0 = vd[0] + K1 * e10, w1 = vd[1] + K1 * e11, w2 = vd[2] + K1 * e12;
    double y0 = i00 * w0 + i01 * w1 + i02 * w2;
    double y1 = i10 * w0 + i11 * w1 + i12 * w2;
    double y2 = i20 * w0 + i21 * w1 + i22 * w2;
    double b0 = ad[0] + K1 * (vd[0] - P[0][6]) - ((P[3][0] + P[0][3]) * y0 + (P[3][1] + P[0][4]) * y1 + (P[3][2] + P[0][5]) * y2);
    double b1 = ad[1] + K1 * (vd[1] - P[1][6]) - ((P[4][0] + P[1][3]) * y0 + (P[4][1] + P[1][4]) * y1 + (P[4][2] + P[1][5]) * y2);
    double b2 = ad[2] + K1 * (vd[2] - P[2][6]) - ((P[5][0] + P[2][3]) * y0 + (P[5][1] + P[2][4]) * y1 + (P[5][2] + P[2][5]) * y2);
    double z0 = i00 * b0 + i01 * b1 + i02 * b2 + K2 * y0 + e10;
    double z1 = i10 * b0 + i11 * b1 + i12 * b2 + K2 * y1 + e11;
    double z2 = i20 * b0 + i21 * b1 + i22 * b2 + K2 * y2 + e12;
    double X0[3 + NMAX], X1[3 + NMAX], sig[3 + NMAX], Mqd[3 + NMAX], Mpq[3 + NMAX], Me2[3 + NMAX];
    const double* qd = G + 6 * nv;
    for (int j = 0; j < nv; j++) {
        X0[j] = z0 * G[j] + z1 * G[nv + j] + z2 * G[2 * nv + j] + y0 * G[3 * nv + j] + y1 * G[4 * nv + j]
                + y2 * G[5 * nv + j] + (-K2) * qd[j];
        X1[j] = y0 * G[j] + y1 * G[nv + j] + y2 * G[2 * nv + j] - qd[j];
    }
    int have_obs = K3 > 0.0;
    if (!have_obs) {
        for (int i = 0; i < nv; i++) {
            double s = 0.0;
            for (int j = 0; j < nv; j++) s += M[i * nv + j] * X0[j];
            sig[i] = s + hv[i];
        }
    } else {
        double* x3 = obs + 1; double* Mprev = obs + 1 + nv;
        for (int kk = 0; kk < nv; kk++) {
            double s = 0.0, t = 0.0;
            for (int j = 0; j < nv; j++) { s += X0[j] * M[j * nv + kk]; t += qd[j] * M[j * nv + kk]; }
            sig[kk] = s;
            Mqd[kk] = t;
        }
        if (use_e2) {  /* M^-1 e2 by Cholesky (before anything is written) */
            double L[(3 + NMAX) * (3 + NMAX)];
            memcpy(L, M, nv * nv * sizeof(double));
            if (chol(L, nv)) return 2;
            for (int i = 0; i < nv; i++) {
                double s = X1[i];
                for (int kk = 0; kk < i; kk++) s -= L[i * nv + kk] * Me2[kk];
                Me2[i] = s / L[i * nv + i];
            }
            for (int i = nv - 1; i >= 0; i--) {
                double s = Me2[i];
                for (int kk = i + 1; kk < nv; kk++) s -= L[kk * nv + i] * Me2[kk];
                Me2[i] = s / L[i * nv + i];
            }
        }
        if (obs[0] == 0.0) {
            for (int i = 0; i < nv; i++) { x3[i] = -K3 * Mqd[i]; Mpq[i] = Mqd[i]; }
            obs[0] = 1.0;
        } else {
            for (int i = 0; i < nv; i++) {
                double s = 0.0;
                for (int j = 0; j < nv; j++) s += Mprev[i * nv + j] * qd[j];
                Mpq[i] = s;
            }
        }
        double tau[3 + NMAX];
        for (int i = 0; i < nv; i++) {
            tau[i] = x3[i] + K3 * Mqd[i];
            sig[i] = sig[i] + hv[i] - tau[i];
        }
        double tw[4], app[3 + NMAX];
        for (int r = 0; r < 4; r++) tw[r] = clampd(Btp[r * 3] * sig[0] + Btp[r * 3 + 1] * sig[1] + Btp[r * 3 + 2] * sig[2], lw);
        for (int r = 0; r < 3; r++) app[r] = Bt[r * 4] * tw[0] + Bt[r * 4 + 1] * tw[1] + Bt[r * 4 + 2] * tw[2] + Bt[r * 4 + 3] * tw[3];
        for (int i = 0; i < na; i++) app[3 + i] = clampd(sig[3 + i], lj[i]);
        double hK3 = h * K3;
        for (int i = 0; i < nv; i++) {
            double r = use_e2 ? app[i] - hv[i] + tau[i] + Me2[i] : app[i] - hv[i] + tau[i];
            x3[i] = x3[i] - hK3 * r - K3 * (Mqd[i] - Mpq[i]);
        }
        memcpy(Mprev, M, nv * nv * sizeof(double));
        for (int r = 0; r < 4; r++) wh[r] = tw[r];
        for (int i = 0; i < na; i++) jo[i] = app[3 + i];
        return 0;
    }
    for (int r = 0; r < 4; r++) wh[r] = clampd(Btp[r * 3] * sig[0] + Btp[r * 3 + 1] * sig[1] + Btp[r * 3 + 2] * sig[2], lw);
    for (int i = 0; i < na; i++) jo[i] = clampd(sig[3 + i], lj[i]);
    return 0;
}

/* ---------------------------------------------------------------- S1 computed-torque laws
   ComputedTorqueBase.sigma_list with the NPID/LPID accel (mode 0) or the CTC accel (mode 1),
   then the allocation. c: 0 G (7 x nv), 1 M, 2 hv, 3 prm [mode Gamma Kc gamma Ko k_null
   tau_wheel_max nv], 4 x_d, 5 v_d, 6 a_d, 7 mu, 8 integ [int_e 3, int_chi 3], 9 Bt_pinv (4x3),
   10 -, 11 joint limits, 12 wheel (4), 13 joint. Returns 0, 1 when J J^T is singular (nothing
   changed: Python decides). */
int mm_ct_step(void** c, double h) {
    const double* G = c[0]; const double* M = c[1]; const double* hv = c[2]; const double* prm = c[3];
    const double* xd = c[4]; const double* vd = c[5]; const double* ad = c[6]; const double* mu = c[7];
    double* ig = c[8]; const double* Btp = c[9]; const double* lj = c[11];
    double* wh = c[12]; double* jo = c[13];
    int mode = (int)prm[0], nv = (int)prm[7], na = nv - 3;
    double Gm = prm[1], Kc = prm[2], gam = prm[3], Ko = prm[4], kn = prm[5], lw = prm[6];
    if (nv > 3 + NMAX) return 1;
    double P[6][7];
    gram67(G, nv, P);
    double I[3][3];
    if (inv3(P, I)) return 1;  /* before the integrators move: a singular step changes nothing */
    double Jqd[3] = {P[0][6], P[1][6], P[2][6]}, acc[3];
    if (mode == 1) {
        double G_2 = 2 * Gm, G2 = pow(Gm, 2);
        for (int i = 0; i < 3; i++) acc[i] = ad[i] + G_2 * (vd[i] - Jqd[i]) + G2 * (xd[i] - mu[i]);
    } else {
        double G2 = Gm * Gm, G_2 = 2 * Gm;
        for (int i = 0; i < 3; i++) {
            double ei = xd[i] - mu[i], ed = vd[i] - Jqd[i];
            double chi = ed + G_2 * ei + G2 * ig[i];
            double sp = pow(fabs(chi), gam) * (chi > 0 ? 1.0 : (chi < 0 ? -1.0 : 0.0));
            acc[i] = ad[i] + G_2 * ed + G2 * ei + Kc * sp + Ko * ig[3 + i];
            ig[i] += ei * h;
            ig[3 + i] += chi * h;
        }
    }
    double r0 = acc[0] - P[3][6] + kn * Jqd[0], r1 = acc[1] - P[4][6] + kn * Jqd[1], r2 = acc[2] - P[5][6] + kn * Jqd[2];
    double i00 = I[0][0], i01 = I[0][1], i02 = I[0][2];
    double i10 = I[1][0], i11 = I[1][1], i12 = I[1][2];
    double i20 = I[2][0], i21 = I[2][1], i22 = I[2][2];
    double y0 = i00 * r0 + i01 * r1 + i02 * r2, y1 = i10 * r0 + i11 * r1 + i12 * r2, y2 = i20 * r0 + i21 * r1 + i22 * r2;
    double X[3 + NMAX], sig[3 + NMAX];
    const double* qd = G + 6 * nv;
    for (int j = 0; j < nv; j++) X[j] = y0 * G[j] + y1 * G[nv + j] + y2 * G[2 * nv + j] + (-kn) * qd[j];
    for (int i = 0; i < nv; i++) {
        double s = 0.0;
        for (int j = 0; j < nv; j++) s += M[i * nv + j] * X[j];
        sig[i] = s + hv[i];
    }
    for (int r = 0; r < 4; r++) wh[r] = clampd(Btp[r * 3] * sig[0] + Btp[r * 3 + 1] * sig[1] + Btp[r * 3 + 2] * sig[2], lw);
    for (int i = 0; i < na; i++) jo[i] = clampd(sig[3 + i], lj[i]);
    return 0;
}

/* ---------------------------------------------------------------- S4 double loop
   DoubleLoopLaw.sigma + allocation + observe. c: 0 J (6 x nv), 1 Jd, 2 M (nv x nv), 3 ng (nv),
   4 p (3), 5 R (9), 6 prm [K1 K2 K3 inertia_floor tau_wheel_max nv], 7 pose_d, 8 vel_d, 9 acc_d,
   10 xi, 11 st [have, z (nv), M_prev (nv^2), xi_prev (nv), d_hat (nv), e1 (6), e2 (nv)],
   12 Bt_pinv (4x3), 13 Bt (3x4), 14 joint limits (nv-3), 15 wheel, 16 joint, 17 dist_est (nv),
   18 e1_norm (1). Returns 0; 1 (nothing changed: Python decides) when the SO(3) error is near
   pi or J J^T is not positive definite. */
int mm_dl_step(void** c, double h) {
    const double* J = c[0]; const double* Jd = c[1]; const double* M0 = c[2]; const double* ng = c[3];
    const double* p = c[4]; const double* R = c[5]; const double* prm = c[6];
    const double* pd = c[7]; const double* vd = c[8]; const double* ad = c[9]; const double* xi = c[10];
    double* st = c[11]; const double* Btp = c[12]; const double* Bt = c[13]; const double* lj = c[14];
    double* wh = c[15]; double* jo = c[16]; double* de = c[17]; double* en = c[18];
    double K1 = prm[0], K2 = prm[1], K3 = prm[2], fl = prm[3], lw = prm[4];
    int nv = (int)prm[5], na = nv - 3;
    if (nv > 3 + NMAX) return 1;
    double Rd[9], e1[6], A[36], L[36], r1[6], y[6], b[6], t6[6];
    double JTy[3 + NMAX], JdTy[3 + NMAX], v[3 + NMAX], M[(3 + NMAX) * (3 + NMAX)];
    rpy_mat(pd[3], pd[4], pd[5], Rd);
    e1[0] = pd[0] - p[0]; e1[1] = pd[1] - p[1]; e1[2] = pd[2] - p[2];
    if (so3_err(Rd, R, e1 + 3)) return 1;
    for (int i = 0; i < 6; i++)
        for (int j = 0; j <= i; j++) {
            double s = 0.0;
            for (int k = 0; k < nv; k++) s += J[i * nv + k] * J[j * nv + k];
            A[i * 6 + j] = A[j * 6 + i] = s;
        }
    memcpy(L, A, sizeof L);
    if (chol(L, 6)) return 1;
#define CHOLSOLVE(rhs, out) do { \
        for (int i_ = 0; i_ < 6; i_++) { double s_ = rhs[i_]; \
            for (int k_ = 0; k_ < i_; k_++) s_ -= L[i_ * 6 + k_] * out[k_]; out[i_] = s_ / L[i_ * 6 + i_]; } \
        for (int i_ = 5; i_ >= 0; i_--) { double s_ = out[i_]; \
            for (int k_ = i_ + 1; k_ < 6; k_++) s_ -= L[k_ * 6 + i_] * out[k_]; out[i_] = s_ / L[i_ * 6 + i_]; } \
    } while (0)
    for (int i = 0; i < 6; i++) r1[i] = vd[i] + K1 * e1[i];
    CHOLSOLVE(r1, y);
    for (int k = 0; k < nv; k++) {
        double s = 0.0, t = 0.0;
        for (int i = 0; i < 6; i++) { s += J[i * nv + k] * y[i]; t += Jd[i * nv + k] * y[i]; }
        JTy[k] = s; JdTy[k] = t;
    }
    for (int i = 0; i < 6; i++) {
        double jx = 0.0, a1 = 0.0, a2 = 0.0;
        for (int k = 0; k < nv; k++) {
            jx += J[i * nv + k] * xi[k];
            a1 += Jd[i * nv + k] * JTy[k];
            a2 += J[i * nv + k] * JdTy[k];
        }
        b[i] = ad[i] + K1 * (vd[i] - jx) - (a1 + a2);
    }
    CHOLSOLVE(b, t6);
    double* z = st + 1; double* Mp = st + 1 + nv; double* xp = st + 1 + nv + nv * nv;
    double* dh = xp + nv; double* se1 = dh + nv; double* se2 = se1 + 6;
    memcpy(M, M0, nv * nv * sizeof(double));
    for (int i = 3; i < nv; i++) { double m = M[i * nv + i]; double add = fl - m; M[i * nv + i] = m + (add > 0.0 ? add : 0.0); }
    for (int k = 0; k < nv; k++) {
        double s = 0.0, je = 0.0;
        for (int i = 0; i < 6; i++) { s += J[i * nv + k] * t6[i]; je += J[i * nv + k] * e1[i]; }
        double e2 = JTy[k] - xi[k];
        se2[k] = e2;
        v[k] = (s + JdTy[k]) + K2 * e2 + je;
    }
    if (st[0] == 0.0) {
        for (int i = 0; i < nv; i++) {
            double s = 0.0;
            for (int j = 0; j < nv; j++) s += M[i * nv + j] * xi[j];
            z[i] = -K3 * s;
        }
        st[0] = 1.0;
    } else {
        for (int i = 0; i < nv; i++) {
            double s = 0.0;
            for (int j = 0; j < nv; j++) s += (M[i * nv + j] - Mp[i * nv + j]) * xp[j];
            z[i] -= K3 * s;
        }
    }
    double sig[3 + NMAX];
    for (int i = 0; i < nv; i++) {
        double mx = 0.0, mv = 0.0;
        for (int j = 0; j < nv; j++) { mx += M[i * nv + j] * xi[j]; mv += M[i * nv + j] * v[j]; }
        dh[i] = z[i] + K3 * mx;
        sig[i] = mv + ng[i] - dh[i];
    }
    memcpy(Mp, M, nv * nv * sizeof(double));
    memcpy(xp, xi, nv * sizeof(double));
    for (int i = 0; i < 6; i++) se1[i] = e1[i];
    double tw[4], app[3 + NMAX];
    for (int r = 0; r < 4; r++) tw[r] = clampd(Btp[r * 3] * sig[0] + Btp[r * 3 + 1] * sig[1] + Btp[r * 3 + 2] * sig[2], lw);
    for (int r = 0; r < 3; r++) app[r] = Bt[r * 4] * tw[0] + Bt[r * 4 + 1] * tw[1] + Bt[r * 4 + 2] * tw[2] + Bt[r * 4 + 3] * tw[3];
    for (int i = 0; i < na; i++) app[3 + i] = clampd(sig[3 + i], lj[i]);
    for (int i = 0; i < nv; i++) z[i] += h * K3 * (ng[i] - app[i] - dh[i]);
    for (int r = 0; r < 4; r++) wh[r] = tw[r];
    for (int i = 0; i < na; i++) jo[i] = app[3 + i];
    for (int i = 0; i < nv; i++) de[i] = dh[i];
    double nn = 0.0;
    for (int i = 0; i < 6; i++) nn += e1[i] * e1[i];
    en[0] = sqrt(nn);
    return 0;
}

/* ---------------------------------------------------------------- trajectories
   the scalar paths of mm_cosim.trajectories (same operations, same libm calls; pow where
   Python writes **). Shapes: prm [shape (0 eight, 1 infinity, 2 circle, 4 cubic), duration,
   t_start, a, b, c, roll/pitch/yaw amplitudes, home (6)]; c: 0 prm, 1 pose, 2 vel, 3 acc. */
static void shape_sigma(const double* prm, double t, double* sg) {
    double tau = (t - prm[2]) / prm[1];
    if (tau <= 0.0) { sg[0] = sg[1] = sg[2] = 0.0; return; }
    if (tau >= 1.0) { sg[0] = 1.0; sg[1] = sg[2] = 0.0; return; }
    if ((int)prm[0] == 4) { sg[0] = tau; sg[1] = 1.0 / prm[1]; sg[2] = 0.0; return; }
    double t2 = tau * tau;
    double s = t2 * tau * (10 - 15 * tau + 6 * t2), ds = 30 * t2 * pow(1 - tau, 2),
           dds = 60 * tau * (1 - tau) * (1 - 2 * tau);
    sg[0] = s; sg[1] = ds / prm[1]; sg[2] = dds / pow(prm[1], 2);
}

void mm_shape_sample(void** c, double t) {
    const double* prm = c[0]; double* pose = c[1]; double* vel = c[2]; double* acc = c[3];
    double sg[3];
    shape_sigma(prm, t, sg);
    double sig = sg[0], sd = sg[1], sdd = sg[2];
    double a = prm[3], b = prm[4], cc = prm[5];
    double d[9], g0, g1, g2;
    int shape = (int)prm[0];
    if (shape == 4) {
        double u, du;
        if (sig <= 0.5) { u = 2 * sig; du = 2.0; } else { u = 2 * (1 - sig); du = -2.0; }
        g0 = 3 * u * u - 2 * pow(u, 3); g1 = (6 * u - 6 * u * u) * du; g2 = (6 - 12 * u) * du * du;
        d[0] = a * g0; d[1] = b * g0; d[2] = cc * g0; d[3] = a * g1; d[4] = b * g1; d[5] = cc * g1;
        d[6] = a * g2; d[7] = b * g2; d[8] = cc * g2;
    } else {
        double tp = 2.0 * M_PI, ph = tp * sig, sn = sin(ph), co = cos(ph), t2 = tp * tp;
        g0 = sn; g1 = tp * co; g2 = -tp * tp * sn;
        if (shape == 2) {
            d[0] = a * sn; d[1] = a * (1 - co); d[2] = cc * sn; d[3] = a * co * tp; d[4] = a * sn * tp;
            d[5] = cc * co * tp; d[6] = -a * sn * t2; d[7] = a * co * t2; d[8] = -cc * sn * t2;
        } else {
            double s2 = sin(2 * ph), c2 = cos(2 * ph);
            if (shape == 0) {
                d[0] = 0.5 * a * s2; d[1] = b * sn; d[2] = cc * sn; d[3] = a * c2 * tp; d[4] = b * co * tp;
                d[5] = cc * co * tp; d[6] = -2 * a * s2 * t2; d[7] = -b * sn * t2; d[8] = -cc * sn * t2;
            } else {
                double q = 1 + co * co, dq = -2 * co * sn, ddq = -2 * c2;
                double f0 = sn / q, f1 = (co - f0 * dq) / q, f2 = (-sn - 2 * f1 * dq - f0 * ddq) / q;
                double h0 = 0.5 * s2 / q, h1 = (c2 - h0 * dq) / q, h2 = (-2 * s2 - 2 * h1 * dq - h0 * ddq) / q;
                d[0] = a * f0; d[1] = b * h0; d[2] = cc * s2; d[3] = a * f1 * tp; d[4] = b * h1 * tp;
                d[5] = 2 * cc * c2 * tp; d[6] = a * f2 * t2; d[7] = b * h2 * t2; d[8] = -4 * cc * s2 * t2;
            }
        }
    }
    const double* hm = prm + 9;
    double ar = prm[6], ap = prm[7], aw = prm[8];
    double sd2 = sd * sd;
    double phr = hm[3] + ar * g0, th = hm[4] + ap * g0, ps = hm[5] + aw * g0;
    double gd = g1 * sd, gdd = g2 * sd2 + g1 * sdd;
    double phd = ar * gd, thd = ap * gd, psd = aw * gd;
    double phdd = ar * gdd, thdd = ap * gdd, psdd = aw * gdd;
    double sps = sin(ps), cps = cos(ps), sth = sin(th), cth = cos(th);
    double ayx = -sps, ayy = cps;
    double axx = cps * cth, axy = sps * cth, axz = -sth;
    double aydx = -psd * ayy, aydy = psd * ayx;
    double wx = thd * ayx, wy = thd * ayy, wz = psd;
    double axdx = wy * axz - wz * axy, axdy = wz * axx - wx * axz, axdz = wx * axy - wy * axx;
    pose[0] = hm[0] + d[0]; pose[1] = hm[1] + d[1]; pose[2] = hm[2] + d[2];
    pose[3] = phr; pose[4] = th; pose[5] = ps;
    vel[0] = d[3] * sd; vel[1] = d[4] * sd; vel[2] = d[5] * sd;
    vel[3] = wx + phd * axx; vel[4] = wy + phd * axy; vel[5] = wz + phd * axz;
    acc[0] = d[6] * sd2 + d[3] * sdd; acc[1] = d[7] * sd2 + d[4] * sdd; acc[2] = d[8] * sd2 + d[5] * sdd;
    acc[3] = thdd * ayx + thd * aydx + phdd * axx + phd * axdx;
    acc[4] = thdd * ayy + thd * aydy + phdd * axy + phd * axdy;
    acc[5] = psdd + phdd * axz + phd * axdz;
}

/* S2 eight (trajectories.s1s2.Eight): prm [T, t0, a, b, c, home (6)]; c: 0 prm, 1 pose, 2 vel, 3 acc
   (orientation = home, angular rates 0) */
void mm_eight_sample(void** c, double t) {
    const double* prm = c[0]; double* pose = c[1]; double* vel = c[2]; double* acc = c[3];
    double T = prm[0], tau = (t - prm[1]) / T, s, sd, sdd;
    if (tau <= 0.0) { s = sd = sdd = 0.0; }
    else if (tau >= 1.0) { s = 1.0; sd = sdd = 0.0; }
    else {
        double t2 = tau * tau;
        s = t2 * tau * (10 - 15 * tau + 6 * t2); sd = 30 * t2 * pow(1 - tau, 2);
        sdd = 60 * tau * (1 - tau) * (1 - 2 * tau);
    }
    double w = 2 * M_PI;
    double ph = w * s, phd = w * sd / T, phdd = w * sdd / pow(T, 2);
    double s1 = sin(ph), c1 = cos(ph), s2 = sin(2 * ph), c2 = cos(2 * ph);
    double a = prm[2], b = prm[3], cc = prm[4];
    const double* hm = prm + 5;
    double d1x = a * c2, d1y = b * c1, d1z = cc * c1, p2 = phd * phd;
    pose[0] = hm[0] + 0.5 * a * s2; pose[1] = hm[1] + b * s1; pose[2] = hm[2] + cc * s1;
    pose[3] = hm[3]; pose[4] = hm[4]; pose[5] = hm[5];
    vel[0] = d1x * phd; vel[1] = d1y * phd; vel[2] = d1z * phd; vel[3] = vel[4] = vel[5] = 0.0;
    acc[0] = -2 * a * s2 * p2 + d1x * phdd; acc[1] = -b * s1 * p2 + d1y * phdd; acc[2] = -cc * s1 * p2 + d1z * phdd;
    acc[3] = acc[4] = acc[5] = 0.0;
}

/* test hooks: the arm and whole-body kinematics and the damped solve alone */
void mm_arm_fkj(const double* ch, const double* q, double* R, double* p, double* J) { arm_fkj(ch, q, R, p, J); }
void mm_wb_fkj(const double* ch, const double* geo, const double* eta, double* R, double* p, double* J) {
    wb_fkj(ch, geo, eta, R, p, J);
}
int mm_dsolve(const double* J, int nc, const double* b, double eps, double lam_max, double* x, double* lam) {
    return dsolve(J, nc, b, eps, lam_max, x, lam);
}
"""

_LIB = None
_LOCK = threading.Lock()


def lib():
    """The compiled kernels (a ctypes CDLL with argtypes set), or None (no C compiler, or
    ``MM_COSIM_NATIVE_LAWS=0``). Thread-safe; processes build into their own temp names."""
    if _LIB is not None:
        return _LIB or None
    with _LOCK:
        return _load()


def _load():
    global _LIB
    if _LIB is None:
        vp, ci, cd = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        # None (no compiler, or MM_COSIM_NATIVE_LAWS=0): the Python fast paths serve
        _LIB = native_build.load_optional(C_SOURCE, "mm_laws", switch="MM_COSIM_NATIVE_LAWS", signatures=(
            ("mm_jplus_step", (vp,), ci), ("mm_rm_target", (vp, cd, ci, ci), ci), ("mm_rm_finish", (vp, ci, ci), ci),
            ("mm_bs_step", (vp, cd), ci), ("mm_ct_step", (vp, cd), ci), ("mm_dl_step", (vp, cd), ci),
            ("mm_shape_sample", (vp, cd), None), ("mm_eight_sample", (vp, cd), None),
            ("mm_arm_fkj", (vp,) * 5, None), ("mm_wb_fkj", (vp,) * 6, None),
            ("mm_dsolve", (vp, ci, vp, cd, cd, vp, vp), ci))) or False
    return _LIB or None


def chain_of(pk) -> np.ndarray:
    """The kernels' chain array of an arm-only :class:`~.fast.PinKinematics`: ``[n, n joint
    placements, tool]``, each placement 12 doubles (rotation row-major, translation)."""
    if pk.base:
        raise ValueError("chain_of needs the arm alone (PinKinematics(base=False))")
    m = pk.model
    out = [float(pk.n)]
    for j in range(1, pk.n + 1):
        M = m.jointPlacements[j]
        out += M.rotation.ravel().tolist() + M.translation.tolist()
    M = m.frames[pk.fid].placement
    out += M.rotation.ravel().tolist() + M.translation.tolist()
    return np.array(out, dtype=float)


class Ctx:
    """A ``void*`` argument block for one kernel: slots hold numpy arrays (kept alive here)."""

    def __init__(self, n: int):
        self.arr = (ctypes.c_void_p * n)()
        self.keep: list = [None] * n
        self.addr = ctypes.addressof(self.arr)

    def set(self, i: int, a: np.ndarray) -> None:
        if self.keep[i] is not a:
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
                raise TypeError(f"kernel argument {i} must be a C-contiguous float64 array")
            self.keep[i] = a
            self.arr[i] = a.ctypes.data

    def bind(self, i: int, a) -> np.ndarray:
        """``set`` after converting ``a`` to float64 if needed (returns the bound array)."""
        if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
            a = np.ascontiguousarray(a, dtype=float)
        self.set(i, a)
        return a
