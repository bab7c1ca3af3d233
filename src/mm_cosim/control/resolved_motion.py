"""Resolved-motion kinematic control in configuration space (thesis 4.40-4.44).

Two steps resolve the redundant 9-dof pose task (6 equations, 9 unknowns):

1. **Vehicle by line of sight (4.42)** with a minimum safe radius ``R_min`` between the
   vehicle frame and the end-effector (EE). The thesis writes
   ``θ_vd = atan2(ẏ_d, ẋ_d)``, ``x_vd = x_d - R_min cos θ_vd``, ``y_vd = y_d - R_min sin θ_vd``;
   that heading is undefined when the EE is at rest (start and end of every trajectory) and
   flips by π when the path velocity reverses. We take the *line of sight from the vehicle to
   the EE target* as the heading: ``u = (p_d - p_v)/|p_d - p_v|`` (horizontal),
   ``p_vd = p_d - R_min u``, ``θ_vd = atan2(u_y, u_x)`` (unwrapped). Updating ``u`` from the
   previous vehicle point each step makes ``p_vd`` the tractrix of ``p_d`` (a tow bar of
   length R_min): on straight stretches ``θ_vd → atan2(ẏ_d, ẋ_d)``, i.e. (4.42), while at rest
   the heading simply holds. Its velocity is analytic (no differentiation of ``η_d``)::

       ṗ_vd = (ṗ_d·u) u,   θ̇_vd = (ṗ_d·u⊥)/R_min,   u⊥ = ẑ × u.

   That is ``heading = 0`` (tractrix, the default and the shipped results); ``heading = 1``
   is (4.42) as printed, the heading along the path tangent, with the at-rest and reversal
   cases handled as documented in :class:`ResolvedMotionLaw`.

2. **Arm joints from the remaining pose (4.43-4.44)**: in the arm base frame the EE target is
   ``μ = [R_min - L_v, 0, z_d - d_v - d_1]`` (the thesis writes ``z_d - d_v`` with its base
   height folded in) with orientation ``R_abᵀ R_d``; ``η_dm`` = the IK of ``μ`` seeded at the
   previous ``η_dm``: the closed-form IK (:mod:`mm_cosim.kinematics.ik`), branch nearest to
   the previous ``η_dm`` within the joint limits. ``η̇_dm = J_arm(η_dm)⁺ [v_rel; ω_rel]`` with
   the EE twist relative to the moving arm base, so ``η̇_d`` is consistent with ``η_d``
   without finite differences of IK solutions. If the nearest branch is more than
   ``max_branch_step`` away from the previous ``η_dm`` (a branch switch at a singularity or
   a joint wrapped by 2π at its limit), ``η_dm`` continues from the previous value by a
   damped-Newton correction instead (:class:`~mm_cosim.control.jplus.ArmKinematics`), so a
   branch switch never becomes a command jump.

Law (4.40; the thesis prints ``J1ᵀ`` for ``J1⁻¹``, equal because J1 is a rotation)::

    ξ = J1(η)⁻¹ (η̇_d + Λ η̃),   η̃ = η_d - η   (yaw difference wrapped to (-π, π])

so ``η̃̇ = -Λ η̃`` with a perfect velocity loop (Lyapunov ``V = ½η̃ᵀη̃``, 4.47-4.52).

**Choice of R_min** (:func:`dexterous_r_min`): the arm's dexterous workspace is where the
wrist centre can reach every point of the sphere of radius ``ρ_t`` (wrist centre to flange)
around the EE: ``|a2 - a3| + ρ_t ≤ |p_EE - p_shoulder| ≤ a2 + a3 - ρ_t``. We put the EE on the
middle of that shell at the EE home height, ``R_min = L_v + sqrt(r_mid² - Δz²)``, and require
it to keep the EE ``ρ_t`` outside the vehicle's half length. For JR2 (AUBO-i5) this gives
R_min ≈ 0.70 m.
"""
from __future__ import annotations

import math

import numpy as np

from ..blocks import Param, Port, config_units
from ..errors import ConfigError
from .jplus import (_B0, KinematicControllerBase, NativeSwitch, WholeBodyKinematics, cross, damped_pinv,
                    damped_solve, jr2_kinematics, rotz, rpy_matrix, rpy_matrix_scalar, wrap)


