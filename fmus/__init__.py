"""Python sources of the four FMUs (one pythonfmu slave class per file); built by ``fmu-hinf build``."""
