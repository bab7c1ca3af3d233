"""FMI side of blocks: the pythonfmu adapter and the FMU build/cache."""
