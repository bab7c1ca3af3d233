"""Operational-space J+ velocity control of the JR2 (thesis 4.39, S3), velocity-mode plant."""
from mm_cosim.control.jplus import JPlusController
from mm_cosim.fmi.slave import BlockSlave


class JPlusControllerFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.control.jplus.JPlusController`."""

    block_class = JPlusController
