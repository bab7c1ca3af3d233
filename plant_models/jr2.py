"""JR2 reduced plant: SUMMIT-XL STEEL planar base (x, y, yaw) + AUBO-i5 (6R), one Exudyn tree.

Ports, parameters, units and sign conventions: :mod:`plant_models.mobile_manipulator`
(n = 6: ``eta``/``xi`` have 9 elements). Robot data: ``mm_cosim.robots.load_robot("jr2")``.
"""
from .mobile_manipulator import make_plant_class

JR2Plant = make_plant_class("JR2Plant", "jr2", __doc__)
JR2Plant.__module__ = __name__
