"""S2 conventional backstepping (thesis eq. 4.17), JR2-3R wheel and joint torques."""
from mm_cosim.control.backstepping import BacksteppingController
from mm_cosim.fmi.slave import BlockSlave


class BacksteppingControllerFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.control.backstepping.BacksteppingController`."""

    block_class = BacksteppingController
