"""Co-simulation, host side: one FMU unit with every call checked, the wiring table, the master, its results.

Nothing here imports pythonfmu: the master runs any FMI 2.0 co-simulation FMUs
that fit the wiring, whoever built them.
"""
