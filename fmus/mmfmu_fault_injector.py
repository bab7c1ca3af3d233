"""Fault injector: actuator, sensor, payload and disturbance faults from a seeded scenario, with labels."""
from mm_cosim.faults.injector import FaultInjector
from mm_cosim.fmi.slave import BlockSlave


class FaultInjectorFmu(BlockSlave):
    """Ports: see :class:`mm_cosim.faults.injector.FaultInjector`."""

    block_class = FaultInjector
