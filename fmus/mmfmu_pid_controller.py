"""PID controller on a scalar error (demo controller)."""
from mm_cosim.control.pid import PID
from mm_cosim.fmi.slave import BlockSlave


class PidController(BlockSlave):
    """Ports: see :class:`mm_cosim.control.pid.PID`."""

    block_class = PID
