"""Spatial 6-D pose trajectories of scenario S3/S4 (thesis Fig. 4.7, 4.16): eight, infinity,
circle, square with blended corners, and a cubic point-to-point profile.

Every shape starts at the ``home`` pose, runs once and returns to ``home``:

* pose ``[x, y, z, roll, pitch, yaw]`` (m, rad), world frame, ``R = Rz(yaw) Ry(pitch) Rx(roll)``;
  the angles are continuous (never wrapped to ±π);
* velocity ``[ẋ, ẏ, ż, ωx, ωy, ωz]`` (m/s, rad/s): linear velocity and the *angular velocity
  in the world frame* (not Euler-angle rates, so no Euler singularity reaches a controller);
* acceleration ``[ẍ, ÿ, z̈, ω̇x, ω̇y, ω̇z]`` (m/s², rad/s²).

Construction: a path ``d(σ)`` (3-D offset from home, ``d(0) = d(1) = 0``) and an orientation
offset ``o(σ)`` (added to home roll/pitch/yaw) are functions of a path parameter σ ∈ [0, 1]
with analytic first and second derivatives. Time enters through ``σ = s(τ)``,
``τ = (t - t_start)/duration`` clamped to [0, 1]; closed shapes use the quintic
``s = 10τ³ - 15τ⁴ + 6τ⁵`` (zero velocity and acceleration at start and end), the cubic
profile uses ``s = τ`` (the profile itself is the cubic). Chain rule:
``ṗ = d' σ̇``, ``p̈ = d'' σ̇² + d' σ̈``.

Shapes (φ = 2πσ; ``size = [a, b, c]`` m; ``rot_amp = [A_roll, A_pitch, A_yaw]`` rad):

=========  ====================================================================
circle     x = a sin φ, y = a (1 - cos φ), z = c sin φ  (tilted circle, starts along +x)
eight      x = (a/2) sin 2φ, y = b sin φ, z = c sin φ  (Gerono lemniscate, lobes along y)
infinity   x = a sin φ / (1 + cos²φ), y = b sin φ cos φ / (1 + cos²φ), z = c sin 2φ
           (Bernoulli-type lemniscate, lobes along x)
square     side a, corners blended by quarter circles of radius ``corner_radius``;
           home at the middle of the first side (moving +x), z = c sin φ; arc-length
           parametrised, so |ṗ| is the time scaling and the curvature is bounded (1/r)
cubic      home -> home + [a, b, c] in the first half, back in the second half,
           each half the cubic 3u² - 2u³ (zero velocity at the ends)
=========  ====================================================================

Orientation offset: ``o = rot_amp * sin φ`` (closed shapes), ``rot_amp * cubic(σ)`` (cubic).

Evaluation: :meth:`ShapePath.sample` (numpy, the reference) and :meth:`ShapePath.sample_into`
(the same formulas in scalar ``math``, written into caller-owned arrays: no allocation per
step; what :class:`ShapeTrajectory` uses). They agree to 1e-12 (tests/test_fastpath_s3.py).
"""
from __future__ import annotations

import math

import numpy as np

from ..blocks import POSE_UNITS, TWIST_RATE_UNITS, TWIST_UNITS, Block, Param, Port
from ..errors import ConfigError

SHAPES = ("eight", "infinity", "circle", "square", "cubic")
_SHAPE_ID = {"eight": 0, "infinity": 1, "circle": 2, "cubic": 4}  # the C kernel's shape codes
TWO_PI = 2.0 * np.pi


# -- time scaling ------------------------------------------------------------------------
def _quintic(tau: float) -> tuple[float, float, float]:
    """s, ds/dτ, d²s/dτ² of 10τ³ - 15τ⁴ + 6τ⁵."""
    t2 = tau * tau
    return (t2 * tau * (10 - 15 * tau + 6 * t2), 30 * t2 * (1 - tau) ** 2, 60 * tau * (1 - tau) * (1 - 2 * tau))


def _cubic_half(sig: float) -> tuple[float, float, float]:
    """Out-and-back cubic: c(σ), c'(σ), c''(σ) on [0, 1]."""
    u, du = (2 * sig, 2.0) if sig <= 0.5 else (2 * (1 - sig), -2.0)
    return 3 * u * u - 2 * u ** 3, (6 * u - 6 * u * u) * du, (6 - 12 * u) * du * du


