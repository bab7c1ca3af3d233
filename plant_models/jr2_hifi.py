"""JR2 high-fidelity plant: SUMMIT-XL STEEL on four rolling-disc mecanum wheels + AUBO-i5.

Same ports as :mod:`plant_models.jr2` (n = 6); model: :mod:`plant_models.hifi`.
"""
from .hifi import make_hifi_plant_class

JR2HifiPlant = make_hifi_plant_class("JR2HifiPlant", "jr2", __doc__)
JR2HifiPlant.__module__ = __name__
