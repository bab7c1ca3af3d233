"""High-fidelity mecanum plant: the base floats on four wheels with rolling-disc contacts.

One Exudyn ``ObjectKinematicTree`` with ``q = [x, y, z, yaw, pitch, roll, w_FL, w_FR, w_RL,
w_RR, q_1 .. q_n]``: a 6-dof chassis (three prismatic + Z-Y-X revolute joints, so the
vehicle rotation is ``Rz(yaw) Ry(pitch) Rx(roll)``), four wheels spinning about the
chassis y axis at ``(±lx, ±ly, R - d_v)`` (positive spin drives forward) and the arm on
the chassis. Each wheel touches the ground through an ``ObjectConnectorRollingDiscPenalty``
(penalty normal contact, regularised dry friction) whose friction directions are turned
by the roller angle (``dryFrictionAngle = -gamma_i``, the convention of
``exudyn.robotics.mobile``'s X layout), with traction along the roller axis
(``roller_friction``) and free rolling across it (``roller_free_friction``, default 0):
this is Exudyn's mecanum-wheel model, with wheel slip, load transfer and pitch/roll.

Integration: implicit generalized-alpha (the contacts are stiff), fixed step ``<=
max_internal_step``. Costs about 3 ms of CPU per 1 ms step for JR2 (bench/bench_plants.py).

Outputs follow the reduced plant's port scheme, with ``eta = [x, y, yaw, q_arm]``,
``xi = [u, v, r, qd_arm]`` (u, v: chassis-origin velocity in the yaw-rotated frame,
r = yaw rate) and the true wheel angles/speeds (with slip, not ``B xi``).
"""
from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from mm_cosim.blocks import Param

from .mobile_manipulator import MobileManipulatorPlant, _cached_spec, plant_params, plant_ports
from .tree import Inertial, MobileManipulatorSpec, TreeModel, combine, ht

HIFI_PARAMS = (
    Param("contact_stiffness", 2.0e5, "N/m", "wheel-ground penalty stiffness"),
    Param("contact_damping", 4.0e3, "N.s/m", "wheel-ground penalty damping"),
    Param("roller_friction", 0.8, "1", "dry friction coefficient along the roller axis (traction)"),
    Param("roller_free_friction", 0.0, "1", "dry friction across the roller axis (free rolling direction)"),
    Param("friction_zone", 0.01, "m/s", "slip velocity of full dry friction (regularisation)"),
)


class HifiTreeModel(TreeModel):
    """Floating-base tree with four rolling-disc wheels (see module docstring)."""

    def __init__(self, spec: MobileManipulatorSpec, *, contact_stiffness=2e5, contact_damping=4e3,
                 roller_friction=0.8, roller_free_friction=0.0, friction_zone=0.01, **kw):
        kw.pop("wheel_spin_inertia", None)  # the wheels are bodies here
        super().__init__(spec, **kw)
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
        import exudyn as exu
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
        last = nq - 1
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
        self._built = True
        self._wrench_set = False
        self._base_offset = np.zeros(3)
        self._voff = np.zeros(nq)
        tr = s.tool_ht[:3, :3]
        self._tool_rot = None if np.allclose(tr, np.eye(3), atol=0, rtol=0) else tr.copy()


    def set_wheel_drive(self, kp: float | None = None, v_offset=None) -> None:
        """Wheel velocity-loop P gain (N m s/rad) and its target speeds (rad/s)."""
        if kp is not None:
            D = np.zeros(self.nq)
            D[6:10] = kp
            self.mbs.SetObjectParameter(self.kt, "jointDControlVector", D)
        if v_offset is not None:
            self._voff[6:10] = v_offset
            self.mbs.SetObjectParameter(self.kt, "jointVelocityOffsetVector", self._voff)


class MobileManipulatorHifiPlant(MobileManipulatorPlant):
    """High-fidelity plant Block (rolling-disc mecanum wheels); same ports as the reduced plant."""

    exact_wheel_angle: ClassVar[bool] = True

    def _make_model(self, q0: np.ndarray):
        p = self.p
        n = self._n
        model = HifiTreeModel(self._s, gravity=p["gravity"], arm_mass_factor=p["arm_mass_factor"],
                              base_mass_factor=p["base_mass_factor"],
                              contact_stiffness=p["contact_stiffness"], contact_damping=p["contact_damping"],
                              roller_friction=p["roller_friction"],
                              roller_free_friction=p["roller_free_friction"], friction_zone=p["friction_zone"])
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
        if self.velocity_mode:
            self.model.set_wheel_drive(kp=float(self._kp[0]))

    def _substep(self, dt: float, cmd: np.ndarray) -> None:
        """Velocity mode: the wheels' P part runs implicitly inside Exudyn (joint damping
        ``kp`` towards a speed offset, the offset limited so that P + I stays within the
        torque limit at the step start); I parts, joint loops and friction as in the
        reduced plant."""
        m = self.model
        qd = m.qd()
        a = np.concatenate([qd[6:10], qd[10:]])
        kp, tmax = self._kp, self._tmax
        if self.velocity_mode:
            e = cmd - a
            self.integ = np.clip(self.integ + self._ki * dt * e, -tmax, tmax)
            ew = np.minimum(np.maximum(e[:4], (-tmax[:4] - self.integ[:4]) / kp[:4]),
                            (tmax[:4] - self.integ[:4]) / kp[:4])
            m.set_wheel_drive(v_offset=a[:4] + ew)
            tau = np.clip(kp * e + self.integ, -tmax, tmax)
            tau[:4] = self.integ[:4]  # + the implicit P part
        else:
            tau = cmd
        lim = self._fc
        tau = tau - self._fb * a - np.minimum(np.maximum(self._Mhalf * a / dt, -lim), lim)
        Q = np.zeros(m.nq)
        Q[6:] = tau
        m.set_forces(Q)
        m.step(dt)

    def _update_outputs(self) -> np.ndarray:
        m = self.model
        q, qd = m.q(), m.qd()
        y = self.y
        eta, xi = y["eta"], y["xi"]
        eta[0], eta[1], eta[2] = q[0], q[1], q[3]
        eta[3:] = q[10:]
        c, s = math.cos(q[3]), math.sin(q[3])
        xi[0] = c * qd[0] + s * qd[1]
        xi[1] = -s * qd[0] + c * qd[1]
        xi[2] = qd[3]
        xi[3:] = qd[10:]
        self.wheel_angle = q[6:10].copy()
        y["wheel_angle"][:] = self.wheel_angle
        y["wheel_speed"][:] = qd[6:10]
        m.tip_pose_rpy(y["ee_pose"])
        return qd[6:10]

    def get_state(self):
        st = super().get_state()
        if hasattr(self, "model"):
            st["data"] = [list(self.model.mbs.systemData.GetDataCoordinates())]
        return st

    def set_state(self, state) -> None:
        super().set_state(state)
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
