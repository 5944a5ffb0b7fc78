"""Co-simulation benchmark on Example 3, from one run.

    python tools/bench_cosim.py [--repeat 3] [--json]

Reports steps per second of
  * the master's 4-FMU Gauss–Seidel loop (``Master.run``: connections,
    stage checks, recording);
  * a bare loop making only the same FMI calls on the same FMUs, with the same
    preallocated ctypes buffers and nothing else — the floor for any master;
  * the single-path numpy engine (``fmu_hinf.engine.simulate``).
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

from fmu_hinf.build import ensure_fmus
from fmu_hinf.control import Gains
from fmu_hinf.design import design_scenario
from fmu_hinf.engine import simulate
from fmu_hinf.master import Master
from fmu_hinf.scenario import load_scenario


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
    """The same fmi2GetReal/SetReal/DoStep calls the master makes, in the same order, and nothing else."""
    with Master(scenario, fmus) as master:
        master.initialize(parameters=parameters)
        ports, times = master.ports, master.times
        stage_get = master.units["controller"].fmu._functions["fmi2GetInteger"]
        stage_ref = (ctypes.c_uint * 1)(master._stage_ref)
        stage_value = (ctypes.c_int * 1)()
        controller_component = master.units["controller"].fmu.component
        x, xr, controller_in, u = ports["x"], ports["xr"], ports["controller_in"], ports["u"]
        plant_in, v3 = ports["plant_in"], ports["v3"]
        n = x.size
        steps = [(function, component) for function, component in master._step.values()]
        get = x._get
        set_ = x._set
        dW = master.inputs[:, 0]
        started = time.perf_counter()
        for k in range(times.size - 1):
            t, h = times[k], times[k + 1] - times[k]
            get(x.component, x.refs, x.size, x.buffer)
            get(xr.component, xr.refs, xr.size, xr.buffer)
            controller_in.values[:n], controller_in.values[n:] = x.values, xr.values
            set_(controller_in.component, controller_in.refs, controller_in.size, controller_in.buffer)
            get(u.component, u.refs, u.size, u.buffer)
            stage_get(controller_component, stage_ref, 1, stage_value)
            plant_in.values[:u.size] = u.values
            plant_in.values[-1] = dW[k]
            set_(plant_in.component, plant_in.refs, plant_in.size, plant_in.buffer)
            set_(v3.component, v3.refs, v3.size, v3.buffer)
            for function, component in steps:
                function(component, t, h, 1)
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
