"""The design pipeline: samples → Âr → augmented system → K2 (Theorem 2) and K3 (Theorem 3).

The hybrid controller calls :func:`design_from_samples` at tN; users call
:func:`design_scenario`. Both return a :class:`Design` whose certificates
have been checked.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..core.errors import InfeasibleRho, InputError
from ..core.messages import BOTH_STAGES, NO_LEVEL
from ..core.settings import NUMERICS
from ..core.estimation import Estimate, estimate
from ..core.options import DesignOptions
from ..core.scenario import Scenario
from ..core.systems import AugmentedSystem, Plant
from ..core.threads import single_threaded
from ..core.validation import as_positive
from .error_feedback import Theorem3Design, synthesize_theorem3
from .state_feedback import Theorem2Design, min_rho_theorem2, synthesize_theorem2


@dataclass(frozen=True)
class Design:
    """A complete hybrid-controller design.

    Attributes
    ----------
    estimate : Estimate
    system : AugmentedSystem
    stage2 : Theorem2Design
    stage3 : Theorem3Design
    rho_min : float or None
        Smallest feasible ρ for Theorem 2 (``None`` when not asked for).
    options : DesignOptions
    seconds : dict
        Wall time of each part.
    """

    estimate: Estimate
    system: AugmentedSystem
    stage2: Theorem2Design
    stage3: Theorem3Design
    rho_min: float | None
    options: DesignOptions
    seconds: dict

    @property
    def rho(self) -> float:
        return self.stage2.rho

    @property
    def K2(self) -> np.ndarray:
        return self.stage2.K2

    @property
    def K3(self) -> np.ndarray:
        return self.stage3.K3

    @property
    def P2(self) -> np.ndarray:
        return self.stage2.P2

    @property
    def P3(self) -> np.ndarray:
        return self.stage3.P3

    def worst_case_gain(self, stage: int) -> np.ndarray:
        """``L`` with ``v* = L x̃`` for stage 2 (from P2) or stage 3 (from P3)."""
        return self.system.worst_case_gain(self.P2 if stage == 2 else self.P3, self.rho)

    def summary(self) -> dict:
        """What the controller reports of the design: its certificates' margins and the ρ its K3 attains."""
        return {"cert2_max_eig": self.stage2.certificate.max_eig_H, "cert3_max_eig": self.stage3.certificate.max_eig_H,
                "cert2_min_eig_M": self.stage2.certificate.min_eig_M,
                "cert3_min_eig_M": self.stage3.certificate.min_eig_M, "rho_K3": self.stage3.rho_K3}

    def to_dict(self) -> dict:
        """JSON-ready summary; matrices as lists of rows."""
        rows = lambda matrix: np.asarray(matrix).tolist()  # noqa: E731
        cert = lambda certificate: {  # noqa: E731
            "max_eig_H": certificate.max_eig_H, "min_eig_P": certificate.min_eig_P,
            "min_eig_M": certificate.min_eig_M, "tolerance": certificate.tolerance, "passed": certificate.passed}
        est = self.estimate
        return {
            "Ar_hat": rows(est.Ar_hat), "estimator": est.method,
            "inv_XrXrT_N": rows(est.inv_XrXrT_N), "inv_XrXrT_N1": rows(est.inv_XrXrT_N1),
            "rank": est.rank, "condition_number": est.condition_number, "residual_norm": est.residual_norm,
            "rho": self.rho, "rho_min": self.rho_min, "method": self.options.method,
            "P2": rows(self.P2), "K2": rows(self.K2), "P3": rows(self.P3), "K3": rows(self.K3),
            "cert2_max_eig": self.stage2.certificate.max_eig_H, "cert3_max_eig": self.stage3.certificate.max_eig_H,
            "certificate2": cert(self.stage2.certificate), "certificate3": cert(self.stage3.certificate),
            "theorem3": {"objective": self.stage3.objective, "rho_K3": self.stage3.rho_K3,
                         "rho_open_loop": self.stage3.rho_open_loop, "evaluations": self.stage3.evaluations,
                         "note": self.stage3.note},
            "discount": self.system.discount, "margin": self.options.margin, "seconds": self.seconds,
        }


@single_threaded
def design_from_samples(plant: Plant, B3, Q, R, rho: float, times, samples, options: DesignOptions | None = None,
                        *, with_rho_min: bool = True) -> Design:
    """Estimate Âr from samples and design both gains (what the controller does at tN).

    Parameters
    ----------
    plant : Plant
    B3, Q, R : array_like
    rho : float
    times, samples : array_like
        Observation times t0 … tN and the recorded xr (n × (N+1)).
    options : DesignOptions
        Estimator, synthesis route, Theorem 3 objective, discount, margin.
    with_rho_min : bool
        Also compute the smallest feasible ρ of Theorem 2 (a bisection).

    Returns
    -------
    Design

    Raises
    ------
    InputError
        For bad data, an infeasible ρ or a non-Hurwitz Âr, naming the field.
    """
    options = options or DesignOptions()
    rho = as_positive("rho", rho)
    started = time.perf_counter()
    est = estimate(times, samples, options.estimator)
    return _designed(est, plant, B3, Q, R, rho, options, with_rho_min, {"estimation": time.perf_counter() - started})


