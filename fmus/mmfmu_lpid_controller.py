"""S1 baseline: linear task-space PID on the nominal computed-torque structure, JR2-3R torques."""
from mm_cosim.control.lpid import LPIDController
from mm_cosim.fmi.slave import BlockSlave


class LpidController(BlockSlave):
    """Ports: see :class:`mm_cosim.control.lpid.LPIDController`."""

    block_class = LPIDController
