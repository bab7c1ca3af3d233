"""Control laws as plain numpy classes (no FMI, no I/O)."""
