"""Monte Carlo on a dask cluster: 2 workers against 1, and the merge cost per chunk, from one run.

    python tools/bench_cluster.py [--scenario example3] [--paths 400000] [--chunk 10000] [--repeat 3] [--json]

Runs the same Monte Carlo (the compiled kernel, no per-point second moments, as `fmu-hinf montecarlo`
runs it) in this process and on dask ``LocalCluster``s of 1 and 2 worker processes
(`fmu_hinf.app.cluster.run_monte_carlo_on_cluster` against the cluster's address, started before any
timing and warmed up by one run, so the workers have loaded the kernel), and reports
  * wall times, best of ``--repeat``: in this process with the kernel on 1 thread and on every core,
    and on each cluster with one kernel thread per worker (what adding a worker machine adds);
  * 2 workers over 1, and over this process;
  * the cost per chunk of the distribution: the 1-worker cluster's time minus this process's on one
    thread, per chunk (submitting, moving the plan and the chunk's statistics, the scheduler);
  * the merge's own cost per chunk (`MonteCarloMerge.add`, in the driver, timed over the run's chunks)
    and the size of what a chunk sends back.
Each cluster run is checked to equal the one in this process bit for bit. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import time

import numpy as np

from bench_common import timed
from fmu_hinf import load_scenario
from fmu_hinf.analysis import kernel
from fmu_hinf.analysis.montecarlo import MonteCarloMerge, chunk_statistics, plan_monte_carlo, run_monte_carlo
from fmu_hinf.app.cluster import run_monte_carlo_on_cluster
from fmu_hinf.app.sweep import local_cluster

FIELDS = ("mean", "path_mean", "path_covariance")


def same(run, reference) -> bool:
    return all(np.array_equal(getattr(run, name), getattr(reference, name)) for name in FIELDS)


def on_cluster(workers: int, threads: int, scenario, options: dict, reference, repeat: int) -> float:
    with local_cluster(workers, {"NUMBA_NUM_THREADS": str(threads)}) as cluster:
        run = lambda: run_monte_carlo_on_cluster(scenario, scheduler=cluster.scheduler_address,  # noqa: E731
                                                 **options)
        if not same(run(), reference):  # the warm-up run: each worker loads the kernel
            raise SystemExit(f"the {workers}-worker run differs from the one in this process")
        seconds, last = timed(run, repeat)
    if not same(last, reference):
        raise SystemExit(f"the {workers}-worker run differs from the one in this process")
    return seconds


def merge_cost(scenario, options: dict) -> tuple[float, int, int]:
    """Seconds per chunk that `MonteCarloMerge.add` takes, the bytes of one chunk's statistics, the chunks."""
    plan = plan_monte_carlo(scenario, options["paths"], chunk=options["chunk"], second_moments=False)
    chunks = [chunk_statistics(plan, first) for first in plan.firsts]
    best = float("inf")
    for _ in range(5):
        merge = MonteCarloMerge(plan)
        started = time.perf_counter()
        for chunk in chunks:
            merge.add(chunk)
        best = min(best, (time.perf_counter() - started) / len(chunks))
    return best, len(pickle.dumps(chunks[0])), len(chunks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example3")
    parser.add_argument("--paths", type=int, default=400_000)
    parser.add_argument("--chunk", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of each; the fastest counts")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    options = {"paths": args.paths, "chunk": args.chunk, "second_moments": False}
    cores = os.cpu_count() or 1
    reference = run_monte_carlo(scenario, **options)  # compiles or loads the kernel once, before any timing
    in_process, _ = timed(lambda: run_monte_carlo(scenario, **options), args.repeat)
    kernel.numba.set_num_threads(1)
    one_thread, _ = timed(lambda: run_monte_carlo(scenario, **options), args.repeat)
    kernel.numba.set_num_threads(cores)
    one = on_cluster(1, 1, scenario, options, reference, args.repeat)
    two = on_cluster(2, 1, scenario, options, reference, args.repeat)
    merge, size, chunks = merge_cost(scenario, options)
    steps = scenario.grid().size - 1
    report = {
        "scenario": args.scenario, "paths": args.paths, "chunk": args.chunk, "chunks": chunks, "cores": cores,
        "steps": steps, "in_process": in_process, "in_process_one_thread": one_thread,
        "one_worker": one, "two_workers": two,
        "speedup_two_over_one": one / two, "speedup_two_over_in_process": in_process / two,
        "distribution_cost_per_chunk": (one - one_thread) / chunks, "merge_per_chunk": merge,
        "chunk_result_bytes": size, "bit_identical": True,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return
    rate = lambda seconds: args.paths * steps / seconds  # noqa: E731
    print(f"{args.scenario}: {args.paths} paths of {steps} steps in {chunks} chunks of {args.chunk} "
          f"({cores} cores); every cluster run equals the one in this process bit for bit")
    for label, seconds in (("this process, kernel on 1 thread", one_thread),
                           (f"this process, kernel on {cores} threads", in_process),
                           ("1 worker (1 kernel thread)", one), ("2 workers (1 kernel thread each)", two)):
        print(f"  {label:44s} {seconds:7.2f} s  {rate(seconds):.3g} path-steps/s")
    print(f"  2 workers / 1: {report['speedup_two_over_one']:.2f}x; 2 workers / this process: "
          f"{report['speedup_two_over_in_process']:.2f}x")
    print(f"  distribution cost per chunk {report['distribution_cost_per_chunk'] * 1e3:.1f} ms; merge per chunk "
          f"{merge * 1e6:.1f} µs; a chunk's statistics {size:,} bytes")


if __name__ == "__main__":
    main()
