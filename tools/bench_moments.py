"""Exact-moments benchmark: the matrix-exponential propagator against integrating the moment equations.

    python tools/bench_moments.py [--json]

For each built-in example, from one run on this machine (wall-clock medians of a few repetitions):
  * ``exact_moments`` (one set of Van Loan exponentials per stage and step length, a few matrix-vector
    products per step) and the baseline it replaced, ``solve_ivp`` (DOP853, rtol 1e-11) on every step
    of the same equations, with the largest relative difference of their second moments;
  * ``scheme_moments``: the exact moments of the Milstein recursion itself;
for the sampled-data loop with the scenario's disturbances (what ``fmu-hinf montecarlo`` compares
with) and for the worst-case disturbance (where the noise reaches the reference too, so the
covariance has twice the dimension). Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fmu_hinf import design_scenario, load_scenario
from fmu_hinf.analysis.moments import _exact_moments_by_ode, exact_moments, scheme_moments
from fmu_hinf.app.scenario_files import builtin_scenarios
from fmu_hinf.core.threads import single_threaded

from bench_common import timed


@single_threaded
def measure() -> list[dict]:
    rows = []
    for name in builtin_scenarios():
        scenario = load_scenario(name)
        if not scenario.single_model:
            continue  # a reference that changes has no exact moments (example4: see tools/bench_adaptation.py)
        design = design_scenario(scenario)
        for disturbance in ("scenario", "worst-case"):
            fast_time, fast = timed(lambda: exact_moments(scenario, design, disturbance=disturbance), 5)
            ode_time, ode = timed(lambda: _exact_moments_by_ode(scenario, design, disturbance=disturbance), 1)
            scheme_time, _ = timed(lambda: scheme_moments(scenario, design, disturbance=disturbance), 5)
            difference = float(np.abs(fast.second - ode.second).max() / np.abs(ode.second).max())
            rows.append({"scenario": name, "n": scenario.n, "steps": int(scenario.grid().size - 1),
                         "disturbance": disturbance, "exact_moments_s": fast_time, "solve_ivp_s": ode_time,
                         "speedup": ode_time / fast_time, "relative_difference": difference,
                         "scheme_moments_s": scheme_time})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    rows = measure()
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print("| scenario | disturbance | exact_moments | solve_ivp (baseline) | speed-up | largest relative "
          "difference | scheme_moments |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['scenario']} (n = {row['n']}, {row['steps']} steps) | {row['disturbance']} | "
              f"{row['exact_moments_s'] * 1e3:.1f} ms | {row['solve_ivp_s'] * 1e3:.0f} ms | {row['speedup']:.0f}× | "
              f"{row['relative_difference']:.1e} | {row['scheme_moments_s'] * 1e3:.1f} ms |")


if __name__ == "__main__":
    main()