# -- paths d(σ) -------------------------------------------------------------------------
def _trig_path(shape: str, sig: float, a: float, b: float, c: float):
    """(d, d', d'') with respect to σ (each shape (3,)), φ = 2πσ."""
    ph = TWO_PI * sig
    s, co = np.sin(ph), np.cos(ph)
    s2, c2 = np.sin(2 * ph), np.cos(2 * ph)
    if shape == "circle":
        d = np.array([a * s, a * (1 - co), c * s])
        d1 = np.array([a * co, a * s, c * co])
        d2 = np.array([-a * s, a * co, -c * s])
    elif shape == "eight":
        d = np.array([0.5 * a * s2, b * s, c * s])
        d1 = np.array([a * c2, b * co, c * co])
        d2 = np.array([-2 * a * s2, -b * s, -c * s])
    elif shape == "infinity":
        # f = sinφ/(1+cos²φ), g = sinφcosφ/(1+cos²φ): quotient rule written out once
        q = 1 + co * co
        dq, ddq = -2 * co * s, -2 * c2
        f_n, f_n1, f_n2 = s, co, -s
        g_n, g_n1, g_n2 = 0.5 * s2, c2, -2 * s2

        def quot(n, n1, n2):
            v = n / q
            v1 = (n1 - v * dq) / q
            v2 = (n2 - 2 * v1 * dq - v * ddq) / q
            return v, v1, v2

        f = quot(f_n, f_n1, f_n2)
        g = quot(g_n, g_n1, g_n2)
        d = np.array([a * f[0], b * g[0], c * s2])
        d1 = np.array([a * f[1], b * g[1], 2 * c * c2])
        d2 = np.array([a * f[2], b * g[2], -4 * c * s2])
    else:  # pragma: no cover - guarded by the caller
        raise ValueError(shape)
    return d, d1 * TWO_PI, d2 * TWO_PI ** 2


class _RoundedSquare:
    """Arc-length parametrised square of side ``a`` with corner radius ``r`` (x-y plane).

    Starts at the middle of the bottom side heading +x, runs counter-clockwise."""

    def __init__(self, a: float, r: float):
        if not 0 <= r <= a / 2:
            raise ConfigError(f"corner_radius {r} must lie in [0, side/2 = {a / 2}]", element="corner_radius")
        self.a, self.r = a, r
        self.ls = a - 2 * r  # straight part of each side
        self.la = 0.5 * np.pi * r  # quarter circle
        # segments: half side, then (arc, side) x 3, arc, half side
        segs = [("line", 0.5 * self.ls)]
        for _ in range(3):
            segs += [("arc", self.la), ("line", self.ls)]
        segs += [("arc", self.la), ("line", 0.5 * self.ls)]
        # start point, heading and arc-length offset of every segment
        self.segs = []
        p, heading, s0 = np.zeros(2), 0.0, 0.0
        for kind, L in segs:
            self.segs.append((kind, L, p.copy(), heading, s0))
            tang = np.array([np.cos(heading), np.sin(heading)])
            nrm = np.array([-np.sin(heading), np.cos(heading)])
            if kind == "line":
                p = p + L * tang
            else:
                p, heading = p + r * (tang + nrm), heading + 0.5 * np.pi
            s0 += L
        self.length = s0
        if self.length <= 0:
            raise ConfigError("square side must be > 0", element="size")
        # scalar copy for eval_scalar: (end arc length, kind is arc, L, px, py, cos h, sin h, s0)
        self._ssegs = [(float(s0_ + L_), kind == "arc", float(L_), float(p_[0]), float(p_[1]),
                        math.cos(h_), math.sin(h_), float(s0_)) for kind, L_, p_, h_, s0_ in self.segs]

    def eval_scalar(self, sig: float) -> tuple[float, ...]:
        """:meth:`eval` in scalar math: (x, y, x', y', x'', y'') (z parts are 0)."""
        s = min(max(float(sig), 0.0), 1.0) * self.length
        seg = self._ssegs[-1]
        for g in self._ssegs:
            if s <= g[0]:
                seg = g
                break
        _, arc, _, px, py, tx, ty, s0 = seg
        s -= s0
        nx, ny = -ty, tx
        Ln = self.length
        if not arc:
            return px + s * tx, py + s * ty, tx * Ln, ty * Ln, 0.0, 0.0
        r = self.r
        ang = s / r
        ca, sa = math.cos(ang), math.sin(ang)
        x = px + r * (sa * tx + (1 - ca) * nx)
        y = py + r * (sa * ty + (1 - ca) * ny)
        t1x, t1y = ca * tx + sa * nx, ca * ty + sa * ny
        k = 1.0 / r * Ln * Ln
        return x, y, t1x * Ln, t1y * Ln, -t1y * k, t1x * k

    def eval(self, sig: float):
        """(d, d', d'') with respect to σ (arc length = σ·L)."""
        s = float(np.clip(sig, 0.0, 1.0)) * self.length
        kind, L, p, heading, s0 = self.segs[-1]
        for seg in self.segs:
            if s <= seg[4] + seg[1]:
                kind, L, p, heading, s0 = seg
                break
        s -= s0
        tang = np.array([np.cos(heading), np.sin(heading)])
        nrm = np.array([-np.sin(heading), np.cos(heading)])
        if kind == "line":
            pos, t1, k = p + s * tang, tang, 0.0
        else:
            ang = s / self.r
            pos = p + self.r * (np.sin(ang) * tang + (1 - np.cos(ang)) * nrm)
            t1, k = np.cos(ang) * tang + np.sin(ang) * nrm, 1.0 / self.r
        n1 = np.array([-t1[1], t1[0]])
        Ln = self.length
        return (np.array([pos[0], pos[1], 0.0]), np.array([t1[0], t1[1], 0.0]) * Ln,
                np.array([n1[0], n1[1], 0.0]) * k * Ln * Ln)


