"""The four FMUs, one folder per model: each ``slave.py`` is the model of its Python-source FMU.

The interface of every model is in :mod:`fmu_hinf.fmu.interface`; ``fmu-hinf build`` turns a
slave and the part of ``fmu_hinf`` it imports into an FMU.
"""
