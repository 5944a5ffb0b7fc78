"""The LMI route (cvxpy): Theorem 2 in ``X = P⁻¹`` form and the Theorem 3 LMIs of SPEC §5.

cvxpy is imported lazily so that the rest of the package — and the FMUs built
from it — run without an SDP solver unless this route is chosen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError, NumericalError
from ..core.options import DEFAULT_MARGIN
from ..core.systems import AugmentedSystem, DissipationInequality

SOLVERS = ("CLARABEL", "SCS")
"""Tried in this order: Clarabel (interior point) by default, SCS as the fallback."""


class LmiFailure(NumericalError):
    """The SDP was infeasible or every solver failed."""


@dataclass(frozen=True)
class LmiSolution:
    """What an LMI solve returns.

    Attributes
    ----------
    P : ndarray
        The Lyapunov matrix (``X⁻¹`` for the X-form LMIs).
    gain : ndarray or None
        The gain the LMI produced (``Y X⁻¹`` for Theorem 2, K3 for Theorem 3).
    rho : float
        The attenuation level (minimised or given).
    solver : str
    status : str
    """

    P: np.ndarray
    gain: np.ndarray | None
    rho: float
    solver: str
    status: str


def _cvxpy():
    try:
        import cvxpy
    except ImportError as exc:  # pragma: no cover - exercised only without cvxpy
        raise InputError("design.method", f"the LMI route needs cvxpy ({exc}); use method='riccati'") from None
    return cvxpy


def _factor(matrix: np.ndarray) -> np.ndarray:
    """F with F'F = matrix for a symmetric PSD matrix, dropping null directions."""
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    keep = values > 1e-14 * max(values.max(), 1e-300)
    return np.sqrt(values[keep])[:, None] * vectors[:, keep].T


def _solve(problem, solvers=SOLVERS) -> tuple[str, str]:
    cp = _cvxpy()
    installed = set(cp.installed_solvers())
    errors = []
    for solver in solvers:
        if solver not in installed:
            errors.append(f"{solver}: not installed")
            continue
        try:
            problem.solve(solver=solver)
        except cp.error.SolverError as exc:
            errors.append(f"{solver}: {exc}")
            continue
        if problem.status in ("optimal", "optimal_inaccurate"):
            return solver, problem.status
        errors.append(f"{solver}: {problem.status}")
    raise LmiFailure("; ".join(errors))


def _symmetric(matrix):
    return (matrix + matrix.T) / 2


def _theorem2_problem(inequality: DissipationInequality, rho: float | None, epsilon: float, T: np.ndarray):
    """Theorem 2 LMI in coordinates z = T⁻¹x̃ (T rescales X towards I for accuracy)."""
    cp = _cvxpy()
    Ti = np.linalg.inv(T)
    A, B, A1 = Ti @ inequality.A @ T, Ti @ inequality.B, Ti @ inequality.A1 @ T
    B1, B2 = Ti @ inequality.B1, Ti @ inequality.B2
    F = _factor(inequality.Q + epsilon * np.eye(inequality.size)) @ T
    G = _factor(inequality.R)
    m, nv, nu, nf = A.shape[0], B1.shape[1], B.shape[1], F.shape[0]
    X = cp.Variable((m, m), symmetric=True)
    Y = cp.Variable((nu, m))
    gamma = cp.Variable() if rho is None else rho ** 2
    zero = np.zeros
    lmi = cp.bmat([
        [A @ X + X @ A.T + B @ Y + Y.T @ B.T, B1, X @ A1.T, X @ F.T, Y.T @ G.T],
        [B1.T, -gamma * np.eye(nv), B2.T, zero((nv, nf)), zero((nv, nu))],
        [A1 @ X, B2, -X, zero((m, nf)), zero((m, nu))],
        [F @ X, zero((nf, nv)), zero((nf, m)), -np.eye(nf), zero((nf, nu))],
        [G @ Y, zero((nu, nv)), zero((nu, m)), zero((nu, nf)), -np.eye(nu)],
    ])
    constraints = [X >> 0, _symmetric(lmi) << 0]
    if rho is None:
        objective = cp.Minimize(gamma)
    else:
        # the smallest P = X⁻¹ on the feasible set is the stabilising Riccati solution
        Z = cp.Variable((m, m), symmetric=True)
        constraints.append(cp.bmat([[Z, np.eye(m)], [np.eye(m), X]]) >> 0)
        objective = cp.Minimize(cp.trace(Z))
    return cp.Problem(objective, constraints), X, Y, gamma


