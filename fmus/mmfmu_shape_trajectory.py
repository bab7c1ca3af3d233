"""Desired 6-D end-effector pose trajectory: eight, infinity, circle, square, cubic (S3/S4)."""
from mm_cosim.fmi.slave import BlockSlave
from mm_cosim.trajectories.shapes import ShapeTrajectory


class ShapeTrajectoryFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.trajectories.shapes.ShapeTrajectory`."""

    block_class = ShapeTrajectory