# -- the evaluated trajectory -------------------------------------------------------------
class ShapePath:
    """Pure evaluation ``sample(t) -> (pose, vel, acc)``; see the module docstring."""

    def __init__(self, shape: str, *, duration: float, t_start: float = 0.0, size=(1.0, 0.5, 0.1),
                 rot_amp=(0.0, 0.0, 0.0), home=(0, 0, 0, 0, 0, 0), corner_radius: float = 0.2):
        if shape not in SHAPES:
            raise ConfigError(f"unknown shape '{shape}'; valid: {', '.join(SHAPES)}", element="shape")
        if not duration > 0:
            raise ConfigError(f"duration must be > 0, got {duration}", element="duration")
        self.shape = shape
        self.duration, self.t_start = float(duration), float(t_start)
        self.size = np.asarray(size, dtype=float).reshape(3)
        self.rot_amp = np.asarray(rot_amp, dtype=float).reshape(3)
        self.home = np.asarray(home, dtype=float).reshape(6)
        self._sq = _RoundedSquare(self.size[0], corner_radius) if shape == "square" else None
        self._size_s = tuple(self.size.tolist())
        self._rot_s = tuple(self.rot_amp.tolist())
        self._home_s = tuple(self.home.tolist())
        self._ctx = None

    def native(self, on: bool | None = None):
        """The C kernel of :meth:`sample_into` (``mm_shape_sample`` in
        :mod:`mm_cosim.kinematics.native`) as ``(ctx, fn)``, or None: off (``on`` False, or
        None and no compiler) or the square (its blends stay in Python)."""
        if on is False or self.shape == "square":
            return None
        if self._ctx is None:
            from ..kinematics import native as nat

            L = nat.lib()
            if L is None:
                return None
            c = nat.Ctx(4)
            c.set(0, np.array([_SHAPE_ID[self.shape], self.duration, self.t_start, *self._size_s, *self._rot_s,
                               *self._home_s], dtype=float))
            self._ctx = (c, L.mm_shape_sample)
        return self._ctx

    def sample_c(self, t: float, pose: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
        """:meth:`sample_into` by the C kernel (float64 arrays; needs :meth:`native`)."""
        c, fn = self._ctx
        c.set(1, pose)
        c.set(2, vel)
        c.set(3, acc)
        fn(c.addr, t)

    # σ(t) and its derivatives
    def _sigma(self, t: float) -> tuple[float, float, float]:
        tau = (t - self.t_start) / self.duration
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if tau >= 1.0:
            return 1.0, 0.0, 0.0
        if self.shape == "cubic":
            return tau, 1.0 / self.duration, 0.0
        s, ds, dds = _quintic(tau)
        return s, ds / self.duration, dds / self.duration ** 2

    def _path(self, sig: float):
        a, b, c = self.size
        if self.shape == "cubic":
            g = _cubic_half(sig)
            return (self.size * g[0], self.size * g[1], self.size * g[2]), g
        ph = TWO_PI * sig
        g = (np.sin(ph), TWO_PI * np.cos(ph), -TWO_PI ** 2 * np.sin(ph))
        if self.shape == "square":
            d, d1, d2 = self._sq.eval(sig)
            d = d + np.array([0, 0, c * g[0]])
            d1 = d1 + np.array([0, 0, c * g[1]])
            d2 = d2 + np.array([0, 0, c * g[2]])
            return (d, d1, d2), g
        return _trig_path(self.shape, sig, a, b, c), g

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose (6,), velocity (6,) [v, ω world], acceleration (6,) at time ``t``."""
        sig, sd, sdd = self._sigma(t)
        (d, d1, d2), g = self._path(sig)
        pos = self.home[:3] + d
        vel = d1 * sd
        acc = d2 * sd * sd + d1 * sdd
        rpy = self.home[3:] + self.rot_amp * g[0]
        rpy_d = self.rot_amp * g[1] * sd
        rpy_dd = self.rot_amp * (g[2] * sd * sd + g[1] * sdd)
        w, wd = euler_zyx_rates_to_omega(rpy, rpy_d, rpy_dd)
        return np.concatenate([pos, rpy]), np.concatenate([vel, w]), np.concatenate([acc, wd])


    # ------------------------------------------------------------------ scalar fast path
    def _path_scalar(self, sig: float):
        """(d, d', d'') as 9 floats and the orientation profile g (3 floats), scalar math."""
        a, b, c = self._size_s
        shape = self.shape
        if shape == "cubic":
            g0, g1, g2 = _cubic_half(sig)
            return (a * g0, b * g0, c * g0, a * g1, b * g1, c * g1, a * g2, b * g2, c * g2), (g0, g1, g2)
        tp = TWO_PI
        ph = tp * sig
        sn, co = math.sin(ph), math.cos(ph)
        g = (sn, tp * co, -tp * tp * sn)
        if shape == "square":
            x, y, x1, y1, x2, y2 = self._sq.eval_scalar(sig)
            return (x, y, c * g[0], x1, y1, c * g[1], x2, y2, c * g[2]), g
        t2 = tp * tp
        if shape == "circle":
            return (a * sn, a * (1 - co), c * sn, a * co * tp, a * sn * tp, c * co * tp,
                    -a * sn * t2, a * co * t2, -c * sn * t2), g
        s2, c2 = math.sin(2 * ph), math.cos(2 * ph)
        if shape == "eight":
            return (0.5 * a * s2, b * sn, c * sn, a * c2 * tp, b * co * tp, c * co * tp,
                    -2 * a * s2 * t2, -b * sn * t2, -c * sn * t2), g
        # infinity: quotients by q = 1 + cos²φ (as _trig_path)
        q = 1 + co * co
        dq, ddq = -2 * co * sn, -2 * c2
        f0 = sn / q
        f1 = (co - f0 * dq) / q
        f2 = (-sn - 2 * f1 * dq - f0 * ddq) / q
        h0 = 0.5 * s2 / q
        h1 = (c2 - h0 * dq) / q
        h2 = (-2 * s2 - 2 * h1 * dq - h0 * ddq) / q
        return (a * f0, b * h0, c * s2, a * f1 * tp, b * h1 * tp, 2 * c * c2 * tp,
                a * f2 * t2, b * h2 * t2, -4 * c * s2 * t2), g

    def sample_into(self, t: float, pose: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
        """:meth:`sample` written into ``pose``, ``vel``, ``acc`` (each (6,)), scalar math."""
        sig, sd, sdd = self._sigma(t)
        (dx, dy, dz, d1x, d1y, d1z, d2x, d2y, d2z), (g0, g1, g2) = self._path_scalar(sig)
        hx, hy, hz, hr, hp, hw = self._home_s
        ar, ap, aw = self._rot_s
        sd2 = sd * sd
        ph, th, ps = hr + ar * g0, hp + ap * g0, hw + aw * g0
        gd, gdd = g1 * sd, g2 * sd2 + g1 * sdd
        phd, thd, psd = ar * gd, ap * gd, aw * gd
        phdd, thdd, psdd = ar * gdd, ap * gdd, aw * gdd
        # euler_zyx_rates_to_omega in scalars: ω = ψ̇ ẑ + θ̇ a_y + φ̇ a_x
        sps, cps, sth, cth = math.sin(ps), math.cos(ps), math.sin(th), math.cos(th)
        ayx, ayy = -sps, cps
        axx, axy, axz = cps * cth, sps * cth, -sth
        # ȧ_y = ψ̇ ẑ × a_y; ȧ_x = (ψ̇ ẑ + θ̇ a_y) × a_x
        aydx, aydy = -psd * ayy, psd * ayx
        wx, wy, wz = thd * ayx, thd * ayy, psd          # ψ̇ ẑ + θ̇ a_y
        axdx = wy * axz - wz * axy
        axdy = wz * axx - wx * axz
        axdz = wx * axy - wy * axx
        pose[:] = (hx + dx, hy + dy, hz + dz, ph, th, ps)
        vel[:] = (d1x * sd, d1y * sd, d1z * sd, wx + phd * axx, wy + phd * axy, wz + phd * axz)
        acc[:] = (d2x * sd2 + d1x * sdd, d2y * sd2 + d1y * sdd, d2z * sd2 + d1z * sdd,
                  thdd * ayx + thd * aydx + phdd * axx + phd * axdx,
                  thdd * ayy + thd * aydy + phdd * axy + phd * axdy,
                  psdd + phdd * axz + phd * axdz)


def _cross(a, b) -> np.ndarray:
    # np.cross costs ~20 µs for a single pair of 3-vectors
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def euler_zyx_rates_to_omega(rpy, rpy_d, rpy_dd):
    """World angular velocity and acceleration of ``R = Rz(ψ) Ry(θ) Rx(φ)`` from roll/pitch/yaw
    rates: ``ω = ψ̇ ẑ + θ̇ a_y + φ̇ a_x`` with ``a_y = Rz ŷ``, ``a_x = Rz Ry x̂``; the axis
    derivatives follow from ``ȧ = (angular velocity of the frame carrying a) × a``."""
    ph, th, ps = rpy
    phd, thd, psd = rpy_d
    phdd, thdd, psdd = rpy_dd
    z = np.array([0.0, 0.0, 1.0])
    ay = np.array([-np.sin(ps), np.cos(ps), 0.0])
    ax = np.array([np.cos(ps) * np.cos(th), np.sin(ps) * np.cos(th), -np.sin(th)])
    w = psd * z + thd * ay + phd * ax
    w_z = psd * z
    w_zy = psd * z + thd * ay
    ay_dot = _cross(w_z, ay)
    ax_dot = _cross(w_zy, ax)
    wd = psdd * z + thdd * ay + thd * ay_dot + phdd * ax + phd * ax_dot
    return w, wd


class ShapeTrajectory(Block):
    """Desired end-effector pose trajectory (eight, infinity, circle, square, cubic).

    Outputs: ``pose_d`` [x, y, z (m), roll, pitch, yaw (rad, continuous)], ``vel_d``
    [linear (m/s), world angular velocity (rad/s)], ``acc_d`` (m/s², rad/s²), all at the
    end of the step (``t + h``). No inputs. See :mod:`mm_cosim.trajectories.shapes`.
    """

    OUTPUTS = (Port("pose_d", 6, description="desired pose [x y z m, roll pitch yaw rad]", units=POSE_UNITS),
               Port("vel_d", 6, description="desired twist [v m/s, omega rad/s] (world frame)", units=TWIST_UNITS),
               Port("acc_d", 6, description="desired twist rate [m/s2, rad/s2] (world frame)", units=TWIST_RATE_UNITS))
    PARAMETERS = (Param("shape", "eight", description="trajectory shape",
                        choices=("eight", "infinity", "circle", "square", "cubic")),
                  Param("duration", 40.0, "s", "time of one lap (or out and back for cubic)"),
                  Param("t_start", 0.0, "s", "hold at home until this time"),
                  Param("size", (1.0, 0.5, 0.1), "m", "a, b, c of the shape (cubic: displacement)", size=3),
                  Param("rot_amp", (0.05, 0.05, 0.1), "rad", "roll/pitch/yaw offset amplitude", size=3),
                  Param("home", (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "1", "home pose [m, rad]", size=6),
                  Param("corner_radius", 0.2, "m", "square: corner blend radius"))

    def _make(self) -> ShapePath:
        p = self.p
        return ShapePath(p["shape"], duration=p["duration"], t_start=p["t_start"], size=p["size"],
                         rot_amp=p["rot_amp"], home=p["home"], corner_radius=p["corner_radius"])

    #: False before ``initialize`` keeps the Python evaluation (the C kernel is used when built)
    native: bool | None = None

    def initialize(self, t0: float) -> None:
        self.path = self._make()
        self._c = self.path.native(self.native) is not None
        self._write(t0)

    def _write(self, t: float) -> None:
        y = self.y
        if self._c:
            self.path.sample_c(t, y["pose_d"], y["vel_d"], y["acc_d"])
        else:
            self.path.sample_into(t, y["pose_d"], y["vel_d"], y["acc_d"])

    def do_step(self, t: float, h: float) -> None:
        self._write(t + h)

    def set_state(self, state) -> None:
        super().set_state(state)
        self.path = self._make()
        self._c = self.path.native(self.native) is not None
