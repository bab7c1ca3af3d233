"""S2 adaptive backstepping with nonlinear disturbance observer (eq. 4.18, 4.33-4.34), JR2-3R torques."""
from mm_cosim.control.backstepping import AdaptiveBacksteppingController
from mm_cosim.fmi.slave import BlockSlave


class AdaptiveBacksteppingControllerFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.control.backstepping.AdaptiveBacksteppingController`."""

    block_class = AdaptiveBacksteppingController
