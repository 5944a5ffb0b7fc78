"""Monte Carlo on a dask cluster: 2 workers against 1, and the cost per chunk, from one run.

    python tools/bench_cluster.py [--scenario example3] [--paths 400000] [--chunk 10000] [--repeat 3] [--json]

Runs the same Monte Carlo (the compiled kernel, no per-point second moments, as `fmu-hinf montecarlo`
runs it) in this process and on dask ``LocalCluster``s of 1 and 2 worker processes
(`fmu_hinf.app.cluster.run_monte_carlo_on_cluster` against the cluster's address; both clusters are
started before any timing and warmed up by one run, so their workers have loaded the kernel), and
reports
  * wall times, the best of ``--repeat`` rounds that time every configuration once each, in turn (so
    a change of the machine's load falls on all of them): in this process with the kernel on 1 thread
    and on every core, and on each cluster with one kernel thread per worker (what adding a worker
    machine adds);
  * 2 workers over 1, and over this process;
  * the cost per chunk: the round trip of one chunk through the 1-worker cluster (submit, the
    scheduler, the chunk's statistics back) minus the same chunk computed in this process on 1 thread,
    the best of the run's chunks; and the merge's own cost per chunk (`MonteCarloMerge.add`, in the
    driver), and the size of what a chunk sends back;
  * the machine's load average before and after (other jobs slow every figure down).
Each cluster run is checked to equal the one in this process bit for bit. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import time
from contextlib import ExitStack

import numpy as np
from distributed import Client

from fmu_hinf import load_scenario
from fmu_hinf.analysis import kernel
from fmu_hinf.analysis.montecarlo import MonteCarloMerge, chunk_statistics, plan_monte_carlo, run_monte_carlo
from fmu_hinf.app.cluster import _chunk, run_monte_carlo_on_cluster
from fmu_hinf.app.sweep import local_cluster

FIELDS = ("mean", "path_mean", "path_covariance")


def same(run, reference) -> bool:
    return all(np.array_equal(getattr(run, name), getattr(reference, name)) for name in FIELDS)


def seconds(function) -> tuple[float, object]:
    started = time.perf_counter()
    result = function()
    return time.perf_counter() - started, result


def in_process(scenario, options: dict, threads: int):
    def run():
        kernel.numba.set_num_threads(threads)
        return run_monte_carlo(scenario, **options)
    return run


def on_cluster(cluster, scenario, options: dict):
    return lambda: run_monte_carlo_on_cluster(scenario, scheduler=cluster.scheduler_address, **options)


def chunk_costs(cluster, scenario, options: dict) -> dict:
    """Per chunk: the best round trip through the cluster minus the best computation here (1 thread), the merge,
    and the bytes a chunk sends back."""
    plan = plan_monte_carlo(scenario, options["paths"], chunk=options["chunk"], second_moments=False)
    kernel.numba.set_num_threads(1)
    here, chunks = [], []
    for first in plan.firsts:
        elapsed, chunk = seconds(lambda: chunk_statistics(plan, first))
        here.append(elapsed)
        chunks.append(chunk)
    trips = []
    with Client(cluster) as client:
        shared = client.scatter(plan, broadcast=True)
        for first in plan.firsts:
            trips.append(seconds(lambda: client.submit(_chunk, shared, first, None, pure=False).result())[0])
    merges = []
    for _ in range(5):
        merge = MonteCarloMerge(plan)
        merges.append(seconds(lambda: [merge.add(chunk) for chunk in chunks])[0] / len(chunks))
    return {"chunks": len(chunks), "compute_here": min(here), "round_trip": min(trips),
            "overhead": min(trips) - min(here), "merge": min(merges), "bytes": len(pickle.dumps(chunks[0]))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example3")
    parser.add_argument("--paths", type=int, default=400_000)
    parser.add_argument("--chunk", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3, help="rounds of timed runs; the fastest of each counts")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    load_before = os.getloadavg()[0]  # what else ran on the machine: timings move with it
    options = {"paths": args.paths, "chunk": args.chunk, "second_moments": False}
    cores = os.cpu_count() or 1
    reference = run_monte_carlo(scenario, **options)  # compiles or loads the kernel once, before any timing
    with ExitStack() as stack:
        one, two = (stack.enter_context(local_cluster(workers, {"NUMBA_NUM_THREADS": "1"})) for workers in (1, 2))
        runs = {"in_process_one_thread": in_process(scenario, options, 1),
                "in_process": in_process(scenario, options, cores),
                "one_worker": on_cluster(one, scenario, options), "two_workers": on_cluster(two, scenario, options)}
        for name in ("one_worker", "two_workers"):  # warm-up: each worker loads the kernel
            if not same(runs[name](), reference):
                raise SystemExit(f"{name}: the cluster run differs from the one in this process")
        best = dict.fromkeys(runs, float("inf"))
        for _ in range(args.repeat):
            for name, run in runs.items():
                elapsed, result = seconds(run)
                if not same(result, reference):
                    raise SystemExit(f"{name}: the run differs from the first one in this process")
                best[name] = min(best[name], elapsed)
        costs = chunk_costs(one, scenario, options)
    kernel.numba.set_num_threads(cores)
    steps = scenario.grid().size - 1
    report = {"scenario": args.scenario, "paths": args.paths, "chunk": args.chunk, "cores": cores, "steps": steps,
              **best, "speedup_two_over_one": best["one_worker"] / best["two_workers"],
              "speedup_two_over_in_process": best["in_process"] / best["two_workers"], "per_chunk": costs,
              "bit_identical": True, "load_average": [load_before, os.getloadavg()[0]]}
    if args.json:
        print(json.dumps(report, indent=2))
        return
    rate = lambda elapsed: args.paths * steps / elapsed  # noqa: E731
    print(f"{args.scenario}: {args.paths} paths of {steps} steps in {costs['chunks']} chunks of {args.chunk} "
          f"({cores} cores, load average {load_before:.1f} before and {report['load_average'][1]:.1f} after); every "
          f"cluster run equals the one in this process bit for bit")
    for label, name in (("this process, kernel on 1 thread", "in_process_one_thread"),
                        (f"this process, kernel on {cores} threads", "in_process"),
                        ("1 worker (1 kernel thread)", "one_worker"), ("2 workers (1 kernel thread each)", "two_workers")):
        print(f"  {label:40s} {best[name]:7.2f} s  {rate(best[name]):.3g} path-steps/s")
    print(f"  2 workers / 1: {report['speedup_two_over_one']:.2f}x; 2 workers / this process: "
          f"{report['speedup_two_over_in_process']:.2f}x")
    print(f"  per chunk: computed here {costs['compute_here'] * 1e3:.1f} ms, through the cluster "
          f"{costs['round_trip'] * 1e3:.1f} ms (overhead {costs['overhead'] * 1e3:.1f} ms); merge "
          f"{costs['merge'] * 1e6:.1f} µs; {costs['bytes']:,} bytes back")


if __name__ == "__main__":
    main()
