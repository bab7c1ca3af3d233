"""Closed-form inverse kinematics of the AUBO-i5 family (6R) and of the 3R position arms.

Targets are given in the **arm base frame** (use :func:`arm_target` to convert a world
target for a given vehicle pose). Angles ``t_i = q_i + offset_i`` are the DH angles.

6R (AUBO-i5, UR-like: α0 = 0, a0 = 0, α1 = ±π/2, α2, α3 ∈ {0, π}, α4, α5 = ±π/2,
a4 = a5 = 0; axes 2, 3, 4 parallel with direction ``n``)
  1. wrist point ``p5 = p6 - d6 z6`` (``p6, z6`` of the flange, tool removed). Every offset
     along ``n`` is constant, so ``n(t1)·p5 = c`` (c from the zero pose) → two ``t1``.
  2. ``z4·z6 = cos α4 cos α5 - sin α4 sin α5 cos t5`` with ``z4 = ±n``, and
     ``|sin t5| = |z4 × z6|`` → two ``t5`` by atan2 (accurate near the wrist singularity).
  3. ``t6`` from ``Rz(t6) (R06ᵀ z4) = (R45 Rx(α5))ᵀ ẑ`` (free at the wrist singularity
     ``sin t5 = 0``: taken from ``q_near``).
  4. ``Rz(t2 + c2 t3 + c2 c3 t4) = Rx(α1)ᵀ R14 Rx(α2+α3)ᵀ`` (c_i = cos α_i) gives the sum;
     the origin of frame 4 gives a planar 2-link problem in ``t2, c2 t3`` → elbow up/down.
  → up to 8 branches.

3R (joint 1 vertical, joints 2, 3 parallel, eq. 3.4 and the prototype): ``n(t1)·p = c``
→ two ``t1``; planar 2-link (links ``a2`` and the tool offset) → two elbows; 4 branches.

:func:`solve` picks the branch nearest to the current joints (each joint moved by a multiple
of 2π into its limits); unreachable targets raise :class:`UnreachableError`.

:meth:`ArmIK.solve_fast` is the same algorithm in scalar ``math`` (transforms as tuples, no
small numpy arrays; ~4x faster), used by the controllers' fast path; :meth:`ArmIK.solve` stays
the numpy reference (agreement to 1e-9: tests/test_kinematics_ik_fast.py).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import MMCosimError
from ..robots.description import ArmSpec, RobotDescription
from .frames import dh_modified, rotx, rotz, transform, transform_from_pose, wrap_angle

_TOL = 1e-9


class UnreachableError(MMCosimError, ValueError):
    """The target pose/position cannot be reached (outside the workspace or the joint limits)."""


def _solve_cos_sin(a: float, b: float, c: float, what: str) -> list[float]:
    """All t with a cos t + b sin t = c."""
    rho = math.hypot(a, b)
    if rho < _TOL or abs(c) > rho * (1 + 1e-12):
        raise UnreachableError(f"{what}: |c| = {abs(c):.6g} m exceeds {rho:.6g} m")
    phi = math.atan2(b, a)
    dlt = math.acos(max(-1.0, min(1.0, c / rho)))
    return [phi + dlt, phi - dlt]


def _planar_2link(x: float, y: float, l1: float, l2: float, what: str) -> list[tuple[float, float]]:
    """(θa, θb) with l1 e(θa) + l2 e(θa + θb) = (x, y); both elbows."""
    c = (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    # a hair beyond ±1 is rounding at the reach boundary (elbow straight); the caller's FK
    # check of the final joints guards exactness
    if abs(c) > 1 + 1e-6:
        raise UnreachableError(f"{what}: distance {math.hypot(x, y):.6g} m outside the planar "
                               f"reach [{abs(l1 - l2):.6g}, {l1 + l2:.6g}] m")
    c = max(-1.0, min(1.0, c))
    # sin θb from the factored 1 - c² (accurate near the straight elbow, where acos is not)
    r = math.hypot(x, y)
    sp, sm = l1 + l2, abs(l1 - l2)
    sb = math.sqrt(max(0.0, (sp - r) * (sp + r) * (r - sm) * (r + sm))) / (2 * l1 * l2)
    out = []
    for tb in (math.atan2(sb, c), -math.atan2(sb, c)):
        ta = math.atan2(y, x) - math.atan2(l2 * math.sin(tb), l1 + l2 * math.cos(tb))
        out.append((ta, tb))
    return out


class ArmIK:
    """Closed-form IK of one arm description (6R AUBO family or 3R position arm)."""

    def __init__(self, arm: ArmSpec):
        self.arm = arm
        self.n = arm.n
        J = arm.joints
        self.al = np.array([j.alpha for j in J])
        self.a = np.array([j.a for j in J])
        self.d = np.array([j.d for j in J])
        self.off = np.array([j.offset for j in J])
        self.tool = arm.tool
        self.tool_inv = np.linalg.inv(arm.tool)

        def is_(x, *vals):
            return any(abs(math.remainder(x - v, 2 * math.pi)) < 1e-9 for v in vals)
        half = (math.pi / 2, -math.pi / 2)
        ok = (self.n in (3, 6) and is_(self.al[0], 0.0) and abs(self.a[0]) < 1e-12
              and is_(self.al[1], *half) and is_(self.al[2], 0.0, math.pi))
        if self.n == 6:
            ok = ok and is_(self.al[3], 0.0, math.pi) and is_(self.al[4], *half) \
                and is_(self.al[5], *half) and abs(self.a[4]) < 1e-12 and abs(self.a[5]) < 1e-12
        if not ok:
            raise NotImplementedError(f"no closed-form IK for arm '{arm.name}': needs the AUBO/UR "
                                      "6R or the 3R (yaw + two parallel pitch axes) structure")
        self.c2 = round(math.cos(self.al[2]))
        self.c3 = round(math.cos(self.al[3])) if self.n == 6 else 1
        # lateral constant n·(p - p1) from the zero pose (it does not depend on the joints)
        T = self._chain(np.zeros(self.n))
        n0 = T[2][:3, 2]
        if self.n == 6:
            self.c_lat = float(n0 @ (T[5][:3, 3] - T[1][:3, 3]))
        else:
            self.c_lat = float(n0 @ ((T[3] @ self.tool)[:3, 3] - T[1][:3, 3]))
        self.n1 = rotx(self.al[1])[:, 2]          # joint-2 axis in frame 1 (horizontal)
        self._scalar = None

    def _chain(self, t) -> list[np.ndarray]:
        """Frames 0..n for DH angles t (offsets included)."""
        T = [np.eye(4)]
        for i in range(self.n):
            T.append(T[-1] @ dh_modified(self.al[i], self.a[i], t[i], self.d[i]))
        return T

    def fk(self, q) -> np.ndarray:
        return self._chain(np.asarray(q, float) + self.off)[-1] @ self.tool

    def _t1_candidates(self, p) -> list[float]:
        # n(t1) = Rz(t1) n1, n·p = c  →  (n1x px + n1y py) cos t1 + (n1x py - n1y px) sin t1 = c
        n1x, n1y = self.n1[0], self.n1[1]
        return _solve_cos_sin(n1x * p[0] + n1y * p[1], n1x * p[1] - n1y * p[0], self.c_lat,
                              "target too close to the axis of joint 1")

    # ------------------------------------------------------------------ 6R
    def _solutions_6r(self, T06: np.ndarray, q_near) -> list[np.ndarray]:
        al, a, d = self.al, self.a, self.d
        R06, p6 = T06[:3, :3], T06[:3, 3]
        z6 = R06[:, 2]
        # frame-6 origin in frame 5 is d6 Rx(α5) ẑ = d6 z6 (a5 = 0)
        p5 = p6 - d[5] * z6
        s_n = self.c2 * self.c3                       # z4 = s_n n
        sa4, sa5 = math.sin(al[4]), math.sin(al[5])
        ca4, ca5 = math.cos(al[4]), math.cos(al[5])
        out = []
        for t1 in self._t1_candidates(p5):
            T01 = dh_modified(al[0], a[0], t1, d[0])
            n = T01[:3, :3] @ self.n1
            v = s_n * (R06.T @ n)                      # z4 in frame-6 coordinates
            c5 = (s_n * float(n @ z6) - ca4 * ca5) / (-sa4 * sa5)
            # |sin t5| = |z4 x z6| = |v_xy| (α4, α5 = ±π/2): atan2 keeps t5 accurate near 0 and π,
            # where acos(c5) loses half the digits
            s5 = math.hypot(v[0], v[1])
            for t5 in (math.atan2(s5, c5), -math.atan2(s5, c5)):
                w = (rotx(al[4]) @ rotz(t5) @ rotx(al[5])).T[:, 2]
                if s5 < 1e-9:
                    # wrist singularity: t6 is free, keep the current one
                    t6 = (0.0 if q_near is None else float(q_near[5])) + self.off[5]
                else:
                    t6 = math.atan2(w[1], w[0]) - math.atan2(v[1], v[0])
                T46 = dh_modified(al[4], a[4], t5, d[4]) @ dh_modified(al[5], a[5], t6, d[5])
                T04 = T06 @ np.linalg.inv(T46)
                R14 = T01[:3, :3].T @ T04[:3, :3]
                Ms = rotx(al[1]).T @ R14 @ rotx(al[2] + al[3]).T
                sigma = math.atan2(Ms[1, 0], Ms[0, 0])
                q1p = np.linalg.inv(T01 @ transform(rotx(al[1]), rotx(al[1]) @ [a[1], 0, 0]))
                qq = q1p[:3, :3] @ T04[:3, 3] + q1p[:3, 3]
                try:
                    elbows = _planar_2link(qq[0], qq[1], a[2], a[3], "wrist centre")
                except UnreachableError:
                    continue
                for t2, phi in elbows:
                    t3 = self.c2 * phi
                    t4 = self.c2 * self.c3 * (sigma - t2 - self.c2 * t3)
                    t = np.array([t1, t2, t3, t4, t5, t6])
                    out.append(wrap_angle(t - self.off))
        if not out:
            raise UnreachableError("pose outside the workspace (no analytic branch)")
        return out

    # ------------------------------------------------------------------ 3R
    def _solutions_3r(self, p) -> list[np.ndarray]:
        al, a, d = self.al, self.a, self.d
        tx, ty, _ = self.tool[:3, 3]
        bx, by = tx, self.c2 * ty                 # tool offset seen in the plane of joints 2, 3
        L, beta = math.hypot(bx, by), math.atan2(by, bx)
        out = []
        for t1 in self._t1_candidates(p):
            T01 = dh_modified(al[0], a[0], t1, d[0])
            q1p = np.linalg.inv(T01 @ transform(rotx(al[1]), rotx(al[1]) @ [a[1], 0, 0]))
            qq = q1p[:3, :3] @ p + q1p[:3, 3]
            for t2, psi in _planar_2link(qq[0], qq[1], a[2], L, "target"):
                t3 = self.c2 * (psi - beta)
                out.append(wrap_angle(np.array([t1, t2, t3]) - self.off))
        return out

    # ------------------------------------------------------------------ public
    def solutions(self, target, q_near=None) -> list[np.ndarray]:
        """Every analytic branch (joint angles wrapped to (-π, π]), limits not applied.
        ``target``: 4x4 or pose [x, y, z, roll, pitch, yaw] (6R), position (3R), arm base frame."""
        target = np.asarray(target, dtype=float)
        if self.n == 6:
            T = target if target.shape == (4, 4) else transform_from_pose(target)
            sols = self._solutions_6r(T @ self.tool_inv, q_near)
            ref = T
        else:
            p = target[:3, 3] if target.shape == (4, 4) else target[:3]
            sols = self._solutions_3r(p)
            ref = p
        # keep only exact solutions (guards the wrist-singular and boundary cases)
        good = []
        for q in sols:
            F = self.fk(q)
            err = np.abs(F - ref).max() if self.n == 6 else np.abs(F[:3, 3] - ref).max()
            if err < 1e-7:
                good.append(q)
        if not good:
            raise UnreachableError("target outside the workspace")
        return good

    def _into_limits(self, q, q_near) -> np.ndarray | None:
        lo, hi = self.arm.lower, self.arm.upper
        ref = np.zeros(self.n) if q_near is None else np.asarray(q_near, float)
        out = ref + wrap_angle(q - ref)
        for i in range(self.n):
            for k in (0.0, -2 * math.pi, 2 * math.pi):
                if lo[i] - 1e-12 <= out[i] + k <= hi[i] + 1e-12:
                    out[i] += k
                    break
            else:
                return None
        return out

    def solve_fast(self, target: np.ndarray, q_near=None) -> np.ndarray:
        """:meth:`solve` (limits respected) for a 4x4 ``target``, in scalar ``math``."""
        if self._scalar is None:
            self._scalar = _ScalarIK(self)
        return self._scalar.solve(np.asarray(target, dtype=float), q_near)

    def solve(self, target, q_near=None, respect_limits: bool = True) -> np.ndarray:
        """The branch nearest to ``q_near`` (default: home), within the joint limits."""
        if q_near is None:
            q_near = self.arm.home
        sols = self.solutions(target, q_near)
        cands = []
        for q in sols:
            qq = self._into_limits(q, q_near) if respect_limits else \
                np.asarray(q_near) + wrap_angle(q - q_near)
            if qq is not None:
                cands.append(qq)
        if not cands:
            raise UnreachableError(f"all {len(sols)} IK branches violate the joint limits")
        return min(cands, key=lambda qq: float(np.sum((qq - q_near) ** 2)))


# ---------------------------------------------------------------------- scalar fast path
# Rigid transforms as (R, p): R a row-major 9-tuple, p a 3-tuple; plain floats, no arrays.
def _s_dh(al: float, a: float, th: float, d: float):
    ca, sa, ct, st = math.cos(al), math.sin(al), math.cos(th), math.sin(th)
    return ((ct, -st, 0.0, st * ca, ct * ca, -sa, st * sa, ct * sa, ca), (a, -sa * d, ca * d))


def _s_mul(R1, R2):
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = R1
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = R2
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def _s_vec(R, v):
    return (R[0] * v[0] + R[1] * v[1] + R[2] * v[2], R[3] * v[0] + R[4] * v[1] + R[5] * v[2],
            R[6] * v[0] + R[7] * v[1] + R[8] * v[2])


def _s_T(R):
    return (R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8])


def _s_compose(A, B):
    (Ra, pa), (Rb, pb) = A, B
    q = _s_vec(Ra, pb)
    return _s_mul(Ra, Rb), (q[0] + pa[0], q[1] + pa[1], q[2] + pa[2])


def _s_inv(A):
    Rt = _s_T(A[0])
    q = _s_vec(Rt, A[1])
    return Rt, (-q[0], -q[1], -q[2])


def _s_rotx(a: float):
    c, s = math.cos(a), math.sin(a)
    return (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)


def _s_of(T: np.ndarray):
    M = T.tolist()
    return (tuple(M[0][:3]) + tuple(M[1][:3]) + tuple(M[2][:3]), (M[0][3], M[1][3], M[2][3]))


_PI, _TWO_PI = math.pi, 2.0 * math.pi


def _s_wrap(a: float) -> float:
    return -((-a + _PI) % _TWO_PI - _PI)


class _ScalarIK:
    """:class:`ArmIK`'s branches, exactness check, limits and nearest-branch choice in scalar
    ``math`` (the same formulas step by step; :class:`ArmIK` keeps the numpy reference).
    Agreement: tests/test_kinematics_ik_fast.py."""

    def __init__(self, ik: "ArmIK"):
        self.ik = ik
        self.n = ik.n
        self.al, self.a, self.d, self.off = (tuple(float(x) for x in v) for v in (ik.al, ik.a, ik.d, ik.off))
        self.tool = _s_of(ik.tool)
        self.tool_inv = _s_of(ik.tool_inv)
        self.n1 = tuple(float(x) for x in ik.n1)
        self.lo = tuple(float(x) for x in ik.arm.lower)
        self.hi = tuple(float(x) for x in ik.arm.upper)
        al = self.al
        # joint-2 frame seen from frame 1: (Rx(α1), Rx(α1) [a1, 0, 0]), for q1p
        R = _s_rotx(al[1])
        self.f12 = (R, _s_vec(R, (self.a[1], 0.0, 0.0)))
        self.Rx1T = _s_T(R)
        self.Rx23T = _s_T(_s_rotx(al[2] + al[3])) if self.n == 6 else None

    def fk(self, q):
        al, a, d, off = self.al, self.a, self.d, self.off
        T = _s_dh(al[0], a[0], q[0] + off[0], d[0])
        for i in range(1, self.n):
            T = _s_compose(T, _s_dh(al[i], a[i], q[i] + off[i], d[i]))
        return _s_compose(T, self.tool)

    def _t1(self, p):
        n1x, n1y = self.n1[0], self.n1[1]
        return _solve_cos_sin(n1x * p[0] + n1y * p[1], n1x * p[1] - n1y * p[0], self.ik.c_lat,
                              "target too close to the axis of joint 1")

    def solutions_6r(self, T06, q_near):
        al, a, d, off = self.al, self.a, self.d, self.off
        ik = self.ik
        R06, p6 = T06
        z6 = (R06[2], R06[5], R06[8])
        p5 = (p6[0] - d[5] * z6[0], p6[1] - d[5] * z6[1], p6[2] - d[5] * z6[2])
        s_n = ik.c2 * ik.c3
        sa4, sa5, ca4, ca5 = math.sin(al[4]), math.sin(al[5]), math.cos(al[4]), math.cos(al[5])
        Rx4, Rx5 = _s_rotx(al[4]), _s_rotx(al[5])
        out = []
        for t1 in self._t1(p5):
            T01 = _s_dh(al[0], a[0], t1, d[0])
            n = _s_vec(T01[0], self.n1)
            v = _s_vec(_s_T(R06), n)
            v = (s_n * v[0], s_n * v[1], s_n * v[2])
            c5 = (s_n * (n[0] * z6[0] + n[1] * z6[1] + n[2] * z6[2]) - ca4 * ca5) / (-sa4 * sa5)
            s5 = math.hypot(v[0], v[1])
            q1p = _s_inv(_s_compose(T01, self.f12))
            for t5 in (math.atan2(s5, c5), -math.atan2(s5, c5)):
                c, s = math.cos(t5), math.sin(t5)
                M = _s_mul(_s_mul(Rx4, (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)), Rx5)
                w = (M[6], M[7], M[8])                      # (Rx4 Rz Rx5)ᵀ[:, 2]
                if s5 < 1e-9:
                    t6 = (0.0 if q_near is None else float(q_near[5])) + off[5]
                else:
                    t6 = math.atan2(w[1], w[0]) - math.atan2(v[1], v[0])
                T46 = _s_compose(_s_dh(al[4], a[4], t5, d[4]), _s_dh(al[5], a[5], t6, d[5]))
                T04 = _s_compose(T06, _s_inv(T46))
                R14 = _s_mul(_s_T(T01[0]), T04[0])
                Ms = _s_mul(_s_mul(self.Rx1T, R14), self.Rx23T)
                sigma = math.atan2(Ms[3], Ms[0])
                qq = _s_vec(q1p[0], T04[1])
                qq = (qq[0] + q1p[1][0], qq[1] + q1p[1][1])
                try:
                    elbows = _planar_2link(qq[0], qq[1], a[2], a[3], "wrist centre")
                except UnreachableError:
                    continue
                for t2, phi in elbows:
                    t3 = ik.c2 * phi
                    t4 = ik.c2 * ik.c3 * (sigma - t2 - ik.c2 * t3)
                    out.append([_s_wrap(x - o) for x, o in zip((t1, t2, t3, t4, t5, t6), off)])
        if not out:
            raise UnreachableError("pose outside the workspace (no analytic branch)")
        return out

    def solutions_3r(self, p):
        al, a, d, off = self.al, self.a, self.d, self.off
        ik = self.ik
        tx, ty = self.tool[1][0], self.tool[1][1]
        bx, by = tx, ik.c2 * ty
        L, beta = math.hypot(bx, by), math.atan2(by, bx)
        out = []
        for t1 in self._t1(p):
            q1p = _s_inv(_s_compose(_s_dh(al[0], a[0], t1, d[0]), self.f12))
            qq = _s_vec(q1p[0], p)
            qq = (qq[0] + q1p[1][0], qq[1] + q1p[1][1])
            for t2, psi in _planar_2link(qq[0], qq[1], a[2], L, "target"):
                t3 = ik.c2 * (psi - beta)
                out.append([_s_wrap(x - o) for x, o in zip((t1, t2, t3), off)])
        return out

    def solutions(self, target: np.ndarray, q_near=None) -> list[list[float]]:
        if self.n == 6:
            T = _s_of(target)
            sols = self.solutions_6r(_s_compose(T, self.tool_inv), q_near)
        else:
            p = tuple(target[:3, 3].tolist())
            sols = self.solutions_3r(p)
        good = []
        for q in sols:
            R, pp = self.fk(q)
            if self.n == 6:
                err = max(max(abs(x - y) for x, y in zip(R, T[0])), max(abs(x - y) for x, y in zip(pp, T[1])))
            else:
                err = max(abs(x - y) for x, y in zip(pp, p))
            if err < 1e-7:
                good.append(q)
        if not good:
            raise UnreachableError("target outside the workspace")
        return good

    def solve(self, target: np.ndarray, q_near) -> np.ndarray:
        """:meth:`ArmIK.solve` (limits respected) for a 4x4 target, scalar math."""
        ref = [float(x) for x in (self.ik.arm.home if q_near is None else q_near)]
        sols = self.solutions(target, ref)
        best, best_d = None, math.inf
        for q in sols:
            out = []
            for qi, ri, lo, hi in zip(q, ref, self.lo, self.hi):
                x = ri + _s_wrap(qi - ri)
                for k in (0.0, -_TWO_PI, _TWO_PI):
                    if lo - 1e-12 <= x + k <= hi + 1e-12:
                        out.append(x + k)
                        break
                else:
                    break
            else:
                dd = sum((x - r) ** 2 for x, r in zip(out, ref))
                if dd < best_d:
                    best, best_d = out, dd
        if best is None:
            raise UnreachableError(f"all {len(sols)} IK branches violate the joint limits")
        return np.array(best)


def arm_target(desc: RobotDescription, eta_v, target_world) -> np.ndarray:
    """A world target (4x4, pose or position) seen from the arm base for vehicle pose
    ``eta_v = [x_v, y_v, θ_v]``; returns the same kind (4x4 for 4x4/pose, (3,) for a position)."""
    x, y, th = (float(v) for v in np.asarray(eta_v, dtype=float)[:3])
    Tb = transform(rotz(th), [x, y, desc.d_v]) @ desc.arm.mount()
    Tinv = np.linalg.inv(Tb)
    tw = np.asarray(target_world, dtype=float)
    if tw.shape == (4, 4):
        return Tinv @ tw
    if tw.shape == (6,):
        return Tinv @ transform_from_pose(tw)
    return Tinv[:3, :3] @ tw[:3] + Tinv[:3, 3]


_IK: dict[int, tuple[ArmSpec, ArmIK]] = {}


def arm_ik(desc: RobotDescription) -> ArmIK:
    """:class:`ArmIK` of a robot description (cached per description object)."""
    if desc.arm is None:
        raise ValueError(f"robot '{desc.name}' has no arm")
    hit = _IK.get(id(desc.arm))
    if hit is None or hit[0] is not desc.arm:
        hit = _IK[id(desc.arm)] = (desc.arm, ArmIK(desc.arm))
    return hit[1]
