"""The FTC mecanum platform of S5 (thesis Table 4.4): a kinematic and an Exudyn dynamic plant.

Both follow the plant port scheme of docs/CONTRIBUTING.md with no arm (n = 0): inputs
``wheel_cmd[1..4]`` (FL FR RL RR), ``payload_mass``, ``wrench[1..6]``; outputs ``eta``/``xi``
(3), ``wheel_angle``/``wheel_speed`` (4), ``ee_pose`` (6, the platform frame at z = 0),
and the noisy ``*_meas`` copies (``noise_sigma``, seeded by ``noise_seed``).

Wheel/roller layout: roller configuration ``config`` 1..4 (:data:`mm_cosim.kinematics.mecanum.CONFIGS`,
docs/ftc.md), wheel radius ``wheel_radius``, half wheelbase ``lx``, half track ``ly``; defaults from
``load_robot("ftc_platform")`` (the thesis' 253 mm "diameter of wheel" cannot fit a 335 x 310 mm
platform; the robot file takes 100 mm and keeps 253 mm as a documented alternative).

Kinematic plant: the drives track their command exactly (``wheel_speed = wheel_cmd``, limited to
``w_limit``; ``payload_mass`` and ``wrench`` have no effect) and the body moves with ``xi = B⁺ w``: the four rolling constraints shared in the
least-squares sense, so a wheel held at 0 (a dead actuator in velocity mode) drags. The pose is
integrated exactly over a step for the held twist (SE(2) exponential).

Dynamic plant (Exudyn, ``ObjectGenericODE2`` on 7 coordinates ``[x, y, psi, theta_1..4]``):
a planar rigid body (mass ``mass`` + payload, yaw inertia ``inertia``) and four wheel rotors
(``wheel_inertia``) coupled by a viscous roller contact: slip ``s = B xi - theta_dot`` (rad/s)
gives the wheel torque ``c_t s`` and the body generalised force ``-Bᵀ c_t s`` (energy
dissipating; at rest ``xi = B⁺ theta_dot``, as the kinematic plant). Drives: ``velocity`` mode, PI
``tau = Kp_drive (w_cmd - theta_dot) + integral`` (integral updated per communication step, clamped),
or ``torque`` mode ``tau = wheel_cmd``; both saturate at ``tau_max``. Body viscous friction
``friction``; external wrench: ``wrench[1:2]`` inertial force, ``wrench[6]`` yaw torque.
``mass_factor`` scales the plant mass and inertias (model uncertainty). Explicit RK4 with
``substeps`` steps per communication step.
"""
from __future__ import annotations

import numpy as np

from mm_cosim.blocks import Block, Param, Port
from mm_cosim.errors import ConfigError
from mm_cosim.kinematics.mecanum import config_matrix  # the kinematics', not the controller's, B
from mm_cosim.robots import load_robot
from .mobile_manipulator import POSE_UNITS, WRENCH_UNITS  # one unit per pose/wrench element

ROBOT = load_robot("ftc_platform")
_W = ROBOT.wheels

_PORTS_IN = (Port("wheel_cmd", 4, "rad/s", "wheel command FL FR RL RR (rad/s; N.m in torque mode)"),
             Port("payload_mass", 1, "kg", "payload mass on the platform"),
             Port("wrench", 6, description="external wrench [Fx N, Fy N, Fz N, Mx N.m, My N.m, Mz N.m] (inertial)",
                  units=WRENCH_UNITS))
_ETA_U, _XI_U = ("m", "m", "rad"), ("m/s", "m/s", "rad/s")
_PORTS_OUT = (Port("eta", 3, description="pose [x m, y m, psi rad]", units=_ETA_U),
              Port("xi", 3, description="body twist [u m/s, v m/s, r rad/s]", units=_XI_U),
              Port("wheel_angle", 4, "rad", "wheel angle FL FR RL RR"),
              Port("wheel_speed", 4, "rad/s", "wheel speed FL FR RL RR"),
              Port("ee_pose", 6, description="platform frame [x, y, z m, roll, pitch, yaw rad]", units=POSE_UNITS),
              Port("eta_meas", 3, description="measured pose (noisy)", units=_ETA_U),
              Port("xi_meas", 3, description="measured body twist (noisy)", units=_XI_U),
              Port("ee_pose_meas", 6, description="measured platform frame (noisy)", units=POSE_UNITS))
