"""Generalized Lyapunov equations ``A'X + XA + N'XN + Q = 0`` and mean-square stability."""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg
import scipy.sparse.linalg
from scipy.linalg.lapack import dtrsyl

from ..core.errors import InputError, NumericalError
from ..core.settings import NUMERICS

KRONECKER_LIMIT = NUMERICS.kronecker_limit
"""Largest size solved by one dense (packed) Kronecker solve; larger sizes iterate on Bartels–Stewart."""

MAX_SWEEPS = NUMERICS.max_sweeps
"""Fixed-point sweeps allowed; GMRES takes over as soon as the measured contraction needs more."""


class LyapunovFailure(NumericalError):
    """The operator ``X ↦ A'X + XA + N'XN`` is not stable (no mean-square stability)."""


@functools.lru_cache(maxsize=None)
def symmetric_packing(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row and column of each packed coordinate (the upper triangle, row by row), and its weight.

    A symmetric X of this size is the vector ``X[rows, columns]``; ``⟨X, Y⟩ = Σ weights·x·y``.
    """
    rows, columns = np.triu_indices(size)
    rows.flags.writeable = columns.flags.writeable = False
    weights = np.where(rows == columns, 1.0, 2.0)
    weights.flags.writeable = False
    return rows, columns, weights


def pack(X: np.ndarray) -> np.ndarray:
    """The packed coordinates of a symmetric matrix (see :func:`symmetric_packing`)."""
    rows, columns, _ = symmetric_packing(X.shape[0])
    return X[rows, columns]


def unpack(x: np.ndarray, size: int) -> np.ndarray:
    """The symmetric matrix with packed coordinates ``x``."""
    rows, columns, _ = symmetric_packing(size)
    X = np.empty((size, size))
    X[rows, columns] = x
    X[columns, rows] = x
    return X


def packed_operator(A: np.ndarray, N: np.ndarray, M: np.ndarray) -> np.ndarray:
    """The matrix of ``X ↦ A'X + XA + N'XM + M'XN`` on symmetric X, in packed coordinates.

    ``packed_operator(A, N, N / 2)`` is the generalized Lyapunov operator ``A'X + XA + N'XN``.
    Working on the m(m+1)/2 independent entries instead of all m² makes a dense solve eight
    times cheaper, and keeps the symmetry exact.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> A, N, X = rng.standard_normal((3, 3, 3))
    >>> X = X + X.T
    >>> image = packed_operator(A, N, N / 2) @ pack(X)
    >>> bool(np.allclose(unpack(image, 3), A.T @ X + X @ A + N.T @ X @ N))
    True
    """
    direct, swapped, off_diagonal = _packed_gathers(A.shape[0])
    a, n, m = A.ravel(), N.ravel(), M.ravel()

    def coefficients(ki, lj, j_is_l, i_is_k):  # of X[k, l] in entry (i, j) of A'X + XA + N'XM + M'XN
        return a[ki] * j_is_l + i_is_k * a[lj] + n[ki] * m[lj] + m[ki] * n[lj]

    # x_kl (k < l) stands for both X_kl and X_lk. The gathers are laid out input by output, so the matrix
    # comes out in Fortran order, as LAPACK takes it (and as every result so far was computed with)
    return (coefficients(*direct) + off_diagonal * coefficients(*swapped)).T


def _packed_gathers(size: int):
    """Flat indices and masks that read the packed operator's entries off A, N, M: entry (q, p) couples the
    packed input X[k, l] (direct) and X[l, k] (swapped), (k, l) = q, to the output (i, j) = p.

    Gathering just these entries does a quarter of the work of the m² × m² Kronecker sums and none of their
    per-call overhead (on the 6 × 6 augmented systems of example 2, five times faster). Small sizes, the
    ones called in loops, are kept."""
    return _cached_gathers(size) if size <= KRONECKER_LIMIT else _build_gathers(size)


def _build_gathers(size: int):
    rows, columns, _ = symmetric_packing(size)
    i, j = rows[None, :], columns[None, :]  # outputs along the second axis, inputs along the first
    parts = []
    for k, l in ((rows[:, None], columns[:, None]), (columns[:, None], rows[:, None])):
        parts.append((k * size + i, l * size + j, (j == l).astype(float), (i == k).astype(float)))
    return parts[0], parts[1], (rows != columns)[:, None].astype(float)


_cached_gathers = functools.lru_cache(maxsize=None)(_build_gathers)


def _solve_kronecker(A: np.ndarray, N: np.ndarray, Q: np.ndarray) -> np.ndarray:
    try:
        solution = np.linalg.solve(packed_operator(A, N, N / 2), -pack(Q))
    except np.linalg.LinAlgError:
        raise LyapunovFailure("the generalized Lyapunov operator is singular") from None
    return unpack(solution, A.shape[0])


class LyapunovOperator:
    """``X ↦ A'X + XA + N'XN`` on one real Schur form ``A = U T U'`` (the ``"schur"`` method of
    :func:`solve_generalized_lyapunov`), for any number of right-hand sides.

    ``hurwitz=False`` accepts an A that is not Hurwitz: the equation then still has its unique solution as long
    as no two eigenvalues of A add up to 0 (Newton's method on a fold crosses the stability boundary).

    Raises
    ------
    LyapunovFailure
        If A is not Hurwitz (unless ``hurwitz=False``).
    """

    def __init__(self, A: np.ndarray, N: np.ndarray, *, hurwitz: bool = True):
        self.T, self.U = scipy.linalg.schur(np.asarray(A, dtype=float), output="real")
        # LAPACK standardises 2x2 Schur blocks to equal diagonals, so diag(T) holds every real part
        if hurwitz and np.diag(self.T).max() >= 0:
            raise LyapunovFailure("A is not Hurwitz")
        self.Ns = self.U.T @ np.asarray(N, dtype=float) @ self.U
        self.size = self.T.shape[0]

    def shift(self, sigma: float) -> None:
        """Make this the operator of A − σI: its Schur form is T − σI on the same U."""
        self.T = self.T - sigma * np.eye(self.size)

    def inverse_lyapunov(self, C: np.ndarray) -> np.ndarray:
        """Y with T'Y + YT = C (Schur coordinates)."""
        Y, scale, info = dtrsyl(self.T, self.T, C, trana="T", tranb="N", isgn=1)
        if info < 0:
            raise LyapunovFailure(f"LAPACK dtrsyl failed (info={info})")
        return Y / scale

    def preconditioned(self, X: np.ndarray) -> np.ndarray:
        """``X + L⁻¹(Ns'XNs)`` (Schur coordinates): the operator divided by its drift part."""
        return X + self.inverse_lyapunov(self.Ns.T @ X @ self.Ns)

    def solve(self, Q, *, tol: float = NUMERICS.lyapunov_rtol, max_iterations: int = NUMERICS.gmres_cycles):
        """The symmetric X with ``A'X + XA + N'XN + Q = 0``.

        Sweeps ``X ← lyap(A, Q + N'XN)``; they contract exactly when (A, N) is mean-square stable (A Hurwitz).
        Near the stability boundary the contraction is slow, and GMRES on the same preconditioned operator takes
        over once the measured contraction rate says the sweeps would need more than MAX_SWEEPS.

        Raises
        ------
        LyapunovFailure
            If the sweeps and GMRES find no solution.
        """
        U = self.U
        Qs = U.T @ np.asarray(Q, dtype=float) @ U
        X = self.inverse_lyapunov(-Qs)
        previous = None
        for _ in range(MAX_SWEEPS):
            Y = self.inverse_lyapunov(-(Qs + self.Ns.T @ X @ self.Ns))
            step = float(np.abs(Y - X).max())
            X = Y
            goal = tol * max(1.0, float(np.abs(X).max()))
            if step <= goal:
                return _symmetric(U @ X @ U.T)
            if not np.isfinite(step):
                break
            if previous is not None:
                ratio = step / previous
                if ratio >= 1 or np.log(goal / step) / np.log(ratio) > MAX_SWEEPS:
                    break
            previous = step
        solution, info = self._gmres(-Qs, X, tol, max_iterations)  # (I + G) X = −L⁻¹(Q), G(X) = L⁻¹(N'XN)
        if info != 0:
            raise LyapunovFailure(f"GMRES did not converge (info={info}): the operator is (nearly) singular")
        return _symmetric(U @ solution @ U.T)

    def approximate(self, Q, *, tol: float, max_iterations: int) -> np.ndarray:
        """X with ``|A'X + XA + N'XN + Q| ≤ tol |Q|`` (in packed coordinates), or GMRES's last iterate when the
        budget runs out first: near a singular operator the attainable accuracy is far above the rounding, and a
        caller that only needs the sign of the residual checks it itself. GMRES runs on ``Y ↦ Y + N'L⁻¹(Y)N``,
        preconditioned from the right, so its residual is the equation's own, and on symmetric matrices only
        (where the operator may be nearly singular on an antisymmetric direction as well); X = L⁻¹(Y)."""
        U, size = self.U, self.size
        Qs = U.T @ np.asarray(Q, dtype=float) @ U
        count = size * (size + 1) // 2
        operator = scipy.sparse.linalg.LinearOperator(
            (count, count), dtype=float,
            matvec=lambda v: v + pack(self.Ns.T @ self.inverse_lyapunov(unpack(v, size)) @ self.Ns))
        solution, _ = scipy.sparse.linalg.gmres(operator, -pack(Qs), x0=-pack(Qs), rtol=tol, atol=0.0,
                                                restart=min(count, NUMERICS.gmres_restart), maxiter=max_iterations)
        return _symmetric(U @ self.inverse_lyapunov(unpack(solution, size)) @ U.T)

    def _gmres(self, C: np.ndarray, start: np.ndarray, tol: float, max_iterations: int):
        size = self.size
        operator = scipy.sparse.linalg.LinearOperator(
            (size * size, size * size), dtype=float,
            matvec=lambda v: self.preconditioned(v.reshape(size, size)).ravel())
        solution, info = scipy.sparse.linalg.gmres(operator, self.inverse_lyapunov(C).ravel(), x0=start.ravel(),
                                                   rtol=tol, atol=0.0,
                                                   restart=min(size * size, NUMERICS.gmres_restart),
                                                   maxiter=max_iterations)
        return solution.reshape(size, size), info


def _symmetric(X: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(X)):
        raise LyapunovFailure("the solution is not finite")
    return (X + X.T) / 2


def solve_generalized_lyapunov(A, N, Q, *, method: str = "auto", tol: float = NUMERICS.lyapunov_rtol,
                               max_iterations: int = NUMERICS.gmres_cycles) -> np.ndarray:
    """Solve ``A'X + XA + N'XN + Q = 0`` for symmetric X.

    Parameters
    ----------
    A, N : (m, m) ndarray
        Drift and diffusion matrices of ``dz = A z dt + N z dW``.
    Q : (m, m) ndarray
        Symmetric right-hand side.
    method : {"auto", "kronecker", "schur"}
        ``"kronecker"`` solves the m²-dimensional linear system directly;
        ``"schur"`` iterates ``X ← lyap(A, Q + N'XN)`` on one real Schur form
        of A (Bartels–Stewart, O(m³) per sweep), switching to GMRES on the
        same preconditioned operator when the sweeps contract slowly.
        ``"auto"`` picks Kronecker up to m = :data:`KRONECKER_LIMIT`.

    Returns
    -------
    X : (m, m) ndarray

    Raises
    ------
    LyapunovFailure
        If the equation has no solution the method can find (the Schur
        route needs A Hurwitz, a necessary condition for mean-square stability).

    Notes
    -----
    The sweep contracts at the rate of the spectral radius of ``L_A⁻¹ Π``
    (``L_A(X) = A'X + XA``, ``Π(X) = N'XN``), which is < 1 exactly when the
    pair is mean-square stable; for the small diffusion terms of the paper's
    examples it is about 10⁻², so GMRES is needed only near the boundary.
    """
    A, N, Q = (np.asarray(M, dtype=float) for M in (A, N, Q))
    if method == "auto":
        method = "kronecker" if A.shape[0] <= KRONECKER_LIMIT else "schur"
    if method == "kronecker":
        return _symmetric(_solve_kronecker(A, N, Q))
    if method == "schur":
        return LyapunovOperator(A, N).solve(Q, tol=tol, max_iterations=max_iterations)
    raise InputError("method", f"unknown method {method!r}; choose auto, kronecker or schur")


def mean_square_stable(A, N) -> bool:
    """True when ``dz = A z dt + N z dW`` is mean-square (exponentially) stable.

    Notes
    -----
    The pair is mean-square stable iff the solution X of
    ``A'X + XA + N'XN = −I`` exists and is positive definite: then ``z'Xz``
    is a strict stochastic Lyapunov function, and conversely.
    """
    A = np.asarray(A, dtype=float)
    try:
        X = solve_generalized_lyapunov(A, N, np.eye(A.shape[0]))
    except LyapunovFailure:
        return False
    return bool(np.linalg.eigvalsh(X).min() > 0)
