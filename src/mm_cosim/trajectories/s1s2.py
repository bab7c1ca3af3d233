"""Desired end-effector paths of scenarios S1 and S2, plus their conditions (payload,
disturbance wrench), as one trajectory block.

Paths (all start and end at ``home`` at rest; every junction has zero velocity and
acceleration or a C² phase blend, so position, velocity and acceleration are continuous):

``pickplace`` (S1 task A, thesis 4.2.1.2 / Fig. 4.1), offsets from home in m, durations
in s times ``time_scale``: vertical descent ``[0, 0, -0.15]`` (2), pick (hold 1), downward
spatial ramp to ``[0.15, 0.15, -0.25]`` (3), spatial circle of radius 0.1 about
``+[0.1, 0, 0]`` with ``z`` swinging ±0.05 (7, one lap), upward spatial ramp to
``[0.3, 0.35, 0]`` (3), drop (hold 1), longitudinal segment to ``[0, 0.35, 0]`` (3),
lateral segment back home (3). Each straight segment uses the quintic
``s = 10τ³ - 15τ⁴ + 6τ⁵``; the circle's phase too. The payload is held from the end of
the descent to the end of the upward ramp (unless ``payload_t_on/off`` say otherwise).

``circle`` (S1 task B, thesis eq. 5.1): ``mu = c + r [sin φ, -cos φ, sin φ]`` with
``c = center`` (default ``[0.6, 0.3, 0.95]``, ``r = 0.3``: exactly eq. 5.1 with
``φ = ω t``). A quintic approach from home to ``mu(0)`` (``approach_time``), then the
phase ``φ`` with ``φ̇ = ω S(τ/ramp_time)`` ramping up and down smoothly
(``S`` the quintic smoothstep), ``laps`` full laps, then the quintic return home.

``eight`` (S2, thesis Fig. 4.4/4.5): the Gerono lemniscate of
:mod:`mm_cosim.trajectories.shapes` (``x = (a/2) sin 2φ, y = b sin φ, z = c sin φ``,
``φ = 2π s(τ)``), one lap of ``duration`` s with the quintic time scaling ``s``; evaluated
here in position only (no orientation part: it runs every step).

Orientation: JR2-3R (3-dof base + 3 arm joints) is controlled in position only, so the
desired orientation is the constant home orientation (``vel_d``/``acc_d`` angular parts
0); orientation metrics are then reported for information.

Conditions: ``payload`` output (kg; ``payload_mass`` between ``payload_t_on`` and
``payload_t_off``), ``wrench`` output ``[A cos ωd t, A sin ωd t, A cos ωd t, 0, 0, 0]``
(N, world frame; thesis eq. 5.2 with ``A = dist_amp``, ``ωd = dist_omega``), to be
connected to the plant's ``payload_mass`` and ``wrench`` inputs.
"""
from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from ..blocks import POSE_UNITS, TWIST_RATE_UNITS, TWIST_UNITS, WRENCH_UNITS, Block, Param, Port
from ..errors import ConfigError

PATHS = ("pickplace", "circle", "eight")


