"""Sweep benchmark: 2 dask workers against 1 for the co-simulation backend, from one run.

    python tools/bench_sweep.py [--scenario example3] [--seeds 60] [--repeat 3] [--json]

Runs the same co-simulation sweep (grid ρ × seeds, the four FMUs through the
fmpy master) on a 1-worker and a 2-worker ``LocalCluster`` (single-threaded
worker processes, `fmu_hinf.app.sweep.LOCAL_CLUSTER_CONFIG`) and in this process, and reports
  * the speed-up of 2 workers over 1, cold (the first sweep on a fresh
    cluster: each worker imports the package and stores and loads its FMUs)
    and warm (the fastest of ``--repeat`` further sweeps on the same cluster,
    which reuse the loaded FMUs; the designs are made again, once per grid
    point, in every sweep);
  * the per-task overhead: wall time × workers minus the time the tasks and
    the grid points' designs themselves took, per task (scheduling, transfers,
    idle workers at the end), and the round trip of an empty task
    (submit → result).
Cluster start-up is timed separately; the FMU sets are built before any
timing starts. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from distributed import Client, wait

from fmu_hinf import load_scenario
from fmu_hinf.app.sweep import build_fmu_sets, expand, local_cluster, point_key, run_sweep


def timed_sweep(scenario, grid, seeds, scheduler, folder) -> dict:
    started = time.perf_counter()
    rows = run_sweep(scenario, grid, seeds, backend="cosim", scheduler=scheduler, folder=folder)
    elapsed = time.perf_counter() - started
    if not all(row["feasible"] for row in rows):
        raise SystemExit(f"a benchmark task failed: {next(row['reason'] for row in rows if not row['feasible'])}")
    designs = {point_key({name: row[name] for name in grid}): row["design_time"] for row in rows}
    return {"elapsed": elapsed, "task_time": sum(row["wall_time"] for row in rows), "tasks": len(rows),
            "design_time": sum(designs.values())}


def empty_task_round_trip(client: Client, count: int = 400) -> float:
    started = time.perf_counter()
    wait(client.map(int, range(count), pure=False))
    return (time.perf_counter() - started) / count


def on_cluster(workers: int, scenario, grid, seeds, folder, repeat: int) -> dict:
    started = time.perf_counter()
    with local_cluster(workers) as cluster, Client(cluster) as client:
        startup = time.perf_counter() - started
        cold = timed_sweep(scenario, grid, seeds, cluster.scheduler_address, folder)
        warm = min((timed_sweep(scenario, grid, seeds, cluster.scheduler_address, folder) for _ in range(repeat)),
                   key=lambda run: run["elapsed"])
        empty = empty_task_round_trip(client)
    overhead = lambda run: (run["elapsed"] * workers - run["task_time"] - run["design_time"]) / run["tasks"]  # noqa: E731
    return {"workers": workers, "startup": startup, "cold": cold, "warm": warm,
            "overhead_per_task_cold": overhead(cold), "overhead_per_task_warm": overhead(warm),
            "empty_task_round_trip": empty}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example3")
    parser.add_argument("--rho", default="1.0,1.5", help="the ρ grid (comma separated)")
    parser.add_argument("--seeds", type=int, default=60, help="seeds per grid point")
    parser.add_argument("--repeat", type=int, default=3, help="warm sweeps per cluster; the fastest counts")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    grid = {"rho": [float(value) for value in args.rho.split(",")]}
    folder = tempfile.mkdtemp(prefix="fmu_hinf_bench_sweep_")
    scenario = load_scenario(args.scenario)
    build_fmu_sets(scenario, expand(grid, 1), folder)  # built before any timing
    serial = timed_sweep(scenario, grid, args.seeds, "serial", folder)
    one = on_cluster(1, scenario, grid, args.seeds, folder, args.repeat)
    two = on_cluster(2, scenario, grid, args.seeds, folder, args.repeat)
    report = {
        "scenario": args.scenario, "tasks": serial["tasks"], "mean_task_time": serial["task_time"] / serial["tasks"],
        "serial_in_process": serial["elapsed"], "one_worker": one, "two_workers": two,
        "speedup_cold": one["cold"]["elapsed"] / two["cold"]["elapsed"],
        "speedup_warm": one["warm"]["elapsed"] / two["warm"]["elapsed"],
        "speedup_over_serial": serial["elapsed"] / two["warm"]["elapsed"],
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{args.scenario}: {report['tasks']} co-simulation tasks, {report['mean_task_time'] * 1e3:.1f} ms each "
          f"+ {serial['design_time']:.2f} s of design (serial in this process {serial['elapsed']:.2f} s)")
    for run in (one, two):
        print(f"  {run['workers']} worker(s): start-up {run['startup']:.2f} s, cold sweep {run['cold']['elapsed']:.2f} s,"
              f" warm sweep {run['warm']['elapsed']:.2f} s; scheduler overhead per task "
              f"{run['overhead_per_task_warm'] * 1e3:.2f} ms (warm), empty-task round trip "
              f"{run['empty_task_round_trip'] * 1e3:.2f} ms")
    print(f"  speed-up 2 workers / 1: {report['speedup_warm']:.2f}x warm, {report['speedup_cold']:.2f}x cold; "
          f"2 workers / serial in this process: {report['speedup_over_serial']:.2f}x")


if __name__ == "__main__":
    main()
