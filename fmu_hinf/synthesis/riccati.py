"""The Riccati route: solve ``H(P) = −εI`` by Newton's method, with no SDP solver.

Works on any :class:`~fmu_hinf.core.systems.DissipationInequality`: the game
Riccati equation of Theorem 2 (a control player and a disturbance player) and
the bounded-real equation of Theorem 3 for a fixed gain (disturbance only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse.linalg

from ..core.errors import InputError, NumericalError
from ..core.options import DEFAULT_MARGIN
from ..core.settings import NUMERICS
from ..core.systems import DissipationInequality
from .lyapunov import (LyapunovFailure, LyapunovOperator, mean_square_stable, pack, packed_operator,
                       solve_generalized_lyapunov, symmetric_packing, unpack)

BISECTION_STEPS = NUMERICS.bisection_steps
"""Newton steps allowed to a warm-started trial inside the ρ bisection."""


COVARIANCE_KRONECKER_LIMIT = NUMERICS.covariance_kronecker_limit
"""Largest size for which :func:`boundary_covariance` uses the dense Kronecker solve."""

FOLD_LIMIT = NUMERICS.fold_limit
"""Largest size for which :func:`find_fold` solves Newton's steps on the fold with their dense Jacobian (m(m+1) + 1
rows); larger sizes solve them on the closed-loop operator (four generalized Lyapunov solves a step)."""

FOLD_STEPS = NUMERICS.fold_steps
"""Newton steps allowed on the fold."""

FOLD_START_RTOL = NUMERICS.fold_start_rtol
"""Relative width of the bisection bracket that starts Newton's method on the fold."""

FOLD_BISECTION_RTOL = NUMERICS.fold_bisection_rtol
"""Relative width of the bisection bracket where Newton's method on the fold fails."""

FOLD_SHIFT = NUMERICS.fold_shift
"""Relative shift δ of the closed-loop operator J: a fold is the stabilising one when J − δ is stable."""

FOLD_APPROACH_RTOL = NUMERICS.fold_approach_rtol
"""Above :data:`FOLD_LIMIT`: Newton's method on the fold starts once the branch's model puts the fold this close."""

FOLD_APPROACH_STEPS = NUMERICS.fold_approach_steps
"""Above :data:`FOLD_LIMIT`: Riccati solves allowed to follow the branch towards the fold."""

FOLD_APPROACH_ROUNDS = NUMERICS.fold_approach_rounds
"""Above :data:`FOLD_LIMIT`: starts for Newton's method, each ten times closer to the fold, before the bisection."""

FOLD_OPERATOR_RTOL = NUMERICS.fold_operator_rtol
"""Above :data:`FOLD_LIMIT`: Newton's method on the fold stops at a step this small (relative)."""

FOLD_GMRES_RTOL, FOLD_GMRES_CYCLES = NUMERICS.fold_gmres_rtol, NUMERICS.fold_gmres_cycles
"""Above :data:`FOLD_LIMIT`: GMRES on a Newton step's extended system, its relative residual and restart cycles."""

FOLD_PRECONDITIONER_GAP = NUMERICS.fold_preconditioner_gap
"""Above :data:`FOLD_LIMIT`: the preconditioning drift's eigenvalues stay this far (relative) left of 0."""

FOLD_TEST_RTOL = NUMERICS.fold_test_rtol
"""Above :data:`FOLD_LIMIT`: the relative residual the solves of the fold's test aim at."""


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
                           tol: float = NUMERICS.lyapunov_rtol, max_iterations: int = NUMERICS.lq_iterations) -> np.ndarray:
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
        if not np.isfinite(change) or change > NUMERICS.newton_divergence:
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
                  margin: float = DEFAULT_MARGIN, tol: float = NUMERICS.newton_rtol,
                  max_iterations: int = NUMERICS.newton_steps) -> RiccatiSolution:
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
        if not np.isfinite(new_residual) or scale > NUMERICS.newton_divergence:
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


