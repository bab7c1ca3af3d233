"""S5 platform trajectory: circle or set-point, pose and pose rate."""
from mm_cosim.control.ftc import FTCTrajectory
from mm_cosim.fmi.slave import BlockSlave


class FtcTrajectory(BlockSlave):
    """Ports: see :class:`mm_cosim.control.ftc.FTCTrajectory`."""

    block_class = FTCTrajectory
