"""Step reference r(t): initial before t_step, final after (demo set-point source)."""
from mm_cosim.fmi.slave import BlockSlave
from mm_cosim.trajectories.step import StepSignal


class StepReference(BlockSlave):
    """Ports: see :class:`mm_cosim.trajectories.step.StepSignal`."""

    block_class = StepSignal
