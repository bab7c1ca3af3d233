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

import numpy as np

from ..blocks import Param, Port, config_units
from ..errors import ConfigError
from .jplus import (KinematicControllerBase, WholeBodyKinematics, cross, damped_pinv, jr2_kinematics, rotz,
                    rpy_matrix, wrap)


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


class ResolvedMotionLaw:
    """Stateful resolved-motion law; ``__call__(pose_d, vel_d, eta, h) -> ξ`` (9,)."""

    def __init__(self, kin: WholeBodyKinematics, lam: float = 3.0, R_min: float = 0.7,
                 max_branch_step: float = 0.2, eps: float = 0.02, lam_max: float = 0.02):
        if not lam > 0:
            raise ConfigError(f"gain Lambda must be > 0, got {lam}", element="lam")
        if not R_min > kin.L_v:
            raise ConfigError(f"R_min = {R_min} m must exceed L_v = {kin.L_v} m", element="R_min")
        self.kin, self.lam, self.R_min = kin, float(lam), float(R_min)
        kin.arm.max_branch_step = float(max_branch_step)
        self.eps, self.lam_max = float(eps), float(lam_max)
        self.started = False

    def reset(self) -> None:
        self.started = False

    def desired(self, pose_d, vel_d, eta, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(η_d, η̇_d) for the current target; advances the internal tractrix/IK state."""
        kin = self.kin
        pose_d, vel_d, eta = (np.asarray(x, dtype=float) for x in (pose_d, vel_d, eta))
        pd, vd, wd = pose_d[:3], vel_d[:3], vel_d[3:]
        if not self.started:
            self.pv, self.th = eta[:2].copy(), float(eta[2])
            self.qd, self.qd_dot = eta[3:].copy(), np.zeros(kin.n - 3)
        los = pd[:2] - self.pv
        dist = np.linalg.norm(los)
        u = los / dist if dist > 1e-9 else np.array([np.cos(self.th), np.sin(self.th)])
        self.pv = pd[:2] - self.R_min * u
        self.th = self.th + float(wrap(np.arctan2(u[1], u[0]) - self.th))
        uperp = np.array([-u[1], u[0]])
        pv_dot = (vd[:2] @ u) * u
        th_dot = float(vd[:2] @ uperp) / self.R_min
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
        eta = np.asarray(eta, dtype=float)
        eta_d, eta_d_dot = self.desired(pose_d, vel_d, eta, h)
        e = eta_d - eta
        e[2] = wrap(e[2])
        self.eta_d = eta_d
        return self.kin.J1_inv(eta) @ (eta_d_dot + self.lam * e)


class ResolvedMotionController(KinematicControllerBase):
    """Resolved-motion kinematic control (thesis 4.40-4.44), velocity-mode plant.

    Ports: see :class:`~mm_cosim.control.jplus.KinematicControllerBase`, plus ``eta_d`` (9)
    the resolved configuration [x_vd, y_vd (m), θ_vd (rad, unwrapped), θ_dm (rad)].
    ``R_min`` = 0 selects :func:`dexterous_r_min`.
    """

    OUTPUTS = KinematicControllerBase.OUTPUTS + (
        Port("eta_d", 9, description="resolved configuration [x y m, psi rad, joints rad]", units=config_units(9)),)
    PARAMETERS = (Param("lam", 3.0, "1/s", "configuration-space gain Lambda = lam I"),
                  Param("R_min", 0.0, "m", "minimum safe vehicle-EE radius (0 = from the dexterous workspace)"),
                  Param("max_branch_step", 0.2, "rad", "largest IK change per step before holding the branch"),
                  Param("robot", "jr2", description="robot description name"))

    def _build(self) -> None:
        self._setup_kin()
        r = self.p["R_min"] or dexterous_r_min(self.robot, self.kin)
        self.law = ResolvedMotionLaw(self.kin, self.p["lam"], r, self.p["max_branch_step"])

    def initialize(self, t0: float) -> None:
        self._build()
        for k in ("wheel_cmd", "joint_cmd", "xi_cmd", "eta_d"):
            self.y[k][:] = 0.0

    def do_step(self, t: float, h: float) -> None:
        eta = self.u["eta"].copy()
        xi = self.law(self.u["pose_d"], self.u["vel_d"], eta, h)
        self.y["eta_d"][:] = self.law.eta_d
        self._emit(xi, eta)

    def get_state(self):
        st = super().get_state()
        L = self.law
        st["_law"] = {"started": L.started, **({"pv": L.pv.tolist(), "th": L.th, "qd": L.qd.tolist(),
                                                "qd_dot": L.qd_dot.tolist()} if L.started else {})}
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
