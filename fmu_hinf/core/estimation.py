"""Theorem 1: estimate the unknown reference matrix Ar from sampled xr.

Two estimators share one result type:

* :func:`estimate_difference` — the paper's forward-difference least squares
  with the Moore–Penrose inverse, for any increasing sample times;
* :func:`estimate_logm` — the matrix-logarithm estimator, exact for noise-free,
  equally spaced samples of ``dxr/dt = Ar xr``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import EstimationWarning, InputError
from .grid import TIME_TOLERANCE
from .options import ESTIMATOR
from .settings import NUMERICS
from .validation import as_increasing, as_matrix


@dataclass(frozen=True)
class Estimate:
    """An estimate of Ar with the diagnostics that say how far to trust it.

    Attributes
    ----------
    Ar_hat : (n, n) ndarray
        The estimate.
    method : str
        ``"difference"`` or ``"logm"``.
    rank : int
        Numerical rank of ``Xr Xr'`` built from the first N samples.
    condition_number : float
        2-norm condition number of that Gram matrix (``inf`` when singular).
    residual_norm : float
        Frobenius norm of the fit residual (``Ξr − Âr Xr`` for the
        difference estimator, ``X₊ − Φ̂ X₋`` for logm).
    inv_XrXrT_N : (n, n) ndarray
        ``(Xr Xr')⁺`` from the first N samples, as Theorem 1 uses it.
    inv_XrXrT_N1 : (n, n) ndarray
        ``(Xr Xr')⁺`` from all N+1 samples, as the paper prints it.
    samples : int
        N + 1, the number of observed states.
    """

    Ar_hat: np.ndarray
    method: str
    rank: int
    condition_number: float
    residual_norm: float
    inv_XrXrT_N: np.ndarray
    inv_XrXrT_N1: np.ndarray
    samples: int

    @property
    def rank_deficient(self) -> bool:
        """True when the estimate is only the minimum-norm least-squares solution."""
        return self.rank < self.Ar_hat.shape[0]


def _checked_samples(times, samples) -> tuple[np.ndarray, np.ndarray]:
    times = as_increasing("observation.times", times)
    samples = as_matrix("observation.Xr", samples)
    n, columns = samples.shape
    if columns != times.size:
        raise InputError("observation.Xr", f"has {columns} samples (columns) but observation.times has "
                                           f"{times.size} entries")
    if columns - 1 < n:
        raise InputError("observation.Xr", f"N = {columns - 1} difference samples for n = {n} states; "
                                           f"Theorem 1 needs N ≥ n (at least {n + 1} observed states)")
    return times, samples


def gram_rank(head: np.ndarray, singular: np.ndarray | None = None) -> int:
    """The numerical rank of ``X X'`` for samples X (columns): the singular values of X above
    ``ε · max(X.shape) · σ_max``, NumPy's ``lstsq`` cut-off (``singular``: X's, when known)."""
    singular = np.linalg.svd(head, compute_uv=False) if singular is None else singular
    return int(np.sum(singular > singular[0] * max(head.shape) * np.finfo(float).eps))


def _gram_diagnostics(head: np.ndarray, samples: np.ndarray) -> tuple[int, float, np.ndarray, np.ndarray]:
    """Rank and condition of ``Xr Xr'`` (first N samples) and both pseudo-inverses of it."""
    singular = np.linalg.svd(head, compute_uv=False)
    rank = gram_rank(head, singular)
    condition = float((singular[0] / singular[-1]) ** 2) if singular[-1] > 0 else float("inf")
    return rank, condition, np.linalg.pinv(head @ head.T), np.linalg.pinv(samples @ samples.T)


def _least_squares(regressors: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``targets · regressors⁺`` by SVD: the minimum-norm least-squares solution.

    Mathematically ``Ξ X' (X X')⁺``; solving on X itself instead of the normal
    equations keeps the digits that forming ``X X'`` (condition squared) loses.
    """
    return np.linalg.lstsq(regressors.T, targets.T, rcond=None)[0].T


def _warn_if_rank_deficient(rank: int, n: int, condition: float) -> None:
    if rank < n:
        warnings.warn(f"observation.Xr: Xr Xr' has rank {rank} < n = {n} (condition {condition:.3g}); "
                      "the estimate is the minimum-norm least-squares solution and is not unique",
                      EstimationWarning, stacklevel=3)


def estimate_difference(times, samples) -> Estimate:
    """Forward-difference least-squares estimate of Ar (Theorem 1).

    Parameters
    ----------
    times : (N+1,) array_like
        Strictly increasing sample times t0 … tN (spacing may vary).
    samples : (n, N+1) array_like
        Observed reference states, one column per time.

    Returns
    -------
    Estimate
        ``Ar_hat = Ξr Xr' (Xr Xr')⁺`` with diagnostics.

    Notes
    -----
    ``ξk = (xr(t_{k+1}) − xr(t_k)) / (t_{k+1} − t_k)`` for k = 0 … N−1 and
    ``Xr = [xr(t0) … xr(t_{N−1})]``. The estimate minimises
    ``Σ‖ξk − Ar xr(tk)‖²``; it has an O(Δt) bias for exact samples of a
    linear ODE (see :func:`estimate_logm`). When ``Xr Xr'`` is singular the
    minimum-norm solution is returned and an :class:`EstimationWarning` says so.

    References
    ----------
    Theorem 1 of "Hybrid partial-data-driven H∞ robust tracking control for
    linear stochastic systems with discrete-time observation of the reference
    trajectory", Mathematics (2025).
    """
    times, samples = _checked_samples(times, samples)
    head = samples[:, :-1]
    slopes = np.diff(samples, axis=1) / np.diff(times)
    rank, condition, inv_n, inv_n1 = _gram_diagnostics(head, samples)
    _warn_if_rank_deficient(rank, samples.shape[0], condition)
    ar_hat = _least_squares(head, slopes)
    residual = float(np.linalg.norm(slopes - ar_hat @ head))
    return Estimate(ar_hat, "difference", rank, condition, residual, inv_n, inv_n1, samples.shape[1])


def estimate_logm(times, samples) -> Estimate:
    """Matrix-logarithm estimate of Ar, exact for noise-free equally spaced samples.

    Parameters
    ----------
    times : (N+1,) array_like
        Equally spaced, strictly increasing sample times.
    samples : (n, N+1) array_like
        Observed reference states, one column per time.

    Returns
    -------
    Estimate
        ``Ar_hat = logm(Φ̂) / Δt`` with ``Φ̂ = X₊ X₋' (X₋ X₋')⁻¹``.

    Raises
    ------
    InputError
        If the spacing is uneven, the samples do not span R^n, or Φ̂ has an
        eigenvalue on the closed negative real axis (no real principal
        logarithm exists: the samples are too sparse for the dynamics, or noisy).

    Notes
    -----
    For ``xr(t_{k+1}) = Φ xr(t_k)`` with ``Φ = expm(Ar Δt)`` the least-squares
    Φ̂ equals Φ, and the principal logarithm recovers Ar whenever the
    eigenvalues of ``Ar Δt`` have imaginary parts in (−π, π).
    """
    times, samples = _checked_samples(times, samples)
    steps = np.diff(times)
    step = float(steps.mean())
    if np.abs(steps - step).max() > TIME_TOLERANCE * step:
        raise InputError("observation.times", "the logm estimator needs equally spaced samples "
                                              f"(steps range from {steps.min():.6g} to {steps.max():.6g}); "
                                              "use the difference estimator")
    head, tail = samples[:, :-1], samples[:, 1:]
    n = samples.shape[0]
    rank, condition, inv_n, inv_n1 = _gram_diagnostics(head, samples)
    if rank < n:
        raise InputError("observation.Xr", f"Xr Xr' has rank {rank} < n = {n}; the logm estimator needs "
                                           "samples that span R^n")
    transition = one_step_transition(samples)
    eigenvalues = np.linalg.eigvals(transition)
    on_negative_axis = (eigenvalues.real <= 0) & (np.abs(eigenvalues.imag)
                                                  <= NUMERICS.negative_axis_rtol * np.maximum(1, np.abs(eigenvalues)))
    if np.any(on_negative_axis):
        bad = ", ".join(f"{value.real:.6g}" for value in eigenvalues[on_negative_axis])
        raise InputError("observation.Xr", f"the estimated transition matrix Φ̂ has eigenvalue(s) {bad} on the "
                                           "closed negative real axis, so it has no real principal logarithm; "
                                           "use the difference estimator or sample faster")
    logarithm = scipy.linalg.logm(transition)
    ar_hat = np.real(logarithm) / step
    residual = float(np.linalg.norm(tail - transition @ head))
    return Estimate(ar_hat, "logm", rank, condition, residual, inv_n, inv_n1, samples.shape[1])


def one_step_transition(samples) -> np.ndarray:
    """``Φ̂ = X₊ X₋' (X₋ X₋')⁺``: the least-squares map from each sample to the next (columns of ``samples``).

    For equally spaced samples of ``dxr/dt = Ar xr`` it is ``expm(Ar Δt)``; the change detector predicts
    each new sample with it.
    """
    samples = np.asarray(samples, dtype=float)
    return _least_squares(samples[:, :-1], samples[:, 1:])


def estimate(times, samples, method: str = "difference") -> Estimate:
    """Dispatch to :func:`estimate_difference` or :func:`estimate_logm` by name."""
    method = ESTIMATOR.check(method, "estimator")
    return estimate_difference(times, samples) if method == "difference" else estimate_logm(times, samples)
