"""The FTC mecanum platform of S5 on four rolling-disc mecanum wheels (high-fidelity plant).

Ports: exactly those of :class:`plant_models.ftc_platform.FTCPlatformDynamic` (inputs
``wheel_cmd[4]`` FL FR RL RR, ``payload_mass``, ``wrench[6]``; outputs ``eta``/``xi`` (3),
``wheel_angle``/``wheel_speed`` (4, the true, slipping wheels), ``ee_pose`` (6, the platform frame
at z = 0) and the noisy ``*_meas`` copies), so ``ssp/s5_ftc``'s wiring is unchanged.

Model: :class:`plant_models.hifi.HifiTreeModel` with no arm (``n = 0``): a 6-dof chassis and
four wheel bodies, each on the ground through an Exudyn ``ObjectConnectorRollingDiscPenalty``
(penalty normal contact, regularised dry friction ``roller_friction`` along the roller axis,
``roller_free_friction`` across it). The roller angle of wheel ``i`` is
``CONFIGS[config][i]`` (:mod:`mm_cosim.kinematics.mecanum`), the angles that give the plant's
``B = config_matrix(config, ...)``: the free-rolling directions match the kinematic model
(tests/test_s5_hifi.py: at low speed the twist is ``B⁺ w`` for every configuration).

Masses: the chassis is ``mass - 4 m_w`` (m_w the wheel mass of ``robots/data/ftc_platform.toml``,
0.4 kg) with the robot file's roll/pitch inertia and yaw inertia ``inertia - 4 m_w (lx² + ly²)``
(the defaults give back the robot file's 10 kg box), the wheels are solid cylinders of the robot
file with spin inertia ``wheel_inertia``; ``mass_factor`` scales all of them. The vehicle frame is
at axle height ``d_v = wheel_radius`` (as the robot file), minus the static penalty sink.

Drives as the Exudyn dynamic plant: ``velocity`` mode PI ``tau = Kp_drive (w_cmd - w) + I``
(``I`` updated per communication step, clamped at ``tau_max``; the P part is integrated
implicitly inside Exudyn as joint damping towards a speed offset limited so that P + I stays
within ``tau_max``), ``torque`` mode ``tau = clip(wheel_cmd, ±tau_max)``. A dead wheel (the
fault injector's ``dead`` sets its command to 0) is held at rest by its drive, up to ``tau_max``.
Body viscous friction ``friction`` on x, y (N.s/m) and yaw (N.m.s/rad); ``wrench``: ``[0:3]``
a force (N, world frame) on the chassis, ``[5]`` a yaw torque (N.m); roll/pitch torques are
ignored (as the dynamic plant). ``payload_mass``: a point mass at the chassis origin.

Parameters: those of the dynamic plant, except ``contact_damping``, which is the wheel-ground
penalty damping here (N.s/m; the dynamic plant's viscous roller slip has no counterpart), plus
the contact/solver parameters of :data:`plant_models.hifi.HIFI_PARAMS`; ``substeps`` internal
implicit steps per communication step (10: 1 ms at S5's 10 ms).
"""
from __future__ import annotations

import math

import numpy as np

from mm_cosim.blocks import Param
from mm_cosim.errors import ConfigError
from mm_cosim.kinematics.mecanum import CONFIGS

from .ftc_platform import ROBOT, FTCPlatformDynamic, _PlatformBase
from .hifi import HIFI_PARAMS, HifiTreeModel
from .tree import Inertial, MobileManipulatorSpec, combine

_W = ROBOT.wheels
_DYN = {p.name: p for p in FTCPlatformDynamic.PARAMETERS}
_HIFI_NAMES = {p.name for p in HIFI_PARAMS}


