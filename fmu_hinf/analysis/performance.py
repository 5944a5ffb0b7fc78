"""How well a run tracks: the stage integrals, the per-stage RMS error and both sides of (★) — once.

Every executor reports the same five integrands at the left end of each
communication step (the zero-order hold's rule): ``|e|``, ``|e|²``, ``e'Qe``,
``u'Ru`` and ``|v|²``. Monte Carlo statistics, the exact moments, the sweep's
per-task measures and the master's fork report are all read off them by the
functions here.

(★) on stage s ∈ {2, 3} with certificate matrix P and the stage's start time
t_s::

    E∫_s (e'Qe [+ u'Ru]) dt  ≤  E[x̃(t_s)' P x̃(t_s)] + ρ² E∫_s |v|² dt

where u'Ru is on the left in stage 2 and, for an effort-weighted design, in
stage 3 (the performance its P3 certifies, which bounds the plain one).

Examples
--------
>>> import numpy as np
>>> t = np.array([0.0, 0.5, 1.0])
>>> x = np.array([[[1.0], [2.0], [0.0]]]); xr = np.zeros_like(x)
>>> u = np.zeros((1, 2, 1)); v = np.zeros((1, 2, 1))
>>> integrals = stage_integrals(t, x, xr, u, v, np.array([1, 1]), np.eye(1), np.eye(1))
>>> integrals[QUANTITIES.index("e2"), 0].tolist()
[2.5, 0.0, 0.0]
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError, NumericalError

QUANTITIES = ("abs_e", "e2", "eQe", "uRu", "v2")
"""The integrands, in the order of the first axis of every integral array here."""

STAGES = (1, 2, 3)

Z95 = 1.959963984540054
"""The 97.5 % quantile of the standard normal: a 95 % interval is the estimate ± Z95 standard errors."""


def integrands(x, xr, u, v, Q, R) -> np.ndarray:
    """``|e|, |e|², e'Qe, u'Ru, |v|²`` at each point: shape (5, …) for inputs (…, n), (…, nu), (…, nv)."""
    e = np.asarray(x) - np.asarray(xr)
    u, v = np.asarray(u), np.asarray(v)
    e2 = (e * e).sum(axis=-1)
    return np.stack([np.sqrt(e2), e2, ((e @ Q) * e).sum(axis=-1), ((u @ R) * u).sum(axis=-1), (v * v).sum(axis=-1)])


def window_integrals(t, x, xr, u, v, mask, Q, R) -> np.ndarray:
    """The five integrals over the steps where ``mask`` is true, left-point rule: shape (5, paths).

    ``t`` (K+1,), ``x``/``xr`` (paths, K+1, n), ``u`` (paths, K, nu), ``v`` (paths, K, nv), ``mask`` (K,).
    """
    h = np.diff(t)[mask]
    values = integrands(np.asarray(x)[:, :-1][:, mask], np.asarray(xr)[:, :-1][:, mask], np.asarray(u)[:, mask],
                        np.asarray(v)[:, mask], Q, R)
    return values @ h


def stage_integrals(t, x, xr, u, v, stage, Q, R) -> np.ndarray:
    """The five integrals on each stage: shape (5, paths, 3); see `window_integrals`."""
    stage = np.asarray(stage)
    return np.stack([window_integrals(t, x, xr, u, v, stage == s, Q, R) for s in STAGES], axis=-1)


def stage_durations(t, stage) -> np.ndarray:
    """Length of each stage on the grid: (3,)."""
    h = np.diff(t)
    return np.array([h[np.asarray(stage) == s].sum() for s in STAGES])


def rms(integral_e2, duration):
    """RMS |e| from ∫|e|² over a window of the given length (NaN for an empty window)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.asarray(integral_e2) / duration)


def star_sides(integrals, zPz, rho: float, stage: int, effort: bool):
    """(LHS, RHS) of (★) on stage 2 or 3.

    Parameters
    ----------
    integrals : (5, …, 3) array_like
        Stage integrals (per path, or their expectations).
    zPz : array_like
        ``x̃(t_s)' P x̃(t_s)`` at the stage's start (per path, or its expectation).
    rho : float
    stage : {2, 3}
    effort : bool
        Whether the stage-3 design is effort-weighted.
    """
    if stage not in (2, 3):
        raise InputError("stage", f"(★) is stated for stages 2 and 3, not {stage}")
    column = stage - 1
    integrals = np.asarray(integrals)
    lhs = integrals[QUANTITIES.index("eQe"), ..., column]
    if stage == 2 or effort:
        lhs = lhs + integrals[QUANTITIES.index("uRu"), ..., column]
    rhs = np.asarray(zPz) + rho ** 2 * integrals[QUANTITIES.index("v2"), ..., column]
    return lhs, rhs


def require_finite(what: str, times: np.ndarray, values: np.ndarray) -> None:
    """Raise when a statistic over the grid (first axis: the grid points) is not finite: a loop that diverges
    has no statistics, and ``inf ± nan`` is not one.

    Examples
    --------
    >>> require_finite("E x", np.array([0.0, 1.0, 2.0]), np.array([1.0, np.inf, np.nan]))
    Traceback (most recent call last):
    ...
    fmu_hinf.core.errors.NumericalError: E x is not finite from t = 1 on: the closed loop diverges beyond what a \
double holds on this horizon, so its statistics do not exist (shorten Tf, or check the plant and the gains)
    """
    finite = np.isfinite(np.reshape(values, (len(values), -1))).all(axis=1)
    if not finite.all():
        first = int(np.argmin(finite))
        raise NumericalError(f"{what} is not finite from t = {times[first]:g} on: the closed loop diverges beyond "
                             "what a double holds on this horizon, so its statistics do not exist (shorten Tf, or "
                             "check the plant and the gains)")