def _stages(system: AugmentedSystem, rho: float, options: DesignOptions, clock: dict):
    """Theorem 2, then Theorem 3 from its K2, at level ρ."""
    started = time.perf_counter()
    stage2 = synthesize_theorem2(system, rho, method=options.method, margin=options.margin)
    clock["theorem2"] = time.perf_counter() - started
    started = time.perf_counter()
    stage3 = synthesize_theorem3(system, rho, objective=options.theorem3, method=options.method, K2=stage2.K2,
                                 margin=options.margin)
    clock["theorem3"] = time.perf_counter() - started
    return stage2, stage3


def _rounded_up(value: float, digits: int = 6) -> float:
    """``value`` rounded up to ``digits`` significant digits: the level a message gives is one that works as
    typed."""
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(value)))
    return math.ceil(value * scale) / scale


def _smallest_for_both(system: AugmentedSystem, options: DesignOptions, first: InfeasibleRho) -> InfeasibleRho:
    """The infeasibility of a stage, restated with the smallest ρ (to six digits) that both stages meet.

    From the level the failing stage was found to meet, each round designs both stages; a stage that fails says
    what it meets, which becomes the next level. A level that passes is what the message gives.
    """
    # Theorem 3's best gain starts from K2, which moves with ρ: a few rounds settle the level
    level = first.smallest
    for _ in range(NUMERICS.settle_rounds):
        level = _rounded_up(level)
        try:
            _stages(system, level, options, {})
        except InfeasibleRho as again:
            level = max(again.smallest, level * (1 + NUMERICS.settle_step))
            continue
        return InfeasibleRho(first.reason + BOTH_STAGES % level, level)
    return InfeasibleRho(first.reason + NO_LEVEL % level, level)


def _designed(est: Estimate, plant: Plant, B3, Q, R, rho: float, options: DesignOptions, with_rho_min: bool,
              clock: dict) -> Design:
    """Theorems 2 and 3 on the augmented system of an estimate (``clock``: the wall times so far).

    An infeasible ρ is refused with the smallest ρ both stages meet, not the smallest of Theorem 2 alone.
    """
    system = AugmentedSystem(plant, est.Ar_hat, B3, Q, R, discount=options.discount)
    try:
        stage2, stage3 = _stages(system, rho, options, clock)
    except InfeasibleRho as infeasible:
        raise _smallest_for_both(system, options, infeasible) from None
    rho_min = None
    if with_rho_min:
        started = time.perf_counter()
        rho_min = min_rho_theorem2(system, method=options.method, margin=options.margin, rho_start=rho)
        clock["rho_min"] = time.perf_counter() - started
    return Design(est, system, stage2, stage3, rho_min, options, clock)


@single_threaded
def design_from_estimate(est: Estimate, plant: Plant, B3, Q, R, rho: float,
                         options: DesignOptions | None = None) -> Design:
    """Design both gains on the augmented system of an estimate already made (an adapting controller checks
    the estimate's rank before it designs)."""
    return _designed(est, plant, B3, Q, R, as_positive("rho", rho), options or DesignOptions(), False, {})


def design_for_reference(plant: Plant, Ar, B3, Q, R, rho: float, options: DesignOptions | None = None) -> Design:
    """Design both gains for a known reference matrix Ar (no samples): what an oracle that is told Ar does.

    The estimate in the result is Ar itself (``method = "given"``, full rank, zero residual).
    """
    Ar = np.asarray(Ar, dtype=float)
    n = Ar.shape[0]
    given = Estimate(Ar, "given", n, 1.0, 0.0, np.zeros((n, n)), np.zeros((n, n)), 0)
    return design_from_estimate(given, plant, B3, Q, R, rho, options)


def design_scenario(scenario: Scenario, *, rho: float | None = None, **option_changes) -> Design:
    """Design the hybrid controller for a scenario from its observed samples.

    Parameters
    ----------
    scenario : Scenario
    rho : float, optional
        Attenuation level (default: the scenario's).
    **option_changes
        Override the scenario's design options (``method``, ``estimator``,
        ``theorem3``, ``discount``, ``margin``); ``None`` keeps the scenario's.

    Returns
    -------
    Design
        Both gains, each with a certificate that passed.

    Raises
    ------
    InputError
        For an infeasible ρ (the message gives the smallest feasible one), a
        non-Hurwitz Âr, or an unknown option.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> design = design_scenario(load_scenario("example1"))
    >>> round(float(design.estimate.Ar_hat[0, 0]), 4), design.stage2.certificate.passed
    (-1.5182, True)
    >>> round(design.rho_min, 6)
    0.740278
    """
    if not isinstance(scenario, Scenario):
        raise InputError("scenario", f"expected a Scenario (see fmu_hinf.load_scenario), got {type(scenario).__name__}")
    changes = {key: value for key, value in option_changes.items() if value is not None}
    unknown = sorted(set(changes) - set(DesignOptions.__dataclass_fields__))
    if unknown:
        raise InputError(f"design.{unknown[0]}", f"is not a design option ({', '.join(DesignOptions.__dataclass_fields__)})")
    options = DesignOptions(**{**scenario.design.__dict__, **changes})
    return design_from_samples(scenario.plant, scenario.B3, scenario.Q, scenario.R,
                               scenario.rho if rho is None else rho, scenario.times, scenario.Xr, options)
