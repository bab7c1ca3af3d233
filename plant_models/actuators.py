"""Optional actuator and joint-limit models of the mobile-manipulator plants (all off by default).

:class:`plant_models.mobile_manipulator.MobileManipulatorPlant` calls two hooks once per
communication step ``h`` (never inside its internal-step loop):

* :meth:`ActuatorModel.command` on the command vector ``cmd = [wheel_cmd (4), joint_cmd (n)]``
  (N m in torque mode, rad/s in velocity mode) after the plant's own saturation (a joint
  stop is not limited by the motor torque), with the outputs of the step start (``eta``,
  ``xi``, ``wheel_speed``);
* :meth:`ActuatorModel.measure` on the measured outputs (``eta_meas``, ``xi_meas``) after
  the sensor noise.

Stages, in the order they act on the command (each one off by its default):

``act_sample_time`` (s, 0 = off)
    zero-order hold of the command at the controller's sample period: the command is
    sampled every ``k = round(act_sample_time / h)`` communication steps and held in between
    (a microcontroller loop slower than the co-simulation step).
``act_delay_samples`` (0 | 1 | ...)
    the held command is the one sampled ``act_delay_samples`` samples earlier
    (computation/transmission delay; 1 = the classic one-sample delay).
``act_current_max_wheel``, ``act_current_max_joint`` (A, <= 0 = off) with ``act_kt_wheel``,
``act_kt_joint`` (N m/A at the output shaft, gear included)
    current (torque) saturation ``|tau| <= kt * I_max`` (torque mode).
``act_torque_lag`` (s, 0 = off)
    first-order lag ``T dtau/dt = tau_cmd - tau`` of the applied torque (current loop and
    motor inductance; torque mode). Applied exactly for a command held over ``h``: the torque
    passed to the plant is the mean of the lag's response over the step, its state the value
    at the step end.
``act_speed_derating`` (bool)
    DC-motor torque-speed line: a torque that drives a coordinate faster in its direction of
    motion is limited to ``tau_max (1 - |w| / w_max)`` (``w_max``: ``wheel_speed_max`` /
    ``joint_speed_max`` of the plant, ``tau_max``: its torque limits). This is the velocity
    limit in torque mode (in velocity mode the plant clips the rate command already).
``act_joint_limits`` (bool)
    position limits of the arm joints from the robot description (``joint_lower/upper``, e.g.
    the AUBO-i5's +-175 deg): torque mode adds a stop torque ``-k (q - q_lim) - c qd`` past a
    limit (``act_limit_stiffness`` N m/rad, damping ``act_limit_damping`` N m s/rad), velocity
    mode zeroes a rate command pushing further out and adds ``-k_v (q - q_lim)`` (1/s, 10) to
    bring the joint back (a drive's software limit).

Measurement: ``act_encoder_cpr`` (counts per output revolution, gear included; 0 = off)
quantises the measured joint angles ``eta_meas[3:]`` to ``2 pi / cpr`` and replaces the
measured joint rates ``xi_meas[3:]`` by the difference of two quantised angles over ``h``
(what a microcontroller computes from an encoder).

All parameters are plant (FMU) parameters, so their values land in ``manifest.json``
(``parameters``) with every run.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from mm_cosim.blocks import Param
from mm_cosim.errors import ConfigError


def actuator_params(spec) -> tuple[Param, ...]:
    """The ``act_*`` parameters of a plant for ``spec`` (defaults: every stage off)."""
    return (
        Param("act_joint_limits", False, description="arm joint position limits from the robot description"),
        Param("act_limit_stiffness", 2000.0, "N.m/rad", "joint stop stiffness (torque mode)"),
        Param("act_limit_damping", 100.0, "N.m.s/rad", "joint stop damping (torque mode)"),
        Param("act_speed_derating", False, description="torque-speed line: tau_max (1 - |w|/w_max) (torque mode)"),
        Param("act_kt_wheel", 1.0, "N.m/A", "wheel motor torque constant at the wheel (gear included)"),
        Param("act_current_max_wheel", -1.0, "A", "wheel motor current limit; <= 0: off"),
        Param("act_kt_joint", 1.0, "N.m/A", "joint motor torque constant at the joint (gear included)"),
        Param("act_current_max_joint", -1.0, "A", "joint motor current limit; <= 0: off"),
        Param("act_torque_lag", 0.0, "s", "first-order torque lag time constant; 0: off (torque mode)"),
        Param("act_sample_time", 0.0, "s", "zero-order hold of the command at this period; 0: off"),
        Param("act_delay_samples", 0, description="command delay in samples of act_sample_time (or of h)"),
        Param("act_encoder_cpr", 0, description="joint encoder counts per output revolution; 0: off"),
    )


def _on(p) -> bool:
    # any non-default value (a negative one too: the constructor then names it)
    return bool(p["act_joint_limits"] or p["act_speed_derating"] or p["act_current_max_wheel"] > 0
                or p["act_current_max_joint"] > 0 or p["act_torque_lag"] != 0 or p["act_sample_time"] != 0
                or p["act_delay_samples"] != 0 or p["act_encoder_cpr"] != 0)


class ActuatorModel:
    """State and stages of the ``act_*`` options (module docstring) for 4 wheels + ``n`` joints."""

    def __init__(self, p, spec, n: int, tmax: np.ndarray, vmax: np.ndarray, velocity_mode: bool):
        for k in ("act_torque_lag", "act_sample_time", "act_limit_stiffness", "act_limit_damping"):
            if p[k] < 0:
                raise ConfigError(f"{k} must be >= 0, got {p[k]}", element=k)
        if int(p["act_delay_samples"]) < 0:
            raise ConfigError(f"act_delay_samples must be >= 0, got {p['act_delay_samples']}",
                              element="act_delay_samples")
        if int(p["act_encoder_cpr"]) < 0:
            raise ConfigError(f"act_encoder_cpr must be >= 0, got {p['act_encoder_cpr']}", element="act_encoder_cpr")
        self.n = n
        self.velocity_mode = velocity_mode
        self.tmax = np.asarray(tmax, dtype=float).copy()
        self.vmax = np.asarray(vmax, dtype=float).copy()
        imax = np.concatenate([np.full(4, p["act_current_max_wheel"]), np.full(n, p["act_current_max_joint"])])
        kt = np.concatenate([np.full(4, p["act_kt_wheel"]), np.full(n, p["act_kt_joint"])])
        self.isat = np.where(imax > 0, kt * imax, np.inf)
        self.lag = float(p["act_torque_lag"])
        self.ts = float(p["act_sample_time"])
        self.delay = int(p["act_delay_samples"])
        self.derate = bool(p["act_speed_derating"])
        self.limits = bool(p["act_joint_limits"])
        self.lower = np.asarray(spec.joint_lower, dtype=float)
        self.upper = np.asarray(spec.joint_upper, dtype=float)
        self.k_stop = float(p["act_limit_stiffness"])
        self.c_stop = float(p["act_limit_damping"])
        cpr = int(p["act_encoder_cpr"])
        self.quantum = 2.0 * math.pi / cpr if cpr > 0 else 0.0
        self.reset()

    @classmethod
    def from_plant(cls, p, spec, n, tmax, vmax, velocity_mode) -> "ActuatorModel | None":
        """The model, or None when every stage is off (the plant then skips both hooks)."""
        return cls(p, spec, n, tmax, vmax, velocity_mode) if _on(p) else None

    def reset(self) -> None:
        self.k = 0            # communication steps since the start
        self.held = None      # command being held (ZOH)
        self.queue: list = []  # sampled commands waiting out the delay
        self.tau = None       # torque-lag state
        self.q_prev = None    # last quantised joint angles

    # -- command path --------------------------------------------------------------------
    def command(self, cmd: np.ndarray, y, h: float) -> None:
        """Transform ``cmd`` (4 + n, in place) for one communication step of length ``h``."""
        every = max(1, int(round(self.ts / h))) if self.ts > 0 else 1
        if self.k % every == 0:  # a sample instant of the controller
            self.queue.append(cmd.copy())
            if len(self.queue) > self.delay:
                self.held = self.queue.pop(0)
            elif self.held is None:
                self.held = np.zeros_like(cmd)  # nothing computed yet: zero command
        self.k += 1
        cmd[:] = self.held
        n = self.n
        rate = np.concatenate([y["wheel_speed"], y["xi"][3:3 + n]])
        if self.velocity_mode:
            if self.limits:
                q = y["eta"][3:3 + n]
                j = cmd[4:]
                over, under = q > self.upper, q < self.lower
                j[over & (j > 0)] = 0.0
                j[under & (j < 0)] = 0.0
                j[over] -= 10.0 * (q[over] - self.upper[over])
                j[under] -= 10.0 * (q[under] - self.lower[under])
            return
        np.clip(cmd, -self.isat, self.isat, out=cmd)
        if self.lag > 0:
            if self.tau is None:
                self.tau = np.zeros_like(cmd)
            a = math.exp(-h / self.lag)
            mean = cmd + (self.tau - cmd) * (self.lag / h) * (1.0 - a)
            self.tau = cmd + (self.tau - cmd) * a
            cmd[:] = mean
        if self.derate:
            lim = self.tmax * np.clip(1.0 - np.abs(rate) / self.vmax, 0.0, 1.0)
            pushing = cmd * rate > 0  # accelerating in the direction of motion
            cmd[pushing] = np.clip(cmd[pushing], -lim[pushing], lim[pushing])
        if self.limits:
            q, qd = y["eta"][3:3 + n], rate[4:]
            stop = np.where(q > self.upper, q - self.upper, np.where(q < self.lower, q - self.lower, 0.0))
            cmd[4:] -= np.where(stop != 0.0, self.k_stop * stop + self.c_stop * qd, 0.0)

    # -- measurement path ----------------------------------------------------------------
    def measure(self, y, h: float | None) -> None:
        """Quantise the measured joint angles and difference them for the rates (in place)."""
        if self.quantum <= 0:
            return
        n = self.n
        qm = y["eta_meas"][3:3 + n]
        qq = np.round(qm / self.quantum) * self.quantum
        y["eta_meas"][3:3 + n] = qq
        if self.q_prev is not None and h:
            y["xi_meas"][3:3 + n] = (qq - self.q_prev) / h
        self.q_prev = qq.copy()

    # -- FMU state -----------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        arr = (lambda a: None if a is None else np.asarray(a).tolist())
        return {"k": self.k, "held": arr(self.held), "queue": [q.tolist() for q in self.queue],
                "tau": arr(self.tau), "q_prev": arr(self.q_prev)}

    def set_state(self, st: dict[str, Any]) -> None:
        arr = (lambda a: None if a is None else np.array(a, dtype=float))
        self.k = int(st["k"])
        self.held, self.tau, self.q_prev = arr(st["held"]), arr(st["tau"]), arr(st["q_prev"])
        self.queue = [np.array(q, dtype=float) for q in st["queue"]]
