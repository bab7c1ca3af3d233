"""Exudyn kinematic-tree model of a mecanum mobile manipulator (planar base + serial arm).

One ``ObjectKinematicTree`` with generalized coordinates
``q = [x_v, y_v, theta_v, q_1 .. q_n]``: two prismatic joints (world x, y) and one
revolute joint (world z) carry the vehicle frame at height ``d_v``; the arm joints are
revolute about the z axis of their (modified-DH) joint frames. Forces enter as
generalized forces (``jointForceVector``) and as a world-frame force/torque on the last
arm link (``linkForces``/``linkTorques``), so the wheels are not bodies here: the plant
maps wheel torques to base forces through the mecanum allocation ``B`` (see
:mod:`plant_models.mobile_manipulator`).

Wheel spin inertia: with wheel speeds ``w = B xi_b`` (``xi_b`` the body twist) the
spinning wheels add ``T = 1/2 I_w xi_b^T B^T B xi_b``. For the symmetric "X"/"O"
layouts ``B^T B = diag(a, a, c)``, which is invariant under the base rotation, so it is
a constant added mass ``I_w a`` on x and y (put on the massless prismatic-y link) and a
constant inertia ``I_w c`` about z (added to the base link). Other layouts keep the
isotropic part only (documented approximation; the high-fidelity plant has real wheels).

Time integration: explicit RK4 (``DynamicSolverType.RK44``) with a fixed step,
advanced incrementally with ``SolveSteps`` (measured here): energy drift over 10 s at 1 ms
is ~1e-6 of the kinetic energy, cost ~25 us per step for 9 dof (exudynCPPfast, idle).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


# one set of rotation helpers for the whole project (same conventions as the FK module)
from mm_cosim.kinematics.frames import matrix_to_rpy as rpy_from_matrix  # noqa: E402,F401
from mm_cosim.kinematics.frames import rotx as rot_x  # noqa: E402
from mm_cosim.kinematics.frames import roty as rot_y  # noqa: E402,F401
from mm_cosim.kinematics.frames import rotz as rot_z  # noqa: E402
from mm_cosim.kinematics.frames import rpy_to_matrix as rpy_matrix  # noqa: E402,F401
from mm_cosim.kinematics.frames import transform as ht  # noqa: E402


def mdh(alpha: float, a: float, d: float, offset: float) -> np.ndarray:
    """Modified (Craig) DH joint frame at q = 0: Rx(alpha) Tx(a) Rz(offset) Tz(d)."""
    return ht(rot_x(alpha)) @ ht(None, [a, 0, 0]) @ ht(rot_z(offset)) @ ht(None, [0, 0, d])


@dataclass(frozen=True)
class Inertial:
    """Mass (kg), COM (m) and inertia about the COM (kg m^2), in one frame."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def transformed(self, T: np.ndarray) -> "Inertial":
        """The same body seen from a frame in which this body's frame is ``T``."""
        R = T[:3, :3]
        return Inertial(self.mass, R @ self.com + T[:3, 3], R @ self.inertia @ R.T)


def combine(parts) -> Inertial:
    """Rigid union of inertials given in one frame (parallel-axis theorem)."""
    parts = [p for p in parts if p.mass > 0.0]
    m = sum(p.mass for p in parts)
    if m <= 0.0:
        return Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    c = sum(p.mass * p.com for p in parts) / m
    inertia = np.zeros((3, 3))
    for p in parts:
        d = p.com - c
        inertia += p.inertia + p.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return Inertial(m, c, inertia)


@dataclass(frozen=True)
class ArmLink:
    """One revolute arm joint + its link. ``joint_ht``: joint frame at q = 0 in the parent
    link frame (first joint: in the vehicle frame); rotation about the joint frame's z."""

    name: str
    joint_ht: np.ndarray
    inertial: Inertial


@dataclass(frozen=True)
class MobileManipulatorSpec:
    """Everything the plant needs, in SI units, taken from a robot description.

    ``base``: rigid chassis (incl. wheels' mass and any fixed arm base) in the vehicle
    frame; ``tool_ht``: end-effector frame in the last link frame.
    """

    name: str
    d_v: float
    base: Inertial
    wheel_radius: float
    lx: float
    ly: float
    roller_angles: np.ndarray
    wheel_inertia_spin: float
    links: tuple[ArmLink, ...]
    tool_ht: np.ndarray
    home: np.ndarray
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    joint_velocity: np.ndarray
    joint_effort: np.ndarray
    wheel_max_speed: float
    base_size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.links)

    def allocation(self) -> np.ndarray:
        from mm_cosim.kinematics.mecanum import allocation_matrix

        return allocation_matrix(self.wheel_radius, self.lx, self.ly, self.roller_angles)


