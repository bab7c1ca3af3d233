"""Dynamic FTC mecanum platform (Exudyn): rigid body, four wheel rotors, roller contact, drives."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.ftc_platform import FTCPlatformDynamic


class FtcPlatformPlant(BlockSlave):
    """Ports: see :class:`plant_models.ftc_platform.FTCPlatformDynamic`."""

    block_class = FTCPlatformDynamic
    output_dependencies = False  # outputs are states: no direct feedthrough
