"""Importing this module imports Exudyn through :func:`plant_models.exudyn_module.import_exudyn`.

For preloading by module name (``multiprocessing`` fork servers, Dask preloads), where a plain
``import exudyn`` would load ``exudynCPP`` and every plant of the forked workers with it.
"""
from .exudyn_module import import_exudyn

exudyn = import_exudyn()
