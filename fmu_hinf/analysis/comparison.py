"""A Monte Carlo run beside the exact moments: the figures it estimates, and what they converge to.

The Monte Carlo estimates the moments of its scheme (Milstein or Euler–Maruyama on the grid); those are
computed exactly by :func:`~fmu_hinf.analysis.moments.scheme_moments`, so the two agree within the Monte
Carlo's standard error. The continuous-time loop the scheme discretises (:func:`exact_moments`) differs from
them by the weak error, which more paths do not reduce; and (★) as the theorems state it is that of the
design model under continuous feedback on x̃(t). :func:`monte_carlo_summary` puts the three side by side.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from .forks import fork_summary
from .moments import exact_moments, scheme_moments
from .montecarlo import MonteCarlo

STAGES = (2, 3)
"""The stages (★) is stated for."""


def _moment_figures(scenario: Scenario, mc: MonteCarlo, scheme: str) -> tuple[dict, list, dict | None, str | None]:
    """(★) sides, E|x(Tf)|² and RMS |e| by stage of the scheme's and the continuous loop's exact moments,
    (★) of the theorem's loop, the weak error, and why the moments are unknown (None when they are known)."""
    n, rho = scenario.n, scenario.rho
    try:
        of_scheme = scheme_moments(scenario, mc.design, scheme=scheme)
        continuous = exact_moments(scenario, mc.design)
        theorem = exact_moments(scenario, mc.design, model="design", control="continuous")
    except InputError as exc:
        unknown = {"star": [(None, None)] * len(STAGES), "final": None, "rms": [None] * 3}
        return {"scheme": unknown, "exact": unknown}, [(None, None)] * len(STAGES), None, str(exc)
    exact = {label: {"star": [m.star(rho, stage, riemann=True) for stage in STAGES],
                     "final": float(np.trace(m.second[-1][:n, :n])),
                     "rms": np.sqrt(m.integral("e2", riemann=True) / mc.durations).tolist()}
             for label, m in (("scheme", of_scheme), ("exact", continuous))}
    difference = lambda key, side: [a[side] - b[side] for a, b in zip(exact["scheme"][key],  # noqa: E731
                                                                      exact["exact"][key])]
    weak = {"star_lhs": difference("star", 0), "star_rhs": difference("star", 1),
            "E_x_Tf_squared": exact["scheme"]["final"] - exact["exact"]["final"],
            "stage_rms_e": [a - b for a, b in zip(exact["scheme"]["rms"], exact["exact"]["rms"])]}
    return exact, [theorem.star(rho, stage) for stage in STAGES], weak, None


def squared(unit: str | None) -> str | None:
    """The unit of a square: ``m`` → ``m²``, ``m/s`` → ``(m/s)²``; None stays None.

    Examples
    --------
    >>> squared("m"), squared("m/s"), squared(None)
    ('m²', '(m/s)²', None)
    """
    if unit is None:
        return None
    return f"{unit}²" if unit.isalnum() else f"({unit})²"


def summary_units(scenario: Scenario) -> dict:
    """The unit of every kind of figure a Monte Carlo summary holds (None where the scenario gives none).

    |e| and its statistics are in the unit of x — when every component shares one; ``e_components`` lists
    each component's. (★) is in the unit of e'Qe + u'Ru times seconds, ``s·[e'Qe + u'Ru]``: the weights Q and R
    carry whatever makes the two terms one unit, which the scenario does not say. The fork's RMS of u is
    R-weighted, √(E (1/T)∫u'Ru dt): in the unit of u where R = I.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> units = summary_units(load_scenario("example1").replace(units={"x": "m", "u": "N"}))
    >>> units["stage_rms_e"], units["E_x_Tf_squared"], units["fork_rms_u"], units["time"]
    ('m', 'm²', 'N', 's')
    """
    e, u = scenario.unit("e"), scenario.unit("u")
    return {"time": "s", "e_components": [scenario.unit("e", i) for i in range(scenario.n)],
            "stage_mean_e": e, "stage_rms_e": e, "E_x_Tf_squared": squared(e),
            "star": "s·[e'Qe + u'Ru]",
            "fork_rms_e": e, "fork_difference": e, "fork_rms_u": u if np.allclose(scenario.R, np.eye(len(scenario.R)))
            else "the unit of √(u'Ru)", "fork_ratio": "1", "fork_p_first_better": "1"}


