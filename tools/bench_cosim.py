"""Co-simulation benchmark on Example 3, from one run.

    python tools/bench_cosim.py [--repeat 3] [--json]

Reports steps per second of
  * the master's 4-FMU Gauss–Seidel loop (``Master.run``: connections,
    stage checks, recording) on the Python-source FMUs, the native FMI 2.0 and
    the native FMI 3.0 FMUs, and the native/Python ratio;
  * a bare loop making only the same FMI calls on the same FMUs, with the same
    preallocated ctypes buffers and nothing else — the floor for any master;
  * the ecos CLI (a C++ host) running the native FMUs' SSP, in FMU-steps per
    second (its start-up, measured by a run of no steps, taken off);
  * the single-path numpy engine (``fmu_hinf.simulate``).
The controller is given the designed gains (``use_given_gains``), so every loop
times stepping, not the synthesis at tN. Then, what a user waits for:
  * the controller FMU's step at tN, where it estimates Âr and designs K2, K3
    with their certificates — the pause a co-simulation sees (each variant);
  * ``fmu-hinf run example3`` end to end with built FMUs, in a fresh process
    (start-up, checking the FMUs, the co-simulation with its fork, the outputs
    without figures).
Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import json
import stat
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

from fmpy import read_model_description

from fmu_hinf import design_scenario, load_scenario, simulate
from fmu_hinf.cosim.master import Master
from fmu_hinf.cosim.unit import Unit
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
    """The same get/set/stage/step calls the master makes, in the same order, and nothing else."""
    with Master(scenario, fmus) as master:
        master.initialize(parameters=parameters)
        times, order = master.times, master._order
        read, write, stage, steps = master._read, master._write, master._stage, master._steps
        outputs, exogenous, draws = master._outputs.values, master._exogenous_slice, master.inputs
        started = time.perf_counter()
        for k in range(times.size - 1):
            t, h = times[k], times[k + 1] - times[k]
            outputs[exogenous] = draws[k]
            read(order["read", False])
            write(order["write", True])
            read(order["read", True])
            stage()
            write(order["write", False])
            for do_step in steps:
                do_step(t, h)
        return (times.size - 1) / (time.perf_counter() - started)


def ecos_cli_fmu_steps(scenario, fmus) -> float | None:
    """FMU-steps per second of the ecos CLI on the SSP of these FMUs (None without ecospy)."""
    try:
        import ecospy
    except ImportError:
        return None
    from fmu_hinf.interop.ssp import export_ssp
    cli = Path(ecospy.__file__).parent / "binaries" / "ecos"
    cli.chmod(cli.stat().st_mode | stat.S_IXUSR)
    with tempfile.TemporaryDirectory() as folder:
        ssp = export_ssp(scenario, Path(folder) / "bench.ssp", fmus)

        def wall(stop: float) -> float:
            started = time.perf_counter()
            subprocess.run([str(cli), "simulate", "--path", str(ssp), "--stopTime", repr(stop), "--stepSize",
                            repr(scenario.h), "--noCsv", "--noParallel"], cwd=folder, check=True,
                           capture_output=True, env={"PATH": "/usr/bin:/bin"})
            return time.perf_counter() - started

        steps = int(round((scenario.Tf - scenario.t0) / scenario.h))
        startup = min(wall(0.0) for _ in range(3))
        running = min(wall(scenario.Tf) for _ in range(3))
    return 4 * steps / max(running - startup, 1e-9)


def engine_loop(scenario, design) -> float:
    gains = Gains(design.K2, design.K3, design.P2, design.P3)
    started = time.perf_counter()
    run = simulate(scenario, 1, gains=gains)
    return run.u.shape[1] / (time.perf_counter() - started)


def design_pause(scenario, fmus) -> float:
    """Seconds of the controller's doStep at tN (the estimation and synthesis), the inputs of a simulated run."""
    run = simulate(scenario, 1)
    times = scenario.grid()
    with Unit(fmus["controller"], "pause") as unit:
        unit.initialize(scenario.t0)
        for k in range(times.size - 1):
            unit.set("x", run.x[0, k])
            unit.set("xr", run.xr[0, k])
            started = time.perf_counter()
            unit.do_step(times[k], times[k + 1] - times[k])
            if times[k] == scenario.tN:
                return time.perf_counter() - started
    raise AssertionError("the grid has no point at tN")


