"""S1 baseline: task-space computed-torque control, JR2-3R torques."""
from mm_cosim.control.ctc import CTCController
from mm_cosim.fmi.slave import BlockSlave


class CtcController(BlockSlave):
    """Ports: see :class:`mm_cosim.control.ctc.CTCController`."""

    block_class = CTCController
