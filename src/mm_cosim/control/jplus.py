"""Operational-space velocity control with the whole-body Jacobian pseudo-inverse (thesis 4.39).

Law::

    ξ = J(η)⁺_λ (ρ̇_d + K ρ̃),    ρ̃ = [p_d - p ; log(R_d Rᵀ)]

* ``ξ = [u, v, r, θ̇1..θ̇6]``: body twist of the vehicle (m/s, m/s, rad/s; x forward, y left)
  and arm joint rates (rad/s). Wheel speeds follow from the mecanum allocation ``w = B ξ_b``.
* ``J`` (6x9) maps ξ to the end-effector twist ``[v, ω]`` in the world frame (geometric
  Jacobian, ``J = J2·J1`` of the thesis with J1 the body-to-world map of η̇ = J1 ξ).
  The thesis writes ``ρ̇`` with Euler angles; we use the world angular velocity and the
  SO(3) orientation error ``log(R_d Rᵀ)`` instead, so no Euler wrap-around or Euler
  singularity enters the loop. With ``J J⁺ = I`` the closed loop is ``ρ̃̇ = -K ρ̃`` for
  small orientation errors (Lyapunov ``V = ½ρ̃ᵀρ̃``, eq. 4.53-4.57).
* Damped pseudo-inverse near singularities (Nakamura/Chiaverini): ``J⁺_λ = Jᵀ(JJᵀ + λ²I)⁻¹``
  with ``λ² = λ_max² (1 - (σ_min/ε)²)`` when the smallest singular value ``σ_min < ε``,
  else 0 (exact Moore-Penrose). Defaults ``ε = 0.04``, ``λ_max = 0.04``.

Also here: :class:`WholeBodyKinematics`, the JR2 forward kinematics/Jacobian assembled
from the arm's kinematics and the mount geometry, shared by the S3/S4 laws.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack as _lapack
from scipy.spatial.transform import Rotation

from ..kinematics.frames import matrix_to_rpy, rotz, rpy_to_matrix

from ..blocks import POSE_UNITS, TWIST_UNITS, Block, Param, Port, config_units, rate_units
from ..errors import ConfigError


_potrf, _posv, _syev, _gesv = _lapack.dpotrf, _lapack.dposv, _lapack.dsyev, _lapack.dgesv
_B0 = np.zeros((4, 3))  # the wheel map when a law runs without its block (outputs unused)
_EYE = {}


def _eye(m: int, scale: float = 1.0) -> np.ndarray:
    """``scale * I_m``, cached read-only (the damping terms of :func:`damped_solve`)."""
    key = (m, scale)
    E = _EYE.get(key)
    if E is None:
        if len(_EYE) > 64:
            _EYE.clear()
        E = _EYE[key] = scale * np.eye(m)
        E.flags.writeable = False
    return E


# -- small SO(3)/planar helpers -----------------------------------------------------------
def rpy_matrix(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rpy_to_matrix(float(rpy[0]), float(rpy[1]), float(rpy[2]))


def matrix_rpy(R: np.ndarray) -> np.ndarray:
    return matrix_to_rpy(R)


def cross(a, b) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10x more for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def so3_error(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R_d Rᵀ`` (world frame, rad): no Euler wrap-around."""
    E = R_d @ R.T
    c = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
    v = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    if c > 1.0 - 1e-8:  # θ < 1.4e-4 rad: log ≈ v (1 + θ²/6)
        return v * (1.0 + (1.0 - c) / 3.0)
    if c > -0.99:
        th = math.acos(max(-1.0, min(1.0, c)))
        return v * (th / math.sin(th))
    return Rotation.from_matrix(E).as_rotvec()  # near π: the skew part vanishes


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def damped_pinv(J: np.ndarray, eps: float, lam_max: float) -> tuple[np.ndarray, float]:
    """``J⁺_λ`` and the λ used (see module docstring). Reference (full SVD)."""
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    smin = S[-1]
    lam2 = lam_max ** 2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
    Sinv = S / (S ** 2 + lam2)
    return (Vt.T * Sinv) @ U.T, float(np.sqrt(lam2))


