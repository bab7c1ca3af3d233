"""JR2 high-fidelity plant (Exudyn: floating chassis on four rolling-disc mecanum wheels + AUBO-i5)."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.jr2_hifi import JR2HifiPlant


class Jr2PlantHifi(BlockSlave):
    """Same ports as ``jr2_plant`` (n = 6): inputs ``wheel_cmd[1..4]``, ``joint_cmd[1..6]``,
    ``payload_mass``, ``wrench[1..6]``; outputs ``eta[1..9]``, ``xi[1..9]``, ``wheel_angle[1..4]``,
    ``wheel_speed[1..4]`` (the true, slipping wheels), ``ee_pose[1..6]`` and the ``*_meas``
    variants. Extra parameters: ``contact_stiffness``, ``contact_damping``, ``roller_friction``,
    ``roller_free_friction``, ``friction_zone``. See :mod:`plant_models.hifi` and docs/plants.md.
    """

    block_class = JR2HifiPlant
    output_dependencies = False  # outputs are states: no direct feedthrough
