"""Engine benchmark: path-steps per second on Example 3, from one run.

    python tools/bench_engine.py [--paths 100000] [--loop-paths 40] [--json]

Compares, on the same closed loop and the same Brownian increments:
  * the vectorised driver with the compiled (numba) kernel — end to end, and
    the kernel alone (increments already drawn) — the kernel generated for the
    loop's dimensions against the general one it replaced (the baseline, run
    here too), with their ratio, and against itself computing every product
    (the structural zeros of the coefficients not left out);
  * the vectorised numpy driver (the reference implementation);
  * a straightforward per-path Python loop over the same step functions;
  * sdeint (itoEuler, handed our increments), if it is installed;
and reports the cost of drawing the increments themselves: one stream per
path, derived from the run's SeedSequence (the reproducibility contract),
drawn by the compiled streams, and by a numpy Generator per path (the same
numbers). Then the peak memory of a whole Monte Carlo run of 10⁵ and 10⁶ paths
(the arrays it allocates, traced), and the kernel's scaling with the state dimension
(n = 2, 6, 12, 24, random stable plants) in path-steps/s and in the floating-
point operations per second the kernel's own count of its arithmetic gives, and the end-to-end
figure with the widest vectors (fmu_hinf.core.vector_width) against LLVM's default preference,
each in a fresh process.
Nothing here is asserted.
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

from bench_common import random_plant, stable_matrix


def rate(path_steps: float, seconds: float) -> float:
    return path_steps / seconds


def end_to_end(scenario, design, paths: int, *, second_moments: bool = True, chunk: int | None = None) -> float:
    """Path-steps/s of a whole compiled Monte Carlo run, compiled outside the timing, the best of three (a run's
    speed moves with what else the machine does)."""
    run_monte_carlo(scenario, 256, design=design, engine="numba")
    chunking = {} if chunk is None else {"chunk": chunk}
    best = float("inf")
    for _ in range(3):
        started = time.perf_counter()
        run_monte_carlo(scenario, paths, design=design, engine="numba", second_moments=second_moments, **chunking)
        best = min(best, time.perf_counter() - started)
    return rate(paths * (scenario.grid().size - 1), best)


def measure(paths: int, loop_paths: int) -> dict:
    scenario = load_scenario("example3")
    design = design_scenario(scenario)
    times = scenario.grid()
    steps = times.size - 1
    report = {"scenario": "example3", "steps": steps, "paths": paths}

    for label, limit, second_moments in (("kernel_end_to_end_general", 0, True),
                                         ("kernel_end_to_end", kernel.UNROLLED_LIMIT, True),
                                         ("kernel_end_to_end_without_second_moments", kernel.UNROLLED_LIMIT, False)):
        default, kernel.UNROLLED_LIMIT = kernel.UNROLLED_LIMIT, limit  # 0: every n takes the general kernel
        try:
            report[label] = end_to_end(scenario, design, paths, second_moments=second_moments,
                                       chunk=min(paths, 20_000))
        finally:
            kernel.UNROLLED_LIMIT = default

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
    for label, options in (("_general", {"unrolled": False}), ("_every_product", {"structural_zeros": False}),
                           ("", {})):
        for second_moments in (True, False):
            kernel.accumulate(loop, maps, inputs.dW[:256], **options)  # compiled outside the timing
            started = time.perf_counter()
            kernel.accumulate(loop, maps, inputs.dW, second_moments=second_moments, **options)
            key = "kernel_only" + label + ("" if second_moments else "_without_second_moments")
            report[key] = rate(paths * steps, time.perf_counter() - started)
    structure = kernel.structure(loop, maps)
    report["flops_per_path_step"] = {"generated": structure.flops(),
                                     "every_product": kernel.Structure.dense(loop.n, scenario.plant.nu).flops()}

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


VECTOR_WIDTH_RUN = """
import json, sys
sys.path.insert(0, TOOLS)
from bench_engine import end_to_end
from fmu_hinf import design_scenario, load_scenario

