"""Reduced Exudyn plant of a mecanum mobile manipulator, as a Block (port scheme of
docs/CONTRIBUTING.md; one subclass per robot).

Ports (n arm joints; wheel order FL, FR, RL, RR)
-------------------------------------------------
inputs
  ``wheel_cmd[4]``   wheel torque (N m, torque mode) or wheel speed (rad/s, velocity mode);
                     positive drives the robot forward.
  ``joint_cmd[n]``   joint torque (N m) or joint rate (rad/s), positive about the joint z axis.
  ``payload_mass``   point mass (kg) at the end-effector point; may change at any step.
  ``wrench[6]``      external force (N) and torque (N m) on the end-effector, world frame.
outputs
  ``eta[3+n]``       x_v, y_v (m), theta_v (rad, not wrapped), joint angles (rad).
  ``xi[3+n]``        body twist u, v (m/s, vehicle x forward / y left), r (rad/s), joint rates.
  ``wheel_angle[4]`` (rad) and ``wheel_speed[4]`` (rad/s) of the ideal rolling wheels, w = B xi_b.
  ``ee_pose[6]``     end-effector x, y, z (m, world) and roll, pitch, yaw (rad, R = Rz Ry Rx).
  ``eta_meas``, ``xi_meas``, ``ee_pose_meas``: the same plus seeded white Gaussian noise.

Model
-----
The vehicle frame sits ``d_v`` above the ground; the base is planar (no suspension).
Wheel torques ``tau_w`` act on the base through the allocation matrix: by virtual power
``tau_w . w = tau_w . (B xi_b)``, the body force is ``F_b = B^T tau_w`` ([F_u, F_v, M_z]),
and the generalized forces on (x_v, y_v, theta_v) are ``[R(theta) F_b[0:2], F_b[2]]``.
Friction (viscous ``b w`` + Coulomb ``c``) acts on each wheel and joint. The Coulomb part
is the force that would stop the coordinate within one internal step, limited to
``c`` (a stick-slip model that stays stable at any step size).

Velocity mode: every internal step, a drive PI loop ``tau = kp e + ki int(e)`` with
``e = sat(cmd) - rate``, saturated at the torque limit, the integrator clamped to the
torque limit (anti-windup), as JR2's built-in drive PID or a CiA 402 drive in
profile-velocity mode.
The joint integrators start at the static holding torque at ``eta0`` (a drive that
has been holding the arm), so a zero command keeps the robot at rest.

Dynamics: Exudyn builds M(q), Coriolis and gravity from the robot description; the
thesis' Newton-Euler recursion (eq. 3.5-3.10, with sign/index typos, e.g. a missing
``+`` and cross product in 3.6 and 3.10) is not transcribed. The model is checked against
Pinocchio (CRBA/RNEA) on the URDF of the same description instead (tests/test_plants.py).

Time: each communication step ``h`` is split into ``max(substeps, ceil(h /
max_internal_step))`` equal internal steps; commands are held over the communication
step, drive loops and friction are updated every internal step.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np

from mm_cosim.blocks import Block, Param, Port
from mm_cosim.errors import ConfigError

from .actuators import ActuatorModel, actuator_params
from .tree import MobileManipulatorSpec, TreeModel

MODES = ("torque", "velocity")
POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
WRENCH_UNITS = ("N", "N", "N", "N.m", "N.m", "N.m")


def plant_ports(n: int) -> tuple[tuple[Port, ...], tuple[Port, ...]]:
    """The plant port scheme for ``n`` arm joints (inputs, outputs). Commands keep unit
    "1": they are N.m or rad/s depending on ``actuator_mode``."""
    m = 3 + n
    eta_u = ("m", "m") + ("rad",) * (1 + n)
    xi_u = ("m/s", "m/s") + ("rad/s",) * (1 + n)
    ins = (
        Port("wheel_cmd", 4, "1", "wheel command FL, FR, RL, RR: N.m (torque mode) or rad/s (velocity mode)"),
        Port("joint_cmd", n, "1", "joint command: N.m (torque mode) or rad/s (velocity mode)"),
        Port("payload_mass", 1, "kg", "payload point mass at the end-effector"),
        Port("wrench", 6, description="external force (N) and torque (N.m) on the end-effector, world frame",
             units=WRENCH_UNITS),
    )
    outs = (
        Port("eta", m, description="x_v, y_v (m), theta_v (rad), joint angles (rad)", units=eta_u),
        Port("xi", m, description="body twist u, v (m/s), r (rad/s), joint rates (rad/s)", units=xi_u),
        Port("wheel_angle", 4, "rad", "wheel angles FL, FR, RL, RR"),
        Port("wheel_speed", 4, "rad/s", "wheel speeds FL, FR, RL, RR"),
        Port("ee_pose", 6, description="end-effector x, y, z (m) and roll, pitch, yaw (rad), world frame",
             units=POSE_UNITS),
        Port("eta_meas", m, description="eta + sensor noise", units=eta_u),
        Port("xi_meas", m, description="xi + sensor noise", units=xi_u),
        Port("ee_pose_meas", 6, description="ee_pose + sensor noise", units=POSE_UNITS),
    )
    return ins, outs


def plant_params(spec: MobileManipulatorSpec) -> tuple[Param, ...]:
    """Parameters of a plant block; robot-dependent defaults come from ``spec``."""
    n = spec.n
    eta0 = np.concatenate([np.zeros(3), spec.home]).tolist()
    # robot-scaled defaults (no drive data in the sources): wheel torque for 0.5 g of the
    # whole robot, friction 2 % of the torque limits (Coulomb) and of limit/speed (viscous)
    m_tot = spec.base.mass + sum(lk.inertial.mass for lk in spec.links)
    tw = round(float(m_tot * 0.5 * 9.81 * spec.wheel_radius / 4.0), 3)
    jc = np.round(0.02 * spec.joint_effort, 4).tolist()
    jb = np.round(0.02 * spec.joint_effort / spec.joint_velocity, 4).tolist()
    return (
        Param("actuator_mode", "torque", description="drive mode (velocity: inner drive PI loop)",
              choices=("velocity", "torque")),
        Param("wheel_kp", -1.0, "N.m.s/rad",
              "wheel drive PI proportional gain; negative: drive_bandwidth * apparent wheel inertia"),
        Param("wheel_ki", -1.0, "N.m/rad", "wheel drive PI integral gain; negative: kp * drive_bandwidth / 4"),
        Param("joint_kp", [-1.0] * n, "N.m.s/rad",
              "joint drive PI proportional gains; negative: drive_bandwidth * M_ii(eta0)", size=n),
        Param("joint_ki", [-1.0] * n, "N.m/rad",
              "joint drive PI integral gains; negative: kp * drive_bandwidth / 4", size=n),
        Param("drive_bandwidth", 150.0, "rad/s", "velocity-loop bandwidth used for automatic joint gains"),
        Param("wheel_torque_max", tw, "N.m", "wheel torque saturation (both modes)"),
        Param("joint_torque_max", spec.joint_effort.tolist(), "N.m", "joint torque saturation", size=n),
        Param("wheel_speed_max", float(spec.wheel_max_speed), "rad/s", "wheel speed command limit"),
        Param("joint_speed_max", spec.joint_velocity.tolist(), "rad/s", "joint rate command limit", size=n),
        Param("wheel_viscous", round(0.02 * tw / spec.wheel_max_speed, 5), "N.m.s/rad", "viscous friction per wheel"),
        Param("wheel_coulomb", round(0.02 * tw, 4), "N.m", "Coulomb friction per wheel"),
        Param("joint_viscous", jb, "N.m.s/rad", "viscous friction per joint", size=n),
        Param("joint_coulomb", jc, "N.m", "Coulomb friction per joint", size=n),
        Param("friction_factor", 1.0, "1", "scales all friction coefficients"),
        Param("arm_mass_factor", 1.0, "1", "uncertainty factor on arm link masses and inertias"),
        Param("base_mass_factor", 1.0, "1", "uncertainty factor on the base mass and inertia"),
        Param("gravity", 9.81, "m/s2", "gravity acceleration (along -z)"),
        Param("wheel_spin_inertia", True, description="include the wheels' spin inertia (I_w B^T B)"),
        Param("noise_sigma", 0.0, "1", "std. dev. of the white noise on *_meas (SI units of each signal)"),
        Param("noise_sigma_xi", -1.0, "1", "std. dev. for xi_meas; negative: noise_sigma"),
        Param("noise_seed", 0, description="seed of the sensor-noise generator (recorded in the manifest)"),
        Param("substeps", 1, description="minimum internal steps per communication step"),
        Param("max_internal_step", 1e-3, "s", "maximum internal step"),
        Param("eta0", eta0, "1", "initial x_v, y_v (m), theta_v (rad), joint angles (rad)", size=3 + n),
    ) + actuator_params(spec)  # act_*: plant_models.actuators (all off by default)


def _cos_sin(theta) -> tuple[float, float]:
    th = float(theta)
    return math.cos(th), math.sin(th)


try:  # the clip ufunc itself: np.clip's Python wrapper costs more than the operation
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as _clip


class MobileManipulatorPlant(Block):
    """Reduced plant of a mecanum mobile manipulator (see module docstring).

    Subclasses set ``ROBOT`` (a name for :func:`plant_models.spec.load_spec`) and the
    port/parameter declarations via :func:`plant_ports`/:func:`plant_params`.
    """

    ROBOT: ClassVar[str] = ""

    @classmethod
    def spec(cls) -> MobileManipulatorSpec:
        from .spec import load_spec

        return load_spec(cls.ROBOT)

    def set_param(self, name: str, value: Any) -> None:
        super().set_param(name, value)
        if name == "actuator_mode" and self.p[name] not in MODES:
            raise ConfigError(f"actuator_mode must be one of {', '.join(MODES)}, got {self.p[name]!r}",
                              element="actuator_mode")

    # -- life cycle ----------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        p = self.p
        s = self.spec()
        self._s = s
        n = s.n
        self._n = n
        for k in ("substeps",):
            if p[k] < 1:
                raise ConfigError(f"{k} must be >= 1, got {p[k]}", element=k)
        if p["max_internal_step"] <= 0:
            raise ConfigError(f"max_internal_step must be > 0, got {p['max_internal_step']}",
                              element="max_internal_step")
        q0 = np.array(np.broadcast_to(np.asarray(p["eta0"], dtype=float), (3 + n,)))
        self.model = self._make_model(q0)
        self.B = s.allocation()
        self.velocity_mode = p["actuator_mode"] == "velocity"
        # actuator vector a = [wheel speeds (4), joint rates (n)] = A(q) qd; generalized
        # forces Q = A^T tau (virtual power). Apparent inertia of each actuator coordinate
        # at eta0: 1 / diag(A M^-1 A^T) (automatic gains, stick-slip Coulomb model)
        M = self.model.mass_matrix()
        self._A = self._actuator_matrix(q0)
        Mapp = 1.0 / np.diag(self._A @ np.linalg.solve(M, self._A.T))
        Mgain, Mj = self._gain_inertias(M, Mapp)
        self._Mj = Mj
        bw = p["drive_bandwidth"]
        vec = self._vec
        kp = vec("joint_kp")
        kp[kp < 0] = bw * Mj[kp < 0]
        ki = vec("joint_ki")
        ki[ki < 0] = kp[ki < 0] * bw / 4.0
        ff = p["friction_factor"]
        self._Rt = np.eye(3)
        cat = np.concatenate
        wkp = p["wheel_kp"] if p["wheel_kp"] >= 0 else bw * float(Mgain[:4].mean())
        wki = p["wheel_ki"] if p["wheel_ki"] >= 0 else wkp * bw / 4.0
        self._kp = cat([np.full(4, wkp), kp])
        self._ki = cat([np.full(4, wki), ki])
        self._fb = cat([np.full(4, p["wheel_viscous"]), vec("joint_viscous")]) * ff
        self._fc = cat([np.full(4, p["wheel_coulomb"]), vec("joint_coulomb")]) * ff
        self._tmax = cat([np.full(4, p["wheel_torque_max"]), vec("joint_torque_max")])
        self._vmax = cat([np.full(4, p["wheel_speed_max"]), vec("joint_speed_max")])
        # stick-slip Coulomb model: half the apparent inertia (margin for the coupling)
        self._Mhalf = 0.5 * Mapp
        self._dt_sub = None
        self._h = None
        self._tmin = -self._tmax
        self._cmin = -self._fc
        self._Bt = self.B.T.copy()
        self._a = np.zeros(4 + n)
        self._cmd = np.zeros(4 + n)
        self._cs = None
        # plain-float copies for the hot loop
        self._Bl = self.B.tolist()
        self._Btl = self._Bt.tolist()
        self._kp_l, self._tmax_l = self._kp.tolist(), self._tmax.tolist()
        self._vmax_l = self._vmax.tolist()
        self._fb_l, self._fc_l = self._fb.tolist(), self._fc.tolist()
        self._Q = np.zeros(self.model.nq)
        # drive integrators (N m): joints start at the holding torque at eta0
        self.integ = np.zeros(4 + n)
        if self.velocity_mode:
            hold = -self.model.rhs()[self.model.arm_slice]
            self.integ[4:] = np.clip(hold, -self._tmax[4:], self._tmax[4:])
        self.integ = self.integ.tolist()  # plain floats (hot loop); the hifi plant takes lists too
        self.wheel_angle = np.zeros(4)
        self.payload = 0.0
        self._rng = np.random.default_rng(int(p["noise_seed"]))
        # actuator/joint-limit hook (plant_models.actuators); None when every act_* stage is off
        self._act = ActuatorModel.from_plant(p, s, n, self._tmax, self._vmax, self.velocity_mode)
        self._k = None
        if not self.exact_wheel_angle and self._act is None:
            self._kernel_init()
        self._update_outputs()
        self.y["wheel_angle"][:] = self.wheel_angle
        self._add_noise()

    # -- model hooks (the high-fidelity plant overrides these) ------------------------------
    exact_wheel_angle: ClassVar[bool] = False

    def _make_model(self, q0: np.ndarray):
        p = self.p
        model = TreeModel(self._s, gravity=p["gravity"], arm_mass_factor=p["arm_mass_factor"],
                          base_mass_factor=p["base_mass_factor"],
                          wheel_spin_inertia=bool(p["wheel_spin_inertia"]))
        model.build(q0, dt=min(1e-3, p["max_internal_step"]))
        return model

    def _actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        """A = blockdiag(B J1(theta)^T, I_n) (reduced plant: wheels roll without slip)."""
        n = self._n
        A = np.zeros((4 + n, 3 + n))
        A[4:, 3:] = np.eye(n)
        c, s = math.cos(q[2]), math.sin(q[2])
        A[:4, :3] = self.B @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        return A

    def _gain_inertias(self, M: np.ndarray, Mapp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inertias for the automatic drive gains: actuator apparent inertias (wheels) and
        the joint diagonal of M."""
        return Mapp, np.diag(M)[self.model.arm_slice].copy()

    # -- the C kernel (plant_models.kernel) --------------------------------------------------
    #: communication steps of sensor noise drawn at once (kernel path)
    NOISE_BATCH: ClassVar[int] = 256

    def _kernel_init(self) -> None:
        """Buffers and pointers of the compiled step (no kernel: the Python loop below)."""
        from .kernel import PORTS, library

        lib = library()
        if lib is None:
            return
        n, nq = self._n, self.model.nq
        m = 4 + n
        S = self._S = np.zeros(16 + 8 * m + 4)
        S[0] = m
        S[1] = 1.0 if self.velocity_mode else 0.0
        S[4:16] = self.B.ravel()
        self._Sv = {k: S[16 + i * m:16 + (i + 1) * m] for i, k in enumerate(
            ("cmd", "kp", "kidt", "tmax", "Md", "fc", "fb", "vmax"))}
        for k, v in (("kp", self._kp), ("tmax", self._tmax), ("fc", self._fc), ("fb", self._fb),
                     ("vmax", self._vmax)):
            self._Sv[k][:] = v
        self._qb, self._qdb, self._Qb = np.zeros(nq), np.zeros(nq), np.zeros(nq)
        self._integ_b = np.array(self.integ, dtype=float)
        self.integ = self._integ_b  # get_state/set_state keep it in place
        self._k = lib
        self._kf, self._kc, self._ko = lib.mm_forces, lib.mm_commands, lib.mm_outputs
        self._kb, self._ke = lib.mm_begin, lib.mm_end
        self._kp_ptr = tuple(a.ctypes.data for a in (S, self._qb, self._qdb, self._integ_b, self._Qb,
                                                     self.wheel_angle))
        # pointer table of mm_begin/mm_end: kernel buffers fixed here, ports in _kernel_io
        from .kernel import fk_data

        self._fk = fk_data(self.model)  # None: ee_pose from Exudyn's sensors
        self._bufs = {"q": self._qb, "qd": self._qdb, "integ": self._integ_b, "Q": self._Qb,
                      "wa": self.wheel_angle}
        if self._fk is not None:
            self._bufs["fk"] = self._fk
        # mm_step reads the state in place: views of Exudyn's own coordinate vectors (allocated by
        # Assemble in TreeModel.build, never resized: set_state checks sizes); the views hold no
        # reference, the model keeps the system alive
        sd = self.model._sd
        try:
            self._vq, self._vqd = sd.GetODE2Coordinates(copy=False), sd.GetODE2Coordinates_t(copy=False)
            self._bufs["vq"], self._bufs["vqd"] = self._vq, self._vqd
        except TypeError:  # an Exudyn without copy=False: no mm_step (below)
            self._vq = None
        self._port_names = [k for k in PORTS if k not in self._bufs and k != "fk"]
        self._P = np.zeros(len(PORTS), dtype=np.uintp)
        self._Pslot = {k: i for i, k in enumerate(PORTS)}
        for k, a in self._bufs.items():
            self._P[self._Pslot[k]] = a.ctypes.data
        self._pP = self._P.ctypes.data
        self._io = None
        # the whole communication step in one C call (kernel.step_library: the Exudyn step driven
        # from C through these bound methods), when h is one internal step and the pose is ours
        from .kernel import step_library

        st = step_library() if self._fk is not None and self._vq is not None else None
        self._kstep = None if st is None else st.step
        m = self.model
        self._kx = (m._set_param, m.kt, "jointForceVector", self._Qb, m._it, "currentTime", "endTime",
                    m._solve, m.mbs, m.ss)
        # sensor noise: standard normals of NOISE_BATCH steps drawn at once (the same
        # stream as one draw per step); _zstate is the generator state at the batch start
        self._nz = 2 * nq + 6
        self._zbuf = None
        self._zj = 0
        self._zstate = None

    def _kernel_io(self) -> tuple:
        """Pointers of the port arrays, re-taken whenever a port array was replaced (the
        FMU adapter gives the block views of its own buffer)."""
        u, y, io = self.u, self.y, self._io
        if io is not None:
            a = io[0]
            if (u["wheel_cmd"] is a[0] and u["joint_cmd"] is a[1] and y["eta"] is a[2] and y["xi"] is a[3]
                    and y["wheel_speed"] is a[4] and y["wheel_angle"] is a[5] and y["ee_pose"] is a[6]
                    and y["eta_meas"] is a[7] and y["xi_meas"] is a[8] and y["ee_pose_meas"] is a[9]):
                return io[1]
        arrs = (u["wheel_cmd"], u["joint_cmd"], y["eta"], y["xi"], y["wheel_speed"], y["wheel_angle"],
                y["ee_pose"], y["eta_meas"], y["xi_meas"], y["ee_pose_meas"])
        for a in arrs:
            if not (a.flags.c_contiguous and a.dtype == np.float64):
                raise RuntimeError("plant port arrays must be contiguous float64")
        ptrs = tuple(a.ctypes.data for a in arrs)
        for k in self._port_names:
            self._P[self._Pslot[k]] = (u[k] if k in u else y[k]).ctypes.data
        self._io = (arrs, ptrs)
        return ptrs

    def _kernel_read(self) -> None:
        m = self.model
        self._qb[:] = m.q()
        self._qdb[:] = m.qd()

    def _noise(self) -> tuple[int, float, float]:
        """(address of this step's 2 nq + 6 standard normals or 0 without noise, sigma,
        sigma_xi) for ``mm_end``; the same draws as :meth:`_add_noise`."""
        p = self.p
        sig = p["noise_sigma"]
        sig_xi = p["noise_sigma_xi"]
        if sig_xi < 0:
            sig_xi = sig
        if not (sig > 0 or sig_xi > 0):
            return 0, 0.0, 0.0
        j = self._zj
        if self._zbuf is None or j >= self.NOISE_BATCH:
            self._zstate = self._rng.bit_generator.state
            self._zbuf = self._rng.standard_normal(self.NOISE_BATCH * self._nz)
            self._zaddr = self._zbuf.ctypes.data
            j = 0
        self._zj = j + 1
        return self._zaddr + 8 * self._nz * j, sig, sig_xi

    def _rng_sync(self) -> None:
        """Put the generator where one draw per step would have left it (drops the batch)."""
        if self._k is not None and self._zbuf is not None:
            self._rng.bit_generator.state = self._zstate
            self._rng.standard_normal(self._zj * self._nz)
            self._zbuf = None
            self._zj = 0

    def _kernel_step(self, h: float, nsub: int, dt: float) -> None:
        """``do_step`` on the compiled kernel: same operations as the Python loop."""
        self._kernel_io()
        pS, pP = self._kp_ptr[0], self._pP
        m = self.model
        if nsub == 1 and self._kstep is not None:  # the same calls, made from C (kernel.STEP_SOURCE)
            if dt != m._dt:
                m.set_step_size(dt)
            z, sig, sig_xi = self._noise()
            if self._kstep(pS, pP, self._kx, z, sig, sig_xi, dt):
                raise RuntimeError(f"Exudyn step failed at t={m._it.currentTime}")
            return
        Qb, step = self._Qb, m.step
        self._kb(pS, pP)  # command saturation + the first internal step's forces
        m.set_forces(Qb)
        step(dt)
        if nsub > 1:
            forces, (_, pq, pqd, pint, pQ, _) = self._kf, self._kp_ptr
            for _ in range(nsub - 1):
                self._kernel_read()
                forces(pS, pq, pqd, pint, pQ, 0)
                m.set_forces(Qb)
                step(dt)
        self._kernel_read()
        if self._fk is None:
            m.tip_pose_rpy(self.y["ee_pose"])
        z, sig, sig_xi = self._noise()
        self._ke(pS, pP, z, sig, sig_xi, dt)

    # -- helpers -----------------------------------------------------------------------------
    def _vec(self, name: str) -> np.ndarray:
        return np.array(np.broadcast_to(np.asarray(self.p[name], dtype=float), (self._n,)))

    def _substep(self, dt: float, cmd: np.ndarray | None = None) -> list:
        """One internal step with the saturated commands of this communication step
        (``self._cmd_l``, 4 + n floats); returns the wheel speeds at its start (for the
        wheel-angle integration). This is the hot loop: plain Python floats over zipped
        lists are faster than numpy calls on 10-element vectors (measured, see
        docs/plants.md), and give the same IEEE results element by element."""
        m = self.model
        if self._cs is not None:  # the state the outputs were computed from
            qd, (c, s) = self._qd_l, self._cs
            self._cs = None
        else:
            qd, (c, s) = m.qd().tolist(), _cos_sin(m.q()[2])
        x0, x1, x2 = qd[0], qd[1], qd[2]
        u, v = c * x0 + s * x1, -s * x0 + c * x1
        a = [r0 * u + r1 * v + r2 * x2 for r0, r1, r2 in self._Bl]
        wheels = a[:]
        a += qd[3:]
        tau = []
        push = tau.append
        if self.velocity_mode:
            integ = []
            keep = integ.append
            for ai, ci, ii, kd, kp, tm, md, cc, b in zip(a, self._cmd_l, self.integ, self._kidt_l, self._kp_l,
                                                        self._tmax_l, self._Md_l, self._fc_l, self._fb_l):
                e = ci - ai
                # anti-windup by clamping the integrator to the torque limit
                ii = ii + kd * e
                ii = tm if ii > tm else (-tm if ii < -tm else ii)
                keep(ii)
                t = kp * e + ii
                t = tm if t > tm else (-tm if t < -tm else t)
                f = md * ai  # stick-slip Coulomb, limited to c
                f = cc if f > cc else (-cc if f < -cc else f)
                push(t - b * ai - f)
            self.integ = integ
        else:
            for ai, t, md, cc, b in zip(a, self._cmd_l, self._Md_l, self._fc_l, self._fb_l):
                f = md * ai
                f = cc if f > cc else (-cc if f < -cc else f)
                push(t - b * ai - f)
        t0, t1, t2, t3 = tau[0], tau[1], tau[2], tau[3]
        (b00, b01, b02, b03), (b10, b11, b12, b13), (b20, b21, b22, b23) = self._Btl
        f0 = b00 * t0 + b01 * t1 + b02 * t2 + b03 * t3
        f1 = b10 * t0 + b11 * t1 + b12 * t2 + b13 * t3
        f2 = b20 * t0 + b21 * t1 + b22 * t2 + b23 * t3
        Q = [c * f0 - s * f1, s * f0 + c * f1, f2]
        Q += tau[4:]
        m.set_forces(Q)
        m.step(dt)
        return wheels

    def do_step(self, t: float, h: float) -> None:
        if h != self._h:
            p = self.p
            self._nsub = max(int(p["substeps"]), math.ceil(h / p["max_internal_step"] - 1e-9))
            self._h = h
        nsub = self._nsub
        dt = h / nsub
        u = self.u
        pm = float(u["payload_mass"][0])
        if pm != self.payload:
            self.model.set_payload(pm)
            self.payload = pm
        wr = u["wrench"]
        if self.model._wrench_set or any(wr.tolist()):
            self.model.set_tip_wrench(wr[:3], wr[3:])
        if dt != self._dt_sub:
            self._Md_l = (self._Mhalf / dt).tolist()
            self._kidt_l = (self._ki * dt).tolist()
            self._Mhalf_dt = self._Mhalf / dt
            self._kidt = self._ki * dt
            self._dt_sub = dt
            if self._k is not None:
                self._Sv["Md"][:] = self._Md_l
                self._Sv["kidt"][:] = self._kidt_l
        if self._k is not None:
            self._kernel_step(h, nsub, dt)
            return
        if self.exact_wheel_angle:
            cmd = self._cmd
            cmd[:4] = u["wheel_cmd"]
            cmd[4:] = u["joint_cmd"]
            lim = self._vmax if self.velocity_mode else self._tmax
            _clip(cmd, -lim, lim, out=cmd)
            if self._act is not None:  # actuator hook (plant_models.actuators), once per communication step
                self._act.command(cmd, self.y, h)
            self._cmd_l = cmd.tolist()
            for _ in range(nsub):
                self._substep(dt, cmd)
            self._update_outputs()
            self._add_noise()
            return
        # commands saturated at the speed (velocity mode) or torque limits, held over the
        # communication step; min(max(x, -m), m) as np.clip, NaN passes through
        cl = u["wheel_cmd"].tolist()
        cl += u["joint_cmd"].tolist()
        self._cmd_l = [-m if x < -m else (m if x > m else x)
                       for x, m in zip(cl, self._vmax_l if self.velocity_mode else self._tmax_l)]
        if self._act is not None:  # actuator hook (plant_models.actuators), once per communication step
            cmd = self._cmd
            cmd[:] = self._cmd_l
            self._act.command(cmd, self.y, h)
            self._cmd_l = cmd.tolist()
        # wheel angles: trapezoid over the internal steps (wheel speeds at the step ends)
        acc = self._substep(dt)
        for _ in range(nsub - 1):
            acc = [x + 2.0 * y for x, y in zip(acc, self._substep(dt))]
        hd = 0.5 * dt
        wa = [a + hd * (x + y) for a, x, y in zip(self.wheel_angle.tolist(), acc, self._update_outputs())]
        self.wheel_angle[:] = wa
        self.y["wheel_angle"][:] = wa
        self._add_noise()

    def _update_outputs(self) -> list:
        """True outputs from the model state; returns the wheel speeds."""
        m = self.model
        if self._k is not None:
            self._kernel_read()
            y = self.y
            self._ko(self._kp_ptr[0], self._kp_ptr[1], self._kp_ptr[2], *self._kernel_io()[2:5], 0, 0, 0.0)
            if self._fk is None:
                m.tip_pose_rpy(y["ee_pose"])
            else:
                self._k.mm_fk(self._fk.ctypes.data, self._kp_ptr[1], self._kernel_io()[6])
            return y["wheel_speed"].tolist()
        q = m.q()
        y = self.y
        y["eta"][:] = q
        c, s = self._cs = _cos_sin(q[2])  # reused by the next internal step,
        self._qd_l = ql = m.qd().tolist()   # as are the rates
        x0, x1, x2 = ql[0], ql[1], ql[2]
        u, v = c * x0 + s * x1, -s * x0 + c * x1
        xi = [u, v, x2]
        xi += ql[3:]
        y["xi"][:] = xi
        w = [r0 * u + r1 * v + r2 * x2 for r0, r1, r2 in self._Bl]
        y["wheel_speed"][:] = w
        m.tip_pose_rpy(y["ee_pose"])
        return w

    def _add_noise(self) -> None:
        if self._k is not None:
            self._rng_sync()
        y = self.y
        p = self.p
        sig = p["noise_sigma"]
        sig_xi = p["noise_sigma_xi"]
        if sig_xi < 0:
            sig_xi = sig
        if sig > 0 or sig_xi > 0:
            nq = 3 + self._n
            z = self._rng.standard_normal(2 * nq + 6)
            y["eta_meas"][:] = y["eta"] + sig * z[:nq]
            y["xi_meas"][:] = y["xi"] + sig_xi * z[nq:2 * nq]
            y["ee_pose_meas"][:] = y["ee_pose"] + sig * z[2 * nq:]
        else:
            y["eta_meas"][:] = y["eta"]
            y["xi_meas"][:] = y["xi"]
            y["ee_pose_meas"][:] = y["ee_pose"]
        if self._act is not None:  # actuator hook: encoder quantisation of the measurements
            self._act.measure(y, self._h)

    # -- FMU state ----------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        st = {"u": {k: v.tolist() for k, v in self.u.items()}, "y": {k: v.tolist() for k, v in self.y.items()},
              "p": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.p.items()}}
        if hasattr(self, "model"):
            self._rng_sync()
            st.update(q=self.model.q().tolist(), qd=self.model.qd().tolist(),
                      integ=np.asarray(self.integ, dtype=float).tolist(),
                      wheel_angle=self.wheel_angle.tolist(), payload=self.payload,
                      rng=self._rng.bit_generator.state,
                      act=None if self._act is None else self._act.get_state())
        return st

    def set_state(self, state: dict[str, Any]) -> None:
        for k in ("u", "y"):
            for n, a in state.get(k, {}).items():
                getattr(self, k)[n][:] = a
        if "q" in state:
            if not hasattr(self, "model"):
                self.initialize(0.0)
            self.model.set_payload(state["payload"])
            self.payload = state["payload"]
            self.model.set_state(state["q"], state["qd"])
            self._cs = None
            self.wheel_angle[:] = state["wheel_angle"]  # in place: the kernel holds its pointer
            if self._k is not None:
                self._integ_b[:] = state["integ"]
                self._kernel_read()
            else:
                self.integ = list(state["integ"])
            self._rng.bit_generator.state = state["rng"]
            if self._k is not None:
                self._zbuf = None  # the next noise batch starts from the restored state
                self._zj = 0
            if self._act is not None and state.get("act"):
                self._act.set_state(state["act"])


@lru_cache(maxsize=None)
def _cached_spec(robot: str) -> MobileManipulatorSpec:
    from .spec import load_spec

    return load_spec(robot)


def make_plant_class(name: str, robot: str, doc: str) -> type[MobileManipulatorPlant]:
    """A plant Block class for ``robot`` (ports and defaults from its description)."""
    spec = _cached_spec(robot)
    ins, outs = plant_ports(spec.n)
    cls = type(name, (MobileManipulatorPlant,), {
        "ROBOT": robot, "INPUTS": ins, "OUTPUTS": outs, "PARAMETERS": plant_params(spec),
        "DESCRIPTION": doc.strip().split("\n")[0], "__doc__": doc,
        "spec": classmethod(lambda c: _cached_spec(c.ROBOT)),
    })
    return cls
