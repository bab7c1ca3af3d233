"""The project's FMU classes: one ``mmfmu_<block>.py`` per block, each registered by name
under the entry-point group ``mm_cosim.blocks`` (test doubles: ``mm_cosim.test_blocks``)
in pyproject.toml (see mm_cosim.fmi.build)."""
