"""S2 eight-shaped desired EE path with payload and disturbance schedules."""
from mm_cosim.trajectories.s1s2 import S2Trajectory
from mm_cosim.fmi.slave import BlockSlave


class S2TrajectoryFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.trajectories.s1s2.S2Trajectory`."""

    block_class = S2Trajectory
