"""FTC mecanum platform on four rolling-disc mecanum wheels (Exudyn penalty contacts, PI drives)."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.ftc_platform_hifi import FTCPlatformHifi


class FtcPlatformPlantHifi(BlockSlave):
    """Same ports as ``ftc_platform_plant``: inputs ``wheel_cmd[1..4]``, ``payload_mass``,
    ``wrench[1..6]``; outputs ``eta[1..3]``, ``xi[1..3]``, ``wheel_angle[1..4]``, ``wheel_speed[1..4]``
    (the true, slipping wheels), ``ee_pose[1..6]`` and the ``*_meas`` variants. Parameters: those of
    ``ftc_platform_plant`` (``contact_damping`` is the penalty damping here) plus ``contact_stiffness``,
    ``roller_friction``, ``roller_free_friction``, ``friction_zone`` and the solver settings. See
    :mod:`plant_models.ftc_platform_hifi` and docs/plants.md.
    """

    block_class = FTCPlatformHifi
    output_dependencies = False  # outputs are states: no direct feedthrough