_COMMON = (Param("config", 1, "1", "roller configuration 1..4 (docs/ftc.md)"),
           Param("wheel_radius", _W.radius, "m", "wheel radius"),
           Param("lx", _W.lx, "m", "half wheelbase"),
           Param("ly", _W.ly, "m", "half track"),
           Param("x0", 0.0, "m", "initial x"), Param("y0", 0.0, "m", "initial y"),
           Param("psi0", 0.0, "rad", "initial yaw"),
           Param("w_limit", _W.max_speed, "rad/s", "wheel speed limit"),
           Param("actuator_mode", "velocity", "1", "drive mode", choices=("velocity", "torque")),
           Param("noise_sigma", 0.0, "1", "std of the measurement noise (SI units of each signal)"),
           Param("noise_seed", 0, "1", "seed of the measurement noise"),
           Param("substeps", 1, "1", "integration substeps per communication step"))


def _B(p) -> np.ndarray:
    return config_matrix(int(p["config"]), float(p["wheel_radius"]), float(p["lx"]), float(p["ly"]))


def se2_step(eta: np.ndarray, xi: np.ndarray, h: float) -> np.ndarray:
    """Exact pose after ``h`` s with the body twist ``xi`` held (SE(2) exponential)."""
    u, v, r = xi
    th = r * h
    if abs(th) < 1e-9:
        a, b = h * (1 - th * th / 6), h * th / 2
    else:
        a, b = np.sin(th) / r, (1 - np.cos(th)) / r
    dx, dy = a * u - b * v, b * u + a * v
    c, s = np.cos(eta[2]), np.sin(eta[2])
    return np.array([eta[0] + c * dx - s * dy, eta[1] + s * dx + c * dy, eta[2] + th])


class _PlatformBase(Block):
    DEFAULT_EXPERIMENT = (0.0, 40.0, 0.01)  # the S5 runs: 40 s circle, 10 ms steps
    INPUTS = _PORTS_IN
    OUTPUTS = _PORTS_OUT

    def _init_common(self) -> None:
        p = self.p
        if p["actuator_mode"] not in self.MODES:
            raise ConfigError(f"actuator_mode must be one of {', '.join(self.MODES)} for {type(self).__name__}, "
                              f"got {p['actuator_mode']!r}", element="actuator_mode")
        if int(p["substeps"]) < 1:
            raise ConfigError(f"substeps must be >= 1, got {p['substeps']}", element="substeps")
        self.B = _B(p)
        self.Bp = np.linalg.pinv(self.B)
        self.rng = np.random.default_rng(int(p["noise_seed"]))

    def _publish(self, eta, xi, theta, w) -> None:
        self.y["eta"][:] = eta
        self.y["xi"][:] = xi
        self.y["wheel_angle"][:] = theta
        self.y["wheel_speed"][:] = w
        self.y["ee_pose"][:] = [eta[0], eta[1], 0.0, 0.0, 0.0, eta[2]]
        s = float(self.p["noise_sigma"])
        if s > 0:
            self.y["eta_meas"][:] = eta + self.rng.normal(0, s, 3)
            self.y["xi_meas"][:] = xi + self.rng.normal(0, s, 3)
            ee = self.y["ee_pose"].copy()
            ee[[0, 1, 5]] += self.rng.normal(0, s, 3)
            self.y["ee_pose_meas"][:] = ee
        else:
            self.y["eta_meas"][:] = eta
            self.y["xi_meas"][:] = xi
            self.y["ee_pose_meas"][:] = self.y["ee_pose"]


class FTCPlatformKinematic(_PlatformBase):
    """Kinematic FTC platform: ``xi = B⁺ w`` with ``w`` the (limited) wheel command (module doc)."""

    MODES = ("velocity",)
    PARAMETERS = _COMMON

    def initialize(self, t0: float) -> None:
        self._init_common()
        self.eta = np.array([self.p["x0"], self.p["y0"], self.p["psi0"]], dtype=float)
        self.theta = np.zeros(4)
        self._publish(self.eta, np.zeros(3), self.theta, np.zeros(4))

    def do_step(self, t: float, h: float) -> None:
        lim = float(self.p["w_limit"])
        w = np.clip(self.u["wheel_cmd"], -lim, lim)
        xi = self.Bp @ w
        self.eta = se2_step(self.eta, xi, h)
        self.theta = self.theta + w * h
        self._publish(self.eta, xi, self.theta, w)