def theorem2_lmi(system: AugmentedSystem, rho: float | None = None, *, margin: float = DEFAULT_MARGIN,
                 solvers=SOLVERS, precondition: bool = True) -> LmiSolution:
    """Solve the Theorem 2 LMI of SPEC §4: at a given ρ, or minimising ρ².

    Parameters
    ----------
    system : AugmentedSystem
    rho : float, optional
        Attenuation level; ``None`` minimises ρ² (then the solution is on the
        boundary and its certificate is marginal).
    margin : float
        ε relative to ‖Q̃‖₂ added to Q̃, so that ``H1(P) ≤ −εI``.
        Every route scales ε by ‖Q‖₂ of the inequality it solves.
    solvers : sequence of str
        cvxpy solver names, tried in order.
    precondition : bool
        Pose the LMI in the coordinates ``z = P_LQ^{1/2} x̃`` of the
        disturbance-free Riccati solution P_LQ (one CARE solve). X = P⁻¹ is
        badly scaled in the original coordinates (condition ~10² on the
        examples, and Clarabel then loses about four digits of ρ); in these
        coordinates it is within a factor ~6 of I.

    Returns
    -------
    LmiSolution
        ``P = X⁻¹`` and the LMI gain ``Y X⁻¹``. The Theorem 2 gain
        ``−R⁻¹B̃'P`` also works (SPEC §4). At a given ρ the LMI minimises
        trace P, which selects the stabilising Riccati solution.

    Raises
    ------
    LmiFailure
        The LMI is infeasible at this ρ, or no solver succeeded.
    """
    from .riccati import RiccatiFailure, stochastic_lq_solution

    inequality = system.theorem2()
    epsilon = margin * float(np.linalg.norm(inequality.Q, 2))
    T = np.eye(inequality.size)
    if precondition:
        try:
            T = _symmetric_sqrt(np.linalg.inv(stochastic_lq_solution(inequality, margin=margin)))
        except (RiccatiFailure, np.linalg.LinAlgError):
            pass  # unscaled coordinates still give a (less accurate) answer
    problem, X, Y, gamma = _theorem2_problem(inequality, rho, epsilon, T)
    solver, status = _solve(problem, solvers)
    X_z = (X.value + X.value.T) / 2
    gain = Y.value @ np.linalg.solve(X_z, np.linalg.inv(T))
    P = np.linalg.inv(T @ X_z @ T.T)
    level = float(np.sqrt(gamma.value)) if rho is None else float(rho)
    return LmiSolution((P + P.T) / 2, gain, level, solver, status)


def _symmetric_sqrt(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.sqrt(np.maximum(values, 0))) @ vectors.T


def _theorem3_block(system: AugmentedSystem, P, K3, gamma, epsilon: float, effort: bool):
    """The H2 inequality in Schur form, affine in P for fixed K3 and in K3 for fixed P.

    ``[[ÃK'P + PÃK + Ã1'PÃ1 + Q̃ + εI, S, (GK3C)'], [S', B̃2'PB̃2 − γI, 0], [GK3C, 0, −I]]``
    with ``S = PB̃1 + Ã1'PB̃2`` and ``G'G = R``; the last row and column only with ``effort``.
    """
    cp = _cvxpy()
    A_K = system.A + system.B @ K3 @ system.C
    m, nv = system.A.shape[0], system.nv
    S = P @ system.B1 + system.A1.T @ P @ system.B2
    top = A_K.T @ P + P @ A_K + system.A1.T @ P @ system.A1 + system.Q_tilde + epsilon * np.eye(m)
    rows = [[top, S], [S.T, system.B2.T @ P @ system.B2 - gamma * np.eye(nv)]]
    if effort:
        G = _factor(system.R)
        GKC = G @ K3 @ system.C
        rows[0].append(GKC.T)
        rows[1].append(np.zeros((nv, G.shape[0])))
        rows.append([GKC, np.zeros((G.shape[0], nv)), -np.eye(G.shape[0])])
    return _symmetric(cp.bmat(rows))


def theorem3_fixed_gain_lmi(system: AugmentedSystem, K3, rho: float | None = None, *, effort: bool = False,
                            margin: float = DEFAULT_MARGIN, solvers=SOLVERS) -> LmiSolution:
    """For a fixed K3, find P with ``H2(P) ≤ −εI`` (an LMI in P and ρ²).

    ``rho=None`` minimises ρ² (the level this gain attains); a given ρ
    minimises trace P (the minimal, stabilising solution).
    """
    cp = _cvxpy()
    K3 = np.asarray(K3, dtype=float)
    m = system.A.shape[0]
    epsilon = margin * float(np.linalg.norm(system.theorem3(K3, effort=effort).Q, 2))
    P = cp.Variable((m, m), symmetric=True)
    gamma = cp.Variable() if rho is None else rho ** 2
    constraints = [P >> 0, _theorem3_block(system, P, K3, gamma, epsilon, effort) << 0]
    problem = cp.Problem(cp.Minimize(gamma if rho is None else cp.trace(P)), constraints)
    solver, status = _solve(problem, solvers)
    level = float(np.sqrt(gamma.value)) if rho is None else float(rho)
    return LmiSolution(_symmetric(P.value), K3, level, solver, status)


