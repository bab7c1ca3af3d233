"""FMU sources: one ``mmfmu_<block>.py`` per exportable block (see mm_cosim.fmi.build)."""