class FTCPlatformDynamic(_PlatformBase):
    """Exudyn dynamic FTC platform: rigid body + 4 wheel rotors, viscous roller contact (module doc)."""

    MODES = ("velocity", "torque")
    PARAMETERS = _COMMON[:-1] + (
        Param("substeps", 10, "1", "RK4 steps per communication step"),
        Param("mass", ROBOT.base.inertial.mass + 4 * _W.mass, "kg", "platform mass (chassis + wheels) without payload"),
        Param("inertia", float(ROBOT.base.inertial.inertia[2, 2]) + 4 * _W.mass * (_W.lx ** 2 + _W.ly ** 2),
              "kg.m2", "platform yaw inertia about the centre"),
        Param("wheel_inertia", _W.inertia_spin, "kg.m2", "wheel spin inertia"),
        # contact and drive gains sized so that the stiffest mode, (c_t + Kp_drive)/J_w, is
        # 800 1/s: RK4 with 1 ms substeps is then well inside its stability limit
        Param("contact_damping", 0.2, "N.m.s/rad", "roller contact slip coefficient c_t"),
        Param("friction", 0.5, "N.s/m", "viscous body friction (N.m.s/rad for yaw)"),
        Param("Kp_drive", 0.2, "N.m.s/rad", "drive velocity-loop P gain"),
        Param("Ki_drive", 2.0, "N.m/rad", "drive velocity-loop I gain"),
        Param("tau_max", 5.0, "N.m", "drive torque limit"),
        Param("mass_factor", 1.0, "1", "plant mass/inertia factor (uncertainty)"))

    def initialize(self, t0: float) -> None:
        from .exudyn_module import import_exudyn

        exu = import_exudyn()  # exudynCPPfast unless told otherwise (plant_models.exudyn_module)
        from exudyn.itemInterface import NodeGenericODE2, ObjectGenericODE2

        self._init_common()
        p = self.p
        self.integral = np.zeros(4)
        self._tau_cmd = np.zeros(4)
        self._I = np.zeros(4)  # integral term held over the step
        self._wrench = np.zeros(3)
        self._payload = float(self.u["payload_mass"][0])
        self.SC = exu.SystemContainer()
        mbs = self.mbs = self.SC.AddSystem()
        q0 = [p["x0"], p["y0"], p["psi0"], 0, 0, 0, 0]
        node = mbs.AddNode(NodeGenericODE2(referenceCoordinates=[0.0] * 7, initialCoordinates=q0,
                                           initialCoordinates_t=[0.0] * 7, numberOfODE2Coordinates=7))
        self.obj = mbs.AddObject(ObjectGenericODE2(nodeNumbers=[node], massMatrix=exu.MatrixContainer(self._mass()),
                                                   forceUserFunction=self._force))
        mbs.Assemble()
        s = self.settings = exu.SimulationSettings()
        s.timeIntegration.verboseMode = 0
        s.timeIntegration.solverType = exu.DynamicSolverType.RK44
        s.solution.file.write = False  # (was solutionSettings.writeSolutionToFile: deprecated)
        s.solution.sensors.writePeriod = 1e9
        self._h = None
        self.solver = None
        self._t0 = t0
        self._n = 0
        self._publish_state()

    def _mass(self) -> np.ndarray:
        p = self.p
        f = float(p["mass_factor"])
        m = f * float(p["mass"]) + max(self._payload, 0.0)
        return np.diag([m, m, f * float(p["inertia"])] + [f * float(p["wheel_inertia"])] * 4)

    def _force(self, mbs, t, itemNumber, q, q_t):
        p = self.p
        q, qd = np.asarray(q), np.asarray(q_t)
        c, s = np.cos(q[2]), np.sin(q[2])
        xi = np.array([c * qd[0] + s * qd[1], -s * qd[0] + c * qd[1], qd[2]])
        wd = qd[3:]
        slip = self.B @ xi - wd
        ct = float(p["contact_damping"])
        Qb = -self.B.T @ (ct * slip) - float(p["friction"]) * xi
        if p["actuator_mode"] == "velocity":
            tau = float(p["Kp_drive"]) * (self._cmd - wd) + self._I
        else:
            tau = self._cmd.copy()
        tm = float(p["tau_max"])
        tau = np.clip(tau, -tm, tm)
        F = np.empty(7)
        F[0] = c * Qb[0] - s * Qb[1] + self._wrench[0]
        F[1] = s * Qb[0] + c * Qb[1] + self._wrench[1]
        F[2] = Qb[2] + self._wrench[2]
        F[3:] = tau + ct * slip
        return F.tolist()

    def _publish_state(self) -> None:
        sd = self.mbs.systemData
        q = np.asarray(sd.GetODE2Coordinates())
        qd = np.asarray(sd.GetODE2Coordinates_t())
        c, s = np.cos(q[2]), np.sin(q[2])
        xi = np.array([c * qd[0] + s * qd[1], -s * qd[0] + c * qd[1], qd[2]])
        self._publish(q[:3], xi, q[3:], qd[3:])

    def do_step(self, t: float, h: float) -> None:
        import exudyn as exu

        p = self.p
        lim = float(p["w_limit"])
        self._cmd = np.array(self.u["wheel_cmd"], dtype=float)
        if p["actuator_mode"] == "velocity":
            self._cmd = np.clip(self._cmd, -lim, lim)
            wd = np.asarray(self.mbs.systemData.GetODE2Coordinates_t())[3:]
            tm = float(p["tau_max"])
            self.integral = np.clip(self.integral + float(p["Ki_drive"]) * (self._cmd - wd) * h, -tm, tm)
            self._I = self.integral
        w = self.u["wrench"]
        self._wrench = np.array([w[0], w[1], w[5]], dtype=float)
        pm = float(self.u["payload_mass"][0])
        if pm != self._payload:
            self._payload = pm
            self.mbs.SetObjectParameter(self.obj, "massMatrix", exu.MatrixContainer(self._mass()))
        # hosts that accumulate time (FMPy: h = t_next - t) pass steps that differ from
        # the nominal one in the last bits; only a real change of step re-initialises
        if self.solver is None or abs(self._h - h) > 1e-9 * h:
            s = self.settings
            s.timeIntegration.numberOfSteps = int(p["substeps"])
            s.timeIntegration.startTime = t
            s.timeIntegration.endTime = t + h
            self.solver = exu.MainSolverExplicit()
            self.solver.InitializeSolver(self.mbs, s)
            self._h, self._tstart, self._n = h, t, 0
        self._n += 1
        self.solver.it.endTime = self._tstart + self._n * h  # integer step count, no drift
        self.solver.SolveSteps(self.mbs, self.settings)
        self._publish_state()

    # FMU state (step rejection): the Exudyn coordinates, the drive integrals and the step count;
    # the solver is rebuilt at the restored time on the next step
    def get_state(self):
        sd = self.mbs.systemData
        return {"q": list(sd.GetODE2Coordinates()), "qd": list(sd.GetODE2Coordinates_t()),
                "integral": self.integral.tolist(), "payload": self._payload,
                "t": None if self.solver is None else self._tstart + self._n * self._h,
                "u": {n: a.tolist() for n, a in self.u.items()}, "y": {n: a.tolist() for n, a in self.y.items()},
                "rng": self.rng.bit_generator.state}

    def set_state(self, state) -> None:
        import exudyn as exu

        sd = self.mbs.systemData
        n = len(sd.GetODE2Coordinates())
        if len(state["q"]) != n or len(state["qd"]) != n:  # exudynCPPfast does not check sizes
            raise ValueError(f"state of {len(state['q'])} coordinates and {len(state['qd'])} rates, "
                             f"the model has {n}")
        # InitializeSolver starts from the Initial configuration: set all three
        for cfg in (exu.ConfigurationType.Initial, exu.ConfigurationType.Current, exu.ConfigurationType.StartOfStep):
            sd.SetODE2Coordinates(state["q"], configuration=cfg)
            sd.SetODE2Coordinates_t(state["qd"], configuration=cfg)
        self.integral = np.array(state["integral"])
        self._I = self.integral
        if state["payload"] != self._payload:
            self._payload = state["payload"]
            self.mbs.SetObjectParameter(self.obj, "massMatrix", exu.MatrixContainer(self._mass()))
        for k in ("u", "y"):
            for n, a in state[k].items():
                getattr(self, k)[n][:] = a
        self.rng.bit_generator.state = state["rng"]
        self.solver = None  # re-initialised at the next step's time
