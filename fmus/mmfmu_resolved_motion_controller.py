"""Resolved-motion kinematic control of the JR2 (thesis 4.40-4.44, S3), velocity-mode plant."""
from mm_cosim.control.resolved_motion import ResolvedMotionController
from mm_cosim.fmi.slave import BlockSlave


class ResolvedMotionControllerFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.control.resolved_motion.ResolvedMotionController`."""

    block_class = ResolvedMotionController
