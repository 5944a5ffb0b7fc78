"""Design-time benchmark: how long the Theorem 2/3 syntheses take, and how they scale.

    python tools/bench_design.py [--sizes 5 10 20 50] [--lmi-limit 50] [--json]

Reports, from one run on this machine:
  * Example 3: LMI min-ρ, the Riccati route (at the scenario ρ, and its min-ρ
    bisection), Theorem 3 (both routes, the scenario's objective);
  * random stable plants of n states (augmented size 2n): the LMI and the
    Riccati route at the same ρ (1.5 × the smallest), each result certified.
Times are wall-clock medians of a few repetitions; nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

from fmu_hinf import design_scenario, load_scenario
from fmu_hinf.core.estimation import estimate
from fmu_hinf.core.systems import AugmentedSystem
from fmu_hinf.core.threads import single_threaded
from fmu_hinf.synthesis.certificates import certify_theorem2
from fmu_hinf.synthesis.error_feedback import synthesize_theorem3
from fmu_hinf.synthesis.lmi import theorem2_lmi
from fmu_hinf.synthesis.state_feedback import min_rho_theorem2, synthesize_theorem2

from bench_common import random_plant, stable_matrix, timed


def random_system(n: int, seed: int) -> AugmentedSystem:
    rng = np.random.default_rng(seed)
    plant = random_plant(rng, n)
    return AugmentedSystem(plant, stable_matrix(rng, n), rng.standard_normal((n, 1)), np.eye(n), np.eye(plant.nu))


@single_threaded  # as the library's entry points run (a multithreaded BLAS is slower on these sizes)
def example3() -> dict:
    scenario = load_scenario("example3")
    system = AugmentedSystem(scenario.plant, estimate(scenario.times, scenario.Xr).Ar_hat, scenario.B3,
                             scenario.Q, scenario.R)
    rho = scenario.rho
    K2 = synthesize_theorem2(system, rho).K2
    rows = {
        "lmi_min_rho_s": timed(lambda: min_rho_theorem2(system, method="lmi"))[0],
        "lmi_at_rho_s": timed(lambda: synthesize_theorem2(system, rho, method="lmi"))[0],
        "riccati_at_rho_s": timed(lambda: synthesize_theorem2(system, rho, method="riccati"), 10)[0],
        "riccati_min_rho_s": timed(lambda: min_rho_theorem2(system, method="riccati"))[0],
    }
    for method in ("riccati", "lmi"):
        seconds, design = timed(lambda: synthesize_theorem3(system, rho, objective=scenario.design.theorem3,
                                                            method=method, K2=K2), 1)
        rows[f"theorem3_{method}_s"] = seconds
        rows[f"theorem3_{method}_rho_K3"] = design.rho_K3
    rows["full_design_s"] = timed(lambda: design_scenario(scenario), 1)[0]
    return rows


@single_threaded
def scaling(sizes, lmi_limit: int) -> list[dict]:
    rows = []
    for n in sizes:
        system = random_system(n, seed=n)
        rho = 1.5 * min_rho_theorem2(system, method="riccati")
        riccati_s, riccati = timed(lambda: synthesize_theorem2(system, rho, method="riccati"), 3)
        row = {"n": n, "augmented": 2 * n, "rho": rho, "riccati_s": riccati_s,
               "riccati_certified": riccati.certificate.passed}
        if n <= lmi_limit:
            lmi_s, solution = timed(lambda: theorem2_lmi(system, rho), 1)
            row.update(lmi_s=lmi_s, lmi_certified=certify_theorem2(system, solution.P, rho).passed,
                       speedup=lmi_s / riccati_s)
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20, 50, 100])
    parser.add_argument("--lmi-limit", type=int, default=20,
                        help="largest n solved by the LMI (n = 20 takes about a minute, n = 50 runs out of memory)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="cvxpy")
    report = {"example3": example3(), "scaling": scaling(args.sizes, args.lmi_limit)}
    if args.json:
        print(json.dumps(report, indent=2))
        return
    ex3 = report["example3"]
    print("Example 3 (n = 6, augmented 12):")
    print(f"  LMI min ρ                 {ex3['lmi_min_rho_s'] * 1e3:9.1f} ms")
    print(f"  LMI at ρ = 0.8            {ex3['lmi_at_rho_s'] * 1e3:9.1f} ms")
    print(f"  Riccati at ρ = 0.8        {ex3['riccati_at_rho_s'] * 1e3:9.1f} ms   "
          f"({ex3['lmi_at_rho_s'] / ex3['riccati_at_rho_s']:.0f}× faster than the LMI at the same ρ, "
          f"{ex3['lmi_min_rho_s'] / ex3['riccati_at_rho_s']:.0f}× than the LMI min ρ)")
    print(f"  Riccati min ρ (bisection) {ex3['riccati_min_rho_s'] * 1e3:9.1f} ms   "
          f"({ex3['lmi_min_rho_s'] / ex3['riccati_min_rho_s']:.1f}× the LMI min ρ)")
    print(f"  Theorem 3, Riccati route  {ex3['theorem3_riccati_s'] * 1e3:9.1f} ms   ρ(K3) = {ex3['theorem3_riccati_rho_K3']:.6g}")
    print(f"  Theorem 3, LMI route      {ex3['theorem3_lmi_s'] * 1e3:9.1f} ms   ρ(K3) = {ex3['theorem3_lmi_rho_K3']:.6g}")
    print(f"  whole design (scenario)   {ex3['full_design_s'] * 1e3:9.1f} ms")
    print("\nRandom stable plants, Theorem 2 at the same ρ (1.5 × smallest):")
    print("     n   2n      Riccati        LMI   LMI/Riccati  certified")
    for row in report["scaling"]:
        lmi = f"{row['lmi_s'] * 1e3:9.1f} ms" if "lmi_s" in row else "   skipped"
        speed = f"{row['speedup']:10.0f}×" if "speedup" in row else "          -"
        cert = "yes" if row["riccati_certified"] and row.get("lmi_certified", True) else "NO"
        print(f"  {row['n']:4d} {row['augmented']:4d} {row['riccati_s'] * 1e3:9.1f} ms {lmi} {speed}  {cert}")


if __name__ == "__main__":
    main()
