"""JR2-3R high-fidelity plant: SUMMIT-XL STEEL on four rolling-disc mecanum wheels + the 3R arm.

Same ports as :mod:`plant_models.jr2_3r` (n = 3); model: :mod:`plant_models.hifi`.
"""
from .hifi import make_hifi_plant_class

JR23RHifiPlant = make_hifi_plant_class("JR23RHifiPlant", "jr2_3r", __doc__)
JR23RHifiPlant.__module__ = __name__
