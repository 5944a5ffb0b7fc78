"""Theorem 3: the error-feedback gain K3 for stage 3, with a verified H2 certificate.

The problem as stated is ill-posed (SPEC §5): the attainable ρ tends to 0 as
‖K3‖ grows. Two well-posed designs are offered:

``"min-norm"`` (default)
    ρ fixed (the scenario's ρ); the smallest-norm K3 whose H2 inequality holds.
    If the open loop (K3 = 0) already attains ρ, that is the answer, and the
    result says so.
``"effort"``
    u'Ru joins the stage-3 performance, so ``min ρ`` over K3 has a finite
    minimiser; K3 is that minimiser and the certificate is issued at the
    scenario's ρ. The minimum *value* is well determined, the minimiser is not:
    it lies in a flat valley (on Example 2, perturbing Âr by 10⁻¹⁴ moves K3 by
    a few percent at the same ρ to 10⁻⁶), so compare designs by ``rho_K3``.

The two routes:

``method="riccati"`` (no SDP solver)
    The fixed-gain oracle ρ*(K3) is the smallest ρ of the bounded-real
    Riccati equation (bisection on Newton's method). Its gradient is exact:
    the stabilising branch ends at ρ* in a fold, where the closed-loop
    Lyapunov operator has a left null vector S ≥ 0, and the implicit-function
    theorem gives ``∇ρ* = (B̃'P + R K3 C) S C' / (ρ tr(L S L'))`` (R-term only
    with effort). With it, L-BFGS (effort) and SLSQP (min-norm) converge in
    tens of oracle calls, where derivative-free search needed hundreds.
``method="lmi"`` (cvxpy)
    Start from the convex restriction ``C X = Mc C``, then alternate LMIs: P
    with the most slack for the current K3, then K3 for that P. Each half-step
    keeps the previous point feasible, so the objective never increases and
    every iterate carries a certificate; that is why it converges reliably
    (to a partial optimum, which the Riccati route can improve on).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize

from ..core.errors import InputError
from ..core.options import DEFAULT_MARGIN, METHOD, THEOREM3
from ..core.systems import AugmentedSystem
from .certificates import Certificate, certify_theorem3
from .riccati import RiccatiFailure, boundary_covariance, min_rho_riccati, solve_riccati
SLACK = 1e-3
"""The min-norm design aims at ρ/(1+SLACK), so the certificate at ρ keeps a margin."""


@dataclass(frozen=True)
class Theorem3Design:
    """A stage-3 gain with its certificate.

    Attributes
    ----------
    K3 : (nu, n) ndarray
    P3 : (2n, 2n) ndarray
        Certifies ``H2(P3) ≤ 0`` at ``rho``.
    rho : float
        Level of the certificate (the scenario's ρ).
    rho_K3 : float
        Smallest ρ this K3 attains (effort-weighted for ``"effort"``).
    rho_open_loop : float
        Smallest ρ attained by K3 = 0 (``inf`` if the open loop is not
        mean-square stable), in the same performance as ``rho_K3``.
    certificate : Certificate
        The H2 certificate of Theorem 3 at ``rho``.
    objective, method : str
    evaluations : int
        Oracle calls (Riccati route) or LMI solves (LMI route) spent.
    note : str
        What the design found, in words.
    epsilon : float
        The design margin: ``H2(P3) ≤ −εI`` for the inequality of the
        objective (effort-weighted for ``"effort"``), ε = margin·‖Q‖₂ of it.
    """

    K3: np.ndarray
    P3: np.ndarray
    rho: float
    rho_K3: float
    rho_open_loop: float
    certificate: Certificate
    objective: str
    method: str
    evaluations: int
    note: str
    epsilon: float


class _RiccatiOracle:
    """ρ*(K3) and its gradient from the bounded-real Riccati equation, cached per gain."""

    RTOL = 1e-9

    def __init__(self, system: AugmentedSystem, effort: bool, rho_hint: float, margin: float):
        self.system, self.effort, self.margin = system, effort, margin
        self.rho_hint = rho_hint
        self.calls = 0
        self.last = None
        self.cache: dict[bytes, tuple[float, np.ndarray]] = {}

    def __call__(self, K3: np.ndarray) -> tuple[float, np.ndarray]:
        K3 = np.asarray(K3, dtype=float).reshape(self.system.plant.nu, self.system.n)
        key = K3.tobytes()
        if key in self.cache:
            return self.cache[key]
        self.calls += 1
        inequality = self.system.theorem3(K3, effort=self.effort)
        start, low = (self.rho_hint, None) if self.last is None else (self.last * 1.01, self.last * 0.99)
        try:
            rho, solution = min_rho_riccati(inequality, start, rtol=self.RTOL, margin=self.margin, low_guess=low)
        except RiccatiFailure:
            rho, solution = float("inf"), None
        try:
            gradient = np.zeros_like(K3) if solution is None else self._gradient(K3, inequality, solution)
        except RiccatiFailure:  # no gradient: the optimiser stops and the best point so far stands
            gradient = np.zeros_like(K3)
        self.last = rho if np.isfinite(rho) else self.last
        self.cache[key] = (rho, gradient)
        return rho, gradient

    def value(self, K3) -> float:
        return self(K3)[0]

    def _gradient(self, K3, inequality, solution) -> np.ndarray:
        system = self.system
        S = boundary_covariance(inequality, solution)
        L = inequality.disturbance_gain(solution.P, solution.rho)
        coupling = system.B.T @ solution.P + (system.R @ K3 @ system.C if self.effort else 0)
        return coupling @ S @ system.C.T / (solution.rho * np.trace(L @ S @ L.T))


def fixed_gain_lyapunov(system: AugmentedSystem, K3, rho: float, *, effort: bool = False,
                        method: str = "riccati", margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """The minimal P with ``H2(P) = −εI`` for a fixed K3 at level ρ.

    Raises
    ------
    InputError
        On ``rho`` when this K3 does not attain ρ.
    """
    K3 = np.asarray(K3, dtype=float)
    if method == "lmi":
        from .lmi import LmiFailure, theorem3_fixed_gain_lmi
        try:
            return theorem3_fixed_gain_lmi(system, K3, rho, effort=effort, margin=margin).P
        except LmiFailure as exc:
            raise InputError("rho", f"K3 does not attain ρ = {rho:.6g} ({exc})") from None
    try:
        return solve_riccati(system.theorem3(K3, effort=effort), rho, margin=margin).P
    except RiccatiFailure as exc:
        raise InputError("rho", f"K3 does not attain ρ = {rho:.6g} ({exc})") from None


def fixed_gain_min_rho(system: AugmentedSystem, K3, *, effort: bool = False, method: str = "riccati",
                       margin: float = DEFAULT_MARGIN, rho_hint: float = 1.0) -> float:
    """Smallest ρ that a fixed K3 attains (``inf`` if its closed loop is not mean-square stable)."""
    K3 = np.asarray(K3, dtype=float)
    if method == "lmi":
        from .lmi import LmiFailure, theorem3_fixed_gain_lmi
        try:
            return theorem3_fixed_gain_lmi(system, K3, None, effort=effort, margin=margin).rho
        except LmiFailure:
            return float("inf")
    return _RiccatiOracle(system, effort, rho_hint, margin).value(K3)


def _starts(system: AugmentedSystem, K2) -> list[np.ndarray]:
    """Error-feedback gains read off a state-feedback gain ``K2 = [Kx, Kr]``."""
    nu, n = system.plant.nu, system.n
    if K2 is None:
        return [-np.eye(nu, n)]
    K2 = np.asarray(K2, dtype=float).reshape(nu, 2 * n)
    Kx, Kr = K2[:, :n], K2[:, n:]
    return [Kx, -Kr, (Kx - Kr) / 2]


def _riccati_min_norm(oracle: _RiccatiOracle, target: float, starts: list[np.ndarray], budget: int) -> np.ndarray:
    feasible = next((scale * start for start in starts for scale in 2.0 ** np.arange(12)
                     if oracle.value(scale * start) <= target), None)
    if feasible is None:
        raise InputError("rho", f"no error-feedback gain found that attains ρ = {target:.6g}")
    feasible = _ray_boundary(oracle, target, feasible)
    shape = feasible.shape
    result = scipy.optimize.minimize(
        lambda k: (float(k @ k), 2 * k), feasible.ravel(), jac=True, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda k: target - oracle(k)[0], "jac": lambda k: -oracle(k)[1].ravel()}],
        options={"maxiter": budget, "ftol": 1e-10})
    candidate = _pull_into_feasible(oracle, target, result.x.reshape(shape), feasible)
    return candidate if np.linalg.norm(candidate) < np.linalg.norm(feasible) else feasible


def _ray_boundary(oracle: _RiccatiOracle, target: float, feasible: np.ndarray, steps: int = 24) -> np.ndarray:
    """The smallest multiple s·K (s ∈ (0, 1]) of a feasible K that still attains the target."""
    low, high = 0.0, 1.0
    for _ in range(steps):
        middle = (low + high) / 2
        if oracle.value(middle * feasible) <= target:
            high = middle
        else:
            low = middle
    return high * feasible


def _pull_into_feasible(oracle: _RiccatiOracle, target: float, candidate: np.ndarray, feasible: np.ndarray,
                        steps: int = 30) -> np.ndarray:
    """The point nearest ``candidate`` on the segment to ``feasible`` that attains the target.

    SLSQP satisfies its constraint only to its own tolerance, so its end point
    may miss the target by a hair; the segment to a certified point fixes that.
    """
    if oracle.value(candidate) <= target:
        return candidate
    low, high = 0.0, 1.0  # fraction of the way from candidate to feasible
    for _ in range(steps):
        middle = (low + high) / 2
        if oracle.value(candidate + middle * (feasible - candidate)) <= target:
            high = middle
        else:
            low = middle
    return candidate + high * (feasible - candidate)


def _riccati_min_rho(oracle: _RiccatiOracle, starts: list[np.ndarray], budget: int) -> np.ndarray:
    best = min(starts, key=oracle.value)
    result = scipy.optimize.minimize(lambda k: (oracle(k)[0], oracle(k)[1].ravel()), best.ravel(), jac=True,
                                     method="L-BFGS-B", options={"maxiter": budget, "ftol": 1e-8, "gtol": 1e-7})
    candidate = result.x.reshape(best.shape)
    return candidate if oracle.value(candidate) <= oracle.value(best) else best


def _lmi_alternate(system: AugmentedSystem, start: np.ndarray, rho: float | None, effort: bool, margin: float,
                   max_rounds: int = 30, rtol: float = 1e-6) -> tuple[np.ndarray, int]:
    """Alternating P / K3 LMIs: ``rho=None`` minimises ρ, a given ρ minimises ‖K3‖."""
    from .lmi import LmiFailure, theorem3_fixed_lyapunov_lmi, theorem3_slack_lmi

    K3, solves = start, 0
    value = np.inf
    for _ in range(max_rounds):
        try:
            P = theorem3_slack_lmi(system, K3, rho, effort=effort, margin=margin).P
            step = theorem3_fixed_lyapunov_lmi(system, P, rho, effort=effort, margin=margin)
        except LmiFailure:
            break
        solves += 2
        new_value = step.rho if rho is None else float(np.linalg.norm(step.gain))
        if new_value > value - rtol * abs(value):
            if new_value <= value:
                K3 = step.gain
            break
        K3, value = step.gain, new_value
    return K3, solves


def _lmi_start(system: AugmentedSystem, rho: float | None, effort: bool, margin: float) -> np.ndarray:
    from .lmi import LmiFailure, theorem3_restricted_lmi
    try:
        return theorem3_restricted_lmi(system, rho, effort=effort, margin=margin).gain
    except LmiFailure as exc:
        level = "any ρ" if rho is None else f"ρ = {rho:.6g}"
        raise InputError("rho", f"the convex restriction C X = Mc C finds no error-feedback gain for {level} "
                                f"({exc})") from None


def synthesize_theorem3(system: AugmentedSystem, rho: float, *, objective: str = "min-norm",
                        method: str = "riccati", K2=None, margin: float = DEFAULT_MARGIN,
                        budget: int = 50) -> Theorem3Design:
    """Design the stage-3 error-feedback gain K3 and certify it (Theorem 3).

    Parameters
    ----------
    system : AugmentedSystem
    rho : float
        Attenuation level of the certificate (normally the scenario's ρ).
    objective : {"min-norm", "effort"}
        See the module docstring.
    method : {"riccati", "lmi"}
        Route: no SDP solver, or cvxpy.
    K2 : (nu, 2n) array_like, optional
        The Theorem 2 gain; the Riccati route starts from error-feedback gains
        read off it (its plant block Kx, −Kr, and their mean).
    margin : float
        Design margin ε relative to ‖Q̃‖₂.
    budget : int
        Iterations allowed to the Riccati-route optimiser.

    Returns
    -------
    Theorem3Design

    Raises
    ------
    InputError
        On ``rho`` when no gain attains it (the message gives the smallest ρ
        found), on ``design.theorem3`` / ``design.method`` for unknown names.

    Notes
    -----
    The closed loop is ``ÃK = [[A + BK3, −BK3], [0, Âr]]``: K3 cannot move
    the reference block, so every design needs Âr Hurwitz.
    """
    THEOREM3.check(objective)
    METHOD.check(method)
    effort = objective == "effort"
    nu, n = system.plant.nu, system.n
    zero = np.zeros((nu, n))
    oracle = _RiccatiOracle(system, effort, rho, margin)
    rho_open_loop = oracle.value(zero)
    lmi_solves = 0

    if objective == "min-norm":
        target = rho / (1 + SLACK)
        if rho_open_loop <= target:
            K3, note = zero, (f"the open loop (K3 = 0) already attains ρ = {rho:.6g} (its smallest ρ is "
                              f"{rho_open_loop:.6g}), so the smallest-norm gain is zero")
        elif method == "lmi":
            K3, lmi_solves = _lmi_alternate(system, _lmi_start(system, target, False, margin), target, False, margin)
            lmi_solves += 1
            note = "convex restriction, then alternating P/K3 LMIs towards the smallest ‖K3‖"
        else:
            K3 = _riccati_min_norm(oracle, target, _starts(system, K2), budget)
            note = ("ray bisection from a gain read off K2 to ρ*(K3) = ρ, then SLSQP on ‖K3‖ subject to "
                    "ρ*(K3) ≤ ρ with the exact fold gradient")
    elif method == "lmi":
        K3, lmi_solves = _lmi_alternate(system, _lmi_start(system, None, True, margin), None, True, margin)
        lmi_solves += 1
        note = "convex restriction (min ρ), then alternating P/K3 LMIs minimising the effort-weighted ρ"
    else:
        K3 = _riccati_min_rho(oracle, [zero] + _starts(system, K2), budget)
        note = "L-BFGS on the effort-weighted ρ*(K3) with the exact fold gradient, from gains read off K2"

    rho_K3 = oracle.value(K3)
    if rho_K3 > rho:
        raise InputError("rho", f"ρ = {rho:.6g} is infeasible for Theorem 3 ({objective}): the best error-feedback "
                                f"gain found attains ρ = {rho_K3:.6g}")
    P3 = fixed_gain_lyapunov(system, K3, rho, effort=effort, method=method, margin=margin)
    certificate = certify_theorem3(system, P3, K3, rho)
    epsilon = margin * float(np.linalg.norm(system.theorem3(K3, effort=effort).Q, 2))
    return Theorem3Design(K3, P3, float(rho), float(rho_K3), float(rho_open_loop), certificate, objective, method,
                          oracle.calls + lmi_solves, note, epsilon)
