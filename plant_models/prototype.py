"""Prototype reduced plant: the thesis' in-house mecanum base + 3R arm (Table 5.2).

Ports, parameters, units and sign conventions: :mod:`plant_models.mobile_manipulator`
(n = 3). Robot data (numbers missing from the thesis are documented assumptions):
``mm_cosim.robots.load_robot("prototype")``.
"""
from .mobile_manipulator import make_plant_class

PrototypePlant = make_plant_class("PrototypePlant", "prototype", __doc__)
PrototypePlant.__module__ = __name__