class TreeModel:
    """The Exudyn model of a :class:`MobileManipulatorSpec` (built in :meth:`build`).

    Coordinates ``q`` (m, m, rad, rad...), rates ``qd``; ``set_forces(Q)`` sets the
    generalized forces (N, N, N m, N m...) held until the next call; ``set_tip_wrench``
    a world-frame force (N) and torque (N m) at the end-effector point; ``set_payload``
    a point mass (kg) at the end-effector point; ``step(dt)`` advances by ``dt`` s.
    """

    def __init__(self, spec: MobileManipulatorSpec, *, gravity: float = 9.81,
                 arm_mass_factor: float = 1.0, base_mass_factor: float = 1.0,
                 wheel_spin_inertia: bool = True):
        self.spec = spec
        self.gravity = float(gravity)
        self.arm_mass_factor = float(arm_mass_factor)
        self.base_mass_factor = float(base_mass_factor)
        self.wheel_spin_inertia = wheel_spin_inertia
        self.nq = 3 + spec.n
        self.arm_slice = slice(3, 3 + spec.n)
        self._built = False
        self.payload = 0.0

    # -- construction ----------------------------------------------------------------
    def _link_inertials(self) -> list[Inertial]:
        s = self.spec
        z = Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
        m_tr = i_rot = 0.0
        if self.wheel_spin_inertia and s.wheel_inertia_spin > 0.0:
            B = s.allocation()
            K = s.wheel_inertia_spin * (B.T @ B)
            m_tr, i_rot = 0.5 * (K[0, 0] + K[1, 1]), K[2, 2]
        fb, fa = self.base_mass_factor, self.arm_mass_factor
        base = Inertial(s.base.mass * fb, s.base.com, s.base.inertia * fb)
        base = Inertial(base.mass, base.com, base.inertia + np.diag([0.0, 0.0, i_rot]))
        out = [z, Inertial(m_tr, np.zeros(3), np.zeros((3, 3))), base]
        for lk in s.links:
            out.append(Inertial(lk.inertial.mass * fa, lk.inertial.com, lk.inertial.inertia * fa))
        return out

    def build(self, q0, qd0=None, dt: float = 1e-3, *, energy_sensors: bool = False) -> None:
        from .exudyn_module import import_exudyn

        exu = import_exudyn()  # exudynCPPfast unless told otherwise (plant_models.exudyn_module)
        from exudyn.itemInterface import NodeGenericODE2, ObjectKinematicTree, SensorKinematicTree

        s = self.spec
        nq = self.nq
        q0 = np.asarray(q0, dtype=float)
        qd0 = np.zeros(nq) if qd0 is None else np.asarray(qd0, dtype=float)
        self._inertials = self._link_inertials()
        self.SC = exu.SystemContainer()
        mbs = self.mbs = self.SC.AddSystem()
        jt = [exu.JointType.PrismaticX, exu.JointType.PrismaticY, exu.JointType.RevoluteZ]
        jt += [exu.JointType.RevoluteZ] * s.n
        hts = [np.eye(4)] * 3 + [lk.joint_ht for lk in s.links]
        node = mbs.AddNode(NodeGenericODE2(referenceCoordinates=[0.0] * nq, initialCoordinates=q0.tolist(),
                                           initialCoordinates_t=qd0.tolist(), numberOfODE2Coordinates=nq))
        self._forces = np.zeros(nq)
        self._lf = np.zeros((nq, 3))
        self._lt = np.zeros((nq, 3))
        ine = self._inertials
        self.kt = mbs.AddObject(ObjectKinematicTree(
            nodeNumber=node, jointTypes=jt, linkParents=list(range(-1, nq - 1)), jointHTs=hts,
            linkInertiasCOM=exu.Matrix3DList([i.inertia for i in ine]),
            linkCOMs=exu.Vector3DList([i.com for i in ine]), linkMasses=[i.mass for i in ine],
            baseOffset=[0.0, 0.0, s.d_v], gravity=[0.0, 0.0, -self.gravity],
            jointForceVector=self._forces.tolist(),
            linkForces=exu.Vector3DList(self._lf.tolist()), linkTorques=exu.Vector3DList(self._lt.tolist())))
        last = nq - 1
        tp = s.tool_ht[:3, 3].tolist()
        ovt = exu.OutputVariableType
        # each sensor costs ~2 us per step (evaluated every step): only the two needed
        self._s_tip = mbs.AddSensor(SensorKinematicTree(objectNumber=self.kt, linkNumber=last, localPosition=tp,
                                                        outputVariableType=ovt.Position, writeToFile=False))
        self._s_rot = mbs.AddSensor(SensorKinematicTree(objectNumber=self.kt, linkNumber=last, localPosition=tp,
                                                        outputVariableType=ovt.RotationMatrix, writeToFile=False))
        self._s_com = []
        if energy_sensors:
            self._s_com = [mbs.AddSensor(SensorKinematicTree(objectNumber=self.kt, linkNumber=i,
                                                             localPosition=ine[i].com.tolist(),
                                                             outputVariableType=ovt.Position, writeToFile=False))
                           for i in range(nq)]
        mbs.Assemble()
        ss = self.ss = exu.SimulationSettings()
        ss.timeIntegration.numberOfSteps = 1
        ss.timeIntegration.endTime = dt
        ss.timeIntegration.verboseMode = 0
        ss.timeIntegration.solverType = exu.DynamicSolverType.RK44
        # the end-of-step accelerations are not used by anyone: skip one tree evaluation
        ss.timeIntegration.explicit.computeEndOfStepAccelerations = False
        ss.solution.file.write = False
        ss.solution.file.writeInitialValues = False
        ss.solution.sensors.writePeriod = 1e9
        # sensors are read on demand (GetSensorValues evaluates them); no per-step update
        ss.solution.sensors.active = False
        self.solver = exu.MainSolverExplicit()
        self.solver.InitializeSolver(mbs, ss)
        self._dt = dt
        self._it = self.solver.it
        self._sd = mbs.systemData
        self._bind()
        self._built = True
        self._wrench_set = False
        self._base_offset = np.array([0.0, 0.0, s.d_v])
        tr = s.tool_ht[:3, :3]
        self._tool_rot = None if np.allclose(tr, np.eye(3), atol=0, rtol=0) else tr.copy()

    def _bind(self) -> None:
        """Bound Exudyn methods of the hot path, looked up once (each attribute lookup on
        the pybind objects costs ~0.1-0.3 us)."""
        self._solve = self.solver.SolveSteps
        self._set_param = self.mbs.SetObjectParameter
        self._sensor = self.mbs.GetSensorValues
        self.q = self._sd.GetODE2Coordinates  # -> float64 array (a copy)
        self.qd = self._sd.GetODE2Coordinates_t

    # -- state ----------------------------------------------------------------------------
    def q(self) -> np.ndarray:  # replaced by the bound Exudyn getter in build()
        """Coordinates (m, m, rad, rad...), a new float64 array."""
        return np.asarray(self._sd.GetODE2Coordinates())

    def qd(self) -> np.ndarray:  # replaced by the bound Exudyn getter in build()
        """Rates, a new float64 array."""
        return np.asarray(self._sd.GetODE2Coordinates_t())

    def set_state(self, q, qd) -> None:
        """Overwrite the current coordinates and rates (FMU state restore, tests)."""
        import exudyn as exu

        q, qd = np.asarray(q, dtype=float).ravel(), np.asarray(qd, dtype=float).ravel()
        if q.size != self.nq or qd.size != self.nq:  # exudynCPPfast does not check sizes
            raise ValueError(f"state of {q.size} coordinates and {qd.size} rates, the model has {self.nq}")
        # the explicit solver starts every step from the current configuration
        for cfg in (exu.ConfigurationType.Current, exu.ConfigurationType.StartOfStep):
            self._sd.SetODE2Coordinates(q.tolist(), configuration=cfg)
            self._sd.SetODE2Coordinates_t(qd.tolist(), configuration=cfg)

    # -- inputs ---------------------------------------------------------------------------
    def set_forces(self, Q) -> None:
        """Generalized forces (list or array of nq), held until the next call."""
        self._set_param(self.kt, "jointForceVector", Q)

    def set_tip_wrench(self, force, torque) -> None:
        """World-frame force (N) at the end-effector point and torque (N m), held until the
        next call (the point is taken at the time of the call)."""
        force = np.asarray(force, dtype=float)
        torque = np.asarray(torque, dtype=float)
        if not (force.any() or torque.any()):
            if self._wrench_set:
                self._lf[-1] = 0.0
                self._lt[-1] = 0.0
                self._push_wrench()
                self._wrench_set = False
            return
        p = np.asarray(self.mbs.GetSensorValues(self._s_tip))
        # measured with exudyn 1.13.6 (tests/test_plants.py checks the result against J^T w):
        # a linkForce acts as a force through the tree's base point (baseOffset, here
        # [0, 0, d_v] in the world), not the link origin, and linkForces/linkTorques enter
        # the equations of motion with the opposite sign to their documentation. So: the
        # moment of the force about the base point, and minus signs.
        p = p - self._base_offset
        self._lf[-1] = -force
        self._lt[-1] = -(torque + np.cross(p, force))
        self._push_wrench()
        self._wrench_set = True

    def _push_wrench(self) -> None:
        import exudyn as exu

        self.mbs.SetObjectParameter(self.kt, "linkForces", exu.Vector3DList(self._lf.tolist()))
        self.mbs.SetObjectParameter(self.kt, "linkTorques", exu.Vector3DList(self._lt.tolist()))

    def set_payload(self, mass: float) -> None:
        """Point mass (kg) at the end-effector point, rigidly on the last link."""
        import exudyn as exu

        mass = max(0.0, float(mass))
        if mass == self.payload:
            return
        self.payload = mass
        ine = list(self._inertials)
        tip = Inertial(mass, self.spec.tool_ht[:3, 3].astype(float), np.zeros((3, 3)))
        ine[-1] = combine([ine[-1], tip])
        self.mbs.SetObjectParameter(self.kt, "linkMasses", [i.mass for i in ine])
        self.mbs.SetObjectParameter(self.kt, "linkCOMs", exu.Vector3DList([i.com.tolist() for i in ine]))
        self.mbs.SetObjectParameter(self.kt, "linkInertiasCOM", exu.Matrix3DList([i.inertia for i in ine]))

    # -- stepping ---------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """One ``SolveSteps`` call advancing by ``dt`` (the solver was initialised once in
        :meth:`build`; the step size is only touched when it changes)."""
        it = self._it  # the solver's iteration data (a reference; looking it up costs ~4 us)
        if dt != self._dt:
            self.set_step_size(dt)
        it.endTime = it.currentTime + dt
        if not self._solve(self.mbs, self.ss):
            raise RuntimeError(f"Exudyn step failed at t={it.currentTime}")

    def set_step_size(self, dt: float) -> None:
        """The step size of the following ``SolveSteps`` calls (``step`` calls this itself)."""
        self._it.currentStepSize = dt
        self._it.maxStepSize = dt
        self._dt = dt

    # -- outputs -----------------------------------------------------------------------------
    def tip_pose_rpy(self, out: np.ndarray) -> None:
        """``out[:] = [x, y, z, roll, pitch, yaw]`` of the end-effector (the outputs' fast path)."""
        sensor = self._sensor
        out[:3] = sensor(self._s_tip)
        if self._tool_rot is not None:
            out[3:] = rpy_from_matrix(self.tip_pose()[1])
            return
        r00, _, _, r10, _, _, r20, r21, r22 = sensor(self._s_rot).tolist()
        out[3:] = (math.atan2(r21, r22), math.atan2(-r20, math.hypot(r00, r10)), math.atan2(r10, r00))

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position (m) and rotation matrix (link rotation times the tool
        rotation), world frame, from the Exudyn sensors."""
        p = np.asarray(self.mbs.GetSensorValues(self._s_tip))
        R = np.asarray(self.mbs.GetSensorValues(self._s_rot)).reshape(3, 3)
        if self._tool_rot is not None:
            R = R @ self._tool_rot
        return p, R

    def mass_matrix(self) -> np.ndarray:
        self.solver.ComputeMassMatrix(self.mbs)
        return np.array(self.solver.GetSystemMassMatrix())

    def rhs(self) -> np.ndarray:
        """Right-hand side f(q, qd) of M qdd = f (applied forces - gravity - Coriolis)."""
        self.solver.ComputeODE2RHS(self.mbs)
        return np.array(self.solver.GetSystemResidual())

    def potential_energy(self) -> float:
        """Gravity potential (J) of all links, zero at z = 0 (payload not included);
        needs ``build(..., energy_sensors=True)``."""
        if not self._s_com:
            raise RuntimeError("potential_energy needs build(..., energy_sensors=True)")
        z = [self.mbs.GetSensorValues(sn)[2] for sn in self._s_com]
        return self.gravity * float(sum(i.mass * zi for i, zi in zip(self._inertials, z)))

    def kinetic_energy(self) -> float:
        v = self.qd()
        return 0.5 * float(v @ self.mass_matrix() @ v)
