"""The design pipeline: samples → Âr → augmented system → K2 (Theorem 2) and K3 (Theorem 3).

The controller FMU calls :func:`design_from_samples` at tN; the CLI calls
:func:`design_scenario`. Both return a :class:`Design` whose certificates
have been checked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .certificates import Certificate
from .estimation import Estimate, estimate
from .scenario import DesignOptions, Scenario, load_scenario
from .systems import AugmentedSystem, Plant
from .theorem2 import Theorem2Design, min_rho_theorem2, synthesize_theorem2
from .theorem3 import Theorem3Design, synthesize_theorem3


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


def design_from_samples(plant: Plant, B3, Q, R, rho: float, times, samples, options: DesignOptions = DesignOptions(),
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
    clock = {}
    started = time.perf_counter()
    est = estimate(times, samples, options.estimator)
    system = AugmentedSystem(plant, est.Ar_hat, B3, Q, R, discount=options.discount)
    clock["estimation"] = time.perf_counter() - started
    started = time.perf_counter()
    stage2 = synthesize_theorem2(system, rho, method=options.method, margin=options.margin)
    clock["theorem2"] = time.perf_counter() - started
    rho_min = None
    if with_rho_min:
        started = time.perf_counter()
        rho_min = min_rho_theorem2(system, method=options.method, margin=options.margin, rho_start=rho)
        clock["rho_min"] = time.perf_counter() - started
    started = time.perf_counter()
    stage3 = synthesize_theorem3(system, rho, objective=options.theorem3, method=options.method, K2=stage2.K2,
                                 margin=options.margin)
    clock["theorem3"] = time.perf_counter() - started
    return Design(est, system, stage2, stage3, rho_min, options, clock)


def design_scenario(scenario, *, rho: float | None = None, **option_changes) -> Design:
    """Design the hybrid controller for a scenario (name, path or :class:`Scenario`).

    Keyword arguments override the scenario's design options
    (``method``, ``estimator``, ``theorem3``, ``discount``, ``margin``).
    """
    scenario: Scenario = load_scenario(scenario)
    options = scenario.design
    changes = {key: value for key, value in option_changes.items() if value is not None}
    if changes:
        options = DesignOptions(**{**options.__dict__, **changes})
    return design_from_samples(scenario.plant, scenario.B3, scenario.Q, scenario.R,
                               scenario.rho if rho is None else rho, scenario.times, scenario.Xr, options)


def format_design(design: Design, title: str = "") -> str:
    """A readable table of a design: estimate, diagnostics, gains, ρ and certificate margins."""
    fmt = lambda matrix: np.array2string(np.asarray(matrix), precision=4, suppress_small=True,  # noqa: E731
                                         max_line_width=100)
    est, s3 = design.estimate, design.stage3
    lines = [title] if title else []
    lines += [
        f"Theorem 1 estimate ({est.method}):",
        f"  Âr =\n{_indent(fmt(est.Ar_hat))}",
        f"  rank(Xr Xr') = {est.rank} of {est.Ar_hat.shape[0]}   condition number = {est.condition_number:.4g}"
        f"   residual = {est.residual_norm:.4g}",
        f"  (Xr Xr')⁻¹ from the first N samples =\n{_indent(fmt(est.inv_XrXrT_N))}",
        f"  (Xr Xr')⁻¹ from all N+1 samples (as the paper prints it) =\n{_indent(fmt(est.inv_XrXrT_N1))}",
        f"Theorem 2 (state feedback, {design.stage2.method}: {design.stage2.detail}):",
        f"  ρ = {design.rho:.6g}" + (f"   smallest feasible ρ = {design.rho_min:.6g}" if design.rho_min is not None else ""),
        f"  K2 =\n{_indent(fmt(design.K2))}",
        f"  {design.stage2.certificate.summary()}",
        f"Theorem 3 (error feedback, {s3.objective}, {s3.method}):",
        f"  K3 =\n{_indent(fmt(s3.K3))}",
        f"  smallest ρ of this K3 = {s3.rho_K3:.6g}   of K3 = 0 (open loop) = {s3.rho_open_loop:.6g}",
        f"  {s3.certificate.summary()}",
        f"  {s3.note}",
        "time: " + ", ".join(f"{part} {seconds * 1e3:.0f} ms" for part, seconds in design.seconds.items()),
    ]
    return "\n".join(lines)


def _indent(text: str, prefix: str = "    ") -> str:
    return "\n".join(prefix + line for line in text.splitlines())


def certificate_rows(certificates: dict[str, Certificate]) -> list[str]:
    """One summary line per named certificate."""
    return [f"{name}: {certificate.summary()}" for name, certificate in certificates.items()]
