"""Sine source whose doStep fails or output turns NaN at a set time (error-path tests)."""
from mm_cosim.cosim.testblocks import Faulty
from mm_cosim.fmi.slave import BlockSlave


class FaultySource(BlockSlave):
    """Ports: see :class:`mm_cosim.cosim.testblocks.Faulty`."""

    block_class = Faulty
    output_dependencies = {"y": (), "y_u": ("u",)}  # y is a clock signal
