"""Engine benchmark: path-steps per second on Example 3, from one run.

    python tools/bench_engine.py [--paths 100000] [--loop-paths 40] [--json]

Compares, on the same closed loop and the same Brownian increments:
  * the vectorised driver with the compiled (numba) kernel — end to end, and
    the kernel alone (increments already drawn);
  * the vectorised numpy driver (the reference implementation);
  * a straightforward per-path Python loop over the same step functions;
  * sdeint (itoEuler, handed our increments), if it is installed;
and reports the cost of drawing the increments themselves: one stream per
path, derived from the run's SeedSequence (the reproducibility contract),
drawn by the compiled streams, and by a numpy Generator per path (the same
numbers). Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np

from fmu_hinf import design_scenario, load_scenario, run_monte_carlo, simulate
from fmu_hinf.analysis import kernel
from fmu_hinf.analysis.closed_loop import closed_loop, step_maps
from fmu_hinf.analysis.noise import brownian_increments, exogenous_inputs
from fmu_hinf.dynamics.controller import Gains


def rate(path_steps: float, seconds: float) -> float:
    return path_steps / seconds


def measure(paths: int, loop_paths: int) -> dict:
    scenario = load_scenario("example3")
    design = design_scenario(scenario)
    times = scenario.grid()
    steps = times.size - 1
    report = {"scenario": "example3", "steps": steps, "paths": paths}

    run_monte_carlo(scenario, 256, design=design, engine="numba")  # compile once, outside the timing
    started = time.perf_counter()
    run_monte_carlo(scenario, paths, design=design, engine="numba", chunk=min(paths, 20_000))
    report["kernel_end_to_end"] = rate(paths * steps, time.perf_counter() - started)

    started = time.perf_counter()
    inputs = exogenous_inputs(scenario, times, paths)
    report["increments_only"] = rate(paths * steps, time.perf_counter() - started)
    buffer = np.empty_like(inputs.dW)
    buffer.fill(0.0)  # touched: what the driver's reused buffer costs after its first chunk
    started = time.perf_counter()
    brownian_increments(scenario.seed, np.diff(times), paths, out=buffer)
    report["increments_only_reused_buffer"] = rate(paths * steps, time.perf_counter() - started)
    numpy_paths = min(paths, 20_000)
    started = time.perf_counter()
    brownian_increments(scenario.seed, np.diff(times), numpy_paths, compiled=False)
    report["increments_numpy_generators"] = rate(numpy_paths * steps, time.perf_counter() - started)
    loop = closed_loop(scenario, design)
    maps = step_maps(loop)
    for second_moments in (True, False):
        started = time.perf_counter()
        kernel.accumulate(loop, maps, inputs.dW, second_moments=second_moments)
        key = "kernel_only" + ("" if second_moments else "_without_second_moments")
        report[key] = rate(paths * steps, time.perf_counter() - started)

    started = time.perf_counter()
    run_monte_carlo(scenario, numpy_paths, design=design, engine="numpy", chunk=numpy_paths)
    report["numpy_vectorised"] = rate(numpy_paths * steps, time.perf_counter() - started)

    gains = Gains(design.K2, design.K3, design.P2, design.P3)
    started = time.perf_counter()
    for path in range(loop_paths):
        simulate(scenario, 1, first_path=path, gains=gains)
    report["per_path_loop"] = rate(loop_paths * steps, time.perf_counter() - started)

    try:
        report["sdeint"] = rate(loop_paths * steps, sdeint_loop(scenario, design, times, loop_paths))
    except ImportError:
        report["sdeint"] = None
    return report


def sdeint_loop(scenario, design, times, paths: int) -> float:
    """sdeint's itoEuler on the same three-stage loop (the stage drifts of the closed loop, no replay, no v)."""
    import sdeint

    from fmu_hinf.dynamics.controller import stage_at

    loop = closed_loop(scenario, design)

    def drift(y, t):
        return loop.stages[stage_at(t, scenario.tN, scenario.T1) - 1].drift @ y

    def diffusion(y, t):
        return (loop.stages[0].diffusion @ y)[:, None]

    y0 = np.r_[scenario.plant.x0, scenario.xr0]
    started = time.perf_counter()
    for path in range(paths):
        dW = exogenous_inputs(scenario, times, 1, first_path=path).dW.T
        sdeint.itoEuler(drift, diffusion, y0, times, dW=dW)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=100_000)
    parser.add_argument("--loop-paths", type=int, default=40)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="cvxpy")
    report = measure(args.paths, args.loop_paths)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    loop = report["per_path_loop"]
    print(f"Example 3: {report['steps']} steps, {report['paths']} paths (path-steps per second; × = per-path loop)")
    rows = [("compiled kernel, end to end (increments drawn too)", "kernel_end_to_end"),
            ("compiled kernel alone", "kernel_only"),
            ("compiled kernel alone, no per-step second moments", "kernel_only_without_second_moments"),
            ("numpy vectorised driver (reference)", "numpy_vectorised"),
            ("per-path Python loop, same step functions", "per_path_loop"),
            ("sdeint itoEuler, per path", "sdeint"),
            ("drawing the increments only (compiled streams, fresh array)", "increments_only"),
            ("drawing the increments only (compiled streams, reused buffer)", "increments_only_reused_buffer"),
            ("drawing the increments only (a numpy Generator per path)", "increments_numpy_generators")]
    for label, key in rows:
        value = report[key]
        if value is None:
            print(f"  {label:58s} not installed")
        else:
            print(f"  {label:58s} {value:10.3g}   {value / loop:8.0f}×")


if __name__ == "__main__":
    main()
