"""Mass-spring-damper plant (demo plant, exact ZOH discretisation)."""
from mm_cosim.fmi.slave import BlockSlave
from plant_models.msd import MassSpringDamper


class MsdPlant(BlockSlave):
    """Ports: see :class:`plant_models.msd.MassSpringDamper`."""

    block_class = MassSpringDamper
    output_dependencies = False  # outputs are states: no direct feedthrough
