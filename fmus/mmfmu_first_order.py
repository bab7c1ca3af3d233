"""First-order block x' = a*x + b*u, y = x, exact ZOH step (tests of the master)."""
from mm_cosim.cosim.testblocks import FirstOrder
from mm_cosim.fmi.slave import BlockSlave


class FirstOrderBlock(BlockSlave):
    """Ports: see :class:`mm_cosim.cosim.testblocks.FirstOrder`."""

    block_class = FirstOrder
    output_dependencies = False  # outputs are states: no direct feedthrough
