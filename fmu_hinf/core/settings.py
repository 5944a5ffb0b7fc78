"""The numerical settings of the package and of its native twin: one immutable table.

Tolerances, iteration budgets, margins and limits that the Python numerics and the C numerics of the
native FMUs (``fmus/numerics``, ``fmus/fmi``) must share live here and nowhere else. The Python modules
read them from :data:`NUMERICS`; the native build generates ``settings.h`` from the same table
(:func:`c_header`), so no such number is written by hand in C, and changing one here changes both sides.

Examples
--------
>>> NUMERICS.time_tolerance
1e-09
>>> print(c_header().splitlines()[4])
#define TIME_TOLERANCE 1e-09 /* relative tolerance under which two times are the same communication point */
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


def _setting(value, meaning: str):
    return field(default=value, metadata={"meaning": meaning})


@dataclass(frozen=True)
class NumericalSettings:
    """Every setting, with what it means (the field's ``meaning``, also the comment in ``settings.h``)."""

    # -- time and values -------------------------------------------------------------------------
    time_tolerance: float = _setting(1e-9, "relative tolerance under which two times are the same communication "
                                           "point")
    largest_value: float = _setting(1e50, "the largest magnitude an input may have: products of a few such numbers "
                                          "stay finite")
    grid_max_steps: int = _setting(2**31 - 1, "the most steps of h the communication grid takes between two events "
                                              "(a step's index fits 32 bits)")
    # -- certificates and margins ----------------------------------------------------------------
    certificate_rtol: float = _setting(1e-9, "certificate tolerance relative to the data scale")
    design_margin: float = _setting(1e-6, "design margin: designs satisfy H(P) = -margin |Q| I, a strict certificate")
    negative_axis_rtol: float = _setting(1e-10, "an eigenvalue this close (relative) to the closed negative real axis "
                                                "is on it")
    logm_square_roots: int = _setting(60, "native: square roots the matrix logarithm takes at most to bring its "
                                          "argument near I")
    logm_series_terms: int = _setting(100, "native: terms of the matrix logarithm's atanh series at most")
    square_root_iterations: int = _setting(100, "native: Denman-Beavers iterations allowed to one matrix square root")
    # -- generalised Lyapunov equations ----------------------------------------------------------
    kronecker_limit: int = _setting(12, "largest size solved by one dense Kronecker solve")
    max_sweeps: int = _setting(40, "fixed-point sweeps allowed before the Krylov solver takes over")
    lyapunov_rtol: float = _setting(1e-13, "relative tolerance of a generalised Lyapunov solve")
    gmres_restart: int = _setting(60, "GMRES on the generalised Lyapunov operator: steps before a restart")
    gmres_cycles: int = _setting(200, "GMRES on the generalised Lyapunov operator: restart cycles allowed")
    # -- Riccati (Newton) route ------------------------------------------------------------------
    newton_rtol: float = _setting(1e-11, "Newton's method on H(P) = -eps I stops at this residual (relative)")
    newton_steps: int = _setting(60, "Newton steps allowed to a cold start")
    newton_divergence: float = _setting(1e12, "a Newton iterate whose scale exceeds this diverges")
    bisection_steps: int = _setting(12, "Newton steps allowed to a warm-started trial inside the rho bisection")
    min_rho_rtol: float = _setting(1e-7, "relative width at which the bisection for the smallest rho stops")
    min_rho_start: float = _setting(1e-3, "the bisection for the smallest rho starts no lower than this")
    min_rho_floor: float = _setting(1e-12, "relative to its start, the smallest rho the bisection looks for")
    feasible_doublings: int = _setting(60, "doublings of the starting rho tried before the bisection for the smallest "
                                           "rho gives up finding a feasible one")
    lq_iterations: int = _setting(500, "iterations allowed to the disturbance-free (rho = infinity) solution that "
                                       "starts Newton's method")
    lq_discount_doublings: int = _setting(200, "native: doublings of the discount that make K = 0 stabilise, before "
                                               "the disturbance-free solution's homotopy gives up")
    lq_homotopy_steps: int = _setting(400, "native: lowerings of the discount the disturbance-free solution's "
                                           "homotopy takes at most")
    lq_discount_floor: float = _setting(1e-3, "native: a discount below this is lowered straight to 0")
    lq_discount_rtol: float = _setting(1e-12, "native: the homotopy gives up (not stabilisable) when a discount "
                                              "cannot be lowered by this much (relative)")
    covariance_kronecker_limit: int = _setting(32, "largest size of a dense Kronecker solve for the boundary "
                                                   "covariance")
    fold_limit: int = _setting(24, "largest size for which Newton's method runs on the fold")
    fold_steps: int = _setting(30, "Newton steps allowed on the fold")
    fold_start_rtol: float = _setting(1e-3, "relative width of the bracket that starts Newton's method on the fold")
    fold_newton_gamma_rtol: float = _setting(1e-14, "Newton's method on the fold (dense route) stops at a step in "
                                                    "rho^2 this small relative to rho^2 (and one in P within "
                                                    "fold_newton_rtol)")
    fold_newton_rtol: float = _setting(1e-12, "Newton's method on the fold (dense route): the step in P it stops "
                                              "at, relative to max(1, |P|)")
    null_direction_sweeps: int = _setting(4, "inverse-iteration sweeps for the closed-loop operator's eigenvector "
                                             "nearest 0, the start of Newton's method on the fold")
    null_vector_sweeps: int = _setting(3, "inverse-iteration sweeps for the left null vector that tests a fold")
    fold_bisection_rtol: float = _setting(1e-9, "relative width of the bracket where the fold is bisected")
    fold_shift: float = _setting(1e-8, "relative shift of the closed-loop operator that tests a fold for the "
                                       "stabilising one")
    fold_approach_rtol: float = _setting(0.3, "above the fold limit: the predicted relative distance to the fold at "
                                              "which Newton's method takes over from following the branch")
    fold_approach_steps: int = _setting(40, "above the fold limit: Riccati solves allowed to follow the branch "
                                            "towards the fold")
    fold_approach_rounds: int = _setting(3, "above the fold limit: starts Newton's method on the fold gets, each "
                                            "ten times closer than the last, before the bisection")
    fold_operator_rtol: float = _setting(1e-10, "above the fold limit: Newton's method on the fold stops at a step "
                                                "of this relative size (the next would be below the solves' noise)")
    fold_gmres_rtol: float = _setting(1e-10, "above the fold limit: relative residual of GMRES on a Newton step's "
                                             "extended system")
    fold_gmres_cycles: int = _setting(1, "above the fold limit: GMRES restart cycles allowed to a Newton step or to a "
                                         "solve of the fold's test")
    fold_preconditioner_gap: float = _setting(1e-6, "above the fold limit: the drift that preconditions a Newton "
                                                    "step is shifted to keep its eigenvalues this far (relative to "
                                                    "max |Ac|) left of 0, where its Lyapunov operator would be "
                                                    "singular")
    fold_test_rtol: float = _setting(1e-6, "above the fold limit: relative residual aimed at by the solves of the "
                                           "fold's test (whose outcome is verified, not trusted)")
    settle_rounds: int = _setting(4, "designs tried to find the smallest rho both stages meet after an infeasible one")
    settle_step: float = _setting(1e-6, "relative step up between two such designs")
    # -- Theorem 3 optimisers --------------------------------------------------------------------
    slack: float = _setting(1e-3, "the min-norm design aims at rho / (1 + slack): the certificate keeps a margin")
    budget: int = _setting(200, "iterations allowed to the Theorem 3 optimisers")
    gtol: float = _setting(1e-9, "L-BFGS gradient tolerance")
    ftol: float = _setting(1e-12, "L-BFGS relative decrease tolerance")
    memory: int = _setting(10, "L-BFGS pairs kept")
    armijo: float = _setting(1e-4, "L-BFGS sufficient-decrease constant")
    line_search_halvings: int = _setting(40, "L-BFGS: halvings of the step allowed in one line search")
    curvature_rtol: float = _setting(1e-14, "L-BFGS keeps a pair only with this much curvature (relative)")
    norm_decrease_rtol: float = _setting(1e-12, "min-norm walk: a gain counts as smaller only by this much (relative)")
    ray_steps: int = _setting(60, "min-norm walk: steps on a ray")
    ray_start_scales: int = _setting(12, "min-norm walk: a start gain is scaled by 1, 2, ... 2^(this - 1) until its "
                                         "ray reaches the target rho")
    ray_rtol: float = _setting(1e-10, "min-norm walk: relative tolerance on a ray")
    min_turn: float = _setting(1e-6, "min-norm walk: smallest turn towards -grad rho*")
    # -- sizes -----------------------------------------------------------------------------------
    native_state_limit: int = _setting(64, "the largest plant state dimension n a native FMU is built for "
                                           "(its controller's augmented system is 2n)")
    # -- the change detector of an adapting controller -------------------------------------------
    threshold_draws: int = _setting(400_000, "simulated windows behind a detection threshold: the false-alarm "
                                             "rate it gives is within about 1.6 % (relative) of the asked one at "
                                             "0.01")
    threshold_seed: int = _setting(20251215, "the seed of PCG64 that simulates a detection threshold, so that "
                                             "every executor and FMU computes the same one")
    rounding_floor: float = _setting(1e-9, "residuals below this fraction of the reference's size count as "
                                           "rounding (the detector's covariance is at least its square)")
    min_calibration: int = _setting(3, "the fewest residuals a calibration of the detector takes")
    min_relearn_samples: int = _setting(2, "the fewest fresh samples a re-learning takes (one difference)")
    native_detector_limit: int = _setting(256, "the most calibration residuals, residuals per test window, or "
                                               "fresh samples a native adapting controller keeps")

    def items(self):
        """(name, value, meaning) of every setting, in the table's order."""
        return [(item.name, getattr(self, item.name), item.metadata["meaning"]) for item in dataclasses.fields(self)]


NUMERICS = NumericalSettings()
"""The settings in force (a frozen instance: nothing changes them at run time)."""


def _c_literal(value) -> str:
    # repr of a float reads back as the same double in C; an int stays an int
    return repr(value) if isinstance(value, int) else repr(float(value))


def c_header(settings: NumericalSettings = NUMERICS) -> str:
    """``settings.h``: every setting as a C macro (``TIME_TOLERANCE``), generated, never edited."""
    lines = ["/* generated by fmu_hinf.core.settings from its table; do not edit */", "#ifndef SETTINGS_H",
             "#define SETTINGS_H", ""]
    lines += [f"#define {name.upper()} {_c_literal(value)} /* {meaning} */" for name, value, meaning in settings.items()]
    return "\n".join(lines + ["", "#endif", ""])
