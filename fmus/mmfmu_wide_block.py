"""Wide block: 100 inputs, 100 outputs y = gain*u + bias (master connection-scaling benchmark)."""
from mm_cosim.cosim.testblocks import WideBlock
from mm_cosim.fmi.slave import BlockSlave


class WideBlockSlave(BlockSlave):
    """Ports: see :class:`mm_cosim.cosim.testblocks.WideBlock`."""

    block_class = WideBlock
