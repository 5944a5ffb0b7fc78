"""fmu-hinf: hybrid, partially data-driven H∞ tracking control of linear Itô systems.

Layer 1 (numerics) lives in this package's modules; the FMU sources are in
``fmus/`` beside it, the fmpy master in :mod:`fmu_hinf.master`, the command
line in :mod:`fmu_hinf.cli`.
"""

from .errors import InputError

__version__ = "0.1.0"
__all__ = ["InputError", "__version__"]
