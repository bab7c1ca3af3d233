"""The HIL adapter: a :class:`Participant` that stands in for the plant component.

The master cannot tell it from the plant FMU: same port names (docs/CONTRIBUTING.md plant
scheme) and the plant's parameters (accepted, stored; ``actuator_mode`` must equal the
drives' mode and ``eta0`` must match the robot's encoders at arm time).

Ports
-----
The plant's own table (``plant_models.mobile_manipulator.plant_ports(n)``: names, sizes,
units) plus the adapter's extras.
inputs   ``wheel_cmd[4]`` (rad/s or N m), ``joint_cmd[n]``, ``payload_mass`` (kg, unused:
         a real payload is on the robot), ``wrench[6]`` (unused), ``pose_ext[3]`` (x, y m,
         psi rad of an external pose source; used when ``[session] external_pose = true``).
outputs  ``eta[3+n]``, ``xi[3+n]``, ``wheel_angle[4]``, ``wheel_speed[4]``, ``ee_pose[6]``
         and the ``*_meas`` copies (the encoders are the measurement), plus
         ``drive_state[N]`` (:class:`DriveState` codes, config order), ``hil_bus_s`` (bus
         round trip of the step, s), ``hil_lateness_s`` (start lateness from the master's
         pacer, 0 unpaced), ``hil_saturated`` (drives clamped this step).

Stop: SIGINT/SIGTERM only set :attr:`HILParticipant.stop_requested`; ``do_step`` runs
the stop sequence at its start and end (a second signal sends the stop frames
lock-free). :meth:`HILParticipant.status` (also the manifest's ``hil`` section) says
whether real time held.

Each step: saturate the commands (speed, torque, acceleration limits from the robot
description, overridable in ``[limits]``), write them to the drives, trigger, read
encoders. Wheel angles are relative to the angles at arm time (the plant's wheel angles
start at 0); the base pose is wheel odometry ``Δpose = Rz(ψ + Δψ/2) B⁺ Δθ_wheels`` from
``eta0``, or ``pose_ext``. ``xi`` = ``[B⁺ w, q̇]``; ``ee_pose`` = FK of ``eta``.
Semantics: with an emulator the feedback after SYNC is the state at ``t + h`` (as a plant
FMU); a real drive samples at SYNC, so on hardware the outputs lag by one step.
"""
from __future__ import annotations

import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..cosim.participant import Participant, VariableInfo
from ..errors import ConfigError, HILError, Interrupted
from .config import HILConfig, open_bus
from ..cosim.pacing import DeadlineMiss, DeadlinePolicy, TimingLog, active_pacer
from .protocols import get_protocol
from .protocols.base import DriveState

log = logging.getLogger(__name__)


class HILInterrupted(Interrupted, HILError):
    """A HIL run stopped by SIGINT/SIGTERM after the stop sequence ran (drives quick-
    stopped and disabled): like the master's own :class:`Interrupted` the run ends
    ``incomplete`` with exit code 128 + signal (130 SIGINT, 143 SIGTERM)."""

    def __init__(self, unit: str, signal: str, signum: int, time: float | None = None):
        super().__init__(signal, signum, time)
        self.unit = unit
        at = f" at t={time:.6g} s" if time is not None else ""
        self.args = (f"{unit}: e-stop ({signal}){at}: drives quick-stopped and disabled",)

    def __str__(self) -> str:
        return self.args[0]