def run_command(fmus, native: bool) -> float:
    """Wall seconds of ``fmu-hinf run example3`` with the built FMUs, in a fresh process."""
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "fmu_hinf", "run", "example3", "--fmus", str(fmus.folder),
                        "--no-plots", "-o", str(Path(folder) / "out")] + (["--native"] if native else []),
                       check=True, capture_output=True)
        return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="runs of each loop; the best is reported")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="cvxpy")
    scenario = load_scenario("example3")
    variants = {"python": ensure_fmus(scenario), "native_fmi2": ensure_fmus(scenario, native=True, fmi=2),
                "native_fmi3": ensure_fmus(scenario, native=True, fmi=3)}
    design = design_scenario(scenario)
    parameters = given_gains(design)
    best = lambda loop, fmus: max(loop(scenario, fmus, parameters) for _ in range(args.repeat))  # noqa: E731
    report = {f"master_{name}": best(master_loop, fmus) for name, fmus in variants.items()}
    report.update({f"bare_fmi_calls_{name}": best(bare_loop, fmus) for name, fmus in variants.items()})
    report["native_over_python"] = report["master_native_fmi2"] / report["master_python"]
    report["ecos_cli_fmu_steps_per_second"] = ecos_cli_fmu_steps(scenario, variants["native_fmi2"])
    # the same host on Example 1's FMUs, which have a seventh of the variables: what its cost grows with
    small = load_scenario("example1")
    report["ecos_cli_fmu_steps_per_second_example1"] = ecos_cli_fmu_steps(small, ensure_fmus(small, native=True))
    report["variables"] = {name: sum(len(read_model_description(str(path)).modelVariables)
                                     for path in fmus.paths.values())
                           for name, fmus in (("example3", variants["native_fmi2"]),
                                              ("example1", ensure_fmus(small, native=True)))}
    report["numpy_engine_single_path"] = max(engine_loop(scenario, design) for _ in range(args.repeat))
    report.update({f"design_pause_{name}_s": min(design_pause(scenario, fmus) for _ in range(3))
                   for name, fmus in variants.items()})
    report.update({f"run_command_{name}_s": min(run_command(fmus, name != "python") for _ in range(3))
                   for name, fmus in variants.items() if name != "native_fmi3"})
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print("Example 3, 650 steps, 4 FMUs (steps per second, best of", args.repeat, "runs)")
    for name in variants:
        print(f"  master on the {name.replace('_', ' ')} FMUs {'':<{14 - len(name)}}{report[f'master_{name}']:10.0f}"
              f"   (bare FMI calls {report[f'bare_fmi_calls_{name}']:10.0f})")
    print(f"  native FMI 2.0 / Python-source FMUs, master        {report['native_over_python']:10.1f}x")
    ecos, small = report["ecos_cli_fmu_steps_per_second"], report["ecos_cli_fmu_steps_per_second_example1"]
    print("  ecos CLI on the native SSP (FMU-steps/s)           " + ("not installed" if ecos is None else
                                                                 f"{ecos:10.0f}   ({report['variables']['example3']} "
                                                                 f"variables; Example 1, "
                                                                 f"{report['variables']['example1']}: {small:.0f})"))
    print(f"  single-path numpy engine                           {report['numpy_engine_single_path']:10.0f}")
    print("What a user waits for (best of 3):")
    for name in variants:
        print(f"  the controller's step at tN (estimate, design, certify), {name.replace('_', ' '):<12}"
              f"{report[f'design_pause_{name}_s'] * 1e3:8.0f} ms")
    for name in ("python", "native_fmi2"):
        print(f"  fmu-hinf run example3, built {name.replace('_', ' ')} FMUs, fresh process"
              f"{'':<{12 - len(name)}}{report[f'run_command_{name}_s']:8.2f} s")


if __name__ == "__main__":
    main()
