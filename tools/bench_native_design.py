"""Native design benchmark: the C twin's design at tN on plants of realistic size, against the Python design.

    python tools/bench_native_design.py [--sizes 20 40 60] [--repeat 3] [--effort-repeat 1]
                                        [--effort-limit 60] [--rho 300] [--json]

What the native controller does at tN — Theorem 1, Theorem 2 and Theorem 3 with their certificates, no
smallest-ρ bisection — on random stable plants of n states (tests/large_plants.py: 2 inputs, augmented
system 2n, 2n + 1 noisy samples of the reference), for both Theorem 3 objectives: in the native numerics
(fmus/numerics compiled with the FMUs' flags, called through ctypes) and in Python (single-threaded
BLAS). Times are the best of --repeat runs (--effort-repeat for the effort objective, whose designs take
tens of seconds at n = 60), wall clock and CPU of this process; CPU is what "on one core" means on a
shared machine. Alongside: how far the two designs are apart (Âr and K2 relative, ρ(K3)). Nothing here
is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fmu_hinf.synthesis.pipeline import design_from_samples

# the ctypes harness of the C numerics and the plants the tests check the native design on live with the tests
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from large_plants import large_plant_scenario  # noqa: E402
from native_numerics import DESIGN_OK, Numerics  # noqa: E402


def best_of(function, repeat: int):
    """(best wall seconds, best CPU seconds, the last result) of ``repeat`` calls."""
    wall = cpu = float("inf")
    result = None
    for _ in range(repeat):
        started, started_cpu = time.perf_counter(), time.process_time()
        result = function()
        wall, cpu = min(wall, time.perf_counter() - started), min(cpu, time.process_time() - started_cpu)
    return wall, cpu, result


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def row(numerics: Numerics, n: int, objective: str, rho: float, repeat: int) -> dict:
    scenario, seed = large_plant_scenario(n, rho=rho, theorem3=objective)
    c_wall, c_cpu, (status, message, out, result) = best_of(lambda: numerics.design(scenario), repeat)
    if status != DESIGN_OK:
        raise SystemExit(f"n = {n}, {objective}: the native design failed: {message}")
    py_wall, py_cpu, design = best_of(lambda: design_from_samples(
        scenario.plant, scenario.B3, scenario.Q, scenario.R, scenario.rho, scenario.times, scenario.Xr,
        scenario.design, with_rho_min=False), repeat)
    return {"n": n, "augmented": 2 * n, "seed": seed, "objective": objective, "rho": rho,
            "c_wall_s": c_wall, "c_cpu_s": c_cpu, "python_wall_s": py_wall, "python_cpu_s": py_cpu,
            "python_stages_s": design.seconds, "rho_K3": result.rho_K3, "python_rho_K3": design.stage3.rho_K3,
            "Ar_hat_rel": relative(out["Ar_hat"], design.estimate.Ar_hat), "K2_rel": relative(out["K2"], design.K2),
            "rho_K3_rel": abs(result.rho_K3 - design.stage3.rho_K3) / design.stage3.rho_K3,
            "certified": bool(result.cert2_max_eig <= 0 and result.cert3_max_eig <= 0
                              and design.stage2.certificate.passed and design.stage3.certificate.passed)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 60])
    parser.add_argument("--repeat", type=int, default=3, help="runs per min-norm design (the best is reported)")
    parser.add_argument("--effort-repeat", type=int, default=1, help="runs per effort design")
    parser.add_argument("--effort-limit", type=int, default=60, help="largest n designed with the effort objective")
    parser.add_argument("--rho", type=float, default=300.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_native_design_") as folder:
        numerics = Numerics(Path(folder))
        rows = [row(numerics, n, "min-norm", args.rho, args.repeat) for n in args.sizes]
        rows += [row(numerics, n, "effort", args.rho, args.effort_repeat) for n in args.sizes if n <= args.effort_limit]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"Design at tN, ρ = {args.rho:g}: native (C) and Python, best of {args.repeat} (min-norm) / "
          f"{args.effort_repeat} (effort); CPU of this process, wall in brackets")
    print("     n   2n  objective        C                   Python            C/Py   ρ(K3)        "
          "|ΔÂr|   |ΔK2|    |Δρ(K3)|  certified")
    for r in rows:
        print(f"  {r['n']:4d} {r['augmented']:4d}  {r['objective']:9s} {r['c_cpu_s']:8.3f} s ({r['c_wall_s']:7.3f})"
              f" {r['python_cpu_s']:8.3f} s ({r['python_wall_s']:7.3f}) {r['c_cpu_s'] / r['python_cpu_s']:6.2f}"
              f"  {r['rho_K3']:11.6g} {r['Ar_hat_rel']:8.1e} {r['K2_rel']:8.1e} {r['rho_K3_rel']:8.1e}  "
              f"{'yes' if r['certified'] else 'NO'}")
    stages = [f"n = {r['n']} {r['objective']}: "
              + ", ".join(f"{key} {value:.3f}" for key, value in r["python_stages_s"].items()) for r in rows]
    print("\nPython's stages (s): " + "; ".join(stages))


if __name__ == "__main__":
    main()
