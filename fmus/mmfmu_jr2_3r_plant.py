"""JR2-3R reduced plant (Exudyn: planar mecanum base + the thesis 3R position-task arm, 6 dof)."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.jr2_3r import JR23RPlant as _Block


class Jr23rPlant(BlockSlave):
    """Ports (n = 3, wheel order FL, FR, RL, RR): inputs ``wheel_cmd[1..4]`` (N.m or rad/s by
    ``actuator_mode``), ``joint_cmd[1..3]``, ``payload_mass`` (kg), ``wrench[1..6]`` (N, N.m,
    world frame, at the end-effector); outputs ``eta[1..6]``, ``xi[1..6]``, ``wheel_angle[1..4]``,
    ``wheel_speed[1..4]``, ``ee_pose[1..6]`` and the ``*_meas`` variants. Units, parameters and
    conventions: :mod:`plant_models.mobile_manipulator` and docs/plants.md.
    """

    block_class = _Block
    output_dependencies = False  # outputs are states: no direct feedthrough
