"""A small kinematic JR2-like plant for HIL development and fast emulator tests.

Not a truth model (that is the Exudyn ``jr2_plant``): each wheel and joint is a first
order velocity loop (velocity mode, time constant ``tau``) or an inertia with viscous
friction (torque mode); the base twist is ``xi_b = B⁺ w`` (mecanum, wheel order FL, FR,
RL, RR) and the pose integrates ``η̇_b = Rz(ψ) xi_b`` exactly for constant twist over a step.

Ports follow the plant scheme of docs/CONTRIBUTING.md: inputs ``wheel_cmd[4]`` (rad/s or
N m), ``joint_cmd[n]``, ``payload_mass``, ``wrench[6]`` (ignored here); outputs ``eta``,
``xi`` (body twist [u, v, r] then joint rates), ``wheel_angle``, ``wheel_speed``,
``ee_pose`` and the ``*_meas`` copies (no noise).
"""
from __future__ import annotations

import numpy as np

from ..blocks import Block, Param, Port

N_JOINTS = 6


class KinematicPlant(Block):
    """See the module docstring. Parameters: ``actuator_mode``, ``tau`` (s), ``inertia``
    (kg m², per axis), ``friction`` (N m s/rad), ``robot`` (description name)."""

    INPUTS = (Port("wheel_cmd", 4, "1", "wheel command: rad/s (velocity) or N m (torque)"),
              Port("joint_cmd", N_JOINTS, "1", "joint command: rad/s or N m"),
              Port("payload_mass", 1, "kg", "payload (ignored)"),
              Port("wrench", 6, "1", "external wrench (ignored)"))
    OUTPUTS = (Port("eta", 3 + N_JOINTS, "1", "[x, y, psi, q1..q6] (m, rad)"),
               Port("xi", 3 + N_JOINTS, "1", "[u, v, r, dq1..dq6] body twist (m/s, rad/s)"),
               Port("wheel_angle", 4, "rad", "wheel angles FL, FR, RL, RR"),
               Port("wheel_speed", 4, "rad/s", "wheel speeds"),
               Port("ee_pose", 6, "1", "end-effector [x, y, z, roll, pitch, yaw] (m, rad)"),
               Port("eta_meas", 3 + N_JOINTS, "1", "measured eta"),
               Port("xi_meas", 3 + N_JOINTS, "1", "measured xi"),
               Port("ee_pose_meas", 6, "1", "measured ee_pose"))
    PARAMETERS = (Param("actuator_mode", "velocity", "1", "drive mode", choices=("velocity", "torque")),
                  Param("tau", 0.02, "s", "velocity-loop time constant"),
                  Param("inertia", 0.5, "kg.m2", "axis inertia (torque mode)"),
                  Param("friction", 0.1, "N.m.s/rad", "viscous friction (torque mode)"),
                  Param("robot", "jr2", "1", "robot description for geometry and FK"),
                  Param("q0", float("nan"), "rad", "initial joint angles; NaN: the robot's home",
                        size=N_JOINTS))

    def initialize(self, t0: float) -> None:
        from ..kinematics.mecanum import pinv
        from ..kinematics.robot import kinematics
        from ..robots import load_robot

        desc = load_robot(self.p["robot"])
        self._kin = kinematics(desc)
        self._Bp = pinv(desc.wheels.allocation_matrix())
        self.q = np.zeros(4 + N_JOINTS)      # wheel angles, joint angles
        q0 = np.asarray(self.p["q0"], dtype=float)
        self.q[4:] = np.where(np.isnan(q0), np.asarray(desc.arm.home, dtype=float), q0)
        self.w = np.zeros(4 + N_JOINTS)      # wheel speeds, joint rates
        self.pose = np.zeros(3)
        self._out()

    def _out(self) -> None:
        xi_b = self._Bp @ self.w[:4]
        eta = np.concatenate([self.pose, self.q[4:]])
        xi = np.concatenate([xi_b, self.w[4:]])
        ee = self._kin.fk(eta)
        for k, v in (("eta", eta), ("xi", xi), ("wheel_angle", self.q[:4]),
                     ("wheel_speed", self.w[:4]), ("ee_pose", ee), ("eta_meas", eta),
                     ("xi_meas", xi), ("ee_pose_meas", ee)):
            self.y[k][:] = v

    def do_step(self, t: float, h: float) -> None:
        cmd = np.concatenate([self.u["wheel_cmd"], self.u["joint_cmd"]])
        w0 = self.w.copy()
        if self.p["actuator_mode"] == "velocity":
            a = np.exp(-h / self.p["tau"])
            self.w = cmd + (w0 - cmd) * a
            # exact integral of the first-order response over the step
            self.q += cmd * h + (w0 - cmd) * self.p["tau"] * (1 - a)
        else:
            J, b = self.p["inertia"], self.p["friction"]
            a = np.exp(-b / J * h)
            w_inf = cmd / b
            self.w = w_inf + (w0 - w_inf) * a
            self.q += w_inf * h + (w0 - w_inf) * J / b * (1 - a)
        xi0 = self._Bp @ w0[:4]
        xi1 = self._Bp @ self.w[:4]
        u, v, r = 0.5 * (xi0 + xi1)
        psi = self.pose[2]
        # midpoint heading: second-order accurate pose update
        c, s = np.cos(psi + 0.5 * r * h), np.sin(psi + 0.5 * r * h)
        self.pose += h * np.array([c * u - s * v, s * u + c * v, r])
        self._out()