def theorem3_fixed_lyapunov_lmi(system: AugmentedSystem, P, rho: float | None = None, *, effort: bool = False,
                                margin: float = DEFAULT_MARGIN, solvers=SOLVERS) -> LmiSolution:
    """For a fixed P, find K3 with ``H2(P) ≤ −εI`` (an LMI in K3 and ρ²).

    ``rho=None`` minimises ρ² (meaningful with ``effort``); a given ρ returns
    the smallest-Frobenius-norm K3 that satisfies the inequality with this P.
    """
    cp = _cvxpy()
    P = np.asarray(P, dtype=float)
    epsilon = margin * float(np.linalg.norm(system.Q_tilde, 2))
    K3 = cp.Variable((system.plant.nu, system.n))
    gamma = cp.Variable() if rho is None else rho ** 2
    constraints = [_theorem3_block(system, P, K3, gamma, epsilon, effort) << 0]
    problem = cp.Problem(cp.Minimize(gamma if rho is None else cp.norm(K3, "fro")), constraints)
    solver, status = _solve(problem, solvers)
    level = float(np.sqrt(gamma.value)) if rho is None else float(rho)
    return LmiSolution(P, np.asarray(K3.value), level, solver, status)


def theorem3_restricted_lmi(system: AugmentedSystem, rho: float | None = None, *, effort: bool = False,
                            margin: float = DEFAULT_MARGIN, solvers=SOLVERS) -> LmiSolution:
    """The convex restriction ``C X = Mc C`` of Theorem 3 (SPEC §5): a feasible start.

    With ``X = P⁻¹`` and ``L = K3 Mc``, ``K3 C X = L C`` and the inequality is
    an LMI in ``(X, Mc, L)``; ``K3 = L Mc⁻¹``. ``rho=None`` minimises ρ²
    (use with ``effort``); a given ρ minimises ‖L‖_F.
    """
    cp = _cvxpy()
    n, nu, nv, m = system.n, system.plant.nu, system.nv, 2 * system.n
    epsilon = margin * float(np.linalg.norm(system.Q_tilde, 2))
    F = _factor(system.Q_tilde + epsilon * np.eye(m))
    nf = F.shape[0]
    X = cp.Variable((m, m), symmetric=True)
    Mc = cp.Variable((n, n))
    L = cp.Variable((nu, n))
    gamma = cp.Variable() if rho is None else rho ** 2
    A, B, A1, B1, B2, C = system.A, system.B, system.A1, system.B1, system.B2, system.C
    zero = np.zeros
    rows = [
        [A @ X + X @ A.T + B @ L @ C + C.T @ L.T @ B.T, B1, X @ A1.T, X @ F.T],
        [B1.T, -gamma * np.eye(nv), B2.T, zero((nv, nf))],
        [A1 @ X, B2, -X, zero((m, nf))],
        [F @ X, zero((nf, nv)), zero((nf, m)), -np.eye(nf)],
    ]
    if effort:
        G = _factor(system.R)
        ng = G.shape[0]
        GLC = G @ L @ C
        for row, width in zip(rows, (None, nv, m, nf)):
            row.append(GLC.T if width is None else zero((width, ng)))
        rows.append([GLC, zero((ng, nv)), zero((ng, m)), zero((ng, nf)), -np.eye(ng)])
    constraints = [X >> 0, _symmetric(cp.bmat(rows)) << 0, C @ X == Mc @ C]
    problem = cp.Problem(cp.Minimize(gamma if rho is None else cp.norm(L, "fro")), constraints)
    solver, status = _solve(problem, solvers)
    try:
        K3 = L.value @ np.linalg.inv(Mc.value)
    except np.linalg.LinAlgError:
        raise LmiFailure("the restricted LMI returned a singular Mc") from None
    level = float(np.sqrt(gamma.value)) if rho is None else float(rho)
    return LmiSolution(np.linalg.inv(_symmetric(X.value)), K3, level, solver, status)


def theorem3_slack_lmi(system: AugmentedSystem, K3, rho: float | None, *, effort: bool = False,
                       margin: float = DEFAULT_MARGIN, solvers=SOLVERS) -> LmiSolution:
    """For a fixed K3, the P that satisfies ``H2(P) ≤ −εI`` with the most slack.

    At a given ρ it maximises t in ``H2-block ≤ −tI``; with ``rho=None`` it
    first finds the smallest ρ for K3 and then maximises the slack at
    ``(1 + 10⁻³)ρ``. A P in the interior leaves the next K3-step room to
    move, which a P on the boundary (min ρ) does not.
    """
    cp = _cvxpy()
    if rho is None:
        rho = (1 + 1e-3) * theorem3_fixed_gain_lmi(system, K3, None, effort=effort, margin=margin,
                                                   solvers=solvers).rho
    K3 = np.asarray(K3, dtype=float)
    m = system.A.shape[0]
    epsilon = margin * float(np.linalg.norm(system.theorem3(K3, effort=effort).Q, 2))
    P = cp.Variable((m, m), symmetric=True)
    slack = cp.Variable()
    block = _theorem3_block(system, P, K3, rho ** 2, epsilon, effort)
    constraints = [P >> 0, block + slack * np.eye(block.shape[0]) << 0, cp.trace(P) <= 1e6 * m]
    problem = cp.Problem(cp.Maximize(slack), constraints)
    solver, status = _solve(problem, solvers)
    return LmiSolution(_symmetric(P.value), K3, float(rho), solver, status)