def dexterous_r_min(robot, kin: WholeBodyKinematics) -> float:
    """R_min (m) on the middle of the dexterous shell at the EE home height (module docstring)."""
    arm = kin.arm
    q0 = np.asarray(robot.arm.home, dtype=float)
    fr = arm.frames(q0)
    flange = arm.fk(q0)[:3, 3]
    rho_t = float(np.linalg.norm(flange - fr[3][:3, 3]))  # wrist centre (frame 4) to flange
    a = sorted(abs(x) for x in arm.a if abs(x) > 1e-9)[-2:]
    r_in, r_out = abs(a[1] - a[0]) + rho_t, a[0] + a[1] - rho_t
    if r_out <= r_in:
        raise ConfigError("arm has no dexterous workspace (a2 + a3 - 2 rho_t <= |a2 - a3|)", element="R_min")
    r_mid = 0.5 * (r_in + r_out)
    dz = flange[2] - fr[1][2, 3]  # EE home height above the shoulder (frame 2) origin
    r_arm = np.sqrt(max(r_mid ** 2 - dz ** 2, 0.0))
    return float(max(kin.L_v + r_arm, 0.5 * robot.base.length + rho_t))


HEADINGS = {0: "tractrix", 1: "line_of_sight"}
#: below this horizontal EE target speed (m/s) the line-of-sight heading is held
V_REST = 1e-3


