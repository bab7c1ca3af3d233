"""Fault-tolerant kinematic controller of the four-mecanum platform (B+, reduced B, (B H)+, LOS)."""
from mm_cosim.control.ftc import FTCController
from mm_cosim.fmi.slave import BlockSlave


class FtcController(BlockSlave):
    """Ports: see :class:`mm_cosim.control.ftc.FTCController`."""

    block_class = FTCController
