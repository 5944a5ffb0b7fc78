"""Time on the communication grid: when two times are the same point, and where the grid lies.

Every executor — the numpy engine, the compiled kernel, the exact moments, the
fmpy master and the ExogenousSource FMU — steps on :func:`communication_grid`,
and every comparison of times goes through :func:`same_time`.

Examples
--------
>>> communication_grid([0.0, 0.05, 0.1], T1=0.2, Tf=0.25, h=0.04)
array([0.  , 0.04, 0.05, 0.09, 0.1 , 0.14, 0.18, 0.2 , 0.24, 0.25])
>>> same_time(3.0, 2.99999999999998)
True
"""

from __future__ import annotations


import numpy as np

from .errors import InputError
from .messages import GRID_FIELDS, GRID_TOO_FINE
from .settings import NUMERICS

TIME_TOLERANCE = NUMERICS.time_tolerance
"""Relative tolerance under which two times are the same communication point.

Masters that accumulate t += h (ecos, libcosim) reach 2.99999999999998 where the
grid has 3.0; a sample time must still be a sample time there."""


def time_tolerance(t: float) -> float:
    """The absolute tolerance at time t: :data:`TIME_TOLERANCE` relative, at least absolute for |t| < 1."""
    return TIME_TOLERANCE * max(1.0, abs(t))


def same_time(a: float, b: float) -> bool:
    """True when a and b are the same communication point."""
    return abs(a - b) <= TIME_TOLERANCE * max(1.0, abs(a), abs(b))


def communication_grid(times, T1: float, Tf: float, h: float) -> np.ndarray:
    """Communication points from ``times[0]`` to Tf with step h, landing exactly on every event.

    The events are the observation times, T1 and Tf. Between consecutive
    events the step is h, except the last one before an event, which is
    shortened to land on it (never skipped).

    Parameters
    ----------
    times : (N+1,) array_like
        Observation times t0 … tN, increasing.
    T1, Tf : float
        The switch to stage 3 and the final time.
    h : float
        The nominal communication step.

    Returns
    -------
    (K+1,) ndarray
    """
    events = np.unique(np.concatenate([np.asarray(times, dtype=float), [float(T1), float(Tf)]]))
    most, segment = most_steps(events, h)
    if not most <= NUMERICS.grid_max_steps:  # refused before anything of that size is made
        raise InputError(GRID_FIELDS, GRID_TOO_FINE % (most, h, events[segment], events[segment + 1],
                                                       NUMERICS.grid_max_steps))
    points = [events[:1]]
    for start, stop in zip(events[:-1], events[1:]):
        count = max(1, int(_steps_between(start, stop, h)))
        points.append(np.concatenate([start + h * np.arange(1, count), [stop]]))
    return np.concatenate(points)


def _steps_between(start: float, stop: float, h: float) -> float:
    """The steps of h from one event to the next, the last one shortened (inf or nan for a step that is none)."""
    return float(np.ceil((stop - start) / h - TIME_TOLERANCE))


def most_steps(events, h: float) -> tuple[float, int]:
    """The most steps of h the grid takes between two of its (sorted) events, and the first segment that takes
    them (a step that is not a number is more than any grid holds).

    Examples
    --------
    >>> most_steps([0.0, 1.0, 3.0], 0.5)
    (4.0, 1)
    """
    most, segment = 1.0, 0
    for index, (start, stop) in enumerate(zip(events[:-1], events[1:])):
        steps = _steps_between(start, stop, h)
        if not steps <= most:
            most, segment = steps, index
    return most, segment


def locate(grid: np.ndarray, t: float, h: float) -> tuple[float, float]:
    """The grid point that t stands for and the step the grid takes from it.

    A time within the tolerance of a grid point is that point. A time off the
    grid (a master that does not follow it) stands for itself, and its step
    runs to the next grid point; after the last point the step is h.
    """
    index = int(np.searchsorted(grid, t))
    for candidate in (index - 1, index):
        if 0 <= candidate < grid.size and same_time(grid[candidate], t):
            point = float(grid[candidate])
            return point, (float(grid[candidate + 1]) - point if candidate + 1 < grid.size else h)
    return float(t), (float(grid[index]) - t if index < grid.size else h)
