"""Actuator fault-tolerant kinematic control of the four-mecanum platform (thesis 4.2.5, 5.5).

Conventions (ours; the thesis' equations mix them up)
-----------------------------------------------------
* ``eta = [x, y, psi]`` (m, m, rad) inertial pose, ``xi = [u, v, r]`` body twist, ``eta_dot = J(psi) xi``
  with ``J`` the planar rotation (so ``J⁻¹ = Jᵀ``; the thesis' ``J⁻¹ ∈ R^{3×1}`` and ``Jᵀ(eta_dot)`` are typos).
* ``B`` (4x3) is OUR inverse-kinematics matrix, ``w = B xi`` (:mod:`mm_cosim.kinematics.mecanum`).
  The thesis writes the forward map ``xi = B_th kappa``; with four wheels rolling on the ground
  (slip shared in the least-squares sense) ``B_th = B⁺`` (3x4).
* Kinematic law (4.74): ``xi_c = J(psi)ᵀ [eta_d_dot + Kp (eta_d - eta)]``, yaw error wrapped
  to (-pi, pi]; ``Kp = 2``. With an exact plant ``e_dot = -Kp e`` (Lyapunov ``V = |e|²/2``).

Allocation ``xi_c -> w`` (``allocation`` parameter), with ``h`` the wheel health (1 healthy, 0 failed):

* no failed wheel: ``w = B xi_c`` (= ``(B⁺)⁺ xi_c``, the Moore-Penrose inverse of the 4-wheel map);
* one failed wheel, ``"pi"`` (thesis 5.4, "inverse of the reduced B"): the 3-wheel platform's
  kinematics ``xi = B_r⁻¹ w_live`` with ``B_r`` = the live rows of ``B`` (the failed wheel assumed to
  roll freely), inverted: ``w_live = B_r xi_c``, ``w_fail = 0``. The other reading, the inverse of
  ``B_th`` without the failed column, equals the binary-``H`` weighted inverse below exactly
  (tested), so it cannot be what the thesis compares against;
* one failed wheel, ``"wpi"`` (weighted pseudo-inverse ``(B_th H)⁺``): ``w = H B_thᵀ (B_th H B_thᵀ)⁻¹ xi_c``,
  the minimum-``Σ w_i²/h_i`` solution of ``B_th w = xi_c``; for a binary ``H`` it is ``(B_th H)⁺ xi_c``.
  It is continuous in ``H``; ``H`` is low-passed (``tau_h``) so the load moves to the live wheels
  without a jump. Exact when the failed wheel is stopped (a velocity-mode drive commanded 0);
* two failed wheels (under-actuated, thesis 5.5.1-5.5.2): line-of-sight guidance on the
  differential-drive reduction of the two live wheels (:func:`diff_drive_reduction`): the live
  twists span a translation along body direction ``d`` and rotations about points of one line
  (the "axle"); its point ``Q`` nearest the body origin moves like a unicycle with heading
  ``psi + angle(d)``. LOS: the point is steered towards the lead point of
  ``v_des = p_d_dot + Kp (p_target - Q)`` (heading gain ``K_psi``, driving backwards when the
  lead point is behind), ``p_target = p_d - e d_w`` on a moving path so that the body origin
  (``Q + e d``) follows ``p_d``, ``p_target = p_d`` at a fixed goal (blended by ``|p_d_dot| / los_v_min``;
  the origin then stops within ``|e|`` of the goal) (the heading loop fades out when ``|v_des| < los_v_min``, so the platform does not
  spin on the spot at a fixed goal); then ``w_live = C⁺ xi`` with ``C = B_th[:, live]`` (3x2, thesis 5.5/5.6).

Wheel commands are scaled uniformly (twist direction kept) to ``|w| <= w_max`` when ``w_max > 0``.
Health comes from the ``health_in`` input (the thesis assumes a detected fault; an injector's
``health`` output is the ground truth) or from a detector comparing the command of
``det_lag_steps`` steps ago (the Jacobi latency of controller -> injector -> plant -> controller)
with the measured wheel speed: ``|w_cmd - w_meas| > det_threshold`` for ``det_time`` s latches a failure.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from ..blocks import POSE_UNITS, Block, Param, Port, config_units, rate_units
from ..errors import ConfigError
from ..kinematics.mecanum import CONFIGS, config_matrix  # noqa: F401  re-exported (old home, kept importable)
from ..robots import load_robot

#: geometry defaults of every S5 block: ``load_robot("ftc_platform")`` (Table 4.4; its wheel
#: diameter is a documented parameter, the claims scale with it only through wheel speeds)
ROBOT = load_robot("ftc_platform")
R0, LX0, LY0 = ROBOT.wheels.radius, ROBOT.wheels.lx, ROBOT.wheels.ly

PAIRS = ((1, 2), (3, 4), (1, 3), (2, 4), (1, 4), (2, 3))
#: pair of LIVE wheels -> thesis name (Tables 5.6/5.7)
PAIR_NAMES = {(1, 2): "front", (3, 4): "rear", (1, 3): "left", (2, 4): "right",
              (1, 4): "primary diagonal", (2, 3): "secondary diagonal"}


def rot(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def allocate_pi(B: np.ndarray, xi: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """Reduced-B allocation: live wheels get their rows of ``B xi``, failed ones 0."""
    w = B @ xi
    w[failed] = 0.0
    return w


def allocate_wpi(B: np.ndarray, xi: np.ndarray, health: np.ndarray, Bth: np.ndarray | None = None) -> np.ndarray:
    """Weighted pseudo-inverse ``H Bthᵀ (Bth H Bthᵀ)⁻¹ xi`` with ``Bth = B⁺`` (see module doc).
    ``Bth``: ``B⁺`` if the caller has it (the controller computes it once), else computed here."""
    if Bth is None:
        Bth = np.linalg.pinv(B)
    H = np.diag(np.clip(health, 0.0, 1.0))
    M = Bth @ H @ Bth.T
    if np.linalg.cond(M) > 1e12:
        raise np.linalg.LinAlgError(f"health {health} leaves fewer than three effective wheels")
    return H @ Bth.T @ np.linalg.solve(M, xi)


def diff_drive_reduction(B: np.ndarray, live) -> dict:
    """Differential-drive reduction of the live wheel pair (0-based indices).

    Returns ``C`` (3x2, twist from the live wheel speeds, the others stopped), the unit
    translation direction ``d`` (body), the unicycle point ``Q`` (body, on the ICR line, nearest
    the origin) and ``e`` with ``origin = Q + e d``.
    """
    Bth = np.linalg.pinv(B)
    C = Bth[:, list(live)]
    if np.linalg.matrix_rank(C, tol=1e-9 * np.abs(C).max()) < 2:
        raise ConfigError(f"live wheels {[i + 1 for i in live]} give a rank-1 twist space", element="health")
    c2 = C[2, :]
    a = np.array([c2[1], -c2[0]])  # C a has zero yaw rate: the pure translation
    t = C @ a
    if np.hypot(t[0], t[1]) < 1e-12:
        raise ConfigError(f"live wheels {[i + 1 for i in live]} cannot translate", element="health")
    d = t[:2] / np.hypot(t[0], t[1])
    a0 = c2 / (c2 @ c2)  # C a0 has yaw rate 1
    c = C @ a0
    q0 = np.array([-c[1], c[0]])  # instantaneous centre of rotation of twist c
    dperp = np.array([-d[1], d[0]])
    Q = q0 - (q0 @ dperp) * dperp
    e = float(-(Q @ d))
    return {"C": C, "d": d, "Q": Q, "e": e, "Cpinv": np.linalg.pinv(C)}


class FTCController(Block):
    """Fault-tolerant kinematic controller of the mecanum platform (module docstring: laws, signs).

    Inputs: ``eta_d``, ``eta_d_dot`` (desired pose m, m, rad and its rate), ``eta`` (measured pose),
    ``health_in`` (wheel health 0..1, used when ``health_source = "input"``), ``wheel_speed``
    (measured, rad/s, for the detector). Outputs: ``wheel_cmd`` (rad/s, FL FR RL RR), ``xi_cmd``
    (body twist realised by the command with the failed wheels stopped), ``health`` (the one
    used), ``mode`` (number of wheels taken as failed).
    """

    DEFAULT_EXPERIMENT = (0.0, 40.0, 0.01)  # the S5 runs: 40 s circle, 10 ms steps

    INPUTS = (Port("eta_d", 3, description="desired pose [x m, y m, psi rad]", units=config_units(3)),
              Port("eta_d_dot", 3, description="desired pose rate [m/s, m/s, rad/s]", units=rate_units(3)),
              Port("eta", 3, description="measured pose [x m, y m, psi rad]", units=config_units(3)),
              Port("health_in", 4, "1", "wheel health FL FR RL RR (1 healthy, 0 failed)", start=1.0),
              Port("wheel_speed", 4, "rad/s", "measured wheel speed FL FR RL RR"))
    OUTPUTS = (Port("wheel_cmd", 4, "rad/s", "wheel speed command FL FR RL RR"),
               Port("xi_cmd", 3, description="commanded body twist [u m/s, v m/s, r rad/s]", units=rate_units(3)),
               Port("health", 4, "1", "wheel health used by the allocation", start=1.0),
               Port("mode", 1, "1", "number of wheels taken as failed"))
    PARAMETERS = (Param("Kp", 2.0, "1/s", "kinematic gain (4.74)", tunable=True),
                  Param("K_psi", 4.0, "1/s", "LOS heading gain (two faults)", tunable=True),
                  Param("allocation", "wpi", "1", "one-fault allocation", choices=("wpi", "pi", "nominal")),
                  Param("health_source", "input", "1", "actuator health from", choices=("input", "detector", "none")),
                  Param("config", 1, "1", "roller configuration 1..4 (docs/ftc.md)"),
                  Param("wheel_radius", R0, "m", "wheel radius (robots/data/ftc_platform.toml)"),
                  Param("lx", LX0, "m", "half wheelbase"),
                  Param("ly", LY0, "m", "half track"),
                  Param("los_v_min", 0.1, "m/s", "LOS: heading loop faded out below this lead speed"),
                  Param("tau_h", 0.3, "s", "health low-pass time constant of the WPI (0: none)"),
                  Param("w_max", ROBOT.base.max_speed / R0, "rad/s",
                        "wheel speed limit, uniform scaling (0: none); default: base max_speed / R"),
                  Param("det_threshold", 0.5, "rad/s", "detector residual threshold"),
                  Param("det_time", 0.1, "s", "detector persistence time"),
                  Param("det_lag_steps", 3, "1", "command-to-measurement latency in steps"))

    def initialize(self, t0: float) -> None:
        p = self.p
        if p["allocation"] not in ("wpi", "pi", "nominal"):
            raise ConfigError(f"allocation must be wpi, pi or nominal, got {p['allocation']!r}", element="allocation")
        if p["health_source"] not in ("input", "detector", "none"):
            raise ConfigError(f"health_source must be input, detector or none, got {p['health_source']!r}",
                              element="health_source")
        self.B = config_matrix(int(p["config"]), p["wheel_radius"], p["lx"], p["ly"])
        self.Bth = np.linalg.pinv(self.B)
        self.h_f = np.ones(4)
        self.det_count = np.zeros(4)
        self.det_failed = np.zeros(4, dtype=bool)
        self.cmd_hist: deque = deque([np.zeros(4)] * (int(p["det_lag_steps"]) + 1),
                                     maxlen=int(p["det_lag_steps"]) + 1)
        self._dd_cache: dict = {}
        self.y["wheel_cmd"][:] = 0.0
        self.y["xi_cmd"][:] = 0.0
        self.y["health"][:] = 1.0
        self.y["mode"][0] = 0

    def _health(self, h: float) -> np.ndarray:
        p = self.p
        if p["health_source"] == "none":
            raw = np.ones(4)
        elif p["health_source"] == "input":
            raw = np.clip(self.u["health_in"], 0.0, 1.0).copy()
        else:
            res = np.abs(self.cmd_hist[-1] - self.u["wheel_speed"])
            self.det_count = np.where(res > p["det_threshold"], self.det_count + h, 0.0)
            self.det_failed |= self.det_count >= p["det_time"] - 1e-12
            raw = np.where(self.det_failed, 0.0, 1.0)
        return raw

    def do_step(self, t: float, h: float) -> None:
        p = self.p
        raw = self._health(h)
        failed = raw < 0.5
        if p["tau_h"] > 0:
            a = 1.0 - np.exp(-h / p["tau_h"])
            self.h_f += a * (raw - self.h_f)
        else:
            self.h_f = raw.copy()
        eta, eta_d, eta_d_dot = self.u["eta"], self.u["eta_d"], self.u["eta_d_dot"]
        nf = int(failed.sum())
        if nf == 0 or p["allocation"] == "nominal":
            xi = self._law(eta, eta_d, eta_d_dot)
            w = self.B @ xi
        elif nf == 1:
            xi = self._law(eta, eta_d, eta_d_dot)
            if p["allocation"] == "pi":
                w = allocate_pi(self.B, xi, failed)
            else:
                w = allocate_wpi(self.B, xi, self.h_f, self.Bth)
        elif nf == 2:
            live = tuple(int(i) for i in np.nonzero(~failed)[0])
            w = self._los(live, eta, eta_d, eta_d_dot)
        else:
            w = np.zeros(4)  # fewer than two live wheels: stop
        if p["w_max"] > 0:
            m = np.abs(w).max()
            if m > p["w_max"]:
                w = w * (p["w_max"] / m)
        w = np.where(failed, 0.0, w) if p["allocation"] != "nominal" else w
        self.y["wheel_cmd"][:] = w
        self.y["xi_cmd"][:] = self.Bth @ w
        self.y["health"][:] = self.h_f
        self.y["mode"][0] = nf
        self.cmd_hist.appendleft(w.copy())

    def _law(self, eta, eta_d, eta_d_dot) -> np.ndarray:
        e = np.asarray(eta_d, dtype=float) - eta
        e[2] = wrap(e[2])
        return rot(float(eta[2])).T @ (np.asarray(eta_d_dot) + self.p["Kp"] * e)

    def _los(self, live, eta, eta_d, eta_d_dot) -> np.ndarray:
        if live not in self._dd_cache:
            self._dd_cache[live] = diff_drive_reduction(self.B, live)
        dd = self._dd_cache[live]
        psi = float(eta[2])
        R2 = rot(psi)[:2, :2]
        d_w = R2 @ dd["d"]
        q_w = np.asarray(eta[:2]) + R2 @ dd["Q"]
        # shift the target by the axle offset only while the path moves: at a fixed goal the
        # shifted target turns with the heading and the platform would circle the goal
        lead = min(1.0, float(np.hypot(*eta_d_dot[:2])) / self.p["los_v_min"])
        target = np.asarray(eta_d[:2]) - lead * dd["e"] * d_w
        v_des = np.asarray(eta_d_dot[:2]) + self.p["Kp"] * (target - q_w)
        speed = float(np.hypot(*v_des))
        if speed < 1e-9:
            return np.zeros(4)
        e_th = wrap(np.arctan2(v_des[1], v_des[0]) - np.arctan2(d_w[1], d_w[0]))
        if abs(e_th) > np.pi / 2:  # lead point behind: drive backwards
            e_th = wrap(e_th + np.pi)
        v = float(v_des @ d_w)
        # near a fixed goal the line of sight turns fast with tiny moves: fade the heading
        # loop out below los_v_min, else the platform spins on the spot around the goal
        omega = self.p["K_psi"] * e_th * min(1.0, speed / self.p["los_v_min"])
        Q = dd["Q"]
        xi = np.array([v * dd["d"][0] + omega * Q[1], v * dd["d"][1] - omega * Q[0], omega])
        w = np.zeros(4)
        w[list(live)] = dd["Cpinv"] @ xi
        return w


class FTCTrajectory(Block):
    """Desired platform pose for S5: ``circle`` (radius ``radius``, period ``period``, starting at
    ``(x0, y0)`` heading +x, counter-clockwise, constant yaw ``psi_d``) or ``setpoint`` (constant
    ``(x_goal, y_goal, psi_d)``).

    Outputs: ``eta_d``, ``eta_d_dot`` ([m, m, rad], [m/s, m/s, rad/s]) and ``pose_d``
    ([x, y, 0, 0, 0, psi], for the tracking metrics against the plant's ``ee_pose``).
    """

    DEFAULT_EXPERIMENT = (0.0, 40.0, 0.01)  # the S5 runs: 40 s circle, 10 ms steps

    OUTPUTS = (Port("eta_d", 3, description="desired pose [x m, y m, psi rad]", units=config_units(3)),
               Port("eta_d_dot", 3, description="desired pose rate [m/s, m/s, rad/s]", units=rate_units(3)),
               Port("pose_d", 6, description="desired pose [x, y, z, roll, pitch, yaw] (m, rad)", units=POSE_UNITS))
    PARAMETERS = (Param("kind", "circle", "1", "reference kind", choices=("circle", "setpoint")),
                  Param("radius", 1.0, "m", "circle radius"),
                  Param("period", 40.0, "s", "circle period"),
                  Param("x0", 0.0, "m", "circle start x"), Param("y0", 0.0, "m", "circle start y"),
                  Param("psi_d", 0.0, "rad", "desired yaw"),
                  Param("x_goal", 10.0, "m", "set-point x"), Param("y_goal", 10.0, "m", "set-point y"))

    def initialize(self, t0: float) -> None:
        if self.p["kind"] not in ("circle", "setpoint"):
            raise ConfigError(f"kind must be circle or setpoint, got {self.p['kind']!r}", element="kind")
        if self.p["kind"] == "circle" and (self.p["radius"] <= 0 or self.p["period"] <= 0):
            raise ConfigError("circle radius and period must be > 0", element="radius")
        self._eval(t0)

    def _eval(self, t: float) -> None:
        p = self.p
        if p["kind"] == "setpoint":
            eta, deta = np.array([p["x_goal"], p["y_goal"], p["psi_d"]]), np.zeros(3)
        else:
            om = 2 * np.pi / p["period"]
            r = p["radius"]
            a = om * t - np.pi / 2
            eta = np.array([p["x0"] + r * np.cos(a), p["y0"] + r + r * np.sin(a), p["psi_d"]])
            deta = np.array([-r * om * np.sin(a), r * om * np.cos(a), 0.0])
        self.y["eta_d"][:] = eta
        self.y["eta_d_dot"][:] = deta
        self.y["pose_d"][:] = [eta[0], eta[1], 0.0, 0.0, 0.0, eta[2]]

    def do_step(self, t: float, h: float) -> None:
        self._eval(t + h)
