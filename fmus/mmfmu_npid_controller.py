"""S1 nonlinear PID without the uncertainty estimator (eq. 4.1, Ko = 0), JR2-3R torques."""
from mm_cosim.control.npid import NPIDController
from mm_cosim.fmi.slave import BlockSlave


class NpidController(BlockSlave):
    """Ports: see :class:`mm_cosim.control.npid.NPIDController`."""

    block_class = NPIDController
