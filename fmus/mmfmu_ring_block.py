"""Ring block: 12 inputs, 12 first-order-lag outputs (master benchmark)."""
from mm_cosim.cosim.testblocks import RingBlock
from mm_cosim.fmi.slave import BlockSlave


class RingBlockSlave(BlockSlave):
    """Ports: see :class:`mm_cosim.cosim.testblocks.RingBlock`."""

    block_class = RingBlock
    output_dependencies = False  # outputs are states: no direct feedthrough