def damped_solve(J: np.ndarray, b: np.ndarray, eps: float, lam_max: float) -> tuple[np.ndarray, float]:
    """``J⁺_λ b`` and λ (same law as :func:`damped_pinv`) by fixed-size solves, no SVD.

    ``J⁺_λ b = Jᵀ (J Jᵀ + λ² I)⁻¹ b`` holds exactly for the uniform damping used here (also
    at λ = 0 when J has full row rank), so this is the same map, not an approximation:

    * ``σ_min ≥ ε`` is certified by a Cholesky factorisation of ``J Jᵀ - ε² I`` (it exists
      iff every σ² > ε²): then λ = 0 and ``x`` solves ``J Jᵀ x = b`` (Cholesky, LAPACK posv);
    * otherwise σ_min² is the smallest eigenvalue of ``J Jᵀ`` (LAPACK syev, values only)
      and the damped system is solved the same way.

    Where it is not bit-for-bit the SVD: rounding. The normal equations square the
    condition number, bounded here by ``(σ_max / min(ε, λ_max))²`` (~1e4 for the S3 arms),
    so the two agree to ~1e-12 relative; exactly at ``σ_min = ε`` the certificate may fall
    either side, where both branches give λ = 0 up to rounding. If the system is still
    singular (ε = 0 or λ_max = 0 at a singularity) this falls back to :func:`damped_pinv`.
    LAPACK is called directly: numpy.linalg costs ~10x more per call at this size.
    """
    A = J @ J.T
    m = A.shape[0]
    _, info = _potrf(A - _eye(m, eps * eps))
    lam2 = 0.0
    if info != 0:
        w, _, info_e = _syev(A, compute_v=0)
        smin = math.sqrt(max(float(w[0]), 0.0)) if info_e == 0 else 0.0
        lam2 = lam_max ** 2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
        if lam2 > 0.0:
            A = A + lam2 * _eye(m)
    _, x, info = _posv(A, b)
    if info != 0:
        Jp, lam = damped_pinv(J, eps, lam_max)
        return Jp @ b, lam
    return np.dot(x, J), math.sqrt(lam2)


def so3_error_scalar(Rd, R) -> tuple[float, float, float]:
    """:func:`so3_error` of two rotations given as nested 3x3 lists (scalar math)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = Rd
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = R
    # E = Rd Rᵀ: E_ij = Σ_k a_ik b_jk
    e00 = a00 * b00 + a01 * b01 + a02 * b02
    e11 = a10 * b10 + a11 * b11 + a12 * b12
    e22 = a20 * b20 + a21 * b21 + a22 * b22
    e21 = a20 * b10 + a21 * b11 + a22 * b12
    e12 = a10 * b20 + a11 * b21 + a12 * b22
    e02 = a00 * b20 + a01 * b21 + a02 * b22
    e20 = a20 * b00 + a21 * b01 + a22 * b02
    e10 = a10 * b00 + a11 * b01 + a12 * b02
    e01 = a00 * b10 + a01 * b11 + a02 * b12
    c = 0.5 * (e00 + e11 + e22 - 1.0)
    vx, vy, vz = 0.5 * (e21 - e12), 0.5 * (e02 - e20), 0.5 * (e10 - e01)
    if c > 1.0 - 1e-8:
        f = 1.0 + (1.0 - c) / 3.0
    elif c > -0.99:
        th = math.acos(max(-1.0, min(1.0, c)))
        f = th / math.sin(th)
    else:
        return tuple(so3_error(np.array(Rd), np.array(R)).tolist())
    return vx * f, vy * f, vz * f


def rpy_matrix_scalar(roll: float, pitch: float, yaw: float) -> list[list[float]]:
    """R = Rz(yaw) Ry(pitch) Rx(roll) as a nested list (scalar math)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


