"""JR2-3R high-fidelity plant (Exudyn: floating chassis on four rolling-disc mecanum wheels + 3R arm)."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.jr2_3r_hifi import JR23RHifiPlant


class Jr23RPlantHifi(BlockSlave):
    """Same ports as ``jr2_3r_plant`` (n = 3): inputs ``wheel_cmd[1..4]``, ``joint_cmd[1..3]``,
    ``payload_mass``, ``wrench[1..6]``; outputs ``eta[1..6]``, ``xi[1..6]``, ``wheel_angle[1..4]``,
    ``wheel_speed[1..4]`` (the true, slipping wheels), ``ee_pose[1..6]`` and the ``*_meas``
    variants. Extra parameters: ``contact_stiffness``, ``contact_damping``, ``roller_friction``,
    ``roller_free_friction``, ``friction_zone``, ``jacobian_steps``, ``newton_tolerance``,
    ``contact_iterations``. See :mod:`plant_models.hifi` and docs/plants.md.
    """

    block_class = JR23RHifiPlant
    output_dependencies = False  # outputs are states: no direct feedthrough
