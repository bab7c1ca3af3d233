"""JR2 reduced plant (Exudyn kinematic tree: planar mecanum base + AUBO-i5, 9 dof)."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.jr2 import JR2Plant


class Jr2Plant(BlockSlave):
    """JR2 reduced plant. Ports (n = 6, wheel order FL, FR, RL, RR):

    inputs ``wheel_cmd[1..4]`` (N.m or rad/s by ``actuator_mode``), ``joint_cmd[1..6]``
    (N.m or rad/s), ``payload_mass`` (kg, at the end-effector), ``wrench[1..6]`` (N, N.m,
    world frame, at the end-effector); outputs ``eta[1..9]`` (x_v m, y_v m, theta_v rad,
    joints rad), ``xi[1..9]`` (body u, v m/s, r rad/s, joint rates rad/s),
    ``wheel_angle[1..4]`` (rad), ``wheel_speed[1..4]`` (rad/s), ``ee_pose[1..6]`` (x, y, z m;
    roll, pitch, yaw rad, R = Rz Ry Rx) and ``eta_meas``, ``xi_meas``, ``ee_pose_meas``
    (+ seeded white noise). Parameters and conventions: :mod:`plant_models.mobile_manipulator`
    and docs/plants.md. The Exudyn model is built in ``initialize`` (exit initialization mode).
    """

    block_class = JR2Plant
    output_dependencies = False  # outputs are states: no direct feedthrough