# -- whole-body kinematics ------------------------------------------------------------------
class WholeBodyKinematics:
    """End-effector pose and Jacobian of a planar base (x, y, ψ) carrying a serial arm.

    ``arm`` provides ``fk(q) -> 4x4`` (flange in the arm base frame), ``jacobian(q) -> 6x6``
    (geometric, arm base frame, rows [v; ω]) and ``ik(T, q_ref) -> q``. Arm base in the
    vehicle frame: ``[L_v, 0, d_1]``, yawed by ``mount_yaw``; vehicle frame ``d_v`` above
    ground. ``eta = [x, y, ψ, q1..qn]`` (world), ``xi = [u, v, r, q̇]`` (body).

    EE twist: ``v = Rz(ψ)[u, v, 0] + r ẑ×(p - p_v) + R_ab J_v q̇``, ``ω = r ẑ + R_ab J_ω q̇``.
    """

    def __init__(self, arm, *, L_v: float, d_1: float, d_v: float, mount_yaw: float = 0.0):
        self.arm = arm
        self.L_v, self.d_1, self.d_v, self.mount_yaw = float(L_v), float(d_1), float(d_v), float(mount_yaw)
        self.n = 3 + arm.n
        self._pk = None
        self._chain = None

    def compiled(self):
        """The same body as a :class:`~mm_cosim.kinematics.fast.PinKinematics` (Pinocchio,
        built once; its velocity coordinates are ξ). Needs ``arm.rk`` (a RobotKinematics)."""
        if self._pk is None:
            from ..kinematics.fast import PinKinematics

            self._pk = PinKinematics(self.arm.rk.desc, L_v=self.L_v, d_1=self.d_1, d_v=self.d_v,
                                     mount_yaw=self.mount_yaw)
        return self._pk

    def native_ctx(self, n_slots: int, extra, native: bool | None):
        """A kernel argument block (:class:`~mm_cosim.kinematics.native.Ctx`) with slot 0 the
        arm chain and slot 1 ``[L_v, d_1, d_v, mount_yaw, *extra]``; None when the kernels are
        off (``native=False``, or ``None`` and no compiler). ``native=True`` and no kernels:
        ConfigError."""
        if native is False or self.arm.n > 8:  # the kernels' fixed buffers: at most 8 arm joints
            if native:
                raise ConfigError("native=True: the C kernels take at most 8 arm joints", element="native")
            return None
        from ..kinematics import native as nat

        L = nat.lib()
        if L is None:
            if native:
                raise ConfigError("native=True but the C kernels cannot be built (gcc missing or "
                                  "MM_COSIM_NATIVE_LAWS=0)", element="native")
            return None
        if self._chain is None:
            self._chain = nat.chain_of(self.arm.compiled())
        self._native = L
        c = nat.Ctx(n_slots)
        c.set(0, self._chain)
        c.set(1, np.array([self.L_v, self.d_1, self.d_v, self.mount_yaw, *extra], dtype=float))
        return c

    def arm_base(self, eta) -> tuple[np.ndarray, np.ndarray]:
        x, y, psi = eta[0], eta[1], eta[2]
        Rv = rotz(psi)
        p_ab = np.array([x, y, self.d_v]) + Rv @ np.array([self.L_v, 0.0, self.d_1])
        return p_ab, rotz(psi + self.mount_yaw)

    def fk(self, eta) -> tuple[np.ndarray, np.ndarray]:
        """EE position (3,) and rotation (3x3) in the world frame."""
        eta = np.asarray(eta, dtype=float)
        p_ab, R_ab = self.arm_base(eta)
        T = self.arm.fk(eta[3:])
        return p_ab + R_ab @ T[:3, 3], R_ab @ T[:3, :3]

    def pose(self, eta) -> np.ndarray:
        p, R = self.fk(eta)
        return np.concatenate([p, matrix_rpy(R)])

    def jacobian(self, eta) -> np.ndarray:
        """J (6 x 3+n): EE twist [v; ω] (world) = J ξ."""
        return self.fk_jacobian(eta)[2]

    def fk_jacobian(self, eta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, R, J) from one pass over the arm chain."""
        eta = np.asarray(eta, dtype=float)
        p_ab, R_ab = self.arm_base(eta)
        T, Ja = self.arm.fk_jacobian(eta[3:])
        p = p_ab + R_ab @ T[:3, 3]
        Rv = rotz(eta[2])
        J = np.zeros((6, self.n))
        J[:3, 0:2] = Rv[:, :2]
        J[:3, 2] = [-(p[1] - eta[1]), p[0] - eta[0], 0.0]  # ẑ × (p - p_v)
        J[5, 2] = 1.0
        J[:3, 3:] = R_ab @ Ja[:3]
        J[3:, 3:] = R_ab @ Ja[3:]
        return p, R_ab @ T[:3, :3], J

    @staticmethod
    def J1(eta) -> np.ndarray:
        """η̇ = J1(η) ξ: body-to-world rotation of the base, identity for the joints."""
        n = len(eta)
        J1 = np.eye(n)
        J1[:3, :3] = rotz(eta[2])
        return J1

    @staticmethod
    def J1_inv(eta) -> np.ndarray:
        n = len(eta)
        Ji = np.eye(n)
        Ji[:3, :3] = rotz(eta[2]).T
        return Ji


class NativeSwitch:
    """The ``native`` switch of a law with a C-kernel step (``self._ctx``, None when the
    kernels were not set up) and a ``fast`` path."""

    @property
    def native(self) -> bool:
        """True when the step runs in the C kernel (:mod:`mm_cosim.kinematics.native`);
        setting False keeps the law on its Pinocchio path from then on."""
        return self.fast and self._ctx is not None

    @native.setter
    def native(self, on: bool) -> None:
        if on and self._ctx is None:
            raise ValueError("the C kernels were not set up for this law (native=False or no compiler)")
        if not on:
            self._ctx = None


# -- the J+ law ---------------------------------------------------------------------------------
class JPlusLaw(NativeSwitch):
    """ξ = J⁺_λ(ρ̇_d + K ρ̃) (see module docstring). No FMI.

    ``fast=True`` (default): FK and J from the compiled model
    (:meth:`WholeBodyKinematics.compiled`), pose error in scalar math, ``J⁺_λ b`` by
    :func:`damped_solve`; with ``native`` (None: when gcc is there) the step is one call of
    the C kernel (:meth:`step_native`, :mod:`mm_cosim.kinematics.native`). ``fast=False``: the
    plain numpy reference (:meth:`reference`, WholeBodyKinematics + SVD); all agree to 1e-9
    (tests/test_fastpath_s3.py).
    """

    def __init__(self, kin: WholeBodyKinematics, k: float = 5.0, eps: float = 0.04, lam_max: float = 0.04,
                 fast: bool = True, native: bool | None = None):
        if not k > 0:
            raise ConfigError(f"gain k must be > 0, got {k}", element="k")
        self.kin, self.k, self.eps, self.lam_max = kin, float(k), float(eps), float(lam_max)
        self.last_lambda = 0.0
        self.fast = bool(fast)
        self._ctx = None
        if self.fast:
            self._pk = kin.compiled()
            self._b = np.empty(6)
            self._ctx = kin.native_ctx(11, [self.k, self.eps, self.lam_max], native)
            if self._ctx is not None:
                n = kin.n
                self._wk = np.zeros(13 + 6 * n)
                self._xi, self._wheel, self._joint, self._dist = np.zeros(n), np.zeros(4), np.zeros(n - 3), np.zeros(1)
                self._ctx.set(10, self._wk)
                self._run = kin._native.mm_jplus_step

    def step_native(self, pose_d, vel_d, eta, xi, wheel, joint, dist, B) -> bool:
        """One step in the C kernel, outputs written into ``xi`` (n), ``wheel`` (4, ``B @ ξ_b``),
        ``joint`` (n - 3), ``dist`` (1, horizontal vehicle-EE distance); float64 arrays.
        False (nothing written) where the kernel leaves the step to Python (the SO(3) error
        near π, a singular damped system): call the law instead."""
        c = self._ctx
        c.bind(2, pose_d)
        c.bind(3, vel_d)
        c.bind(4, eta)
        c.set(5, xi)
        c.set(6, wheel)
        c.set(7, joint)
        c.set(8, dist)
        c.set(9, B)
        if self._run(c.addr):
            return False
        wk = self._wk
        self.p_ee = wk[:3]
        self.last_lambda = float(wk[3])
        return True

    def error(self, pose_d, eta) -> np.ndarray:
        p, R = self.kin.fk(eta)
        return np.concatenate([np.asarray(pose_d[:3]) - p, so3_error(rpy_matrix(pose_d[3:6]), R)])

    def __call__(self, pose_d, vel_d, eta) -> np.ndarray:
        if not self.fast:
            return self.reference(pose_d, vel_d, eta)
        if self._ctx is not None and self.step_native(pose_d, vel_d, eta, self._xi, self._wheel, self._joint,
                                                      self._dist, _B0):
            return self._xi.copy()
        return self.pinocchio(pose_d, vel_d, eta)

    def pinocchio(self, pose_d, vel_d, eta) -> np.ndarray:
        """The law on the compiled Pinocchio model in scalar math (the path without gcc)."""
        p, R, J = self._pk.fk_jacobian(eta)
        self.p_ee = p
        xd, yd, zd, ro, pi, ya = np.asarray(pose_d, dtype=float).tolist()[:6]
        px, py, pz = p.tolist()
        wx, wy, wz = so3_error_scalar(rpy_matrix_scalar(ro, pi, ya), R.tolist())
        v0, v1, v2, v3, v4, v5 = np.asarray(vel_d, dtype=float).tolist()[:6]
        k = self.k
        b = self._b
        b[:] = (v0 + k * (xd - px), v1 + k * (yd - py), v2 + k * (zd - pz), v3 + k * wx, v4 + k * wy, v5 + k * wz)
        xi, self.last_lambda = damped_solve(J, b, self.eps, self.lam_max)
        return xi

    def reference(self, pose_d, vel_d, eta) -> np.ndarray:
        """The plain numpy law (WholeBodyKinematics, full-SVD damped pseudo-inverse)."""
        p, R, J = self.kin.fk_jacobian(eta)
        self.p_ee = p
        e = np.concatenate([np.asarray(pose_d[:3]) - p, so3_error(rpy_matrix(pose_d[3:6]), R)])
        Jp, self.last_lambda = damped_pinv(J, self.eps, self.lam_max)
        return Jp @ (np.asarray(vel_d, dtype=float) + self.k * e)


# -- robot binding --------------------------------------------------------------------------
class ArmKinematics:
    """The arm seen from its base frame, on top of :mod:`mm_cosim.kinematics`.

    ``fk(q)`` 4x4 tool frame and ``frames(q)`` DH frames 1..n (arm base frame) from
    :class:`~mm_cosim.kinematics.RobotKinematics`; ``jacobian(q)`` geometric 6xn in the arm
    base frame; ``ik(T, q_ref)`` the closed-form IK (:mod:`mm_cosim.kinematics.ik`), branch
    nearest to ``q_ref`` within the joint limits. When that branch is far from ``q_ref``
    (a branch switch, or a joint limit wrapping a joint by 2π) or the target is unreachable,
    ``ik`` returns a damped-Newton refinement from ``q_ref`` instead (the thesis' "partial
    Jacobian inverse" route), which is continuous by construction; ``switch_refused`` counts
    those steps.
    """

    def __init__(self, rk, max_branch_step: float = 0.2):
        from ..kinematics.ik import arm_ik

        self.rk = rk
        self.solver = arm_ik(rk.desc)
        self.n = rk.n
        self.home = np.asarray(rk.desc.arm.home, dtype=float)
        self.a = np.array([j.a for j in rk.desc.arm.joints])
        self.lower, self.upper = rk.desc.arm.lower, rk.desc.arm.upper
        self.max_branch_step = float(max_branch_step)
        self.switch_refused = 0
        self._pk = None
        self._lo, self._hi = np.asarray(self.lower, float).tolist(), np.asarray(self.upper, float).tolist()

    def compiled(self):
        """The arm alone (base frame = world) as a :class:`~mm_cosim.kinematics.fast.PinKinematics`."""
        if self._pk is None:
            from ..kinematics.fast import PinKinematics

            self._pk = PinKinematics(self.rk.desc, base=False)
        return self._pk

    def ik_warm_fast(self, Rt, pt, q_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``ik(T, q_ref, warm=True)`` with the Newton steps on the compiled arm (same steps,
        same tests). ``Rt`` nested 3x3 list, ``pt`` 3 floats (arm base frame). Returns ``q``
        and the arm Jacobian at ``q`` when the Newton steps converged (else None)."""
        pk = self.compiled()
        q = q_ref.copy()
        ee = math.inf
        for _ in range(4):
            p, R, J = pk.fk_jacobian(q)
            px, py, pz = p.tolist()
            e = (pt[0] - px, pt[1] - py, pt[2] - pz) + so3_error_scalar(Rt, R.tolist())
            ee = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3] + e[4] * e[4] + e[5] * e[5]
            if ee < 1e-20:
                break
            _, _, x, info = _gesv(J, e)
            if info != 0:  # singular: the closed form decides (as np.linalg.solve raising)
                break
            q = q + x
        if ee < 1e-20:
            ql, step, inside = q.tolist(), self.max_branch_step, True
            for a, b, lo, hi in zip(ql, q_ref.tolist(), self._lo, self._hi):
                if abs(a - b) > step:
                    break
                inside = inside and lo <= a <= hi
            else:
                if not inside:
                    self.switch_refused += 1  # outside the limits: the closed form would wrap
                return q, J
        T = np.eye(4)
        T[:3, :3] = Rt
        T[:3, 3] = pt
        return self.closed_form_step(T, q_ref, True, fast=True), None

    def frames(self, q):
        return self.rk.arm_frames(np.asarray(q, dtype=float))[1:-1]

    def fk(self, q) -> np.ndarray:
        return self.rk.arm_fk(q)

    def jacobian(self, q) -> np.ndarray:
        return self.fk_jacobian(q)[1]  # modified DH: joint i turns about z_i

    def fk_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tool frame and geometric Jacobian from one pass over the DH chain."""
        F = self.rk.arm_frames(np.asarray(q, dtype=float))
        pe = F[-1][:3, 3]
        J = np.zeros((6, self.n))
        for i in range(self.n):
            z, o = F[1 + i][:3, 2], F[1 + i][:3, 3]
            J[:3, i] = cross(z, pe - o)
            J[3:, i] = z
        return F[-1], J

    def ik(self, T_target: np.ndarray, q_ref, warm: bool = False) -> np.ndarray:
        """Closed-form IK, branch nearest ``q_ref`` (see the class docstring).

        ``warm``: ``q_ref`` is the solution of the previous step; a few Newton steps from it
        converge (quadratically) to the same branch's exact solution, which is what the
        closed form would return without a branch switch, at a quarter of its cost. When
        they do not converge to 1e-10, or leave the joint limits (where the closed form
        would wrap a joint by 2π), the closed form decides as below."""
        q_ref = np.asarray(q_ref, dtype=float)
        if warm:
            q = q_ref.copy()
            for _ in range(4):
                T, J = self.fk_jacobian(q)
                e = np.concatenate([T_target[:3, 3] - T[:3, 3], so3_error(T_target[:3, :3], T[:3, :3])])
                if e @ e < 1e-20:
                    break
                try:  # square 6x6 and regular away from singularities; else the closed form decides
                    q = q + np.linalg.solve(J, e)
                except np.linalg.LinAlgError:
                    break
            if e @ e < 1e-20 and np.max(np.abs(q - q_ref)) <= self.max_branch_step:
                if np.all(q >= self.lower) and np.all(q <= self.upper):
                    return q
                self.switch_refused += 1  # outside the limits: the closed form would wrap
                return q
        return self.closed_form_step(T_target, q_ref, warm)

    def closed_form_step(self, T_target: np.ndarray, q_ref: np.ndarray, warm: bool, fast: bool = False) -> np.ndarray:
        """The closed-form branch nearest ``q_ref``; with ``warm``, a branch farther than
        ``max_branch_step`` (or no branch) gives the damped-Newton refinement instead.
        ``fast``: the scalar-math closed form (:meth:`~mm_cosim.kinematics.ik.ArmIK.solve_fast`)."""
        from ..kinematics.ik import UnreachableError

        try:
            q = self.solver.solve_fast(T_target, q_ref) if fast else self.solver.solve(T_target, q_ref)
            if np.max(np.abs(q - q_ref)) <= self.max_branch_step or not warm:
                return q
        except UnreachableError:
            pass
        self.switch_refused += 1
        return self.newton(T_target, q_ref)

    def newton(self, T_target, q_ref, iters: int = 20, tol: float = 1e-12) -> np.ndarray:
        q = np.array(q_ref, dtype=float)
        for _ in range(iters):
            T, J = self.fk_jacobian(q)
            e = np.concatenate([T_target[:3, 3] - T[:3, 3], so3_error(T_target[:3, :3], T[:3, :3])])
            if e @ e < tol:
                break
            Jp, _ = damped_pinv(J, 0.02, 0.02)
            q = q + Jp @ e
        return q


def jr2_kinematics(robot: str = "jr2"):
    """(WholeBodyKinematics, mecanum allocation B 4x3, RobotDescription) of a robot."""
    from ..kinematics import kinematics
    from ..robots import load_robot

    try:
        rd = load_robot(robot)
    except Exception as e:  # the loader's own error names the file
        raise ConfigError(f"cannot load robot '{robot}': {e}", element="robot") from e
    if rd.arm is None:
        raise ConfigError(f"robot '{robot}' has no arm", element="robot")
    w = rd.wheels
    B = w.allocation_matrix()
    kin = WholeBodyKinematics(ArmKinematics(kinematics(rd)), L_v=rd.arm.L_v, d_1=rd.arm.d_1, d_v=rd.d_v,
                              mount_yaw=rd.arm.mount_yaw)
    return kin, B, rd


class KinematicControllerBase(Block):
    """Common ports of the S3 kinematic controllers (velocity-mode plant).

    Inputs: ``pose_d`` (m, rad), ``vel_d`` (m/s, rad/s world twist), ``eta`` = [x, y, ψ (m, rad),
    θ1..θ6 (rad)] measured configuration. Outputs: ``wheel_cmd`` (rad/s, FL FR RL RR),
    ``joint_cmd`` (rad/s), ``xi_cmd`` = [u, v, r, θ̇] (body frame), ``ee_vehicle_dist`` (m,
    horizontal distance from the vehicle frame to the measured EE).
    """

    INPUTS = (Port("pose_d", 6, description="desired EE pose [m, rad]", units=POSE_UNITS),
              Port("vel_d", 6, description="desired EE twist [m/s, rad/s] world", units=TWIST_UNITS),
              Port("eta", 9, description="configuration [x y m, psi rad, joints rad]", units=config_units(9)))
    OUTPUTS = (Port("wheel_cmd", 4, "rad/s", "wheel speed commands FL FR RL RR"),
               Port("joint_cmd", 6, "rad/s", "arm joint rate commands"),
               Port("xi_cmd", 9, description="commanded body twist [u v m/s, r rad/s, joint rates rad/s]", units=rate_units(9)),
               Port("ee_vehicle_dist", 1, "m", "horizontal vehicle-frame to EE distance"))

    #: the C kernels (:mod:`mm_cosim.kinematics.native`) are used when built; False before
    #: ``initialize`` keeps the law on its Pinocchio path (same outputs to 1e-9)
    native: bool | None = None

    def _setup_kin(self):
        self.kin, self.B, self.robot = jr2_kinematics(self.p["robot"])
        # the kernels' wheel map (4 wheels; any other count keeps the Python outputs)
        self._Bc = np.ascontiguousarray(self.B, dtype=float) if np.shape(self.B) == (4, 3) else None

    def _emit(self, xi: np.ndarray, eta: np.ndarray, p=None) -> None:
        self.y["xi_cmd"][:] = xi
        self.y["wheel_cmd"][:] = self.B @ xi[:3]
        self.y["joint_cmd"][:] = xi[3:]
        if p is None:
            p, _ = self.kin.compiled().fk(eta) if getattr(self.law, "fast", False) else self.kin.fk(eta)
        self.y["ee_vehicle_dist"][0] = math.hypot(float(p[0]) - float(eta[0]), float(p[1]) - float(eta[1]))


class JPlusController(KinematicControllerBase):
    """Operational-space J⁺ velocity control (thesis 4.39), velocity-mode plant.

    Ports: see :class:`KinematicControllerBase`. Gain ``k`` (1/s) on the SO(3) pose error;
    damping ``eps``/``lam_max`` of the pseudo-inverse (see :mod:`mm_cosim.control.jplus`).
    """

    PARAMETERS = (Param("k", 5.0, "1/s", "task-space gain K = k I"),
                  Param("eps", 0.04, "1", "singular-value threshold of the damping"),
                  Param("lam_max", 0.04, "1", "maximum damping factor"),
                  Param("robot", "jr2", description="robot description name"))

    def _build(self) -> None:
        self._setup_kin()
        self.law = JPlusLaw(self.kin, self.p["k"], self.p["eps"], self.p["lam_max"], native=self.native)

    def initialize(self, t0: float) -> None:
        self._build()
        for k in ("wheel_cmd", "joint_cmd", "xi_cmd"):
            self.y[k][:] = 0.0

    def do_step(self, t: float, h: float) -> None:
        u, y, law = self.u, self.y, self.law
        if law.native and self._Bc is not None and law.step_native(
                u["pose_d"], u["vel_d"], u["eta"], y["xi_cmd"], y["wheel_cmd"], y["joint_cmd"], y["ee_vehicle_dist"],
                self._Bc):
            return
        eta = u["eta"].copy()
        xi = law(u["pose_d"], u["vel_d"], eta)
        self._emit(xi, eta, law.p_ee)

    def set_state(self, state) -> None:
        super().set_state(state)
        self._build()