def monte_carlo_summary(scenario: Scenario, mc: MonteCarlo, *, scheme: str | None = None,
                        antithetic: bool = False, fork=None) -> dict:
    """Every figure of a Monte Carlo run, with its standard error, beside the exact moments' figures.

    Parameters
    ----------
    scenario : Scenario
        The scenario the run simulated (its seed, ρ and adaptation are read).
    mc : MonteCarlo
    scheme : {"milstein", "em"}, optional
        The scheme the run used (default: the scenario's).
    antithetic : bool
        Whether the run used antithetic pairs (recorded).
    fork : Fork, optional
        A paired fork of the same scenario (:func:`~fmu_hinf.analysis.forks.run_fork`), summarised as ``fork``
        (:func:`~fmu_hinf.analysis.forks.fork_summary`).

    Returns
    -------
    dict
        Plain data (lists and floats, None where unknown): the stage statistics, both sides of (★) per stage
        from the Monte Carlo, the scheme's and the continuous loop's exact moments and the theorem's loop,
        E|x(Tf)|², the weak error, notes on what the columns mean, the stage windows (``windows``, s), the
        ``units`` of every kind of figure (:func:`summary_units`), and the ``fork`` (None without one).

    Examples
    --------
    >>> from fmu_hinf import load_scenario, run_monte_carlo
    >>> scenario = load_scenario("example1")
    >>> summary = monte_carlo_summary(scenario, run_monte_carlo(scenario, 200, second_moments=False))
    >>> summary["star_stages"], len(summary["stage_rms_e"]), summary["exact_note"] is None
    ([2, 3], 3, True)
    """
    scheme = scheme or scenario.scheme
    effort = mc.design.stage3.objective == "effort"
    star_mc = [mc.star(scenario.rho, stage, effort) for stage in STAGES]
    exact, star_theorem, weak, exact_note = _moment_figures(scenario, mc, scheme)
    redesigned = mc.adaptation["paths_redesigned"] if mc.adaptation is not None else 0.0
    # (★) is stated for one pair of gains; a path that re-designed ran others after its re-design
    star_note = None
    if redesigned:
        star_note = (f"{redesigned:.1%} of the paths re-designed: for them the Monte Carlo (★) columns, which weigh "
                     f"x̃ with the tN design's P2 and P3, are not the theorem's check"
                     + ("; the exact columns are the tN design's loop without re-designs" if exact_note is None
                        else ""))
    rms, rms_se = mc.stage_rms_e()
    mean, mean_se = mc.stage_mean_e()
    final = mc.final_x2()
    sides = lambda key, side: [pair[side] for pair in key]  # noqa: E731
    return {
        "scenario": scenario.name, "paths": mc.paths, "seed": scenario.seed, "scheme": scheme,
        "antithetic": antithetic,
        "stage_mean_e": mean, "stage_mean_e_se": mean_se, "stage_rms_e": rms, "stage_rms_e_se": rms_se,
        "star_stages": list(STAGES),
        "star_lhs_mc": [lhs[0] for lhs, _ in star_mc], "star_lhs_mc_se": [lhs[1] for lhs, _ in star_mc],
        "star_rhs_mc": [rhs[0] for _, rhs in star_mc], "star_rhs_mc_se": [rhs[1] for _, rhs in star_mc],
        "star_lhs_scheme": sides(exact["scheme"]["star"], 0), "star_rhs_scheme": sides(exact["scheme"]["star"], 1),
        "star_lhs_exact": sides(exact["exact"]["star"], 0), "star_rhs_exact": sides(exact["exact"]["star"], 1),
        "star_lhs_theorem": sides(star_theorem, 0), "star_rhs_theorem": sides(star_theorem, 1),
        "stage_rms_e_scheme": exact["scheme"]["rms"], "stage_rms_e_exact": exact["exact"]["rms"],
        "E_x_Tf_squared_mc": final[0], "E_x_Tf_squared_mc_se": final[1],
        "E_x_Tf_squared_scheme": exact["scheme"]["final"], "E_x_Tf_squared_exact": exact["exact"]["final"],
        "weak_error": weak, "exact_note": exact_note, "star_note": star_note, "adaptation": mc.adaptation,
        "windows": [[float(mc.t[:-1][mc.stage == s][0]), float(mc.t[1:][mc.stage == s][-1])] for s in (1, 2, 3)],
        "units": summary_units(scenario), "fork": None if fork is None else fork_summary(scenario, fork),
    }