def platform_spec(p) -> MobileManipulatorSpec:
    """The arm-less :class:`MobileManipulatorSpec` of the FTC platform for parameters ``p``."""
    R, lx, ly = float(p["wheel_radius"]), float(p["lx"]), float(p["ly"])
    f = float(p["mass_factor"])
    mw = _W.mass
    m_ch = float(p["mass"]) - 4.0 * mw
    izz = float(p["inertia"]) - 4.0 * mw * (lx * lx + ly * ly)
    if m_ch <= 0 or izz <= 0:
        raise ConfigError(f"mass {p['mass']} kg / inertia {p['inertia']} kg.m2 leave no chassis after the four "
                          f"{mw} kg wheels", element="mass")
    I0 = np.asarray(ROBOT.base.inertial.inertia, dtype=float)
    chassis = Inertial(f * m_ch, np.zeros(3), f * np.diag([I0[0, 0], I0[1, 1], izz]))
    gam = np.deg2rad(CONFIGS[int(p["config"])])
    Iw_t = f * _W.inertia_transverse
    Iw_s = f * float(p["wheel_inertia"])
    parts = [chassis] + [Inertial(f * mw, np.array([x, y, 0.0]), np.diag([Iw_t, Iw_s, Iw_t]))
                         for x, y in ((lx, ly), (lx, -ly), (-lx, ly), (-lx, -ly))]
    z0 = np.zeros(0)
    return MobileManipulatorSpec(
        name="ftc_platform", d_v=R, base=combine(parts), wheel_radius=R, lx=lx, ly=ly, roller_angles=gam,
        wheel_inertia_spin=Iw_s, links=(), tool_ht=np.eye(4), home=z0, joint_lower=z0, joint_upper=z0,
        joint_velocity=z0, joint_effort=z0, wheel_max_speed=float(p["w_limit"]),
        base_size=(ROBOT.base.length, ROBOT.base.width, ROBOT.base.height),
        extra={"wheel_mass": f * mw, "wheel_width": _W.width, "wheel_inertia_transverse": Iw_t,
               "chassis": chassis, "mount": np.eye(4), "arm_base": None, "source": ROBOT.source})