class ResolvedMotionLaw(NativeSwitch):
    """Stateful resolved-motion law; ``__call__(pose_d, vel_d, eta, h) -> ξ`` (9,).

    ``heading`` (Integer, so that every tool can set it): ``0`` = tractrix (the module
    docstring; default, the shipped results), ``1`` = line of sight (thesis 4.42)::

        θ_vd = atan2(ẏ_d, ẋ_d),  p_vd = p_d - R_min [cos θ_vd, sin θ_vd]

    with ``θ_vd`` unwrapped (continuous) and two cases the thesis leaves open:

    * **at rest** (``|ṗ_d,xy| < V_REST`` = 1 mm/s: before the start, at the end, at the turning
      point of an out-and-back path) the heading is held (``θ̇_vd = 0``); before the first
      motion it is the measured vehicle heading;
    * **reversal** (the path tangent turns by more than π/2 from the held heading: an
      out-and-back path, a cusp): the heading follows the *reversed* tangent and the vehicle
      keeps its side of the EE (drives backwards) instead of swinging around it by π, which
      would make ``η_d`` jump by ``2 R_min``. The first motion from rest takes the tangent as is.

    ``θ̇_vd`` is the backward difference of the unwrapped heading over ``h`` (the controller
    has no acceleration input; 0 on the first moving step), ``ṗ_vd = ṗ_d + R_min θ̇_vd
    [sin θ_vd, -cos θ_vd]``.

    ``fast=True`` (default): scalar math for the vehicle target and frames, the IK Newton
    steps and the arm Jacobian on the compiled arm (:meth:`ArmKinematics.compiled`),
    ``J⁺_λ v`` by :func:`~mm_cosim.control.jplus.damped_solve`; with ``native`` (None: when
    gcc is there) the whole step is one call of the C kernel (:meth:`step_native`,
    :mod:`mm_cosim.kinematics.native`), the closed-form IK staying in Python.
    ``fast=False``: the plain numpy reference (:meth:`desired_reference`); all agree to 1e-9
    (tests/test_fastpath_s3.py). The state ``pv``, ``th``, ``qd``, ``qd_dot``, ``moved`` are
    views of one array the kernel updates.
    """

    def __init__(self, kin: WholeBodyKinematics, lam: float = 3.0, R_min: float = 0.7,
                 max_branch_step: float = 0.2, eps: float = 0.02, lam_max: float = 0.02,
                 heading: int = 0, fast: bool = True, native: bool | None = None):
        if not lam > 0:
            raise ConfigError(f"gain Lambda must be > 0, got {lam}", element="lam")
        if not R_min > kin.L_v:
            raise ConfigError(f"R_min = {R_min} m must exceed L_v = {kin.L_v} m", element="R_min")
        if heading not in HEADINGS or isinstance(heading, bool):
            raise ConfigError(f"heading must be 0 (tractrix) or 1 (line_of_sight), got {heading!r}",
                              element="heading")
        self.kin, self.lam, self.R_min = kin, float(lam), float(R_min)
        kin.arm.max_branch_step = float(max_branch_step)
        self.eps, self.lam_max = float(eps), float(lam_max)
        self.heading = int(heading)
        self.fast = bool(fast)
        n = kin.n - 3
        self._n = n
        # the state [pv (2), th, qd (n), qd_dot (n), moved]: one array the C kernel updates
        self._st = np.zeros(4 + 2 * n)
        self._ctx = None
        if self.fast:
            self._pk = kin.compiled()
            kin.arm.compiled()
            self._v = np.empty(6)
            arm = kin.arm
            self._ctx = kin.native_ctx(13, [self.R_min, self.lam, self.eps, self.lam_max, arm.max_branch_step,
                                            V_REST, *arm._lo, *arm._hi], native)
            if self._ctx is not None:
                self._wk = np.zeros(24 + 6 * n)
                self._wkJ = self._wk[24:].reshape(6, n)
                self._xi, self._wheel, self._joint = np.zeros(kin.n), np.zeros(4), np.zeros(n)
                self._eta_d, self._dist = np.zeros(kin.n), np.zeros(1)
                self._ctx.set(2, self._st)
                self._ctx.set(12, self._wk)
                lib = kin._native
                self._target, self._finish = lib.mm_rm_target, lib.mm_rm_finish
        self.started = False

    # the law state, views into ``_st``
    pv = property(lambda self: self._st[0:2], lambda self, v: self._st.__setitem__(slice(0, 2), v))
    th = property(lambda self: float(self._st[2]), lambda self, v: self._st.__setitem__(2, v))
    qd = property(lambda self: self._st[3:3 + self._n],
                  lambda self, v: self._st.__setitem__(slice(3, 3 + self._n), v))
    qd_dot = property(lambda self: self._st[3 + self._n:3 + 2 * self._n],
                      lambda self, v: self._st.__setitem__(slice(3 + self._n, 3 + 2 * self._n), v))
    moved = property(lambda self: bool(self._st[3 + 2 * self._n]),
                     lambda self, v: self._st.__setitem__(3 + 2 * self._n, 1.0 if v else 0.0))

    def reset(self) -> None:
        self.started = False

    def step_native(self, pose_d, vel_d, eta, h: float, xi, wheel, joint, eta_d, dist, B) -> None:
        """One step in the C kernel, outputs written into float64 arrays ``xi`` (n), ``wheel``
        (4, ``B @ ξ_b``), ``joint``, ``eta_d`` (n) and ``dist`` (1, horizontal vehicle-EE
        distance). The closed-form IK (cold start, branch guard) and a singular damped system
        stay in Python, with the same methods as :meth:`desired`."""
        c = self._ctx
        if not self.started:
            self._start(eta)
        c.bind(3, pose_d)
        c.bind(4, vel_d)
        c.bind(5, eta)
        c.set(6, xi)
        c.set(7, wheel)
        c.set(8, joint)
        c.set(9, eta_d)
        c.set(10, dist)
        c.set(11, B)
        rc = self._target(c.addr, h, self.heading, self.started)
        have_j = 1
        if rc == 4:
            self.kin.arm.switch_refused += 1  # accepted outside the limits (ik_warm_fast)
        elif rc:
            wk, arm = self._wk, self.kin.arm
            Rt, pt = wk[6:15].reshape(3, 3).tolist(), wk[15:18].tolist()
            if rc == 1:
                self.qd, J = arm.ik_warm_fast(Rt, pt, self.qd)
                if J is None:
                    have_j = 0
                else:
                    self._wkJ[:] = J
            else:
                T_rel = np.eye(4)
                T_rel[:3, :3] = Rt
                T_rel[:3, 3] = pt
                self.qd, have_j = arm.closed_form_step(T_rel, self.qd, False, fast=True), 0
        if self._finish(c.addr, have_j, 0):  # singular: J is in the work array now
            self.qd_dot, _ = damped_solve(self._wkJ, self._wk[18:24], self.eps, self.lam_max)
            self._finish(c.addr, 1, 1)
        self.started = True
        self.eta_d = eta_d

    def _start(self, eta) -> None:
        self.pv, self.th = np.array(eta[:2], dtype=float), float(eta[2])
        self.qd, self.qd_dot = np.array(eta[3:], dtype=float), np.zeros(self.kin.n - 3)
        self.moved = False

    # ------------------------------------------------------------------ vehicle target
    def _line_of_sight(self, pdx, pdy, vdx, vdy, h) -> tuple[float, float, float, float, float, float]:
        """(x_vd, y_vd, θ_vd, ẋ_vd, ẏ_vd, θ̇_vd) by 4.42 (class docstring); advances the state."""
        th0 = self.th
        th = th0
        th_dot = 0.0
        if math.hypot(vdx, vdy) >= V_REST:
            cand = math.atan2(vdy, vdx)
            dth = (cand - th0 + math.pi) % (2 * math.pi) - math.pi
            if self.moved and abs(dth) > 0.5 * math.pi:  # reversal: keep the side, drive backwards
                dth = (dth + 2 * math.pi) % (2 * math.pi) - math.pi
            th = th0 + dth
            th_dot = dth / h if (self.moved and h > 0) else 0.0
            self.moved = True
        c, s = math.cos(th), math.sin(th)
        R = self.R_min
        self.th = th
        return pdx - R * c, pdy - R * s, th, vdx + R * th_dot * s, vdy - R * th_dot * c, th_dot

    def _tractrix(self, pdx, pdy, vdx, vdy) -> tuple[float, float, float, float, float, float]:
        """The tractrix target (module docstring) in scalar math; advances the state."""
        lx, ly = pdx - float(self.pv[0]), pdy - float(self.pv[1])
        dist = math.sqrt(lx * lx + ly * ly)
        if dist > 1e-9:
            ux, uy = lx / dist, ly / dist
        else:
            ux, uy = math.cos(self.th), math.sin(self.th)
        R = self.R_min
        th = self.th + ((math.atan2(uy, ux) - self.th + math.pi) % (2 * math.pi) - math.pi)
        self.th = th
        a = vdx * ux + vdy * uy
        return pdx - R * ux, pdy - R * uy, th, a * ux, a * uy, (-vdx * uy + vdy * ux) / R

    # ------------------------------------------------------------------ desired configuration
    def desired(self, pose_d, vel_d, eta, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(η_d, η̇_d) for the current target; advances the internal heading/IK state."""
        if not self.fast:
            return self.desired_reference(pose_d, vel_d, eta, h)
        kin = self.kin
        if not self.started:
            self._start(eta)
        pdx, pdy, pdz, ro, pi, ya = np.asarray(pose_d, dtype=float).tolist()[:6]
        vdx, vdy, vdz, wdx, wdy, wdz = np.asarray(vel_d, dtype=float).tolist()[:6]
        if self.heading == 0:
            pvx, pvy, th, pvdx, pvdy, th_dot = self._tractrix(pdx, pdy, vdx, vdy)
        else:
            pvx, pvy, th, pvdx, pvdy, th_dot = self._line_of_sight(pdx, pdy, vdx, vdy, h)
        self.pv[0], self.pv[1] = pvx, pvy
        # arm base (desired) and the EE target relative to it
        cv, sv = math.cos(th), math.sin(th)
        L, d1 = kin.L_v, kin.d_1
        abx, aby, abz = pvx + cv * L, pvy + sv * L, kin.d_v + d1   # p_ab = p_v + Rz(θ)[L_v, 0, d_1]
        ca, sa = math.cos(th + kin.mount_yaw), math.sin(th + kin.mount_yaw)
        Rd = rpy_matrix_scalar(ro, pi, ya)
        # R_abᵀ R_d and R_abᵀ (p_d - p_ab), R_ab = Rz(θ + mount_yaw)
        Rt = [[ca * Rd[0][j] + sa * Rd[1][j] for j in range(3)],
              [-sa * Rd[0][j] + ca * Rd[1][j] for j in range(3)],
              list(Rd[2])]
        dx, dy, dz = pdx - abx, pdy - aby, pdz - abz
        pt = (ca * dx + sa * dy, -sa * dx + ca * dy, dz)
        arm = kin.arm
        if self.started:
            self.qd, J = arm.ik_warm_fast(Rt, pt, self.qd)
        else:
            T_rel = np.eye(4)
            T_rel[:3, :3] = Rt
            T_rel[:3, 3] = pt
            self.qd, J = arm.closed_form_step(T_rel, self.qd, False, fast=True), None
        if J is None:
            J = arm.compiled().jacobian(self.qd)
        # EE twist relative to the moving arm base: pab_dot = ṗ_v + ω_v × (p_ab - p_v)
        rx, ry = abx - pvx, aby - pvy
        pabx, paby = pvdx - th_dot * ry, pvdy + th_dot * rx
        # v_rel = R_abᵀ (v_d - pab_dot - ω_v × (p_d - p_ab)),  ω_v × d = θ̇ (-d_y, d_x, 0)
        ax, ay = vdx - pabx + th_dot * dy, vdy - paby - th_dot * dx
        v = self._v
        v[:] = (ca * ax + sa * ay, -sa * ax + ca * ay, vdz,
                ca * wdx + sa * wdy, -sa * wdx + ca * wdy, wdz - th_dot)
        self.qd_dot, _ = damped_solve(J, v, self.eps, self.lam_max)
        self.started = True
        self._last = (pvx, pvy, th, pvdx, pvdy, th_dot)
        eta_d = np.empty(kin.n)
        eta_d[0], eta_d[1], eta_d[2] = pvx, pvy, th
        eta_d[3:] = self.qd
        eta_d_dot = np.empty(kin.n)
        eta_d_dot[0], eta_d_dot[1], eta_d_dot[2] = pvdx, pvdy, th_dot
        eta_d_dot[3:] = self.qd_dot
        return eta_d, eta_d_dot

    def desired_reference(self, pose_d, vel_d, eta, h: float) -> tuple[np.ndarray, np.ndarray]:
        """The plain numpy :meth:`desired` (WholeBodyKinematics/RobotKinematics, SVD)."""
        kin = self.kin
        pose_d, vel_d, eta = (np.asarray(x, dtype=float) for x in (pose_d, vel_d, eta))
        pd, vd, wd = pose_d[:3], vel_d[:3], vel_d[3:]
        if not self.started:
            self._start(eta)
        if self.heading == 0:
            los = pd[:2] - self.pv
            dist = np.linalg.norm(los)
            u = los / dist if dist > 1e-9 else np.array([np.cos(self.th), np.sin(self.th)])
            self.pv = pd[:2] - self.R_min * u
            self.th = self.th + float(wrap(np.arctan2(u[1], u[0]) - self.th))
            uperp = np.array([-u[1], u[0]])
            pv_dot = (vd[:2] @ u) * u
            th_dot = float(vd[:2] @ uperp) / self.R_min
        else:
            pvx, pvy, _, pvdx, pvdy, th_dot = self._line_of_sight(pd[0], pd[1], vd[0], vd[1], h)
            self.pv, pv_dot = np.array([pvx, pvy]), np.array([pvdx, pvdy])
        # arm base (desired) and the EE target relative to it
        Rv = rotz(self.th)
        pv3 = np.array([self.pv[0], self.pv[1], kin.d_v])
        p_ab = pv3 + Rv @ np.array([kin.L_v, 0.0, kin.d_1])
        R_ab = rotz(self.th + kin.mount_yaw)
        T_rel = np.eye(4)
        T_rel[:3, :3] = R_ab.T @ rpy_matrix(pose_d[3:6])
        T_rel[:3, 3] = R_ab.T @ (pd - p_ab)
        self.qd = kin.arm.ik(T_rel, self.qd, warm=self.started)
        w_v = np.array([0.0, 0.0, th_dot])
        pab_dot = np.array([pv_dot[0], pv_dot[1], 0.0]) + cross(w_v, p_ab - pv3)
        v_rel = R_ab.T @ (vd - pab_dot - cross(w_v, pd - p_ab))
        w_rel = R_ab.T @ (wd - w_v)
        Jp, _ = damped_pinv(kin.arm.jacobian(self.qd), self.eps, self.lam_max)
        self.qd_dot = Jp @ np.concatenate([v_rel, w_rel])
        self.started = True
        eta_d = np.concatenate([self.pv, [self.th], self.qd])
        eta_d_dot = np.concatenate([pv_dot, [th_dot], self.qd_dot])
        return eta_d, eta_d_dot

    def __call__(self, pose_d, vel_d, eta, h: float) -> np.ndarray:
        if self.native:
            self.step_native(pose_d, vel_d, eta, h, self._xi, self._wheel, self._joint, self._eta_d, self._dist,
                             _B0)
            self.eta_d = self._eta_d.copy()
            return self._xi.copy()
        eta = np.asarray(eta, dtype=float)
        eta_d, eta_d_dot = self.desired(pose_d, vel_d, eta, h)
        self.eta_d = eta_d
        if not self.fast:
            e = eta_d - eta
            e[2] = wrap(e[2])
            return self.kin.J1_inv(eta) @ (eta_d_dot + self.lam * e)
        # ξ = J1⁻¹ (η̇_d + Λ η̃) in scalars (J1⁻¹ turns the base rows, the joints pass)
        lam = self.lam
        pvx, pvy, th, pvdx, pvdy, th_dot = self._last
        el = eta.tolist()
        psi = el[2]
        bx, by = pvdx + lam * (pvx - el[0]), pvdy + lam * (pvy - el[1])
        epsi = (th - psi + math.pi) % (2 * math.pi) - math.pi
        c, s = math.cos(psi), math.sin(psi)
        return np.array([c * bx + s * by, -s * bx + c * by, th_dot + lam * epsi]
                        + [v + lam * (q - e) for v, q, e in zip(self.qd_dot.tolist(), self.qd.tolist(), el[3:])])


class ResolvedMotionController(KinematicControllerBase):
    """Resolved-motion kinematic control (thesis 4.40-4.44), velocity-mode plant.

    Ports: see :class:`~mm_cosim.control.jplus.KinematicControllerBase`, plus ``eta_d`` (9)
    the resolved configuration [x_vd, y_vd (m), θ_vd (rad, unwrapped), θ_dm (rad)].
    ``R_min`` = 0 selects :func:`dexterous_r_min`. ``heading`` (Integer): 0 = tractrix
    (default), 1 = line of sight (thesis 4.42, see :class:`ResolvedMotionLaw`).
    """

    OUTPUTS = KinematicControllerBase.OUTPUTS + (
        Port("eta_d", 9, description="resolved configuration [x y m, psi rad, joints rad]", units=config_units(9)),)
    PARAMETERS = (Param("lam", 3.0, "1/s", "configuration-space gain Lambda = lam I"),
                  Param("R_min", 0.0, "m", "minimum safe vehicle-EE radius (0 = from the dexterous workspace)"),
                  Param("max_branch_step", 0.2, "rad", "largest IK change per step before holding the branch"),
                  Param("robot", "jr2", description="robot description name"),
                  Param("heading", 0, "1", "vehicle heading: 0 = tractrix, 1 = line_of_sight (thesis 4.42)"))

    def _build(self) -> None:
        self._setup_kin()
        r = self.p["R_min"] or dexterous_r_min(self.robot, self.kin)
        self.law = ResolvedMotionLaw(self.kin, self.p["lam"], r, self.p["max_branch_step"],
                                     heading=int(self.p["heading"]), native=self.native)

    def initialize(self, t0: float) -> None:
        self._build()
        for k in ("wheel_cmd", "joint_cmd", "xi_cmd", "eta_d"):
            self.y[k][:] = 0.0

    def do_step(self, t: float, h: float) -> None:
        law, u, y = self.law, self.u, self.y
        if law.native and self._Bc is not None:
            law.step_native(u["pose_d"], u["vel_d"], u["eta"], h, y["xi_cmd"], y["wheel_cmd"], y["joint_cmd"],
                            y["eta_d"], y["ee_vehicle_dist"], self._Bc)
            return
        eta = self.u["eta"].copy()
        xi = self.law(self.u["pose_d"], self.u["vel_d"], eta, h)
        self.y["eta_d"][:] = self.law.eta_d
        self._emit(xi, eta)

    def get_state(self):
        st = super().get_state()
        L = self.law
        st["_law"] = {"started": L.started, **({"pv": L.pv.tolist(), "th": L.th, "qd": L.qd.tolist(),
                                                "qd_dot": L.qd_dot.tolist(), "moved": L.moved}
                                               if L.started else {})}
        return st

    def set_state(self, state) -> None:
        state = dict(state)
        law = state.pop("_law", {"started": False})
        super().set_state(state)
        self._build()
        self.law.started = law["started"]
        if law["started"]:
            self.law.pv, self.law.th = np.array(law["pv"]), law["th"]
            self.law.qd, self.law.qd_dot = np.array(law["qd"]), np.array(law["qd_dot"])
            self.law.moved = bool(law.get("moved", False))
