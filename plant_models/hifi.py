"""High-fidelity mecanum plant: the base floats on four wheels with rolling-disc contacts.

One Exudyn ``ObjectKinematicTree`` with ``q = [x, y, z, yaw, pitch, roll, w_FL, w_FR, w_RL,
w_RR, q_1 .. q_n]``: a 6-dof chassis (three prismatic + Z-Y-X revolute joints, so the
vehicle rotation is ``Rz(yaw) Ry(pitch) Rx(roll)``), four wheels spinning about the
chassis y axis at ``(±lx, ±ly, R - d_v)`` (positive spin drives forward) and the arm on
the chassis (``n = 0``: no arm, the FTC platform of :mod:`plant_models.ftc_platform_hifi`;
its tool frame and payload sit on the chassis). Each wheel touches the ground through an
``ObjectConnectorRollingDiscPenalty``
(penalty normal contact, regularised dry friction) whose friction directions are turned
by the roller angle (``dryFrictionAngle = -gamma_i``, the convention of
``exudyn.robotics.mobile``'s X layout), with traction along the roller axis
(``roller_friction``) and free rolling across it (``roller_free_friction``, default 0):
this is Exudyn's mecanum-wheel model, with wheel slip, load transfer and pitch/roll.

Integration: implicit generalized-alpha (the contacts are stiff), fixed step ``<=
max_internal_step``, modified Newton with tolerance ``newton_tolerance`` relative to the
step predictor's residual (1e-2: ~1 iteration per step, its error ~1 % of the 1 ms step's
own), the contact/friction states updated ``contact_iterations`` times per step. One Newton
Jacobian serves up to ``jacobian_steps`` steps (Exudyn would recompute it at every
``SolveSteps`` call, i.e. every step): ~0.18 ms of CPU per 1 ms step for JR2 (issue 16;
~1.2 ms with a Jacobian per step; bench/bench_plants.py, docs/plants.md). The reuse is a
Python pre-step user function; it runs in every host and thread (the FMU runtime takes
the GIL per call), so results do not depend on who steps the plant.

Outputs follow the reduced plant's port scheme, with ``eta = [x, y, yaw, q_arm]``,
``xi = [u, v, r, qd_arm]`` (u, v: chassis-origin velocity in the yaw-rotated frame,
r = yaw rate) and the true wheel angles/speeds (with slip, not ``B xi``).
"""
from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from mm_cosim.blocks import Param
from mm_cosim.errors import ConfigError

from .mobile_manipulator import MobileManipulatorPlant, _cached_spec, plant_params, plant_ports
from .tree import Inertial, MobileManipulatorSpec, TreeModel, combine, ht

HIFI_PARAMS = (
    Param("contact_stiffness", 2.0e5, "N/m", "wheel-ground penalty stiffness"),
    Param("contact_damping", 4.0e3, "N.s/m", "wheel-ground penalty damping"),
    Param("roller_friction", 0.8, "1", "dry friction coefficient along the roller axis (traction)"),
    Param("roller_free_friction", 0.0, "1", "dry friction across the roller axis (free rolling direction)"),
    Param("friction_zone", 0.01, "m/s", "slip velocity of full dry friction (regularisation)"),
    Param("jacobian_steps", 200, description="internal steps one Newton Jacobian serves at most (1: a new one "
          "every step, Exudyn's SolveSteps default; earlier when Newton converges poorly, the payload changes "
          "or a state is restored)"),
    Param("newton_tolerance", 1e-2, "1", "Newton tolerance of the implicit step, relative to the residual of "
          "the step's predictor"),
    Param("contact_iterations", 1, description="discontinuous (contact/friction state) iterations per step"),
)


