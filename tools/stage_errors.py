"""Stage-wise tracking error and both sides of (★) for the built-in examples.

    python tools/stage_errors.py [--paths 1000]

Prints, per example: RMS |e| in each stage over the Monte Carlo paths (± one
standard error), and (★) on stages 2 and 3 by exact moments — for the
scenario's disturbances and for the worst case v*, in the setting of the
theorems (model with Âr, feedback on x̃(t)).
"""

from __future__ import annotations

import argparse
import warnings

from fmu_hinf import builtin_scenarios, exact_moments, load_scenario, run_monte_carlo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=1000)
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="cvxpy")
    print(f"RMS |e| per stage over {args.paths} paths (± standard error)")
    print(f"{'scenario':10s} {'stage 1':>20s} {'stage 2':>20s} {'stage 3':>20s}  decreasing")
    star_rows = []
    for name in builtin_scenarios():
        scenario = load_scenario(name)
        if not scenario.single_model:
            continue  # a reference that changes has no exact moments (example4: see tools/bench_adaptation.py)
        mc = run_monte_carlo(scenario, args.paths)
        rms, se = mc.stage_rms_e()
        cells = [f"{value:.4g} ± {error:.1g}" for value, error in zip(rms, se)]
        print(f"{name:10s} {cells[0]:>20s} {cells[1]:>20s} {cells[2]:>20s}  {'yes' if rms[0] > rms[1] > rms[2] else 'NO'}")
        for disturbance in ("scenario", "worst-case"):
            moments = exact_moments(scenario, mc.design, model="design", control="continuous",
                                    disturbance=disturbance)
            for stage in (2, 3):
                lhs, rhs = moments.star(mc.design.rho, stage)
                star_rows.append((name, disturbance, stage, lhs, rhs))
    print("\n(★) by exact moments: E∫(e'Qe + u'Ru) ≤ E[x̃'Px̃](stage start) + ρ² E∫|v|²")
    print(f"{'scenario':10s} {'disturbance':11s} {'stage':>5s} {'LHS':>12s} {'RHS':>12s} {'LHS/RHS':>9s}")
    for name, disturbance, stage, lhs, rhs in star_rows:
        print(f"{name:10s} {disturbance:11s} {stage:5d} {lhs:12.6g} {rhs:12.6g} {lhs / rhs:9.5f}")


if __name__ == "__main__":
    main()
