"""The exceptions fmu-hinf raises: one root, one type per kind of failure.

``FmuHinfError`` is the root, so ``except fmu_hinf.FmuHinfError`` catches
everything the package raises on purpose. Below it:

* :class:`InputError` (also a ``ValueError``) — input a user can fix; it
  names the field and the reason;
* :class:`NumericalError` (also an ``ArithmeticError``) — a computation that
  failed or whose result failed its own check (a solver, a certificate);
* :class:`BuildError` — an FMU that could not be built or does not validate;
* :class:`CosimulationError` (also a ``RuntimeError``) — an FMU call that
  failed, or stages that did not follow the schedule.
"""

from __future__ import annotations

from .messages import FIELD_REASON


class FmuHinfError(Exception):
    """Root of every exception fmu-hinf raises on purpose."""


class InputError(FmuHinfError, ValueError):
    """Bad input: names the offending field and says what is wrong with it.

    Parameters
    ----------
    field : str
        Dotted path of the input, e.g. ``"plant.A"`` or ``"rho"``.
    reason : str
        What is wrong, in words a user can act on.

    Examples
    --------
    >>> error = InputError("plant.A", "must be square")
    >>> str(error), error.field, isinstance(error, ValueError)
    ('plant.A: must be square', 'plant.A', True)
    """

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(FIELD_REASON % (field, reason))

    def __reduce__(self):  # keep the two-argument form picklable (dask, multiprocessing)
        return (type(self), (self.field, self.reason))


class InfeasibleRho(InputError):
    """ρ is below what a stage of the design attains; ``smallest`` is the lowest ρ that stage was found to meet.

    Examples
    --------
    >>> error = InfeasibleRho("ρ = 0.5 is infeasible for Theorem 2", 0.74)
    >>> error.field, error.smallest, isinstance(error, InputError)
    ('rho', 0.74, True)
    """

    def __init__(self, reason: str, smallest: float):
        self.smallest = smallest
        super().__init__("rho", reason)

    def __reduce__(self):
        return (type(self), (self.reason, self.smallest))


class NumericalError(FmuHinfError, ArithmeticError):
    """A computation failed, or its result failed the check made on it."""


class CertificateError(NumericalError):
    """A solver returned a solution that fails its certificate (checked independently of the solver)."""

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(FIELD_REASON % (field, reason))

    def __reduce__(self):
        return (type(self), (self.field, self.reason))


class BuildError(FmuHinfError):
    """An FMU could not be built, or it does not validate."""


class CosimulationError(FmuHinfError, RuntimeError):
    """An FMU call failed, or the stages did not follow the schedule.

    Attributes
    ----------
    status : int or None
        The FMI status the call returned (``None`` when no call failed).
    """

    def __init__(self, message: str, status: int | None = None):
        self.status = status
        super().__init__(message)

    def __reduce__(self):
        return (type(self), (str(self), self.status))


class EstimationWarning(UserWarning):
    """The Theorem 1 estimate exists but is not unique (rank-deficient samples)."""


class PlatformWarning(UserWarning):
    """A native build left platforms out: the installed toolchain cannot build them (the warning says why)."""


class SamplingWarning(UserWarning):
    """The controller took a sample of xr later than its observation time (the master's grid misses it)."""

