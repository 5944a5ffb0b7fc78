"""The Riccati route: solve ``H(P) = −εI`` by Newton's method, with no SDP solver.

Works on any :class:`~fmu_hinf.core.systems.DissipationInequality`: the game
Riccati equation of Theorem 2 (a control player and a disturbance player) and
the bounded-real equation of Theorem 3 for a fixed gain (disturbance only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..core.errors import NumericalError
from ..core.options import DEFAULT_MARGIN
from ..core.systems import DissipationInequality
from .lyapunov import LyapunovFailure, mean_square_stable, solve_generalized_lyapunov

BISECTION_STEPS = 12
"""Newton steps allowed to a warm-started trial inside the ρ bisection."""


COVARIANCE_KRONECKER_LIMIT = 32
"""Largest size for which :func:`boundary_covariance` uses the dense Kronecker solve."""


class RiccatiFailure(NumericalError):
    """Newton's method found no stabilising solution (normally: ρ is infeasible)."""


@dataclass(frozen=True)
class RiccatiSolution:
    """A stabilising solution of ``H(P) + εI = 0``.

    Attributes
    ----------
    P : ndarray
    rho : float
    margin : float
        The absolute ε that was subtracted: ``H(P) = −εI`` up to ``residual``.
    iterations : int
        Newton steps taken.
    residual : float
        ``max |H(P) + εI|`` relative to the data scale at exit.
    """

    P: np.ndarray
    rho: float
    margin: float
    iterations: int
    residual: float


def _absolute_margin(inequality: DissipationInequality, margin: float) -> float:
    return margin * max(float(np.linalg.norm(inequality.Q, 2)), np.finfo(float).tiny)


def stochastic_lq_solution(inequality: DissipationInequality, *, margin: float = DEFAULT_MARGIN,
                           tol: float = 1e-13, max_iterations: int = 500) -> np.ndarray:
    """The disturbance-free (ρ = ∞) solution: a mean-square stabilising starting point.

    Solves ``A'P + PA + A1'PA1 + Q + εI − PBR⁻¹B'P = 0`` by the monotone
    iteration ``P_{k+1} = care(A, B, Q + εI + A1'P_kA1, R)`` from ``P_0 = 0``;
    ``−R⁻¹B'P`` is then a mean-square stabilising gain. Without a control
    player it returns 0 after checking that (A, A1) is mean-square stable.
    """
    size = inequality.size
    if not inequality.has_control:
        if not mean_square_stable(inequality.A, inequality.A1):
            raise RiccatiFailure("the closed loop is not mean-square stable")
        return np.zeros((size, size))
    Q = inequality.Q + _absolute_margin(inequality, margin) * np.eye(size)
    P = np.zeros((size, size))
    for _ in range(max_iterations):
        try:
            update = scipy.linalg.solve_continuous_are(inequality.A, inequality.B,
                                                       Q + inequality.A1.T @ P @ inequality.A1, inequality.R)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise RiccatiFailure(f"the system is not stabilisable by state feedback ({exc})") from None
        change = float(np.abs(update - P).max())
        P = (update + update.T) / 2
        if change <= tol * max(1.0, float(np.abs(P).max())):
            return P
        if not np.isfinite(change) or change > 1e12:
            break
    raise RiccatiFailure("the system is not mean-square stabilisable by state feedback")


