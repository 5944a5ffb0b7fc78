"""Theorem 2: the state-feedback gain ``K2 = −R⁻¹B̃'P`` for stage 2, with a verified H1 certificate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InfeasibleRho, InputError
from ..core.messages import INFEASIBLE_THEOREM2
from ..core.settings import NUMERICS
from ..core.validation import as_positive
from ..core.options import DEFAULT_MARGIN, METHOD
from ..core.systems import AugmentedSystem
from .certificates import Certificate, certify_theorem2, require_passed
from .riccati import RiccatiFailure, min_rho_riccati, solve_riccati, stochastic_lq_solution


@dataclass(frozen=True)
class Theorem2Design:
    """A stage-2 gain with its certificate.

    Attributes
    ----------
    P2 : (2n, 2n) ndarray
        Satisfies ``H1(P2) ≤ −εI`` at ``rho``.
    K2 : (nu, 2n) ndarray
        ``−R⁻¹B̃'P2``.
    rho : float
    certificate : Certificate
    method : str
    detail : str
        Newton steps (Riccati route) or solver and status (LMI route).
    epsilon : float
        The design margin: ``H1(P2) ≤ −εI`` (``= −εI`` on the Riccati route).
    """

    P2: np.ndarray
    K2: np.ndarray
    rho: float
    certificate: Certificate
    method: str
    detail: str
    epsilon: float


def check_reference_hurwitz(system: AugmentedSystem) -> None:
    """Refuse a design whose reference block cannot be stabilised.

    Raises
    ------
    InputError
        On ``Ar_hat`` when ``Âr − (α/2)I`` has an eigenvalue with real part
        ≥ 0: the reference block of Ã is uncontrollable, so no mean-square
        stabilising gain and no strict solution of Theorem 2 or 3 exists.
    """
    abscissa = float(np.linalg.eigvals(system.Ar_hat).real.max()) + 0.0  # + 0.0: no "-0" in the message
    if abscissa - system.discount / 2 >= 0:
        raise InputError("Ar_hat", f"Âr is not Hurwitz (largest real part of an eigenvalue {abscissa:.6g}"
                                   + (f", {abscissa - system.discount / 2:.6g} after the discount α = {system.discount:g}"
                                      if system.discount else "")
                                   + "): the reference block is uncontrollable, so no mean-square stabilising gain "
                                     "and no strict solution of Theorems 2 and 3 exists; design for the discounted "
                                     f"cost e^(−αt) with design.discount = α > {max(2 * abscissa, 0.0):.6g}")


def min_rho_theorem2(system: AugmentedSystem, *, method: str = "riccati", margin: float = DEFAULT_MARGIN,
                     rho_start: float = 1.0) -> float:
    """The smallest ρ for which Theorem 2 has a strict solution (an infimum, not attained)."""
    check_reference_hurwitz(system)
    if method == "lmi":
        from .lmi import theorem2_lmi
        return theorem2_lmi(system, None, margin=margin).rho
    try:
        stochastic_lq_solution(system.theorem2(), margin=margin)
        return min_rho_riccati(system.theorem2(), rho_start, margin=margin)[0]
    except RiccatiFailure as exc:
        raise InputError("plant", f"the plant is not mean-square stabilisable: {exc}") from None


def synthesize_theorem2(system: AugmentedSystem, rho: float, *, method: str = "riccati",
                        margin: float = DEFAULT_MARGIN) -> Theorem2Design:
    """Design the stage-2 gain at level ρ and certify it.

    Parameters
    ----------
    system : AugmentedSystem
    rho : float
        Attenuation level ρ > 0.
    method : {"riccati", "lmi"}
        Newton's method on ``H1(P) = −εI`` (no SDP solver), or the LMI of
        SPEC §4 in cvxpy (minimal trace P at this ρ).
    margin : float
        ε relative to ‖Q̃‖₂, so the certificate is strict.

    Returns
    -------
    Theorem2Design

    Raises
    ------
    InfeasibleRho
        When ρ is infeasible (the message and ``smallest`` give the smallest
        ρ Theorem 2 meets).
    InputError
        On ``Ar_hat`` when Âr is not Hurwitz, on ``design.method``.
    """
    METHOD.check(method)
    rho = as_positive("rho", rho)
    check_reference_hurwitz(system)

    def infeasible(reason: str) -> InfeasibleRho:
        smallest = min_rho_theorem2(system, method=method, margin=margin, rho_start=max(rho, NUMERICS.min_rho_start))
        return InfeasibleRho(INFEASIBLE_THEOREM2 % (rho, reason, smallest), smallest)

    if method == "lmi":
        from .lmi import LmiFailure, theorem2_lmi
        try:
            solution = theorem2_lmi(system, rho, margin=margin)
        except LmiFailure as exc:
            raise infeasible(str(exc)) from None
        P, detail = solution.P, f"{solution.solver} ({solution.status})"
    else:
        try:
            solution = solve_riccati(system.theorem2(), rho, margin=margin)
        except RiccatiFailure as exc:
            if "stabilisable" in str(exc):
                raise InputError("plant", f"the plant is not mean-square stabilisable: {exc}") from None
            raise infeasible(str(exc)) from None
        P, detail = solution.P, f"{solution.iterations} Newton steps, residual {solution.residual:.1e}"
    certificate = require_passed(certify_theorem2(system, P, rho), "P2")
    K2 = system.theorem2().control_gain(P)
    epsilon = margin * float(np.linalg.norm(system.Q_tilde, 2))
    return Theorem2Design(P, K2, float(rho), certificate, method, detail, epsilon)