class HifiTreeModel(TreeModel):
    """Floating-base tree with four rolling-disc wheels (see module docstring)."""

    def __init__(self, spec: MobileManipulatorSpec, *, contact_stiffness=2e5, contact_damping=4e3,
                 roller_friction=0.8, roller_free_friction=0.0, friction_zone=0.01, jacobian_steps=200,
                 newton_tolerance=1e-2, contact_iterations=1, **kw):
        kw.pop("wheel_spin_inertia", None)  # the wheels are bodies here
        super().__init__(spec, **kw)
        self.jacobian_steps = int(jacobian_steps)
        # the kept Jacobian needs a Python user function inside SolveSteps; our FMU runtime takes
        # the GIL per call and releases it between calls, so it runs in every host and thread
        # (C hosts, libcosim's worker threads, Dask) and the results do not depend on the host
        self.jacobian_reuse = self.jacobian_steps > 1
        self._jac_age = 0
        self.newton_tolerance = float(newton_tolerance)
        self.contact_iterations = int(contact_iterations)
        self._jac_stale = True
        self.nq = 10 + spec.n
        self.arm_slice = slice(10, 10 + spec.n)
        self.wheel_slice = slice(6, 10)
        self.contact = dict(k=float(contact_stiffness), d=float(contact_damping), mu=float(roller_friction),
                            mu_free=float(roller_free_friction), zone=float(friction_zone))

    def _link_inertials(self) -> list[Inertial]:
        s = self.spec
        z = Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
        chassis = s.extra["chassis"]
        parts = [chassis]
        if s.extra.get("arm_base") is not None:
            parts.append(s.extra["arm_base"].transformed(s.extra["mount"]))
        fb, fa = self.base_mass_factor, self.arm_mass_factor
        c = combine(parts)
        c = Inertial(c.mass * fb, c.com, c.inertia * fb)
        Iw = np.diag([s.extra["wheel_inertia_transverse"], s.wheel_inertia_spin, s.extra["wheel_inertia_transverse"]])
        wheels = [Inertial(s.extra["wheel_mass"], np.zeros(3), Iw)] * 4
        arm = [Inertial(lk.inertial.mass * fa, lk.inertial.com, lk.inertial.inertia * fa) for lk in s.links]
        return [z] * 5 + [c] + wheels + arm

    def static_sink(self) -> float:
        """Static penalty compression (m) of the wheels under the robot's weight."""
        m = sum(i.mass for i in self._link_inertials())
        return m * self.gravity / (4.0 * self.contact["k"])

    def build(self, q0, qd0=None, dt: float = 1e-3, *, energy_sensors: bool = False) -> None:
        # the same module as every plant (exudynCPPfast unless EXUDYN_MODULE says otherwise): the
        # module is chosen once per process, so if this plant took "whatever is loaded" its results
        # would depend on which plant the process built first (the fast module's last bits move
        # this plant's Newton decisions: S4 hifi metrics by up to 1.8 %, docs/plants.md "Cost")
        from .exudyn_module import import_exudyn

        exu = import_exudyn()
        from exudyn.itemInterface import (MarkerBodyRigid, MarkerKinematicTreeRigid, NodeGenericData,
                                          NodeGenericODE2, ObjectConnectorRollingDiscPenalty, ObjectGround,
                                          ObjectKinematicTree, SensorKinematicTree)

        s = self.spec
        nq = self.nq
        q0 = np.asarray(q0, dtype=float)
        qd0 = np.zeros(nq) if qd0 is None else np.asarray(qd0, dtype=float)
        self._inertials = ine = self._link_inertials()
        self.SC = exu.SystemContainer()
        mbs = self.mbs = self.SC.AddSystem()
        J = exu.JointType
        jt = [J.PrismaticX, J.PrismaticY, J.PrismaticZ, J.RevoluteZ, J.RevoluteY, J.RevoluteX]
        parents = [-1, 0, 1, 2, 3, 4]
        hts = [np.eye(4)] * 6
        from mm_cosim.kinematics.mecanum import wheel_positions

        for x, y in wheel_positions(s.lx, s.ly):
            jt.append(J.RevoluteY)
            parents.append(5)
            hts.append(ht(None, [x, y, s.wheel_radius - s.d_v]))
        prev = 5
        for lk in s.links:
            jt.append(J.RevoluteZ)
            parents.append(prev)
            hts.append(lk.joint_ht)
            prev = len(jt) - 1
        node = mbs.AddNode(NodeGenericODE2(referenceCoordinates=[0.0] * nq, initialCoordinates=q0.tolist(),
                                           initialCoordinates_t=qd0.tolist(), numberOfODE2Coordinates=nq))
        self._lf = np.zeros((nq, 3))
        self._lt = np.zeros((nq, 3))
        self.kt = mbs.AddObject(ObjectKinematicTree(
            nodeNumber=node, jointTypes=jt, linkParents=parents, jointHTs=hts,
            linkInertiasCOM=exu.Matrix3DList([i.inertia for i in ine]),
            linkCOMs=exu.Vector3DList([i.com for i in ine]), linkMasses=[i.mass for i in ine],
            baseOffset=[0.0, 0.0, 0.0], gravity=[0.0, 0.0, -self.gravity], jointForceVector=[0.0] * nq,
            # wheel drives' proportional part as joint damping towards a velocity offset:
            # integrated implicitly, so it stays stable when a slipping wheel only has its
            # spin inertia (set by set_wheel_drive)
            jointPControlVector=[0.0] * nq, jointDControlVector=[0.0] * nq,
            jointPositionOffsetVector=[0.0] * nq, jointVelocityOffsetVector=[0.0] * nq,
            linkForces=exu.Vector3DList(self._lf.tolist()), linkTorques=exu.Vector3DList(self._lt.tolist())))
        ground = mbs.AddObject(ObjectGround())
        mg = mbs.AddMarker(MarkerBodyRigid(bodyNumber=ground, localPosition=[0.0, 0.0, 0.0]))
        c = self.contact
        gap0 = q0[2] - s.d_v  # wheel-centre height - R (negative: pressed into the ground)
        self._contacts = []
        for k in range(4):
            mk = mbs.AddMarker(MarkerKinematicTreeRigid(objectNumber=self.kt, linkNumber=6 + k,
                                                        localPosition=[0.0, 0.0, 0.0]))
            nd = mbs.AddNode(NodeGenericData(initialCoordinates=[0.0, 0.0, min(gap0, 0.0)],
                                             numberOfDataCoordinates=3))
            self._contacts.append(mbs.AddObject(ObjectConnectorRollingDiscPenalty(
                markerNumbers=[mg, mk], nodeNumber=nd, discRadius=s.wheel_radius, discAxis=[0.0, 1.0, 0.0],
                planeNormal=[0.0, 0.0, 1.0], dryFrictionAngle=float(-s.roller_angles[k]),
                contactStiffness=c["k"], contactDamping=c["d"], dryFriction=[c["mu"], c["mu_free"]],
                dryFrictionProportionalZone=c["zone"], useLinearProportionalZone=True)))
        # the tool frame on the last arm link; without an arm (n = 0, the FTC platform) on the chassis
        last = nq - 1 if s.n else 5
        tp = s.tool_ht[:3, 3].tolist()
        ovt = exu.OutputVariableType
        self._s_tip = mbs.AddSensor(SensorKinematicTree(objectNumber=self.kt, linkNumber=last, localPosition=tp,
                                                        outputVariableType=ovt.Position, writeToFile=False))
        self._s_rot = mbs.AddSensor(SensorKinematicTree(objectNumber=self.kt, linkNumber=last, localPosition=tp,
                                                        outputVariableType=ovt.RotationMatrix, writeToFile=False))
        self._s_com = []
        mbs.Assemble()
        ss = self.ss = exu.SimulationSettings()
        ss.timeIntegration.numberOfSteps = 1
        ss.timeIntegration.endTime = dt
        ss.timeIntegration.verboseMode = 0
        ss.timeIntegration.newton.useModifiedNewton = True
        ss.timeIntegration.newton.relativeTolerance = self.newton_tolerance
        # contact and friction states (the connectors' data coordinates) are updated once
        # per step by default instead of re-solving the step until they settle (5 max)
        ss.timeIntegration.discontinuous.maxIterations = self.contact_iterations
        ss.timeIntegration.generalizedAlpha.spectralRadius = 0.8
        ss.solution.file.write = False
        ss.solution.file.writeInitialValues = False
        ss.solution.sensors.writePeriod = 1e9
        # sensors are read on demand (GetSensorValues evaluates them); no per-step update
        ss.solution.sensors.active = False
        self.solver = exu.MainSolverImplicitSecondOrder()
        self.solver.InitializeSolver(mbs, ss)
        self._dt = dt
        self._it = self.solver.it
        self._sd = mbs.systemData
        self._bind()
        if self.jacobian_reuse:
            # SolveSteps requests a new Jacobian at every call (CSolverBase::SolveSteps:
            # "jacobianUpdateRequested = true"), i.e. at every communication step: ~75 % of
            # the cost. The pre-step function (called inside SolveSteps, before Newton)
            # withdraws that request; modified Newton still recomputes the Jacobian when it
            # converges poorly (contractivity / iteration limits of the Newton settings)
            self._jac_stale = True
            mbs.SetPreStepUserFunction(self._keep_jacobian)
        self._built = True
        self._wrench_set = False
        self._base_offset = np.zeros(3)
        self._voff = [0.0] * nq
        tr = s.tool_ht[:3, :3]
        self._tool_rot = None if np.allclose(tr, np.eye(3), atol=0, rtol=0) else tr.copy()


    def _keep_jacobian(self, mbs, t) -> bool:
        sol = self.solver
        self._jac_age += 1
        if self._jac_stale or self._jac_age >= self.jacobian_steps or self._it.newtonJacobiCount == 0:
            self._jac_stale = False
            self._jac_age = 0
            return True
        conv = sol.conv  # a copy: written back as a whole
        if conv.jacobianUpdateRequested:
            conv.jacobianUpdateRequested = False
            sol.conv = conv
        return True

    def set_payload(self, mass: float) -> None:
        old = self.payload
        if self.spec.n:
            super().set_payload(mass)
        else:  # no arm: a point mass at the tool point of the chassis (the last link is a wheel)
            self._chassis_payload(mass)
        if self.payload != old:
            self._jac_stale = True  # the masses changed: a fresh Jacobian at the next step

    def _chassis_payload(self, mass: float) -> None:
        import exudyn as exu

        mass = max(0.0, float(mass))
        if mass == self.payload:
            return
        self.payload = mass
        ine = list(self._inertials)
        ine[5] = combine([ine[5], Inertial(mass, self.spec.tool_ht[:3, 3].astype(float), np.zeros((3, 3)))])
        self.mbs.SetObjectParameter(self.kt, "linkMasses", [i.mass for i in ine])
        self.mbs.SetObjectParameter(self.kt, "linkCOMs", exu.Vector3DList([i.com.tolist() for i in ine]))
        self.mbs.SetObjectParameter(self.kt, "linkInertiasCOM", exu.Matrix3DList([i.inertia for i in ine]))

    def set_state(self, q, qd) -> None:
        super().set_state(q, qd)
        self._jac_stale = True

    def step(self, dt: float) -> None:
        if dt != self._dt:
            self._jac_stale = True  # the Jacobian's integration factors depend on the step
        super().step(dt)

    def set_wheel_drive(self, kp: float | None = None, v_offset=None) -> None:
        """Wheel velocity-loop P gain (N m s/rad) and its target speeds (rad/s)."""
        if kp is not None:
            D = np.zeros(self.nq)
            D[6:10] = kp
            self.mbs.SetObjectParameter(self.kt, "jointDControlVector", D)
            self._jac_stale = True
        if v_offset is not None:
            self._voff[6:10] = v_offset
            self._set_param(self.kt, "jointVelocityOffsetVector", self._voff)


