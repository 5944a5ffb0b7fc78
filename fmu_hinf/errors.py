"""The one exception type the library raises for input a user can fix."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: names the offending field and says what is wrong with it.

    Parameters
    ----------
    field : str
        Dotted path of the input, e.g. ``"plant.A"`` or ``"rho"``.
    reason : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")

    def __reduce__(self):  # keep the two-argument form picklable (dask, multiprocessing)
        return (type(self), (self.field, self.reason))


class EstimationWarning(UserWarning):
    """The Theorem 1 estimate exists but is not unique (rank-deficient samples)."""
