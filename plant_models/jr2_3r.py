"""JR2-3R reduced plant: JR2 base + the thesis' 3R position-task arm (eq. 3.4, Table 4.1).

Ports, parameters, units and sign conventions: :mod:`plant_models.mobile_manipulator`
(n = 3: ``eta``/``xi`` have 6 elements; ``ee_pose`` is the point of eq. 3.4 and the frame
of link 3). Robot data: ``mm_cosim.robots.load_robot("jr2_3r")``.
"""
from .mobile_manipulator import make_plant_class

JR23RPlant = make_plant_class("JR23RPlant", "jr2_3r", __doc__)
JR23RPlant.__module__ = __name__
