"""Theorem 3: the error-feedback gain K3 for stage 3, with a verified H2 certificate.

The problem as stated is ill-posed (SPEC §5): the attainable ρ tends to 0 as
‖K3‖ grows. Two well-posed designs are offered:

``"min-norm"``
    ρ fixed (the scenario's ρ); the smallest-norm K3 whose H2 inequality holds.
    If the open loop (K3 = 0) already attains ρ, that is the answer, and the
    result says so — and stage 3 then applies no control, which tracks worse
    than staying in stage 2 (docs/stages.md).
``"effort"`` (default)
    u'Ru joins the stage-3 performance, so ``min ρ`` over K3 has a finite
    minimiser; K3 is that minimiser and the certificate is issued at the
    scenario's ρ. The minimum *value* is well determined, the minimiser is not:
    it lies in a flat valley (on Example 2, perturbing Âr by 10⁻¹⁴ moves K3 by
    a few percent at the same ρ to 10⁻⁶), so compare designs by ``rho_K3``.

The two routes:

``method="riccati"`` (no SDP solver)
    The fixed-gain oracle ρ*(K3) is the smallest ρ of the bounded-real
    Riccati equation, where its stabilising branch ends in a fold; Newton's
    method on the fold finds it to machine precision (:func:`~fmu_hinf.synthesis.riccati.find_fold`).
    There the closed-loop Lyapunov operator has a left null vector S ≥ 0 (trace 1),
    and the implicit-function theorem gives the exact gradient
    ``∇ρ* = [(B̃'P + R K3 C) S C' + margin·R K3 C v v'C'] / (ρ tr(L S L'))``
    (R-terms only with effort; v is the top eigenvector of the effort-weighted Q,
    whose norm sets ε). With it, L-BFGS minimises ρ* (effort), and a walk on
    rays turned towards −∇ρ* finds the smallest ‖K3‖ on ρ* = ρ (min-norm). The
    native controller runs the same algorithms, so both designs agree to the
    optimisers' tolerances.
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

from ..core.errors import InfeasibleRho, InputError
from ..core.options import DEFAULT_MARGIN, METHOD, THEOREM3
from ..core.messages import INFEASIBLE_THEOREM3
from ..core.settings import NUMERICS
from ..core.systems import AugmentedSystem
from .certificates import Certificate, certify_theorem3
from .riccati import Fold, RiccatiFailure, find_fold, solve_riccati

# the optimisers' settings, shared with the native controller (core.settings)
SLACK, BUDGET = NUMERICS.slack, NUMERICS.budget
GTOL, FTOL, MEMORY, ARMIJO = NUMERICS.gtol, NUMERICS.ftol, NUMERICS.memory, NUMERICS.armijo
RAY_STEPS, RAY_RTOL, MIN_TURN = NUMERICS.ray_steps, NUMERICS.ray_rtol, NUMERICS.min_turn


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


class _FoldOracle:
    """ρ*(K3) and its gradient, from the fold of the bounded-real Riccati branch, cached per gain.

    Each call starts Newton's method on the fold from the previous gain's fold (:func:`find_fold`), so along
    a search it costs one or two Newton steps.
    """

    def __init__(self, system: AugmentedSystem, effort: bool, rho_hint: float, margin: float):
        self.system, self.effort, self.margin = system, effort, margin
        self.rho_hint = rho_hint
        self.calls = 0
        self.warm: Fold | None = None
        self.cache: dict[bytes, tuple[float, np.ndarray]] = {}

    def __call__(self, K3: np.ndarray) -> tuple[float, np.ndarray]:
        K3 = np.asarray(K3, dtype=float).reshape(self.system.plant.nu, self.system.n)
        key = K3.tobytes()
        if key in self.cache:
            return self.cache[key]
        self.calls += 1
        inequality = self.system.theorem3(K3, effort=self.effort)
        try:
            fold = find_fold(inequality, self.rho_hint, margin=self.margin, warm=self.warm)
        except RiccatiFailure:  # not mean-square stabilising
            result = (float("inf"), np.zeros_like(K3))
        else:
            self.warm = fold
            result = (fold.rho, self._gradient(K3, inequality, fold))
        self.cache[key] = result
        return result

    def value(self, K3) -> float:
        return self(K3)[0]

    def _gradient(self, K3: np.ndarray, inequality, fold: Fold) -> np.ndarray:
        # implicit-function theorem at the fold: ⟨S, ∂F/∂K3⟩ + ⟨S, ∂F/∂γ⟩ dγ = 0 with ∂F/∂γ = −L'L, γ = ρ²
        system = self.system
        coupling = system.B.T @ fold.P
        if self.effort:
            control = system.R @ K3 @ system.C
            coupling = coupling + control
        numerator = coupling @ fold.S @ system.C.T
        if self.effort and self.margin:
            # ε = margin·‖Q(K3)‖₂ moves with K3 as well: dε = 2·margin·v'C'K3'R dK3 C v (v: top eigenvector)
            top = np.linalg.eigh(inequality.Q)[1][:, -1]
            numerator = numerator + self.margin * np.outer(control @ top, system.C @ top)
        return numerator / (fold.rho * np.trace(fold.L @ fold.S @ fold.L.T))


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
    return _FoldOracle(system, effort, rho_hint, margin).value(K3)


def _starts(system: AugmentedSystem, K2) -> list[np.ndarray]:
    """Error-feedback gains read off a state-feedback gain ``K2 = [Kx, Kr]``."""
    nu, n = system.plant.nu, system.n
    if K2 is None:
        return [-np.eye(nu, n)]
    K2 = np.asarray(K2, dtype=float).reshape(nu, 2 * n)
    Kx, Kr = K2[:, :n], K2[:, n:]
    return [Kx, -Kr, (Kx - Kr) / 2]


def _ray_to_target(oracle: _FoldOracle, direction: np.ndarray, target: float, limit: float) -> np.ndarray | None:
    """A multiple s·direction (0 < s ≤ limit) where ρ* meets the target from below; None if s = limit misses it.

    Newton's method on s ↦ ρ*(s·direction) − target with the exact slope ∇ρ*·direction, kept inside the
    bracket [infeasible, feasible] and bisecting when it would leave it; the end point always attains the target.
    """
    low, high, scale = 0.0, limit, limit
    for _ in range(RAY_STEPS):
        value, gradient = oracle(scale * direction)
        if value <= target:
            high = scale
            if target - value <= RAY_RTOL * target:
                break
        elif scale == limit:
            return None
        else:
            low = scale
        if high - low <= RAY_RTOL * high:
            break
        slope = float(np.sum(gradient * direction))
        newton = scale - (value - target) / slope if np.isfinite(value) and slope != 0 else np.nan
        scale = newton if low < newton < high else (low + high) / 2
    return high * direction


def _riccati_min_norm(oracle: _FoldOracle, target: float, starts: list[np.ndarray], budget: int) -> np.ndarray:
    """The smallest-norm K3 with ρ*(K3) ≤ target, walking along rays.

    At the optimum K3 points against ∇ρ* (the first-order condition of min ‖K3‖ on ρ* = target). From a
    feasible gain read off K2, each step turns the ray towards −∇ρ* and finds where ρ* meets the target on
    it; the turn is halved until the norm falls, and the walk ends when no turn lowers it.
    """
    K3 = next((reached for start in starts for scale in 2.0 ** np.arange(NUMERICS.ray_start_scales)
               if (reached := _ray_to_target(oracle, start, target, scale)) is not None), None)
    if K3 is None:
        raise InputError("rho", f"no error-feedback gain found that attains ρ = {target:.6g}")
    for _ in range(budget):
        norm = np.linalg.norm(K3)
        gradient = oracle(K3)[1]
        length = np.linalg.norm(gradient)
        if not length > 0:
            break
        here, downhill = K3 / norm, -gradient / length
        turn = 1.0
        while True:
            ray = here + turn * (downhill - here)
            reached = _ray_to_target(oracle, ray / np.linalg.norm(ray), target, 2 * norm)
            if reached is not None and np.linalg.norm(reached) < norm * (1 - NUMERICS.norm_decrease_rtol):
                K3 = reached
                break
            turn /= 2
            if turn < MIN_TURN:  # no ray lowers the norm: the first-order condition holds
                return K3
        if abs(norm - np.linalg.norm(K3)) <= RAY_RTOL * norm:
            break
    return K3


def _lbfgs(oracle: _FoldOracle, K: np.ndarray, budget: int) -> np.ndarray:
    """Minimise ρ*(K) by L-BFGS with backtracking to Armijo's condition, from K.

    Stops when max |∇ρ*| ≤ :data:`GTOL`, when a step lowers ρ* by less than :data:`FTOL` relative, or when
    no step along the search direction lowers it enough.
    """
    shape = K.shape
    value, gradient = oracle(K)
    K, gradient = K.ravel().copy(), gradient.ravel()
    steps: list[np.ndarray] = []
    changes: list[np.ndarray] = []
    for _ in range(budget):
        if not np.isfinite(value) or np.abs(gradient).max() <= GTOL:
            break
        direction = -gradient  # the two-loop recursion
        alphas = []
        for step, change in zip(reversed(steps), reversed(changes)):
            alphas.append(step @ direction / (step @ change))
            direction = direction - alphas[-1] * change
        if steps:
            direction = direction * (steps[-1] @ changes[-1]) / (changes[-1] @ changes[-1])
        for (step, change), alpha in zip(zip(steps, changes), reversed(alphas)):
            direction = direction + (alpha - change @ direction / (step @ change)) * step
        slope = gradient @ direction
        if not slope < 0:  # not a descent direction: restart from the gradient
            steps, changes = [], []
            direction, slope = -gradient, -(gradient @ gradient)
        length = 1.0 if steps else min(1.0, 1.0 / max(np.linalg.norm(gradient), np.finfo(float).tiny))
        for _ in range(NUMERICS.line_search_halvings):
            trial = K + length * direction
            trial_value, trial_gradient = oracle(trial.reshape(shape))
            if np.isfinite(trial_value) and trial_value <= value + ARMIJO * length * slope:
                break
            length /= 2
        else:
            break
        trial_gradient = trial_gradient.ravel()
        step, change = trial - K, trial_gradient - gradient
        if step @ change > NUMERICS.curvature_rtol * np.linalg.norm(step) * np.linalg.norm(change):  # curvature
            steps.append(step)
            changes.append(change)
            if len(steps) > MEMORY:
                steps.pop(0)
                changes.pop(0)
        relative = (value - trial_value) / max(abs(value), abs(trial_value), 1.0)
        K, value, gradient = trial, trial_value, trial_gradient
        if relative <= FTOL:
            break
    return K.reshape(shape)


def _riccati_min_rho(oracle: _FoldOracle, starts: list[np.ndarray], budget: int) -> np.ndarray:
    best = min(starts, key=oracle.value)
    candidate = _lbfgs(oracle, best, budget)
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


def synthesize_theorem3(system: AugmentedSystem, rho: float, *, objective: str = THEOREM3.default,
                        method: str = "riccati", K2=None, margin: float = DEFAULT_MARGIN,
                        budget: int = BUDGET) -> Theorem3Design:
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
    oracle = _FoldOracle(system, effort, rho, margin)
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
            note = ("from a gain read off K2, rays turned towards −∇ρ* (exact, at the fold) to where ρ*(K3) meets "
                    "ρ, until no turn lowers ‖K3‖")
    elif method == "lmi":
        K3, lmi_solves = _lmi_alternate(system, _lmi_start(system, None, True, margin), None, True, margin)
        lmi_solves += 1
        note = "convex restriction (min ρ), then alternating P/K3 LMIs minimising the effort-weighted ρ"
    else:
        K3 = _riccati_min_rho(oracle, [zero] + _starts(system, K2), budget)
        note = "L-BFGS on the effort-weighted ρ*(K3) with the exact fold gradient, from gains read off K2"

    rho_K3 = oracle.value(K3)
    if rho_K3 > rho:
        raise InfeasibleRho(INFEASIBLE_THEOREM3 % (rho, objective, rho_K3), rho_K3)
    P3 = fixed_gain_lyapunov(system, K3, rho, effort=effort, method=method, margin=margin)
    certificate = certify_theorem3(system, P3, K3, rho)
    epsilon = margin * float(np.linalg.norm(system.theorem3(K3, effort=effort).Q, 2))
    return Theorem3Design(K3, P3, float(rho), float(rho_K3), float(rho_open_loop), certificate, objective, method,
                          oracle.calls + lmi_solves, note, epsilon)
