"""Co-simulation benchmark on Example 3, from one run.

    python tools/bench_cosim.py [--repeat 3] [--json]

Reports steps per second of
  * the master's 4-FMU Gauss–Seidel loop (``Master.run``: connections,
    stage checks, recording);
  * a bare loop making only the same FMI calls on the same FMUs, with the same
    preallocated ctypes buffers and nothing else — the floor for any master;
  * the single-path numpy engine (``fmu_hinf.simulate``).
The controller is given the designed gains (``use_given_gains``), so all three
time stepping, not the synthesis at tN. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import time
import warnings

import numpy as np

from fmu_hinf import design_scenario, load_scenario, simulate
from fmu_hinf.cosim.master import Master
from fmu_hinf.dynamics.controller import Gains
from fmu_hinf.fmu.build import ensure_fmus


def given_gains(design) -> dict:
    return {"controller": {"use_given_gains": True, "K2_given": design.K2, "K3_given": design.K3,
                           "P2_given": design.P2, "P3_given": design.P3}}


def master_loop(scenario, fmus, parameters) -> float:
    with Master(scenario, fmus) as master:
        master.initialize(parameters=parameters)
        started = time.perf_counter()
        master.run()
        return (master.times.size - 1) / (time.perf_counter() - started)


def bare_loop(scenario, fmus, parameters) -> float:
    """The same fmi2GetReal/SetReal/GetInteger/DoStep calls the master makes, in the same order, and nothing else."""
    with Master(scenario, fmus) as master:
        master.initialize(parameters=parameters)
        times = master.times
        reads, writes, steps = master._reads, master._writes, master._steps
        order = master._order
        early, late = [reads[role] for role in order["read", False]], [reads[role] for role in order["read", True]]
        inputs_late = [writes[role] for role in order["write", True]]
        inputs_early = [writes[role] for role in order["write", False]]
        outputs, exogenous, draws = master._outputs.values, master._exogenous_slice, master.inputs
        stage = (master._stage_get, master._stage_refs, master._stage_value)
        started = time.perf_counter()
        for k in range(times.size - 1):
            t, h = times[k], times[k + 1] - times[k]
            outputs[exogenous] = draws[k]
            for get, refs, size, view in early:
                get(refs, size, view)
            for set_, refs, size, values, gather in inputs_late:
                values.values[:] = outputs[gather]
                set_(refs, size, values.buffer)
            for get, refs, size, view in late:
                get(refs, size, view)
            stage[0](stage[1], 1, stage[2])
            for set_, refs, size, values, gather in inputs_early:
                values.values[:] = outputs[gather]
                set_(refs, size, values.buffer)
            for do_step in steps:
                do_step(t, h, 1)
        return (times.size - 1) / (time.perf_counter() - started)


def engine_loop(scenario, design) -> float:
    gains = Gains(design.K2, design.K3, design.P2, design.P3)
    started = time.perf_counter()
    run = simulate(scenario, 1, gains=gains)
    return run.u.shape[1] / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs of each loop; the best is reported")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="cvxpy")
    scenario = load_scenario("example3")
    fmus = ensure_fmus(scenario)
    design = design_scenario(scenario)
    parameters = given_gains(design)
    report = {
        "master": max(master_loop(scenario, fmus, parameters) for _ in range(args.repeat)),
        "bare_fmi_calls": max(bare_loop(scenario, fmus, parameters) for _ in range(args.repeat)),
        "numpy_engine_single_path": max(engine_loop(scenario, design) for _ in range(args.repeat)),
    }
    report["master_overhead"] = report["bare_fmi_calls"] / report["master"]
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print("Example 3, 650 steps, 4 FMUs (steps per second, best of", args.repeat, "runs)")
    print(f"  master (Gauss-Seidel, recording, stage checks)  {report['master']:10.0f}")
    print(f"  bare loop, the same FMI calls only              {report['bare_fmi_calls']:10.0f}")
    print(f"  master overhead over the bare calls             {report['master_overhead']:10.2f}x")
    print(f"  single-path numpy engine                        {report['numpy_engine_single_path']:10.0f}")


if __name__ == "__main__":
    main()