def _first_feasible(inequality: DissipationInequality, rho_start: float,
                    margin: float) -> tuple[float, RiccatiSolution]:
    """The first of ρ_start, 2ρ_start, 4ρ_start, … with a stabilising solution, and the solution there."""
    high = float(rho_start)
    for _ in range(NUMERICS.feasible_doublings):
        try:
            return high, solve_riccati(inequality, high, margin=margin)
        except RiccatiFailure:
            high *= 2
    raise RiccatiFailure(f"no feasible ρ found up to {high:.3g}")


def min_rho_riccati(inequality: DissipationInequality, rho_start: float, *, rtol: float = NUMERICS.min_rho_rtol,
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
    high, best = _first_feasible(inequality, rho_start, margin)

    def lower_bound(P: np.ndarray) -> float:
        return float(np.sqrt(max(np.linalg.eigvalsh(inequality.B2.T @ P @ inequality.B2).max(), 0.0)))

    low = lower_bound(best.P)
    if low_guess is not None and low < low_guess < high:
        try:
            best = solve_riccati(inequality, low_guess, P0=best.P, margin=margin, max_iterations=BISECTION_STEPS)
            high = low_guess
        except RiccatiFailure:
            low = low_guess
    while high - low > rtol * high and high > NUMERICS.min_rho_floor * rho_start:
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


@dataclass(frozen=True)
class Fold:
    """The end of the stabilising branch of a bounded-real Riccati equation: ρ* and what the gradient of ρ* needs.

    Attributes
    ----------
    rho : float
        The smallest ρ with a stabilising solution.
    P : ndarray
        The solution there.
    S : ndarray
        Left null vector of the closed-loop operator ``X ↦ Ac'X + XAc + A1c'XA1c`` (trace 1): the
        worst-case covariance.
    phi : ndarray or None
        Its right null vector, the direction in which the branch turns (None after bisection).
    L : ndarray
        The worst-case disturbance gain ``M(P)⁻¹S(P)'``.
    epsilon : float
        The absolute margin in ``H(P) = −εI``.
    newton_steps : int
        Steps of Newton's method on the fold (0: found by bisection).
    """

    rho: float
    P: np.ndarray
    S: np.ndarray
    phi: np.ndarray | None
    L: np.ndarray
    epsilon: float
    newton_steps: int


def find_fold(inequality: DissipationInequality, rho_start: float, *, margin: float = DEFAULT_MARGIN,
              warm: Fold | None = None) -> Fold:
    """The smallest ρ of a bounded-real Riccati equation, to machine precision, with its worst-case covariance.

    Parameters
    ----------
    inequality : DissipationInequality
        Without a control player (Theorem 3 for a fixed gain, the bounded-real lemma).
    rho_start : float
        A first guess of ρ*, as for :func:`min_rho_riccati`.
    margin : float
        ε relative to ‖Q‖₂.
    warm : Fold, optional
        The fold of a nearby inequality (the previous gain of a search): Newton's method starts there.

    Returns
    -------
    Fold

    Raises
    ------
    RiccatiFailure
        When no ρ has a stabilising solution (the closed loop is not mean-square stable).

    Notes
    -----
    At ρ* the stabilising solution P(ρ) ends in a fold: ``F(P, γ) = H(P) + εI = 0`` (γ = ρ²) with
    ``J = D_P F`` singular. Moore and Spence's extended system

    ``F(P, γ) = 0,  J(P, γ) φ = 0,  ⟨φ0, φ⟩ = 1``

    is regular there, so Newton's method on (P, γ, φ) converges quadratically to ρ* itself; a bisection
    would need some fifty Riccati solves for the same digits. Its Jacobian has the blocks
    ``D_γF = −L'L``, ``D_P(Jφ)[X] = E'X + XE + F'XA1c + A1c'XF`` with ``E = B1Lφ``, ``F = B2Lφ``,
    ``Lφ = M⁻¹(B1'φ + B2'φA1c)``, and ``D_γ(Jφ) = −(Lφ'L + L'Lφ)``. The start is a coarse bisection
    (or ``warm``). The end point is accepted only if M(P) > 0 and every other eigenvalue of J lies in the
    open left half-plane — the fold of the *stabilising* branch, not of another one; otherwise a fine bisection
    decides.

    Above :data:`FOLD_LIMIT` the Jacobian (m(m+1) + 1 rows) is never formed: each step runs GMRES on the
    extended system, preconditioned by the drift part of J on one Schur form (:func:`_fold_newton_operator`),
    and the cold start follows the stabilising branch with its exact derivatives instead of bisecting
    (:func:`_approach_fold`).

    References
    ----------
    G. Moore and A. Spence, "The calculation of turning points of nonlinear equations", SIAM J. Numer.
    Anal. 17 (1980).

    Examples
    --------
    The scalar bounded-real equation ``2aP + q + P²b²/ρ²`` (no diffusion) has its fold at
    ``ρ* = b·sqrt(q)/|a|``:

    >>> import numpy as np
    >>> from fmu_hinf.core.systems import DissipationInequality
    >>> a, b, q = -2.0, 0.5, 3.0
    >>> h = DissipationInequality(np.array([[a]]), np.zeros((1, 1)), np.array([[b]]), np.zeros((1, 1)),
    ...                           np.array([[q]]), np.zeros((1, 0)), np.zeros((0, 0)))
    >>> fold = find_fold(h, 1.0, margin=0.0)
    >>> bool(abs(fold.rho - b * np.sqrt(q) / abs(a)) < 1e-15), fold.newton_steps > 0
    (True, True)
    """
    if inequality.has_control:
        raise InputError("inequality", "find_fold needs a bounded-real inequality (no control player)")
    epsilon = _absolute_margin(inequality, margin)
    dense = inequality.size <= FOLD_LIMIT
    newton = _fold_newton if dense else _fold_newton_operator
    if warm is not None and warm.phi is not None:
        fold = newton(inequality, epsilon, warm.P, warm.rho ** 2, warm.phi)
        if fold is not None:
            return fold
        rho_start = warm.rho * 1.01
    if dense:
        rho, solution = min_rho_riccati(inequality, rho_start, rtol=FOLD_START_RTOL, margin=margin)
        starts = [(solution.P, rho ** 2, _null_direction(inequality, solution.P, rho ** 2))]
    else:
        starts = _approach_fold(inequality, rho_start, margin)
    for start in starts:
        fold = newton(inequality, epsilon, *start)
        if fold is not None:
            return fold
    rho, solution = min_rho_riccati(inequality, rho_start, rtol=FOLD_BISECTION_RTOL, margin=margin)
    return Fold(rho, solution.P, boundary_covariance(inequality, solution), None,
                inequality.disturbance_gain(solution.P, rho), epsilon, 0)


def _closed_loop(h: DissipationInequality, P: np.ndarray, gamma: float):
    M = gamma * np.eye(h.B2.shape[1]) - h.B2.T @ P @ h.B2
    L = np.linalg.solve(M, h.S(P).T)
    return M, L, h.A + h.B1 @ L, h.A1 + h.B2 @ L


def _fold_parts(h: DissipationInequality, epsilon: float, P: np.ndarray, gamma: float, phi: np.ndarray):
    """What a Newton step on the fold needs at (P, γ, φ): M, L, Ac, A1c, the residual ``F = H(P) + εI`` and
    ``Lφ = M⁻¹(B1'φ + B2'φA1c)``, the change of the worst-case gain along φ."""
    M, L, A_closed, A1_closed = _closed_loop(h, P, gamma)
    F = h.A.T @ P + P @ h.A + h.A1.T @ P @ h.A1 + h.Q + epsilon * np.eye(h.size) + h.S(P) @ L
    return M, L, A_closed, A1_closed, F, np.linalg.solve(M, (phi @ h.B1 + A1_closed.T @ phi @ h.B2).T)


def _null_direction(h: DissipationInequality, P: np.ndarray, gamma: float,
                    sweeps: int = NUMERICS.null_direction_sweeps) -> np.ndarray:
    """The eigenvector of the closed-loop operator nearest 0, by inverse iteration from I.

    Near the fold the rightmost eigenvalue is O(sqrt(ρ − ρ*)) and the others are O(1), so a few sweeps
    give a start well inside the basin of Newton's method.
    """
    _, _, A_closed, A1_closed = _closed_loop(h, P, gamma)
    factors = scipy.linalg.lu_factor(packed_operator(A_closed, A1_closed, A1_closed / 2))
    x = pack(np.eye(h.size))
    for _ in range(sweeps):
        x = scipy.linalg.lu_solve(factors, x)
        x /= np.abs(x).max()
    return unpack(x, h.size)


def _fold_newton(h: DissipationInequality, epsilon: float, P: np.ndarray, gamma: float,
                 phi: np.ndarray) -> Fold | None:
    """Newton's method on the Moore–Spence system from (P, γ, φ); None unless it ends on the stabilising fold."""
    size = h.size
    _, _, weights = symmetric_packing(size)
    count = weights.size
    x_phi = pack(phi)
    normal = weights * x_phi / (weights * x_phi @ x_phi)     # ⟨φ0, φ⟩ / ⟨φ0, φ0⟩ = 1
    jacobian = np.zeros((2 * count + 1, 2 * count + 1))
    with np.errstate(all="ignore"):
        try:
            for step in range(1, FOLD_STEPS + 1):
                M, L, A_closed, A1_closed, F, L_phi = _fold_parts(h, epsilon, P, gamma, phi)
                J = packed_operator(A_closed, A1_closed, A1_closed / 2)
                jacobian[:count, :count] = J
                jacobian[:count, count] = -pack(L.T @ L)
                jacobian[count:2 * count, :count] = packed_operator(h.B1 @ L_phi, h.B2 @ L_phi, A1_closed)
                jacobian[count:2 * count, count] = -pack(L_phi.T @ L + L.T @ L_phi)
                jacobian[count:2 * count, count + 1:] = J
                jacobian[2 * count, count + 1:] = normal
                residual = np.concatenate([pack(F), J @ x_phi, [normal @ x_phi - 1]])
                change = np.linalg.solve(jacobian, -residual)
                if not np.all(np.isfinite(change)):
                    return None
                P = P + unpack(change[:count], size)
                gamma += change[count]
                x_phi = x_phi + change[count + 1:]
                phi = unpack(x_phi, size)
                if (abs(change[count]) <= NUMERICS.fold_newton_gamma_rtol * abs(gamma)
                        and np.abs(change[:count]).max() <= NUMERICS.fold_newton_rtol * max(1.0, np.abs(P).max())):
                    break
            else:
                return None
        except np.linalg.LinAlgError:
            return None
    return _accept_fold(h, epsilon, P, gamma, phi, step)


def _accept_fold(h: DissipationInequality, epsilon: float, P: np.ndarray, gamma: float, phi: np.ndarray,
                 steps: int) -> Fold | None:
    """The fold at (P, γ) if it ends the stabilising branch, with its left null vector; None otherwise."""
    if not (np.isfinite(gamma) and gamma > 0 and np.all(np.isfinite(P))):
        return None
    size = h.size
    _, _, weights = symmetric_packing(size)
    M, L, A_closed, A1_closed = _closed_loop(h, P, gamma)
    J = packed_operator(A_closed, A1_closed, A1_closed / 2)
    # the operator is resolvent-positive: its rightmost eigenvalue is below δ exactly when J − δ maps some
    # X > 0 to −I; the null vector φ puts 0 in the spectrum, so 0 is the rightmost eigenvalue
    shifted = J - FOLD_SHIFT * np.abs(J).max() * np.eye(weights.size)
    try:
        np.linalg.cholesky(M)
        factors = scipy.linalg.lu_factor(shifted, check_finite=True)
        np.linalg.cholesky(unpack(scipy.linalg.lu_solve(factors, -pack(np.eye(size))), size))
    except (np.linalg.LinAlgError, ValueError):
        return None
    y = weights * pack(np.eye(size))   # the left null vector, by inverse iteration on the same factors
    for _ in range(NUMERICS.null_vector_sweeps):
        y = scipy.linalg.lu_solve(factors, y, trans=1)
        y /= np.abs(y).max()
    S = unpack(y / weights, size)
    S /= np.trace(S)
    return Fold(float(np.sqrt(gamma)), (P + P.T) / 2, S, phi, L, epsilon, steps)


def _branch_derivatives(h: DissipationInequality, P: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """dP/dγ and d²P/dγ² along the stabilising branch at its point (P, γ).

    Differentiating ``F(P(γ), γ) = 0`` once gives ``J(P') = L'L`` and twice
    ``J(P'') = L̇'L + L'L̇ − J̇(P')``, with ``L̇ = M⁻¹(B1'P' + B2'P'A1 − (I − B2'P'B2)L)`` and ``J̇`` the closed-loop
    operator with the drift ``B1L̇`` and diffusion ``B2L̇``: two solves with one operator.
    """
    M, L, A_closed, A1_closed = _closed_loop(h, P, gamma)
    solve = LyapunovOperator(A_closed, A1_closed).solve  # X with J(X) = −Q
    first = solve(-L.T @ L)
    L_dot = np.linalg.solve(M, h.B1.T @ first + h.B2.T @ first @ h.A1
                            - (np.eye(M.shape[0]) - h.B2.T @ first @ h.B2) @ L)
    A_dot, A1_dot = h.B1 @ L_dot, h.B2 @ L_dot
    image = A_dot.T @ first + first @ A_dot + A1_dot.T @ first @ A1_closed + A1_closed.T @ first @ A1_dot
    return first, solve(image - L_dot.T @ L - L.T @ L_dot)


def _approach_fold(h: DissipationInequality, rho_start: float, margin: float):
    """Starts (P, γ, φ) for Newton's method on the fold, reached by following the stabilising branch down from
    a feasible level: one within :data:`FOLD_APPROACH_RTOL` of the fold, then (while the caller asks) each ten
    times closer, :data:`FOLD_APPROACH_ROUNDS` in all; fewer when the budget runs out.

    Along the branch ``t(γ) = tr P'(γ)`` behaves like ``(γ − γ*)^(−1/2)`` at the fold and like ``γ⁻²`` far from
    it (P = P∞ + O(1/γ)); the model ``t ∝ (γ − γ*)^(−1/2) γ^(−3/2)`` fitted to t and t' = tr P'' puts the fold
    at ``γ* = γ + 1/(2(t'/t + 3/(2γ)))``. Each step goes there (at most to γ/4) and solves the Riccati equation
    from the second-order Taylor predictor, halving the step when it is infeasible. Near the fold P' is the
    direction in which the branch turns, the null vector φ. A start too far from the fold can take Newton's
    method to another fold, which its test refuses; the next start is closer.
    """
    high, solution = _first_feasible(h, rho_start, margin)
    P, gamma = solution.P, high ** 2
    solves, rtol, rounds = 0, FOLD_APPROACH_RTOL, 0
    with np.errstate(all="ignore"):
        try:
            while solves < FOLD_APPROACH_STEPS:
                first, second = _branch_derivatives(h, P, gamma)
                slope = np.trace(second) / np.trace(first) + 1.5 / gamma
                target = max(gamma + 0.5 / slope if slope < 0 else gamma / 2, gamma / 4)
                if not np.isfinite(target):
                    return
                while gamma - target <= rtol * gamma:  # close enough: a start, then (if refused) ten times closer
                    yield P, target, first
                    rounds += 1
                    if rounds == FOLD_APPROACH_ROUNDS:
                        return
                    rtol /= 10
                while solves < FOLD_APPROACH_STEPS:
                    solves += 1
                    step = target - gamma
                    try:
                        solution = solve_riccati(h, np.sqrt(target), P0=P + step * first + step ** 2 / 2 * second,
                                                 margin=margin, max_iterations=BISECTION_STEPS)
                        break
                    except RiccatiFailure:
                        target = (target + gamma) / 2
                else:
                    return
                P, gamma = solution.P, target
        except (LyapunovFailure, np.linalg.LinAlgError):
            return


def _fold_newton_operator(h: DissipationInequality, epsilon: float, P: np.ndarray, gamma: float,
                          phi: np.ndarray) -> Fold | None:
    """:func:`_fold_newton` without the Jacobian: each step by GMRES on the extended system.

    The unknowns (ΔP, Δφ, Δγ) of a step solve ``J ΔP − W1 Δγ = −F``, ``K ΔP + J Δφ − W2 Δγ = −Jφ`` and
    ``⟨φ0, Δφ⟩ = ⟨φ0, φ0 − φ⟩`` (``W1 = L'L``, ``W2 = Lφ'L + L'Lφ``, ``K = D_P(Jφ)``), with both block rows divided
    by the drift part ``L(X) = T'X + XT`` of J on one Schur form. Near the fold J is singular and a solve with
    it alone could not be accurate (its solution dwarfs its right-hand side), but the extended system stays
    regular, so GMRES converges in a few iterations; the steps shrink quadratically and stop at a step of
    :data:`FOLD_OPERATOR_RTOL`. GMRES works in packed coordinates: on all m × m matrices J would also be nearly
    singular on an antisymmetric direction (the partner of φ when a complex pair of Ac nears the imaginary axis),
    which the border does not remove. And the drift that preconditions is shifted left when an iterate brings Ac
    within :data:`FOLD_PRECONDITIONER_GAP` of instability, where its own Lyapunov operator would be singular.
    """
    size = h.size
    count = size * (size + 1) // 2
    normal = phi / np.sum(phi * phi)  # ⟨normal, φ⟩ = 1 at the start
    with np.errstate(all="ignore"):
        try:
            for step in range(1, FOLD_STEPS + 1):
                M, L, A_closed, A1_closed, F, L_phi = _fold_parts(h, epsilon, P, gamma, phi)
                # precondition with the drift of Ac − σI, σ ≥ 0 the least that keeps every real part a gap left of
                # 0: an iterate may put two eigenvalues of Ac on a sum of 0, where L of Ac itself is singular
                op = LyapunovOperator(A_closed, A1_closed, hurwitz=False)
                sigma = max(0.0, np.diag(op.T).max() + FOLD_PRECONDITIONER_GAP * np.abs(A_closed).max())
                op.shift(sigma)
                U = op.U
                E, G, Ns = U.T @ h.B1 @ L_phi @ U, U.T @ h.B2 @ L_phi @ U, op.Ns
                first = op.inverse_lyapunov(U.T @ (L.T @ L) @ U)
                second = op.inverse_lyapunov(U.T @ (L_phi.T @ L + L.T @ L_phi) @ U)
                normal_s, phi_s = U.T @ normal @ U, U.T @ phi @ U
                # the border in unit scale: Δγ = scale·c, and the last row divided by |normal| (in floating point
                # GMRES drifts from the true residual when a column or row dwarfs the rest)
                scale = 1 / max(np.linalg.norm(first), np.finfo(float).tiny)
                first, second, row = scale * first, scale * second, normal_s / np.linalg.norm(normal_s)

                def rest(X, Ns=Ns, sigma=sigma):  # J − L of the preconditioning drift
                    return Ns.T @ X @ Ns + 2 * sigma * X

                # packed coordinates: on all m × m matrices J would also be nearly singular on an antisymmetric
                # direction (the partner of φ when a complex pair of Ac nears the axis), which no border removes
                def extended(v, E=E, G=G, Ns=Ns, op=op, first=first, second=second, row=row, rest=rest):
                    X, Y, change = unpack(v[:count], size), unpack(v[count:2 * count], size), v[-1]
                    coupled = E.T @ X + X @ E + G.T @ X @ Ns + Ns.T @ X @ G  # K(X)
                    return np.concatenate([pack(X + op.inverse_lyapunov(rest(X)) - change * first),
                                           pack(Y + op.inverse_lyapunov(rest(Y) + coupled) - change * second),
                                           [np.sum(row * Y)]])

                rhs = np.concatenate([-pack(op.inverse_lyapunov(U.T @ F @ U)),
                                      -pack(phi_s + op.inverse_lyapunov(rest(phi_s))),
                                      [(1 - np.sum(normal_s * phi_s)) / np.linalg.norm(normal_s)]])
                operator = scipy.sparse.linalg.LinearOperator((2 * count + 1, 2 * count + 1), matvec=extended,
                                                              dtype=float)
                solution, info = scipy.sparse.linalg.gmres(operator, rhs, rtol=FOLD_GMRES_RTOL, atol=0.0,
                                                           restart=min(2 * count + 1, NUMERICS.gmres_restart),
                                                           maxiter=FOLD_GMRES_CYCLES)
                if info != 0 or not np.all(np.isfinite(solution)):
                    return None
                P_change = U @ unpack(solution[:count], size) @ U.T
                P_change = (P_change + P_change.T) / 2
                phi_change = U @ unpack(solution[count:2 * count], size) @ U.T
                change = scale * solution[-1]
                P, gamma, phi = P + P_change, gamma + change, phi + (phi_change + phi_change.T) / 2
                if (abs(change) <= FOLD_OPERATOR_RTOL * abs(gamma)
                        and np.abs(P_change).max() <= FOLD_OPERATOR_RTOL * max(1.0, np.abs(P).max())):
                    break
            else:
                return None
        except (np.linalg.LinAlgError, LyapunovFailure, ValueError):
            return None
    return _accept_fold_operator(h, epsilon, P, gamma, phi, step)


def _accept_fold_operator(h: DissipationInequality, epsilon: float, P: np.ndarray, gamma: float, phi: np.ndarray,
                          steps: int) -> Fold | None:
    """:func:`_accept_fold` on the operator, with solves that need not be accurate: the fold ends the stabilising
    branch when J − δ (the closed-loop operator of Ac − δ/2, δ scaled as J: 2 max|Ac| + max|A1c|²) is stable,
    which some X > 0 with (J − δ)(X) < 0 proves (J is resolvent-positive); X approximates the solution of
    (J − δ)(X) = −I, and both definiteness conditions are checked on what it gives. S by inverse iteration on
    the adjoint of J − δ, whose inexact solves leave its direction accurate (the errors grow along it)."""
    if not (np.isfinite(gamma) and gamma > 0 and np.all(np.isfinite(P))):
        return None
    size = h.size
    M, L, A_closed, A1_closed = _closed_loop(h, P, gamma)
    shift = FOLD_SHIFT * (2 * np.abs(A_closed).max() + np.abs(A1_closed).max() ** 2)
    shifted = A_closed - shift / 2 * np.eye(size)
    budget = {"tol": FOLD_TEST_RTOL, "max_iterations": FOLD_GMRES_CYCLES}
    try:
        np.linalg.cholesky(M)
        X = LyapunovOperator(shifted, A1_closed).approximate(np.eye(size), **budget)
        np.linalg.cholesky(X)
        image = shifted.T @ X + X @ shifted + A1_closed.T @ X @ A1_closed
        np.linalg.cholesky(-(image + image.T) / 2)
        adjoint = LyapunovOperator(shifted.T, A1_closed.T)  # X with (J − δ)*(X) = −Q
        S = np.eye(size)
        for _ in range(NUMERICS.null_vector_sweeps):
            S = adjoint.approximate(-S, **budget)
            S /= np.abs(S).max()
    except (np.linalg.LinAlgError, LyapunovFailure):
        return None
    return Fold(float(np.sqrt(gamma)), (P + P.T) / 2, S / np.trace(S), phi, L, epsilon, steps)
