"""Example 1 against the paper, and Theorem 3's open-loop levels on all examples, from one run.

    python tools/paper_table.py

Prints what ``docs/theory.md`` quotes: the estimate and (Xr Xr')⁻¹ against the
paper's printed values, the certificates of the paper's P2 and K3, the
certificates of two wrong P's, the smallest feasible ρ by both routes, the ρ
that K3 = 0 attains on every example, and the effort-weighted K3 of Example 1.
"""

from __future__ import annotations

import warnings

import numpy as np

from fmu_hinf import builtin_scenarios, design_scenario, load_scenario
from fmu_hinf.core.estimation import estimate_difference
from fmu_hinf.core.systems import AugmentedSystem
from fmu_hinf.synthesis.certificates import certify_theorem2, certify_theorem3
from fmu_hinf.synthesis.error_feedback import fixed_gain_min_rho
from fmu_hinf.synthesis.state_feedback import min_rho_theorem2


def main() -> None:
    warnings.filterwarnings("ignore", module="cvxpy")
    scenario = load_scenario("example1")
    paper = {key: np.array(value) for key, value in scenario.paper.items() if isinstance(value, list)}
    estimate = estimate_difference(scenario.times, scenario.Xr)
    system = AugmentedSystem(scenario.plant, estimate.Ar_hat, scenario.B3, scenario.Q, scenario.R)
    print("Example 1 against the paper")
    print(f"  âr                             paper {paper['Ar_hat'][0, 0]:.4f}   ours {estimate.Ar_hat[0, 0]:.4f}")
    print(f"  (Xr Xr')⁻¹, all N+1 samples    paper {paper['inv_XrXrT'][0, 0]:.4f}   ours "
          f"{estimate.inv_XrXrT_N1[0, 0]:.4f} (first N, as Theorem 1 uses: {estimate.inv_XrXrT_N[0, 0]:.4f})")
    h1 = certify_theorem2(system, paper["P2"], 0.9)
    h2 = certify_theorem3(system, paper["P2"], paper["K3"], 0.9)
    print(f"  paper's P2 at ρ = 0.9          λmax(H1) = {h1.max_eig_H:.3f}  [{'pass' if h1.passed else 'FAIL'}]")
    print(f"  paper's K3 with P3 = P2        λmax(H2) = {h2.max_eig_H:.3f}  [{'pass' if h2.passed else 'FAIL'}]")
    for label, P in (("0.3 · P2", 0.3 * paper["P2"]), ("P2, off-diagonal sign flipped", paper["P2"] * [[1, -1], [-1, 1]])):
        wrong = certify_theorem2(system, P, 0.9)
        print(f"  {label:30s} λmax(H1) = {wrong.max_eig_H:+.2f}  [{'pass' if wrong.passed else 'rejected'}]")
    riccati, lmi = (min_rho_theorem2(system, method=method) for method in ("riccati", "lmi"))
    print(f"  smallest feasible ρ (Theorem 2)  Riccati {riccati:.6f}   LMI {lmi:.6f}   "
          f"relative difference {abs(riccati - lmi) / riccati:.1e}")
    print("\nTheorem 3: the smallest ρ of K3 = 0 (the open loop) against the scenario's ρ")
    for name in builtin_scenarios():
        other = load_scenario(name)
        other_estimate = estimate_difference(other.times, other.Xr)
        other_system = AugmentedSystem(other.plant, other_estimate.Ar_hat, other.B3, other.Q, other.R)
        open_loop = fixed_gain_min_rho(other_system, np.zeros((other.plant.nu, other.n)))
        print(f"  {name}: {open_loop:.4g} against ρ = {other.rho:g}")
    design = design_scenario(scenario)
    print(f"\nExample 1, effort-weighted K3 = {design.K3[0, 0]:.4f}, attaining ρ = {design.stage3.rho_K3:.5f} "
          f"(the paper's K3: {paper['K3'][0, 0]:.4f})")


if __name__ == "__main__":
    main()
