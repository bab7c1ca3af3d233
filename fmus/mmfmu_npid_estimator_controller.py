"""S1 nonlinear PID with uncertainty estimator (thesis eq. 4.1), JR2-3R wheel and joint torques."""
from mm_cosim.control.npid import NPIDEstimatorController
from mm_cosim.fmi.slave import BlockSlave


class NpidEstimatorController(BlockSlave):
    """Ports: see :class:`mm_cosim.control.npid.NPIDEstimatorController`."""

    block_class = NPIDEstimatorController