scenario = load_scenario("example3")
print(json.dumps(end_to_end(scenario, design_scenario(scenario), PATHS, second_moments=False)))
"""


def vector_widths(paths: int) -> dict:
    """End-to-end path-steps/s (no second moments) with the widest vectors and with LLVM's default, each in a
    fresh process: numba reads its code-generation features once, when it is imported."""
    import os
    import subprocess
    import sys
    rates = {}
    for label, environment in (("widest", {}), ("llvm_default", {"FMU_HINF_VECTOR_WIDTH": "default"})):
        env = {key: value for key, value in os.environ.items() if key != "NUMBA_CPU_FEATURES"}
        program = VECTOR_WIDTH_RUN.replace("TOOLS", repr(os.path.dirname(os.path.abspath(__file__)))).replace(
            "PATHS", str(paths))
        done = subprocess.run([sys.executable, "-c", program], check=True, capture_output=True, text=True,
                              env={**env, **environment})
        rates[label] = json.loads(done.stdout.strip().splitlines()[-1])
    return rates


def peak_memory(paths: int) -> float:
    """Peak MiB of the arrays a Monte Carlo run of ``paths`` paths on Example 3 allocates (numpy reports its
    allocations to tracemalloc), the kernel compiled beforehand."""
    import tracemalloc
    scenario = load_scenario("example3")
    run_monte_carlo(scenario, 256)
    tracemalloc.start()
    try:
        run_monte_carlo(scenario, paths)
        return tracemalloc.get_traced_memory()[1] / 2 ** 20
    finally:
        tracemalloc.stop()


def scaled_scenario(n: int):
    """A random stable plant of n states and a random stable reference. The kernel's speed does not depend on
    the gains, so the samples are random (one trajectory's samples are ill-conditioned beyond a few states)
    and the design is discounted past the estimate's abscissa."""
    from fmu_hinf.core.estimation import estimate
    from fmu_hinf.core.scenario import Scenario
    from fmu_hinf.core.signals import SIGNALS, parse_signal
    rng = np.random.default_rng(n)
    plant = random_plant(rng, n, diffusion=0.1 / np.sqrt(n), random_x0=True)
    Ar, times = stable_matrix(rng, n), 0.05 * np.arange(2 * n + 2)
    samples = rng.standard_normal((n, times.size))
    abscissa = np.linalg.eigvals(estimate(times, samples).Ar_hat).real.max()
    disturbances = {name: parse_signal(name, "zero", 1) for name in SIGNALS}
    return Scenario(name=f"n{n}", title="", plant=plant, B3=rng.standard_normal((n, 1)), Ar_true=Ar, replay=True,
                    Q=np.eye(n), R=np.eye(plant.nu), rho=50.0, times=times, Xr=samples, T1=times[-1] + 2.0,
                    Tf=times[-1] + 4.0, h=0.01, disturbances=disturbances).replace(
        theorem3="min-norm", discount=max(0.0, abscissa) + 0.5)


def scaling(paths: int) -> list[dict]:
    rows = []
    for n in (2, 6, 12, 24):
        scenario = scaled_scenario(n)
        design = design_scenario(scenario)
        loop = closed_loop(scenario, design)
        maps = step_maps(loop)
        dW = exogenous_inputs(scenario, scenario.grid(), paths).dW
        kernel.accumulate(loop, maps, dW[:256])  # compile once, outside the timing
        started = time.perf_counter()
        kernel.accumulate(loop, maps, dW)
        per_second = rate(paths * dW.shape[1], time.perf_counter() - started)
        # the general kernel computes every product; a generated one only those its structure has
        flops = (kernel.structure(loop, maps) if kernel.generated(n)
                 else kernel.Structure.dense(n, scenario.plant.nu)).flops()
        rows.append({"n": n, "nu": scenario.plant.nu, "kernel": "generated" if kernel.generated(n)
                     else "general", "path_steps_per_second": per_second, "flops_per_path_step": flops,
                     "gflops": per_second * flops / 1e9})
    return rows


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
    report["peak_memory_mib"] = {str(paths): peak_memory(paths) for paths in (10 ** 5, 10 ** 6)}
    report["scaling"] = scaling(min(args.paths, 50_000))
    report["vector_widths"] = vector_widths(args.paths)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    loop = report["per_path_loop"]
    print(f"Example 3: {report['steps']} steps, {report['paths']} paths (path-steps per second; × = per-path loop)")
    rows = [("compiled kernel, end to end (increments drawn too)", "kernel_end_to_end"),
            ("  the same, no per-step second moments (as montecarlo runs)", "kernel_end_to_end_without_second_moments"),
            ("  baseline: the general kernel, end to end", "kernel_end_to_end_general"),
            ("compiled kernel alone", "kernel_only"),
            ("  the same, every product computed (no structural zeros left out)", "kernel_only_every_product"),
            ("  baseline: the general kernel alone", "kernel_only_general"),
            ("compiled kernel alone, no per-step second moments", "kernel_only_without_second_moments"),
            ("  the same, every product computed", "kernel_only_every_product_without_second_moments"),
            ("  baseline: the general kernel alone, no second moments", "kernel_only_general_without_second_moments"),
            ("numpy vectorised driver (reference)", "numpy_vectorised"),
            ("per-path Python loop, same step functions", "per_path_loop"),
            ("sdeint itoEuler, per path", "sdeint"),
            ("drawing the increments only (compiled streams, fresh array)", "increments_only"),
            ("drawing the increments only (compiled streams, reused buffer)", "increments_only_reused_buffer"),
            ("drawing the increments only (a numpy Generator per path)", "increments_numpy_generators")]
    for label, key in rows:
        value = report[key]
        if value is None:
            print(f"  {label:66s} not installed")
        else:
            print(f"  {label:66s} {value:10.3g}   {value / loop:8.0f}×")
    print(f"  generated / general kernel: {report['kernel_only'] / report['kernel_only_general']:.2f}× alone, "
          f"{report['kernel_end_to_end'] / report['kernel_end_to_end_general']:.2f}× end to end; leaving out the "
          f"structural zeros ({report['flops_per_path_step']['generated']} instead of "
          f"{report['flops_per_path_step']['every_product']} flops per path-step): "
          f"{report['kernel_only'] / report['kernel_only_every_product']:.2f}× alone")
    widths = report["vector_widths"]
    print(f"  vector width (end to end, no second moments, each in a fresh process): widest "
          f"{widths['widest']:.3g}, LLVM's default {widths['llvm_default']:.3g} "
          f"({widths['widest'] / widths['llvm_default']:.2f}×)")
    memory = report["peak_memory_mib"]
    print("Peak memory of the arrays of a whole run (traced): "
          + ", ".join(f"{int(paths):,} paths {mib:.0f} MiB" for paths, mib in memory.items()))
    print("Kernel scaling with n (random stable plants, nu = n/2):")
    print("     n  kernel      path-steps/s   flops/path-step   GFLOP/s")
    for row in report["scaling"]:
        print(f"  {row['n']:4d}  {row['kernel']:9s}  {row['path_steps_per_second']:12.3g}   "
              f"{row['flops_per_path_step']:15d}   {row['gflops']:7.1f}")


if __name__ == "__main__":
    main()
