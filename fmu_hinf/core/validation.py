"""Input checking shared by every public function: shapes, finiteness, definiteness.

Every check raises :class:`fmu_hinf.core.errors.InputError` naming the field, so a
user never sees a traceback from deep inside numpy for input they can fix.
Numbers must be numbers: a string or a boolean is refused, never converted.
"""

from __future__ import annotations

import os

import numpy as np

from .errors import InputError
from .messages import AT_LEAST, SIGNED
from .settings import NUMERICS

LARGEST = NUMERICS.largest_value
"""The largest magnitude an input may have: squares and the products of a few such numbers stay finite in double
precision, so no cost or moment overflows to inf on its way."""


def _numbers(field: str, value, what: str) -> np.ndarray:
    """``value`` as a float array, refusing text, booleans and ragged nesting instead of converting them."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise InputError(field, f"expected {what} of numbers with rows of equal length, got {value!r}") from None
    if raw.dtype.kind not in "iuf":
        raise InputError(field, f"expected {what} of numbers, got {value!r}")
    return raw.astype(float)


def _bounded(field: str, array: np.ndarray) -> None:
    if not np.all(np.isfinite(array)):
        raise InputError(field, "contains NaN or infinite entries")
    largest = float(np.abs(array).max())
    if largest > LARGEST:
        raise InputError(field, f"an entry of magnitude {largest:.3g} is beyond {LARGEST:g}, where products "
                                f"overflow; rescale the units")


def as_matrix(field: str, value, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, optionally of a given shape.

    ``shape`` entries that are ``None`` are free. A 1-D input is accepted only
    when a column count of 1 is not asked for explicitly, in which case it is
    read as a single row.
    """
    array = _numbers(field, value, "a matrix (list of rows)")
    if array.ndim == 1:
        array = array.reshape(1, -1)
    if array.ndim != 2 or array.size == 0:
        raise InputError(field, f"expected a non-empty matrix (list of rows), got shape {array.shape}")
    _bounded(field, array)
    if shape is not None:
        rows, cols = shape
        if (rows is not None and array.shape[0] != rows) or (cols is not None and array.shape[1] != cols):
            want = f"({'any' if rows is None else rows}, {'any' if cols is None else cols})"
            raise InputError(field, f"expected shape {want}, got {array.shape}")
    return array


def as_vector(field: str, value, length: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite 1-D float array, optionally of a given length."""
    array = _numbers(field, value, "a list")
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1 or array.size == 0:
        raise InputError(field, f"expected a non-empty list of numbers, got shape {array.shape}")
    _bounded(field, array)
    if length is not None and array.size != length:
        raise InputError(field, f"expected {length} entries, got {array.size}")
    return array


def as_square(field: str, value, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite square matrix (of ``size`` if given)."""
    array = as_matrix(field, value)
    if array.shape[0] != array.shape[1]:
        raise InputError(field, f"expected a square matrix, got shape {array.shape}")
    if size is not None and array.shape[0] != size:
        raise InputError(field, f"expected shape ({size}, {size}), got {array.shape}")
    return array


def as_number(field: str, value) -> float:
    """Return ``value`` as a finite float; strings and booleans are refused, not converted."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(field, f"expected a number, got {value!r}")
    number = float(value)
    if not np.isfinite(number):
        raise InputError(field, f"must be finite, got {number}")
    if abs(number) > LARGEST:
        raise InputError(field, f"{number:.3g} is beyond {LARGEST:g}, where products overflow; rescale the units")
    return number


def as_positive(field: str, value, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float that is > 0 (or ≥ 0)."""
    number = as_number(field, value)
    if number < 0 or (number == 0 and not allow_zero):
        raise InputError(field, SIGNED % ("≥" if allow_zero else ">", number))
    return number


def as_count(field: str, value, minimum: int = 1, why: str = "") -> int:
    """Return ``value`` as an int ≥ ``minimum`` (a number of paths, a chunk size, …); ``why`` explains the minimum."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(field, f"expected a whole number, got {value!r}")
    if value < minimum:
        raise InputError(field, AT_LEAST % (minimum, f" ({why})" if why else "", value))
    return int(value)


SEED_LIMIT = 2 ** 31
"""Seeds are below this: an FMI Integer (the ExogenousSource FMU's ``seed``) holds no more."""


def as_seed(field: str, value) -> int:
    """Return ``value`` as a seed: a whole number in [0, 2³¹), the same range for every verb and FMU."""
    seed = as_count(field, value, minimum=0)
    if seed >= SEED_LIMIT:
        raise InputError(field, f"must be below 2**31 = {SEED_LIMIT} (an FMI Integer carries it), got {seed}")
    return seed


def symmetric_tolerance(matrix: np.ndarray) -> float:
    """Absolute tolerance for symmetry and definiteness tests on ``matrix``."""
    return 1e-10 * max(1.0, float(np.abs(matrix).max()))


def as_symmetric(field: str, value, size: int | None = None, *, definite: str) -> np.ndarray:
    """Return a symmetric matrix that is positive definite or semidefinite.

    Parameters
    ----------
    definite : {"pd", "psd"}
        Require positive definiteness or semidefiniteness.
    """
    matrix = as_square(field, value, size)
    tolerance = symmetric_tolerance(matrix)
    if np.abs(matrix - matrix.T).max() > tolerance:
        raise InputError(field, "must be symmetric")
    matrix = (matrix + matrix.T) / 2
    smallest = float(np.linalg.eigvalsh(matrix).min())
    if definite == "pd" and smallest <= tolerance:
        raise InputError(field, f"must be positive definite (smallest eigenvalue {smallest:.6g})")
    if definite == "psd" and smallest < -tolerance:
        raise InputError(field, f"must be positive semidefinite (smallest eigenvalue {smallest:.6g})")
    return matrix


def as_increasing(field: str, value) -> np.ndarray:
    """Return a finite, strictly increasing 1-D array."""
    times = as_vector(field, value)
    steps = np.diff(times)
    if np.any(steps <= 0):
        where = int(np.argmax(steps <= 0))
        raise InputError(field, f"must be strictly increasing (entry {where + 1} = {times[where + 1]} "
                                f"follows {times[where]})")
    return times


def physical_memory() -> int | None:
    """This machine's memory in bytes (None where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def _bytes(count: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if count < 1024 or unit == "PiB":
            return f"{count:.3g} {unit}"
        count /= 1024
    raise AssertionError  # the loop returns


def check_memory(field: str, nbytes: float, what: str) -> None:
    """Refuse work whose arrays would take more than half of this machine's memory, before allocating them.

    Examples
    --------
    >>> check_memory("paths", 1e3, "1000 paths")
    >>> check_memory("paths", 1e30, "10²⁸ paths")
    Traceback (most recent call last):
    ...
    fmu_hinf.core.errors.InputError: paths: 10²⁸ paths need about 8.88e+14 PiB, more than half of this machine's ...
    """
    memory = physical_memory()
    if memory is not None and nbytes > memory / 2:
        raise InputError(field, f"{what} need about {_bytes(nbytes)}, more than half of this machine's "
                                f"{_bytes(memory)}")