class MobileManipulatorHifiPlant(MobileManipulatorPlant):
    """High-fidelity plant Block (rolling-disc mecanum wheels); same ports as the reduced plant."""

    exact_wheel_angle: ClassVar[bool] = True

    def _make_model(self, q0: np.ndarray):
        p = self.p
        n = self._n
        if not p["newton_tolerance"] > 0:
            raise ConfigError(f"newton_tolerance must be > 0, got {p['newton_tolerance']}", element="newton_tolerance")
        if int(p["jacobian_steps"]) < 1:
            raise ConfigError(f"jacobian_steps must be >= 1, got {p['jacobian_steps']}", element="jacobian_steps")
        if int(p["contact_iterations"]) < 1:
            raise ConfigError(f"contact_iterations must be >= 1, got {p['contact_iterations']}",
                              element="contact_iterations")
        model = HifiTreeModel(self._s, gravity=p["gravity"], arm_mass_factor=p["arm_mass_factor"],
                              base_mass_factor=p["base_mass_factor"],
                              contact_stiffness=p["contact_stiffness"], contact_damping=p["contact_damping"],
                              roller_friction=p["roller_friction"],
                              roller_free_friction=p["roller_free_friction"], friction_zone=p["friction_zone"],
                              jacobian_steps=int(p["jacobian_steps"]), newton_tolerance=p["newton_tolerance"],
                              contact_iterations=int(p["contact_iterations"]))
        qf = np.zeros(10 + n)
        qf[0], qf[1], qf[3] = q0[0], q0[1], q0[2]
        qf[2] = self._s.d_v - model.static_sink()
        qf[10:] = q0[3:]
        model.build(qf, dt=min(1e-3, p["max_internal_step"]))
        return model

    def _actuator_matrix(self, q: np.ndarray) -> np.ndarray:
        n = self._n
        A = np.zeros((4 + n, 10 + n))
        A[:4, 6:10] = np.eye(4)
        A[4:, 10:] = np.eye(n)
        return A

    def _gain_inertias(self, M: np.ndarray, Mapp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The drives are tuned as on the reduced plant (on the ground a wheel sees the
        robot's inertia through the contact, not only its spin inertia)."""
        n = self._n
        red = TreeModel(self._s, gravity=self.p["gravity"], arm_mass_factor=self.p["arm_mass_factor"],
                        base_mass_factor=self.p["base_mass_factor"])
        q0 = np.array(np.broadcast_to(np.asarray(self.p["eta0"], dtype=float), (3 + n,)))
        red.build(q0)
        Mr = red.mass_matrix()
        Ar = MobileManipulatorPlant._actuator_matrix(self, q0)
        Mapp_r = 1.0 / np.diag(Ar @ np.linalg.solve(Mr, Ar.T))
        return Mapp_r, np.diag(Mr)[3:].copy()

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self._Mhalf_l = self._Mhalf.tolist()
        if self.velocity_mode:
            self.model.set_wheel_drive(kp=float(self._kp[0]))

    def _substep(self, dt: float, cmd: np.ndarray) -> None:
        """Velocity mode: the wheels' P part runs implicitly inside Exudyn (joint damping
        ``kp`` towards a speed offset, the offset limited so that P + I stays within the
        torque limit at the step start); I parts, joint loops and friction as in the
        reduced plant."""
        m = self.model
        qd = self._qd_l if self._qd_l is not None else m.qd().tolist()
        self._qd_l = None
        a = qd[6:10]
        a += qd[10:]
        cl, fb, fc, mh = self._cmd_l, self._fb_l, self._fc_l, self._Mhalf_l
        if self.velocity_mode:
            kp, tmax, kidt = self._kp_l, self._tmax_l, self._kidt_l
            integ, tau, vo = [], [], []
            for i, (ai, ci, ii, k, tm) in enumerate(zip(a, cl, self.integ, kp, tmax)):
                e = ci - ai
                ii = ii + kidt[i] * e
                ii = tm if ii > tm else (-tm if ii < -tm else ii)
                integ.append(ii)
                if i < 4:  # wheel: P part implicit, towards a speed offset within the torque limit
                    lo, hi = (-tm - ii) / k, (tm - ii) / k
                    vo.append(ai + (hi if e > hi else (lo if e < lo else e)))
                    tau.append(ii)
                else:
                    t = k * e + ii
                    tau.append(tm if t > tm else (-tm if t < -tm else t))
            self.integ = integ
            m.set_wheel_drive(v_offset=vo)
        else:
            tau = list(cl)
        Q = [0.0] * 6
        for ti, ai, b, c, h in zip(tau, a, fb, fc, mh):
            f = h * ai / dt
            f = c if f > c else (-c if f < -c else f)
            Q.append(ti - b * ai - f)
        m.set_forces(Q)
        m.step(dt)

    def _update_outputs(self) -> list:
        m = self.model
        q, qd = m.q().tolist(), m.qd().tolist()
        self._qd_l = qd  # the next internal step starts from this state
        y = self.y
        eta = [q[0], q[1], q[3]]
        eta += q[10:]
        y["eta"][:] = eta
        c, s = math.cos(q[3]), math.sin(q[3])
        xi = [c * qd[0] + s * qd[1], -s * qd[0] + c * qd[1], qd[3]]
        xi += qd[10:]
        y["xi"][:] = xi
        self.wheel_angle = np.array(q[6:10])
        y["wheel_angle"][:] = q[6:10]
        w = qd[6:10]
        y["wheel_speed"][:] = w
        m.tip_pose_rpy(y["ee_pose"])
        return w

    def get_state(self):
        st = super().get_state()
        if hasattr(self, "model"):
            st["data"] = [list(self.model.mbs.systemData.GetDataCoordinates())]
        return st

    def set_state(self, state) -> None:
        super().set_state(state)
        self._qd_l = None
        if "data" in state:
            self.model.mbs.systemData.SetDataCoordinates(state["data"][0])


def make_hifi_plant_class(name: str, robot: str, doc: str) -> type[MobileManipulatorHifiPlant]:
    spec = _cached_spec(robot)
    ins, outs = plant_ports(spec.n)
    return type(name, (MobileManipulatorHifiPlant,), {
        "ROBOT": robot, "INPUTS": ins, "OUTPUTS": outs, "PARAMETERS": plant_params(spec) + HIFI_PARAMS,
        "DESCRIPTION": doc.strip().split("\n")[0], "__doc__": doc,
        "spec": classmethod(lambda c: _cached_spec(c.ROBOT)),
    })
