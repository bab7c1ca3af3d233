"""Robust double-loop control of the JR2 (thesis 4.60-4.63, S4), torque-mode plant."""
from mm_cosim.control.double_loop import DoubleLoopController
from mm_cosim.fmi.slave import BlockSlave


class DoubleLoopControllerFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.control.double_loop.DoubleLoopController`."""

    block_class = DoubleLoopController
