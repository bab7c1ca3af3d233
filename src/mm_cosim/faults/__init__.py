"""Faults: declarative scenarios, the injector block and master-side application.

* :mod:`.scenario` - scenario files (TOML/YAML/JSON), validation with line numbers;
* :mod:`.engine` - the shared fault arithmetic (labels, health, seeded noise);
* :mod:`.injector` - :class:`FaultInjector`, the block between controller and plant;
* :mod:`.manipulator` - :class:`FaultManipulator`, the same scenarios as master overrides;
* :mod:`.study` - the S5 fault-tolerant-control cases (thesis 5.5) run in-process.
"""
from .engine import FaultEngine
from .injector import FaultInjector
from .manipulator import FaultManipulator
from .scenario import KINDS, LABEL_BIT, Condition, Fault, Scenario, load_scenario, single_fault

__all__ = ["KINDS", "LABEL_BIT", "Condition", "Fault", "FaultEngine", "FaultInjector", "FaultManipulator",
           "Scenario", "load_scenario", "single_fault"]
