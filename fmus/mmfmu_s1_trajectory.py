"""S1 desired EE path (pick-and-place or eq. 5.1 circle) with payload and disturbance schedules."""
from mm_cosim.trajectories.s1s2 import S1S2Trajectory
from mm_cosim.fmi.slave import BlockSlave


class S1TrajectoryFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.trajectories.s1s2.S1S2Trajectory`."""

    block_class = S1S2Trajectory