def quintic(tau: float) -> tuple[float, float, float]:
    """s, ds/dτ, d²s/dτ² of the smoothstep 10τ³ - 15τ⁴ + 6τ⁵ (τ clamped to [0, 1])."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10 - 15 * tau + 6 * t2), 30 * t2 * (1 - tau) ** 2, 60 * tau * (1 - tau) * (1 - 2 * tau)


def _quintic_int(u: float) -> float:
    """∫_0^u smoothstep = 2.5u⁴ - 3u⁵ + u⁶ (= 0.5 at u = 1)."""
    return u ** 4 * (2.5 - 3 * u + u * u)


def _arrays(k):
    """9 floats (p, v, a) -> three (3,) arrays."""
    return np.array(k[0:3]), np.array(k[3:6]), np.array(k[6:9])


class Segment:
    """A piece of path of duration ``T``: :meth:`sample9` ``(t)`` gives position, velocity
    and acceleration as 9 floats (scalar math, the per-step path), :meth:`sample` as
    three arrays."""

    T: float

    def sample9(self, t: float) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, t: float):
        return _arrays(self.sample9(t))


class Line(Segment):
    """Quintic straight segment ``p0 -> p1`` in ``T`` seconds (rest to rest)."""

    def __init__(self, p0, p1, T: float):
        self.p0, self.d, self.T = np.asarray(p0, float), np.asarray(p1, float) - np.asarray(p0, float), float(T)
        self._p0, self._d = tuple(self.p0.tolist()), tuple(self.d.tolist())

    def end(self):
        return self.p0 + self.d

    def sample9(self, t: float) -> tuple:
        s, sd, sdd = quintic(t / self.T)
        T, T2 = self.T, self.T ** 2
        (x0, y0, z0), (dx, dy, dz) = self._p0, self._d
        return (x0 + dx * s, y0 + dy * s, z0 + dz * s, dx * sd / T, dy * sd / T, dz * sd / T,
                dx * sdd / T2, dy * sdd / T2, dz * sdd / T2)


class Hold(Line):
    def __init__(self, p, T: float):
        super().__init__(p, p, T)


class PhaseCurve(Segment):
    """``p = f(φ)`` with a phase that ramps ``φ̇`` 0 -> ω -> 0 (smoothstep, ``ramp`` s each)
    and covers ``total`` rad. ``f(φ)`` -> 9 floats ``(p, p', p'')`` with respect to φ."""

    def __init__(self, f, omega: float, total: float, ramp: float):
        if not omega > 0 or not ramp > 0:
            raise ConfigError(f"phase curve needs omega > 0 and ramp > 0 (got {omega}, {ramp})",
                              element="omega")
        self.f, self.w, self.Tr = f, float(omega), float(ramp)
        self.T = total / self.w + self.Tr  # the two ramps together lose ω·Tr of phase
        self.total = float(total)

    def end(self):
        return np.array(self.f(self.total)[0:3])

    def phase(self, t: float) -> tuple[float, float, float]:
        w, Tr, T = self.w, self.Tr, self.T
        t = min(max(t, 0.0), T)
        if t < Tr:
            s, sd, _ = quintic(t / Tr)
            return w * Tr * _quintic_int(t / Tr), w * s, w * sd / Tr
        if t > T - Tr:
            u = (T - t) / Tr
            s, sd, _ = quintic(u)
            return self.total - w * Tr * _quintic_int(u), w * s, -w * sd / Tr
        return w * (0.5 * Tr + (t - Tr)), w, 0.0

    def sample9(self, t: float) -> tuple:
        ph, phd, phdd = self.phase(t)
        x, y, z, x1, y1, z1, x2, y2, z2 = self.f(ph)
        return (x, y, z, x1 * phd, y1 * phd, z1 * phd,
                x2 * phd * phd + x1 * phdd, y2 * phd * phd + y1 * phdd, z2 * phd * phd + z1 * phdd)


class Piecewise:
    """Segments in sequence from ``t_start``; holds the last point afterwards."""

    def __init__(self, segments, t_start: float = 0.0):
        self.segs = list(segments)
        self.t0 = [t_start]
        for s in self.segs:
            self.t0.append(self.t0[-1] + s.T)

    @property
    def t_end(self) -> float:
        return self.t0[-1]

    def sample9(self, t: float) -> tuple:
        t0 = self.t0
        if t <= t0[0]:
            return self.segs[0].sample9(0.0)
        i = bisect_right(t0, t) - 1   # t0[i] <= t < t0[i + 1]
        if i < len(self.segs):
            return self.segs[i].sample9(t - t0[i])
        last = self.segs[-1]
        return last.sample9(last.T)

    def sample(self, t: float):
        return _arrays(self.sample9(t))


class Eight:
    """Gerono lemniscate from home and back in ``T`` s (see module docstring)."""

    def __init__(self, home, size, T: float, t_start: float = 0.0):
        if not T > 0:
            raise ConfigError(f"duration must be > 0, got {T}", element="duration")
        self.h = np.asarray(home, float)[:3]
        self.a, self.b, self.c = (float(x) for x in size)
        self.T, self.t0 = float(T), float(t_start)
        self.t_end = self.t0 + self.T
        self._h = tuple(self.h.tolist())

    def sample9(self, t: float) -> tuple:
        T = self.T
        s, sd, sdd = quintic((t - self.t0) / T)
        w = 2 * math.pi
        ph, phd, phdd = w * s, w * sd / T, w * sdd / T ** 2
        s1, c1, s2, c2 = math.sin(ph), math.cos(ph), math.sin(2 * ph), math.cos(2 * ph)
        a, b, c = self.a, self.b, self.c
        hx, hy, hz = self._h
        d1x, d1y, d1z = a * c2, b * c1, c * c1
        p2 = phd * phd
        return (hx + 0.5 * a * s2, hy + b * s1, hz + c * s1, d1x * phd, d1y * phd, d1z * phd,
                -2 * a * s2 * p2 + d1x * phdd, -b * s1 * p2 + d1y * phdd, -c * s1 * p2 + d1z * phdd)

    def sample(self, t: float):
        return _arrays(self.sample9(t))


def pickplace_path(home, time_scale: float = 1.0, t_start: float = 0.0):
    """S1 task A (see module docstring). Returns ``(Piecewise, t_pick, t_drop)``."""
    h = np.asarray(home, float)[:3]
    k = float(time_scale)
    if not k > 0:
        raise ConfigError(f"time_scale must be > 0, got {k}", element="time_scale")
    p1 = h + [0.0, 0.0, -0.15]
    p2 = h + [0.15, 0.15, -0.25]
    c = p2 + [0.1, 0.0, 0.0]
    r, zc = 0.1, 0.05
    cx, cy, cz = c.tolist()

    def circ(ph):
        # starts at p2 (φ = 0: c - [r, 0, 0]), counter-clockwise, z swings ±zc
        s, co = math.sin(ph), math.cos(ph)
        return (cx + -r * co, cy + -r * s, cz + zc * s, r * s, -r * co, zc * co, r * co, r * s, -zc * s)

    circle = PhaseCurve(circ, 2 * np.pi / (6.0 * k), 2 * np.pi, 1.0 * k)
    p3 = h + [0.3, 0.35, 0.0]
    p4 = h + [0.0, 0.35, 0.0]
    segs = [Line(h, p1, 2 * k), Hold(p1, 1 * k), Line(p1, p2, 3 * k), circle,
            Line(p2, p3, 3 * k), Hold(p3, 1 * k), Line(p3, p4, 3 * k), Line(p4, h, 3 * k)]
    pw = Piecewise(segs, t_start)
    return pw, pw.t0[1], pw.t0[5]


def circle_path(home, center=(0.6, 0.3, 0.95), radius=0.3, omega=0.5, laps=1.0,
                ramp_time=2.0, approach_time=3.0, t_start: float = 0.0):
    """S1 task B, thesis eq. 5.1 (see module docstring)."""
    cx, cy, cz = np.asarray(center, float).tolist()
    r = float(radius)

    def f(ph):
        s, co = math.sin(ph), math.cos(ph)
        return (cx + r * s, cy + r * -co, cz + r * s, r * co, r * s, r * co, r * -s, r * co, r * -s)

    h = np.asarray(home, float)[:3]
    start = np.array(f(0.0)[0:3])
    curve = PhaseCurve(f, omega, 2 * np.pi * laps, ramp_time)
    end = curve.end()
    return Piecewise([Line(h, start, approach_time), curve, Line(end, h, approach_time)], t_start)


class S1S2Trajectory(Block):
    """Desired EE path of S1/S2 with payload and disturbance-wrench schedules.

    Outputs (valid at the end of the step): ``pose_d`` [x, y, z (m, world), roll, pitch,
    yaw (rad) = home], ``vel_d`` [m/s, rad/s], ``acc_d`` [m/s², rad/s²], ``payload`` (kg),
    ``wrench`` [F (N), M (N m)] world frame at the EE. No inputs. Paths and conventions:
    :mod:`mm_cosim.trajectories.s1s2`.
    """

    OUTPUTS = (Port("pose_d", 6, description="desired pose [x y z m, roll pitch yaw rad]", units=POSE_UNITS),
               Port("vel_d", 6, description="desired twist [m/s, rad/s] (world frame)", units=TWIST_UNITS),
               Port("acc_d", 6, description="desired twist rate [m/s2, rad/s2] (world frame)", units=TWIST_RATE_UNITS),
               Port("payload", 1, "kg", "payload mass carried at the flange"),
               Port("wrench", 6, description="disturbance wrench at the EE [N, N.m] (world frame)", units=WRENCH_UNITS))
    PARAMETERS = (
        Param("path", "pickplace", description="reference path", choices=("pickplace", "circle", "eight")),
        Param("home", (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "1", "home EE pose [m, rad] (= plant start)", size=6),
        Param("t_start", 0.0, "s", "hold at home until this time"),
        Param("time_scale", 1.0, "1", "pickplace: multiplies every segment duration"),
        Param("center", (0.6, 0.3, 0.95), "m", "circle: centre (eq. 5.1)", size=3),
        Param("radius", 0.3, "m", "circle: radius (eq. 5.1)"),
        Param("omega", 0.5, "rad/s", "circle: trajectory frequency"),
        Param("laps", 1.0, "1", "circle: number of laps"),
        Param("ramp_time", 2.0, "s", "circle: phase-rate ramp time"),
        Param("approach_time", 3.0, "s", "circle: home -> circle start (and back) time"),
        Param("size", (0.5, 0.4, 0.1), "m", "eight: a, b, c", size=3),
        Param("duration", 30.0, "s", "eight: time of the lap"),
        Param("payload_mass", 0.0, "kg", "payload mass", tunable=True),
        Param("payload_t_on", -1.0, "s", "payload picked at (pickplace default: end of the descent; <0 = path default/never)"),
        Param("payload_t_off", -1.0, "s", "payload dropped at (pickplace default: end of the upward ramp; <0 = path default/never)"),
        Param("dist_amp", 0.0, "N", "disturbance force amplitude A (eq. 5.2)", tunable=True),
        Param("dist_omega", 0.0, "rad/s", "disturbance frequency wd (eq. 5.2)", tunable=True),
    )

    #: False before ``initialize`` keeps the Python evaluation (the eight uses the C kernel
    #: when it is built; pick-and-place and circle are Python)
    native: bool | None = None

    def _make(self) -> None:
        p = self.p
        home = np.asarray(p["home"], float)
        self.t_on, self.t_off = float(p["payload_t_on"]), float(p["payload_t_off"])
        if p["path"] == "pickplace":
            self.path, t_pick, t_drop = pickplace_path(home, p["time_scale"], p["t_start"])
            self.t_on = t_pick if self.t_on < 0 else self.t_on
            self.t_off = t_drop if self.t_off < 0 else self.t_off
        elif p["path"] == "circle":
            self.path = circle_path(home, p["center"], p["radius"], p["omega"], p["laps"],
                                    p["ramp_time"], p["approach_time"], p["t_start"])
        elif p["path"] == "eight":
            self.path = Eight(home, p["size"], p["duration"], p["t_start"])
        else:
            raise ConfigError(f"unknown path '{p['path']}'; valid: {', '.join(PATHS)}", element="path")
        if self.t_off < 0:
            self.t_off = np.inf
        self.home = home
        self._home_rpy = tuple(home[3:].tolist())
        self._ctx = None
        if isinstance(self.path, Eight) and self.native is not False:
            from ..kinematics import native as nat

            L = nat.lib()
            if L is not None:  # the eight in C (mm_eight_sample): pose, vel, acc in one call
                c = nat.Ctx(4)
                c.set(0, np.array([self.path.T, self.path.t0, self.path.a, self.path.b, self.path.c,
                                   *home.tolist()], dtype=float))
                self._ctx, self._fn = c, L.mm_eight_sample

    def sample(self, t: float):
        """(pose (6,), vel (6,), acc (6,)) at ``t``."""
        p, v, a = _arrays(self.path.sample9(t))
        z = np.zeros(3)
        return np.concatenate([p, self.home[3:]]), np.concatenate([v, z]), np.concatenate([a, z])

    def initialize(self, t0: float) -> None:
        self._make()
        self._write(t0)

    def _write(self, t: float) -> None:
        y, p = self.y, self.p
        c = self._ctx
        if c is not None:
            c.set(1, y["pose_d"])
            c.set(2, y["vel_d"])
            c.set(3, y["acc_d"])
            self._fn(c.addr, t)
        else:  # scalar evaluation, one slice assignment per output (no per-step arrays)
            px, py, pz, vx, vy, vz, ax, ay, az = self.path.sample9(t)
            y["pose_d"][:] = (px, py, pz) + self._home_rpy
            y["vel_d"][:] = (vx, vy, vz, 0.0, 0.0, 0.0)
            y["acc_d"][:] = (ax, ay, az, 0.0, 0.0, 0.0)
        on = self.t_on >= 0 and self.t_on <= t < self.t_off
        y["payload"][0] = p["payload_mass"] if on else 0.0
        A, wd = p["dist_amp"], p["dist_omega"]
        if A == 0.0:
            y["wrench"][:] = 0.0
        else:
            c = A * math.cos(wd * t)
            y["wrench"][:] = (c, A * math.sin(wd * t), c, 0.0, 0.0, 0.0)

    def do_step(self, t: float, h: float) -> None:
        self._write(t + h)

    def set_state(self, state) -> None:
        super().set_state(state)
        self._make()


class S2Trajectory(S1S2Trajectory):
    """S2 eight-shaped EE path with payload and disturbance schedules (same ports as
    :class:`S1S2Trajectory`, ``path`` defaults to ``eight``)."""

    PARAMETERS = tuple(Param("path", "eight", description=p.description, choices=p.choices) if p.name == "path" else p
                       for p in S1S2Trajectory.PARAMETERS)