def default_start(inequality: DissipationInequality, *, margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """The P of a mean-square stabilising policy to start Newton's method from.

    K = 0 when the open loop is mean-square stable (then P0 = 0; no Riccati
    solve needed — it costs seconds at n = 50), otherwise the
    disturbance-free solution of :func:`stochastic_lq_solution`.
    """
    if mean_square_stable(inequality.A, inequality.A1):
        return np.zeros((inequality.size, inequality.size))
    return stochastic_lq_solution(inequality, margin=margin)


def solve_riccati(inequality: DissipationInequality, rho: float, *, P0: np.ndarray | None = None,
                  margin: float = DEFAULT_MARGIN, tol: float = 1e-11, max_iterations: int = 60) -> RiccatiSolution:
    """Newton's method (policy iteration) for the stabilising solution of ``H(P) + εI = 0``.

    Parameters
    ----------
    inequality : DissipationInequality
    rho : float
        Attenuation level.
    P0 : ndarray, optional
        Starting point; by default :func:`default_start` (a mean-square
        stabilising policy), retried from the disturbance-free solution if
        that fails. A solution at a larger ρ is an excellent warm start.
    margin : float
        ε relative to ‖Q‖₂, so that the returned P satisfies ``H(P) < 0`` strictly.
    tol : float
        Stop when ``max |H(P) + εI| ≤ tol · scale``.

    Returns
    -------
    RiccatiSolution

    Raises
    ------
    RiccatiFailure
        When ``M(P)`` loses definiteness, the Lyapunov step has no solution,
        the residual diverges, or the limit is not stabilising or not ≥ 0 — in
        practice, when ρ is below the smallest feasible level.

    Notes
    -----
    At ``P_k`` take the saddle-point policies ``K_k = −R⁻¹B'P_k`` and
    ``L_k = M(P_k)⁻¹S(P_k)'`` and solve the generalized Lyapunov equation
    ``Ac'P + PAc + A1c'PA1c + Q + εI + K_k'RK_k − ρ²L_k'L_k = 0`` with
    ``Ac = A + BK_k + B1L_k``, ``A1c = A1 + B2L_k`` for ``P_{k+1}``. Because
    the policies are stationary points of the Hamiltonian, this is exactly
    Newton's method on ``H(P) + εI = 0`` (quadratic convergence). Without a
    control player ``H`` is convex in P and the iterates increase
    monotonically from ``P_0 = 0`` to the minimal solution.

    References
    ----------
    T. Damm, *Rational Matrix Equations in Stochastic Control*, Springer (2004).
    D. Kleinman, "On an iterative technique for Riccati equation
    computations", IEEE TAC 13 (1968).
    """
    if P0 is None:
        start = default_start(inequality, margin=margin)
        try:
            return _newton(inequality, rho, start, margin, tol, max_iterations)
        except RiccatiFailure:
            if not np.any(start) and inequality.has_control:  # K = 0 was the start: retry from the LQ gain
                return _newton(inequality, rho, stochastic_lq_solution(inequality, margin=margin), margin, tol,
                               max_iterations)
            raise
    return _newton(inequality, rho, np.asarray(P0, dtype=float), margin, tol, max_iterations)


def _newton(inequality: DissipationInequality, rho: float, P: np.ndarray, margin: float, tol: float,
            max_iterations: int) -> RiccatiSolution:
    epsilon = _absolute_margin(inequality, margin)
    size = inequality.size
    identity = np.eye(size)
    residual = np.inf
    rising = 0
    for iteration in range(1, max_iterations + 1):
        M = inequality.M(P, rho)
        if np.linalg.eigvalsh(M).min() <= 0:
            raise RiccatiFailure(f"M(P) = ρ²I − B2'PB2 lost positive definiteness at ρ = {rho:.6g}")
        K = inequality.control_gain(P)
        L = np.linalg.solve(M, inequality.S(P).T)
        A_closed = inequality.A + inequality.B @ K + inequality.B1 @ L
        A1_closed = inequality.A1 + inequality.B2 @ L
        Q_closed = inequality.Q + epsilon * identity + K.T @ inequality.R @ K - rho ** 2 * L.T @ L
        try:
            P = solve_generalized_lyapunov(A_closed, A1_closed, Q_closed)
        except LyapunovFailure as exc:
            raise RiccatiFailure(f"Newton step failed at ρ = {rho:.6g}: {exc}") from None
        try:
            terms = inequality.terms(P, rho)
        except np.linalg.LinAlgError:
            raise RiccatiFailure(f"M(P) became singular at ρ = {rho:.6g}") from None
        scale = max(float(np.abs(term).max()) for term in terms) + epsilon
        new_residual = float(np.abs(sum(terms) + epsilon * identity).max()) / scale
        if not np.isfinite(new_residual) or scale > 1e12:
            raise RiccatiFailure(f"Newton iterates diverge at ρ = {rho:.6g}")
        rising = rising + 1 if new_residual >= residual else 0
        residual = new_residual
        if residual <= tol:
            break
        if rising >= 4:
            raise RiccatiFailure(f"Newton's method does not converge at ρ = {rho:.6g}")
    else:
        raise RiccatiFailure(f"no convergence in {max_iterations} Newton steps at ρ = {rho:.6g}")
    P = (P + P.T) / 2
    if np.linalg.eigvalsh(inequality.M(P, rho)).min() <= 0 or np.linalg.eigvalsh(P).min() < -tol * scale:
        raise RiccatiFailure(f"the Riccati solution at ρ = {rho:.6g} is not admissible")
    if not mean_square_stable(*inequality.closed_loop(P, rho)):
        raise RiccatiFailure(f"the Riccati solution at ρ = {rho:.6g} is not stabilising")
    return RiccatiSolution(P, float(rho), epsilon, iteration, residual)


def min_rho_riccati(inequality: DissipationInequality, rho_start: float, *, rtol: float = 1e-7,
                    margin: float = DEFAULT_MARGIN, low_guess: float | None = None) -> tuple[float, RiccatiSolution]:
    """Smallest ρ with a stabilising solution, by bisection on Newton's method.

    Parameters
    ----------
    inequality : DissipationInequality
    rho_start : float
        A first guess; doubled until feasible if it is not.
    rtol : float
        Relative width of the final bracket.
    low_guess : float, optional
        A level believed infeasible; tried first to narrow the bracket (useful
        when the answer is known to be close, as in a search over gains).

    Returns
    -------
    rho_min : float
        The upper end of the final bracket (feasible).
    solution : RiccatiSolution
        The solution there (a marginal certificate: it sits on the boundary).

    Notes
    -----
    Each trial starts from the solution at the smallest feasible ρ found so
    far and is given few Newton steps: the stabilising solution is continuous
    in ρ, so a feasible trial converges quadratically from there. Because that
    solution also decreases in ρ, every feasible P gives the lower bound
    ``ρ* ≥ sqrt(λmax(B2'PB2))`` (M(P) must stay positive definite below).
    """
    high, best = float(rho_start), None
    for _ in range(60):
        try:
            best = solve_riccati(inequality, high, margin=margin)
            break
        except RiccatiFailure:
            high *= 2
    if best is None:
        raise RiccatiFailure(f"no feasible ρ found up to {high:.3g}")

    def lower_bound(P: np.ndarray) -> float:
        return float(np.sqrt(max(np.linalg.eigvalsh(inequality.B2.T @ P @ inequality.B2).max(), 0.0)))

    low = lower_bound(best.P)
    if low_guess is not None and low < low_guess < high:
        try:
            best = solve_riccati(inequality, low_guess, P0=best.P, margin=margin, max_iterations=BISECTION_STEPS)
            high = low_guess
        except RiccatiFailure:
            low = low_guess
    while high - low > rtol * high and high > 1e-12 * rho_start:
        middle = (low + high) / 2
        try:
            best = solve_riccati(inequality, middle, P0=best.P, margin=margin, max_iterations=BISECTION_STEPS)
            high = middle
            low = max(low, lower_bound(best.P))
        except RiccatiFailure:
            low = middle
    return high, best


def boundary_covariance(inequality: DissipationInequality, solution: RiccatiSolution,
                        iterations: int = 8) -> np.ndarray:
    """The worst-case covariance S ≥ 0 at a solution close to the smallest ρ.

    At ρ* the stabilising branch ends in a fold: the closed-loop operator
    ``X ↦ Ac'X + XAc + A1c'XA1c`` (worst-case policies) becomes singular. Its
    left null vector S (trace 1) is found by inverse iteration on the adjoint
    ``S ↦ Ac S + S Ac' + A1c S A1c'``. S is what the LMI dual would give, and
    it turns the implicit-function theorem into the gradient of ρ* (see
    :mod:`fmu_hinf.synthesis.error_feedback`).
    """
    A_closed, A1_closed = inequality.closed_loop(solution.P, solution.rho)
    # a direct solve copes with the near-singular operator that inverse iteration is about
    method = "kronecker" if inequality.size <= COVARIANCE_KRONECKER_LIMIT else "schur"
    S = np.eye(inequality.size) / inequality.size
    for _ in range(iterations):
        try:
            S = solve_generalized_lyapunov(A_closed.T, A1_closed.T, S, method=method)
        except LyapunovFailure as exc:
            raise RiccatiFailure(f"the boundary covariance is not computable ({exc})") from None
        S = S / np.trace(S)
    return (S + S.T) / 2
