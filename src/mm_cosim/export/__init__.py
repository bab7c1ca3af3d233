"""Export blocks as standalone FMI 2.0 co-simulation FMUs for external tools.

:func:`mm_cosim.fmi.build.build_fmu` makes the FMU; :mod:`.portable` makes its Linux
binary load in plain C hosts; :mod:`.checks` validates the result.
"""
