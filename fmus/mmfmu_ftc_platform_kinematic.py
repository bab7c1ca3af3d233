"""Kinematic FTC mecanum platform: integrates the body twist B+ w realised by the wheel speeds."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.ftc_platform import FTCPlatformKinematic


class FtcPlatformKinematic(BlockSlave):
    """Ports: see :class:`plant_models.ftc_platform.FTCPlatformKinematic`."""

    block_class = FTCPlatformKinematic
    output_dependencies = False  # outputs are states: no direct feedthrough
