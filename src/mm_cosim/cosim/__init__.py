"""The co-simulation master: SSP loading, units (FMUs, HIL), algorithms, routing, results."""
