"""Export blocks as standalone FMI 2.0 co-simulation FMUs for external tools.

:func:`mm_cosim.fmi.build.build_fmu` makes the FMU (with the project's C runtime,
:mod:`mm_cosim.fmi.runtime_build`); :mod:`.checks` validates the result.
"""