class HILParticipant(Participant):
    """See the module docstring. ``bus``: a ``can.BusABC`` owned by the caller (library
    use); without it the adapter opens ``[bus]`` at :meth:`instantiate` and closes it."""

    def __init__(self, cfg: HILConfig, *, name: str | None = None, plant_class=None, bus=None,
                 log_dir: str | Path | None = None, period_s: float | None = None,
                 master_heartbeat: bool = True, signals: bool = True, robot=None):
        from ..kinematics.robot import kinematics
        from ..robots import load_robot

        self.cfg = cfg
        self.name = name or cfg.component
        self.plant_class = plant_class
        self._bus_in = bus
        self.bus = None
        self.log_dir = Path(log_dir) if log_dir else None
        self.period_s = period_s
        self.master_heartbeat = master_heartbeat
        self.use_signals = signals
        try:
            self.robot = robot or load_robot(cfg.robot or "jr2")
        except ConfigError as e:
            raise ConfigError(str(e), source=cfg.source, element="[session] robot") from e
        self.kin = kinematics(self.robot)
        self.nj = self.robot.n_arm
        if cfg.n_wheels != 4:
            raise ConfigError(f"need 4 wheel drives, found {cfg.n_wheels}", source=cfg.source,
                              element="[[drives]]")
        if cfg.n_joints != self.nj:
            raise ConfigError(f"robot {self.robot.name} has {self.nj} joints, config has "
                              f"{cfg.n_joints} joint drives", source=cfg.source, element="[[drives]]")
        self.B = self.robot.wheels.allocation_matrix()
        self.Bp = np.linalg.pinv(self.B)
        g = cfg.geometry
        if g:  # an explicit geometry wins (e.g. a bench with other wheels)
            from ..kinematics.mecanum import allocation_matrix

            try:
                self.B = allocation_matrix(g["wheel_radius"], g["lx"], g["ly"])
            except KeyError as e:
                raise ConfigError(f"missing {e.args[0]}", source=cfg.source, element="[geometry]") from None
            self.Bp = np.linalg.pinv(self.B)
        self.limits = cfg.limits(self._robot_limits())
        self.policy = DeadlinePolicy.parse(cfg.deadline_policy, cfg.source)
        self.external_pose = cfg.external_pose
        self._build_variables()
        self.proto = None
        self.timing = TimingLog(period_s or float("nan"))
        self.paced = False
        self.saturation_counts = np.zeros(len(cfg.drives), dtype=np.int64)
        self.misses = 0
        self._consecutive = 0
        self._n = 0
        self._armed = False
        self._terminated = False
        self._freed = False
        self._old_handlers: dict[int, Any] = {}
        self.error: str | None = None
        self.estop_reason: str | None = None
        #: name of the signal asking to stop (set by the handler, acted on by do_step)
        self.stop_requested: str | None = None
        self._stop_signum = 0
        self._gc_frozen = False
        self._switch_interval: float | None = None  # the interpreter's, restored by free()
        self._cpu0: float | None = None  # process CPU (s) when the first step starts
        self._cpu1: float | None = None  # ... when the last step ended
        self._first_misses: list[tuple[int, float]] = []
        self._stop_t = 0.0
        self._stop_raised = False

    # -- description -----------------------------------------------------------------
    def _robot_limits(self) -> dict[str, Any]:
        r = self.robot
        out: dict[str, Any] = {"wheel_speed": float(r.wheels.max_speed)}
        if r.arm is not None:
            out["joint_speed"] = [float(j.velocity) for j in r.arm.joints]
            out["joint_torque"] = [float(j.effort) for j in r.arm.joints]
        return out

    def _build_variables(self) -> None:
        nj, nd = self.nj, len(self.cfg.drives)
        m = 3 + nj
        self._vars: dict[str, VariableInfo] = {}
        vr = 0

        def add(port, causality, start=None):
            nonlocal vr
            first = vr
            for nm, unit in zip(port.names(), port.element_units()):
                self._vars[nm] = VariableInfo(nm, vr, "Real", causality, "continuous", unit, start,
                                              port.description)
                vr += 1
            return slice(first, vr)

        from plant_models.mobile_manipulator import plant_ports

        from ..blocks import Port

        # the plant's own port table (same names, sizes and units as the plant FMU),
        # then the adapter's extras
        ins, outs = plant_ports(nj)
        ins = ins + (Port("pose_ext", 3, description="external base pose x, y (m), psi (rad); used with "
                          "[session] external_pose", units=("m", "m", "rad")),)
        outs = outs + (Port("drive_state", nd, "1", "DriveState code per drive (config order)"),
                       Port("hil_bus_s", 1, "s", "bus round trip of the step"),
                       Port("hil_lateness_s", 1, "s", "step start lateness (paced runs)"),
                       Port("hil_saturated", 1, "1", "number of drives clamped this step"))
        self._in = {}
        for port in ins:
            self._in[port.name] = add(port, "input", start=0.0)
        self._n_in = vr
        self._out = {}
        for port in outs:
            self._out[port.name] = add(port, "output")
        self._params: dict[str, Any] = {}
        self._param_vr: dict[int, tuple[str, type]] = {}
        if self.plant_class is not None:
            for prm in self.plant_class.PARAMETERS:
                t = {bool: "Boolean", int: "Integer", str: "String"}.get(prm.kind, "Real")
                for i, nm in enumerate(prm.names()):
                    start = prm.start if prm.size == 1 else np.broadcast_to(
                        np.asarray(prm.start, dtype=float), (prm.size,))[i]
                    self._vars[nm] = VariableInfo(nm, vr, t, "parameter",
                                                  "tunable" if prm.tunable else "fixed", prm.unit,
                                                  prm.code(start) if prm.choices else start,
                                                  prm.fmi_description)
                    self._param_vr[vr] = (nm, prm if prm.choices else prm.kind)
                    self._params[nm] = start
                    vr += 1
        self._values = np.zeros(vr)
        self._values[:self._n_in] = 0.0

    @property
    def variables(self) -> dict[str, VariableInfo]:
        return self._vars

    def _set(self, vrs, values) -> None:
        for vr, v in zip(vrs, values):
            vr = int(vr)
            if vr in self._param_vr:
                nm, kind = self._param_vr[vr]
                self._params[nm] = v if isinstance(kind, type) else kind.choice(v)  # enum: its name
                if vr < len(self._values) and isinstance(v, (int, float, np.floating)):
                    self._values[vr] = float(v)
            elif 0 <= vr < self._n_in:
                self._values[vr] = float(v)
            else:
                raise HILError(f"{self.name}: value reference {vr} is not an input or parameter")

    def set_real(self, vrs: Sequence[int], values) -> None:
        vrs = np.asarray(vrs, dtype=np.int64)
        if vrs.size and vrs.max() < self._n_in:  # the hot path: inputs only
            self._values[vrs] = values
            return
        self._set(vrs, values)

    set_integer = set_boolean = set_string = _set

    def get_real(self, vrs: Sequence[int]) -> np.ndarray:
        return self._values[np.asarray(vrs, dtype=np.int64)].copy()

    def real_reader(self, vrs):
        idx = np.asarray(list(vrs), dtype=np.int64)
        buf = np.empty(idx.size)
        return lambda: np.take(self._values, idx, out=buf)

    def real_writer(self, vrs):
        idx = np.asarray(list(vrs), dtype=np.int64)
        if idx.size and idx.max() < self._n_in:
            def w(values):
                self._values[idx] = values
            return w
        return lambda values: self._set(idx, values)

    # -- life cycle ------------------------------------------------------------------------
    def instantiate(self) -> None:
        # the stop flag is armed before anything touches the bus: a signal during arming
        # stops right after it (see exit_initialization)
        self._install_signals()
        self.bus = self._bus_in if self._bus_in is not None else open_bus(self.cfg)
        cls = get_protocol(self.cfg.protocol_name, self.cfg.source)
        can_log = None
        if self.log_dir is not None and self.cfg.can_log != "none":
            can_log = self.log_dir / f"can_traffic.{self.cfg.can_log}"
        if not self.period_s:
            raise ConfigError(f"{self.name}: the step size is unknown at arm time; pass period_s "
                              "(make_replacement takes it from --step or the SSD's default experiment)",
                              source=self.cfg.source, element="step")
        self.proto = cls(self.cfg, self.bus, period_s=self.period_s, limits=self.limits,
                         can_log=can_log, master_heartbeat=self.master_heartbeat)
        self.proto.open()

    def setup(self, start_time: float, stop_time: float | None) -> None:
        self.t0 = float(start_time)
        eta0 = self._eta0()
        self._write_outputs(eta0, np.zeros(3 + self.nj), np.zeros(4), np.zeros(4),
                            np.full(len(self.cfg.drives), float(DriveState.DISABLED)))

    def _eta0(self) -> np.ndarray:
        m = 3 + self.nj
        if "eta0[1]" in self._params:
            return np.array([float(self._params[f"eta0[{i}]"]) for i in range(1, m + 1)])
        if self.robot.arm is not None:
            return np.concatenate([np.zeros(3), np.asarray(self.robot.arm.home, dtype=float)])
        return np.zeros(m)

    def exit_initialization(self) -> None:
        mode = self._params.get("actuator_mode")
        if mode is not None and mode != self.cfg.mode:
            raise ConfigError(f"{self.name}.actuator_mode = {mode!r} but the drives run in "
                              f"{self.cfg.mode!r} mode", source=self.cfg.source, element="[protocol] mode")
        self._freeze_gc()  # before arm: a full collection must not delay the master heartbeat
        self._short_switch_interval()
        try:
            self.proto.arm()
            self._armed = True
            self._check_stop()
            fb = self.proto.read_feedback()
        except BaseException:
            self._fail_safe()
            raise
        self._widx = [i for i, d in enumerate(self.cfg.drives) if d.axis == "wheel"]
        self._widx.sort(key=lambda i: self.cfg.drives[i].index)
        self._jidx = [i for i, d in enumerate(self.cfg.drives) if d.axis == "joint"]
        self._jidx.sort(key=lambda i: self.cfg.drives[i].index)
        self._wheel0 = fb.position[self._widx].copy()
        eta0 = self._eta0()
        q = fb.position[self._jidx]
        bad = np.flatnonzero(np.abs(q - eta0[3:]) > 0.05)
        if bad.size:
            i = int(bad[0])
            self._fail_safe()
            raise ConfigError(f"robot not in the start pose: joint {i + 1} encoder {q[i]:.4f} rad, "
                              f"scenario eta0[{4 + i}] = {eta0[3 + i]:.4f} rad (tolerance 0.05)",
                              source=self.cfg.source, element=f"{self.name}.eta0")
        self._pose = eta0[:3].copy()
        self._theta_prev = np.zeros(4)
        self._u_prev = np.zeros(len(self.cfg.drives))
        self._fb_prev = fb
        self._update_outputs(fb, 0.0, first=True)

    def _freeze_gc(self) -> None:
        """Soft real time: the loop must not pause for a full garbage collection of
        everything loaded before it (modules, FMUs, canopen: ~80k objects, 40-170 ms here
        under load). Collect once just before arming (the drives do not supervise the
        master heartbeat yet: a collection holds the GIL and delays the heartbeat thread)
        and move the survivors to the permanent generation (``gc.freeze``); :meth:`free`
        undoes it."""
        import gc

        if not self._gc_frozen and gc.isenabled():
            gc.collect()
            gc.freeze()
            self._gc_frozen = True

    #: GIL switch interval (s) during a session. Python's default (5 ms) lets a thread in a
    #: pure-Python stretch (CAN log writer, results writer, controller FMUs) keep a bus
    #: receive thread that just woke up waiting up to 5 ms: a late cycle. 0.5 ms bounds it.
    SWITCH_INTERVAL_S = 0.0005

    def _short_switch_interval(self) -> None:
        if self._switch_interval is None:
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval, self.SWITCH_INTERVAL_S))

    def _install_signals(self) -> None:
        if not self.use_signals or threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
            except (ValueError, OSError):
                pass
        if self._old_handlers:
            threading.Thread(target=self._stopper, daemon=True, name="mm-cosim-hil-stopper").start()

    def _restore_signals(self) -> None:
        for sig, h in self._old_handlers.items():
            try:
                signal.signal(sig, h)
            except (ValueError, OSError, TypeError):
                pass
        self._old_handlers.clear()

    def _on_signal(self, signum, frame) -> None:
        """Only sets a flag: the control loop runs the stop sequence at its next check
        (start and end of every step), owning no bus lock. A second signal pushes the
        drives' stop frames out through the lock-free path and interrupts the process.
        Nothing here logs or takes a lock (the interrupted code may hold it)."""
        name = signal.Signals(signum).name
        if self.stop_requested is None:
            self._stop_t = time.monotonic()
            self._stop_signum = int(signum)
            self.stop_requested = name
            return
        n = self.proto.force_stop() if self.proto is not None else 0
        try:
            os.write(2, f"\n{name} again: {n} stop frames sent to the drives (lock-free); "
                        "interrupting\n".encode())
        except OSError:
            pass
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)  # as the master's StopGuard: SIGTERM twice -> 143

    def _check_stop(self, t: float | None = None) -> None:
        name = self.stop_requested
        if name is not None and not self._stop_raised:
            self._stop_raised = True
            if self.estop_reason is None:
                self.emergency_stop(f"e-stop ({name})")
            self.error = f"e-stop ({name}): drives quick-stopped and disabled"
            raise HILInterrupted(self.name, name, self._stop_signum or int(signal.SIGINT), t)

    def _stopper(self) -> None:
        """Fallback if the control loop does not reach its next check (blocked in another
        unit, say): after ``grace`` s this thread, which owns no bus lock, runs the stop
        sequence itself; the loop still raises when it gets back."""
        while not self._freed:
            time.sleep(0.05)
            t = self._stop_t
            if self.stop_requested is not None and self.estop_reason is None and \
                    time.monotonic() - t > max(0.3, 5 * (self.period_s or 0.0)):
                self.emergency_stop(f"e-stop ({self.stop_requested}; control loop blocked)")

    def emergency_stop(self, reason: str = "e-stop") -> None:
        """Quick stop then disable every drive now, from the control thread (a signal
        handler only sets :attr:`stop_requested`; :meth:`do_step` then calls this)."""
        self.estop_reason = reason
        if self.proto is not None:
            self.proto.safe_stop(reason)

    def _fail_safe(self) -> None:
        if self.proto is not None:
            self.proto.safe_stop("adapter error")

    # -- stepping ----------------------------------------------------------------------------
    def saturate(self, u: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Clamp commands (config drive order) to the limits; returns (u, clamped mask)."""
        lim = self.limits
        v = u.copy()
        if self.cfg.mode == "velocity":
            v = np.clip(v, -lim.speed, lim.speed)
            dv = np.clip(v - self._u_prev, -lim.accel * h, lim.accel * h)
            v = self._u_prev + dv
        else:
            v = np.clip(v, -lim.torque, lim.torque)
            speed = self._fb_prev.velocity
            over = (np.abs(speed) >= lim.speed) & (np.sign(v) == np.sign(speed))
            v[over] = 0.0  # no torque pushing an axis beyond its speed limit
        return v, ~(np.abs(v - u) <= 1e-12)  # NaN-safe: a NaN command counts as clamped

    def do_step(self, t: float, h: float) -> None:
        t_call = time.perf_counter()
        if self._cpu0 is None:
            self._cpu0 = time.process_time()
        n = self._n
        if self.proto is None or not self._armed:
            raise HILError(f"{self.name}: do_step before arming")
        self._check_stop(t)
        if abs(h - self.period_s) > 1e-12 * max(1.0, h):
            # the drives were armed with the run's step (0x1006); no SDO inside the loop
            self._fail_safe()
            self.error = (f"step size {h:g} s differs from the {self.period_s:g} s the drives were "
                          "armed with")
            raise HILError(f"{self.name}: {self.error}")
        pacer = active_pacer()
        late = float("nan")
        missed = False
        # the master's pacer waited for this very step just before calling us
        if pacer is not None and pacer.log.n and pacer.log.n[-1] == n and \
                t_call - pacer.last_wake < max(0.5, 10 * h):
            late = pacer.log.lateness[-1]
            missed = pacer.log.miss[-1]
            self.paced = True
            self.timing.factor = pacer.factor
            self.timing.deadline_s = pacer.deadline_s
        if missed:
            self.misses += 1
            self._consecutive += 1
            if self.policy is DeadlinePolicy.STOP or (self.policy is DeadlinePolicy.DEGRADE
                                                      and self._consecutive > self.cfg.max_misses):
                self.proto.safe_stop(f"deadline miss at step {n} ({late * 1e3:.2f} ms late)")
                self.error = f"deadline miss at step {n}, t={t:.6g} s: {late * 1e3:.3f} ms late"
                raise DeadlineMiss(f"{self.name}: {self.error}; policy {self.policy.value}: "
                                   "drives quick-stopped and disabled")
            if self.policy is DeadlinePolicy.WARN and len(self._first_misses) < 10:
                self._first_misses.append((n, late))  # logged at the end: no I/O in the loop
        else:
            self._consecutive = 0
        cmd = np.empty(len(self.cfg.drives))
        wc = self._values[self._in["wheel_cmd"]]
        jc = self._values[self._in["joint_cmd"]]
        cmd[self._widx] = wc
        cmd[self._jidx] = jc
        try:
            if not np.isfinite(cmd).all():
                raise HILError(f"{self.name}: non-finite command at t={t:.6g} s: {cmd}")
            u, clamped = self.saturate(cmd, h)
            self.saturation_counts += clamped
            self._u_prev = u
            fb = self.proto.cycle(u)
        except HILError as e:
            self.error = str(e)
            raise
        except BaseException as e:  # anything else: drives first, then report
            self._fail_safe()
            self.error = f"{type(e).__name__}: {e}"
            raise
        t_end = time.perf_counter()
        self._values[self._out["hil_saturated"]] = float(clamped.sum())
        self._update_outputs(fb, h)
        self._values[self._out["hil_lateness_s"]] = 0.0 if math.isnan(late) else late
        tl = self.timing
        tl.n.append(n)
        tl.lateness.append(late)
        tl.compute.append(t_end - t_call - fb.bus_s)
        tl.bus.append(fb.bus_s)
        tl.miss.append(bool(missed))
        if pacer is not None and not math.isnan(late):
            pacer.mark_bus(fb.bus_s)
            pacer.mark_compute(t_end - t_call - fb.bus_s)
        self._fb_prev = fb
        self._n += 1
        self._cpu1 = time.process_time()
        self._check_stop(t + h)

    def _update_outputs(self, fb, h: float, first: bool = False) -> None:
        theta = fb.position[self._widx] - self._wheel0
        w = fb.velocity[self._widx]
        q = fb.position[self._jidx]
        dq = fb.velocity[self._jidx]
        if self.external_pose:
            self._pose = self._values[self._in["pose_ext"]].copy()
        elif not first:
            d = self.Bp @ (theta - self._theta_prev)  # body displacement over the step
            psi = self._pose[2]
            c, s = math.cos(psi + 0.5 * d[2]), math.sin(psi + 0.5 * d[2])
            self._pose += np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
        self._theta_prev = theta
        eta = np.concatenate([self._pose, q])
        xi = np.concatenate([self.Bp @ w, dq])
        self._values[self._out["hil_bus_s"]] = 0.0 if math.isnan(fb.bus_s) else fb.bus_s
        self._write_outputs(eta, xi, theta, w, fb.state)

    def _write_outputs(self, eta, xi, theta, w, state) -> None:
        ee = self.kin.fk(eta)
        o, v = self._out, self._values
        v[o["eta"]] = eta
        v[o["eta_meas"]] = eta
        v[o["xi"]] = xi
        v[o["xi_meas"]] = xi
        v[o["wheel_angle"]] = theta
        v[o["wheel_speed"]] = w
        v[o["ee_pose"]] = ee
        v[o["ee_pose_meas"]] = ee
        v[o["drive_state"]] = state

    # -- end ------------------------------------------------------------------------------------
    def terminate(self) -> None:
        """Disarm (quick stop, disable) and write the timing log. Idempotent."""
        if self._terminated:
            return
        self._terminated = True
        if self.proto is not None:
            self.proto.shutdown()
        self._write_logs()
        for n, late in self._first_misses:
            log.warning("%s: deadline miss at step %d (%.3f ms late)", self.name, n, late * 1e3)
        if self._armed:
            print(f"HIL {self.name}: {self.summary_line()}", file=sys.stderr, flush=True)

    def status(self) -> dict[str, Any]:
        """The session's honest status (manifest ``hil.<name>``, ``hil_session.json``):
        ``real_time`` True only for a paced run without a deadline miss (None: unpaced),
        misses, lateness p50/p99, how the drives ended, foreign frames, the error."""
        tsum = self.timing.summary()
        proto = self.proto
        drives = "not armed"
        if self._armed and proto is not None:
            drives = {True: "disabled", False: "not confirmed disabled",
                      None: "disabled"}[proto.disabled_confirmed]
        return {"real_time": (self.misses == 0) if self.paced else None,
                "deadline_policy": self.policy.value, "deadline_misses": self.misses,
                "steps": self._n, "lateness_p50_s": tsum.get("lateness_s_p50"),
                "lateness_p99_s": tsum.get("lateness_s_p99"), "lateness_max_s": tsum.get("lateness_s_max"),
                "compute_p50_s": tsum.get("compute_s_p50"), "compute_p99_s": tsum.get("compute_s_p99"),
                "bus_p50_s": tsum.get("bus_s_p50"), "bus_p99_s": tsum.get("bus_s_p99"),
                # the whole master process (every thread: controllers, pacer, bus, logs)
                "cpu_per_step_s": ((self._cpu1 - self._cpu0) / self._n
                                   if self._cpu1 is not None and self._n else None),
                "drives": drives, "stop": self.estop_reason,
                "foreign_frames": list(proto.foreign_frames[:20]) if proto is not None else [],
                "error": self.error}

    #: the master's manifest takes this (``hil`` section) from every unit that has it
    manifest_info = status

    def summary_line(self) -> str:
        st = self.status()
        ms = lambda v: "-" if v is None else f"{v * 1e3:.3f} ms"  # noqa: E731
        end = f"drives {st['drives']}" + (f" after {st['stop']}" if st["stop"] else "")
        if st["real_time"] is None:
            rt = "not paced"
        elif st["real_time"]:
            rt = f"real time held (0 deadline misses in {st['steps']} steps"
            rt += f", lateness p50 {ms(st['lateness_p50_s'])}, p99 {ms(st['lateness_p99_s'])})"
        else:
            rt = (f"REAL TIME LOST: {st['deadline_misses']} of {st['steps']} deadlines missed, lateness "
                  f"p50 {ms(st['lateness_p50_s'])}, p99 {ms(st['lateness_p99_s'])} (policy {st['deadline_policy']})")
        return f"{end}; {rt}"

    def _write_logs(self) -> None:
        if self.log_dir is None:
            return
        self.timing.write(self.log_dir / "hil_timing.jsonl")
        import json

        info = {"config": self.cfg.source, "protocol": self.cfg.protocol_name, "mode": self.cfg.mode,
                "bus": {k: v for k, v in self.cfg.bus.items()}, "steps": self._n,
                "deadline_policy": self.policy.value, "deadline_misses": self.misses,
                "unknown_frames": self.proto.unknown_frames if self.proto else 0,
                "unknown_ids": {f"0x{k:X}": v for k, v in
                                (self.proto.bus.unknown_ids.items() if self.proto and self.proto.bus else [])},
                "saturation_counts": {d.name: int(c) for d, c in
                                      zip(self.cfg.drives, self.saturation_counts)},
                "emcy": [{"node_id": n, "code": f"0x{c:04X}", "text": t}
                         for n, c, t in (self.proto.emcy_log if self.proto else [])],
                "fault": self.proto.fault if self.proto else None, "error": self.error,
                "estop": self.estop_reason, "timing": self.timing.summary(), "status": self.status()}
        (self.log_dir / "hil_session.json").write_text(json.dumps(info, indent=2, default=str))

    def free(self) -> None:
        """Always safe: drives disabled (if the bus works), bus closed, handlers restored."""
        if self._freed:
            return
        self._freed = True
        try:
            self.terminate()
        finally:
            self._restore_signals()
            if self._gc_frozen:
                import gc

                gc.unfreeze()
                self._gc_frozen = False
            if self._switch_interval is not None:
                sys.setswitchinterval(self._switch_interval)
                self._switch_interval = None
            if self._bus_in is None and self.bus is not None:
                try:
                    self.bus.shutdown()
                except Exception:
                    pass
            self.bus = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.free()