class FTCPlatformHifi(_PlatformBase):
    """FTC platform on four rolling-disc mecanum wheels (module doc).

    ``free_after`` (attribute, not a parameter; default none): ``{wheel index 0..3: time s}``,
    from which that wheel's drive gives no torque (a back-drivable failed drive, the wheel spins
    freely): the what-if of tools/fid_s5_hifi.py ``--free-wheel``, beside the held dead wheel."""

    free_after: dict = {}

    MODES = ("velocity", "torque")
    PARAMETERS = tuple(
        Param("substeps", 10, "1", "implicit internal steps per communication step") if p.name == "substeps" else p
        for p in FTCPlatformDynamic.PARAMETERS if p.name not in _HIFI_NAMES) + HIFI_PARAMS

    def initialize(self, t0: float) -> None:
        self._init_common()
        p = self.p
        for k in ("jacobian_steps", "contact_iterations"):
            if int(p[k]) < 1:
                raise ConfigError(f"{k} must be >= 1, got {p[k]}", element=k)
        if not p["newton_tolerance"] > 0:
            raise ConfigError(f"newton_tolerance must be > 0, got {p['newton_tolerance']}", element="newton_tolerance")
        spec = self.spec = platform_spec(p)
        m = self.model = HifiTreeModel(
            spec, contact_stiffness=p["contact_stiffness"], contact_damping=p["contact_damping"],
            roller_friction=p["roller_friction"], roller_free_friction=p["roller_free_friction"],
            friction_zone=p["friction_zone"], jacobian_steps=int(p["jacobian_steps"]),
            newton_tolerance=p["newton_tolerance"], contact_iterations=int(p["contact_iterations"]))
        q0 = np.zeros(10)
        q0[0], q0[1], q0[3] = p["x0"], p["y0"], p["psi0"]
        q0[2] = spec.d_v - m.static_sink()
        m.build(q0, dt=1e-3)
        self.velocity_mode = p["actuator_mode"] == "velocity"
        self._kp = float(p["Kp_drive"])
        self._tm = float(p["tau_max"])
        if self.velocity_mode:
            m.set_wheel_drive(kp=self._kp)
        self.integral = [0.0] * 4
        self._free = set()
        self._payload = 0.0
        self._h = None
        self._set_payload(float(self.u["payload_mass"][0]))
        self._publish_state()

    def _set_payload(self, pm: float) -> None:
        if pm != self._payload:
            self.model.set_payload(pm)
            self._payload = pm

    def _publish_state(self) -> None:
        m = self.model
        q, qd = m.q().tolist(), m.qd().tolist()
        c, s = math.cos(q[3]), math.sin(q[3])
        xi = np.array([c * qd[0] + s * qd[1], -s * qd[0] + c * qd[1], qd[3]])
        self._publish(np.array([q[0], q[1], q[3]]), xi, np.array(q[6:10]), np.array(qd[6:10]))

    def do_step(self, t: float, h: float) -> None:
        p = self.p
        # hosts that accumulate time (FMPy: h = t_next - t) pass steps that differ from the
        # nominal one in the last bits; keep the nominal one (a new step size costs a Jacobian)
        if self._h is None or abs(self._h - h) > 1e-9 * h:
            self._h = h
        nsub = int(p["substeps"])
        dt = self._h / nsub
        m = self.model
        self._set_payload(float(self.u["payload_mass"][0]))
        tm, kp = self._tm, self._kp
        fr = float(p["friction"])
        wr = self.u["wrench"].tolist()
        if self.velocity_mode:
            lim = float(p["w_limit"])
            cmd = [min(max(x, -lim), lim) for x in self.u["wheel_cmd"].tolist()]
            wd = m.qd().tolist()[6:10]
            kih = float(p["Ki_drive"]) * self._h
            self.integral = [min(max(i + kih * (c - w), -tm), tm) for i, c, w in zip(self.integral, cmd, wd)]
        else:
            cmd = [min(max(x, -tm), tm) for x in self.u["wheel_cmd"].tolist()]
        if self.free_after:
            self._free_wheels(t)
            cmd = [0.0 if i in self._free and not self.velocity_mode else c for i, c in enumerate(cmd)]
        integ = self.integral
        for _ in range(nsub):
            qd = m.qd().tolist()
            if self.velocity_mode:
                vo = []
                for c, w, i in zip(cmd, qd[6:10], integ):
                    e = c - w  # P part k (vo - w), implicit; P + I within tau_max at the step start
                    lo, hi = (-tm - i) / kp, (tm - i) / kp
                    vo.append(w + (hi if e > hi else (lo if e < lo else e)))
                m.set_wheel_drive(v_offset=vo)
                tau = integ
            else:
                tau = cmd
            Q = [wr[0] - fr * qd[0], wr[1] - fr * qd[1], wr[2], wr[5] - fr * qd[3], 0.0, 0.0]
            Q += tau
            m.set_forces(Q)
            m.step(dt)
        self._publish_state()

    def _free_wheels(self, t: float) -> None:
        free = {i for i, t0 in self.free_after.items() if t >= t0 - 1e-9}
        if free != self._free:
            self._free = free
            D = np.zeros(self.model.nq)
            if self.velocity_mode:
                D[6:10] = [0.0 if i in free else self._kp for i in range(4)]
            self.model.mbs.SetObjectParameter(self.model.kt, "jointDControlVector", D)
            self.model._jac_stale = True
        for i in free:  # no torque: I part 0 (velocity mode), command 0 (torque mode)
            self.integral[i] = 0.0

    # FMU state (step rejection): coordinates, rates, contact data, drive integrals, payload
    def get_state(self):
        m = self.model
        return {"q": m.q().tolist(), "qd": m.qd().tolist(), "data": list(m.mbs.systemData.GetDataCoordinates()),
                "integral": list(self.integral), "payload": self._payload,
                "u": {n: a.tolist() for n, a in self.u.items()}, "y": {n: a.tolist() for n, a in self.y.items()},
                "rng": self.rng.bit_generator.state}

    def set_state(self, state) -> None:
        m = self.model
        self._set_payload(state["payload"])
        m.set_state(state["q"], state["qd"])
        m.mbs.systemData.SetDataCoordinates(state["data"])
        self.integral = list(state["integral"])
        for k in ("u", "y"):
            for n, a in state[k].items():
                getattr(self, k)[n][:] = a
        self.rng.bit_generator.state = state["rng"]
