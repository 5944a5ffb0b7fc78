"""Run a scenario's SSP in ecos (CLI and Python API) and libcosim; compare with the fmpy master.

    python tools/interop_report.py [example2] [--native]

Prints, for each external master, the largest difference of the plant state
from our master's Gauss–Seidel and Jacobi runs (noise from the ExogenousSource
FMU, as the external masters have it), which tells which ordering it uses.
``--native`` runs the native FMI 2.0 FMUs instead of the Python-source ones.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from fmu_hinf import load_scenario, run_cosimulation
from fmu_hinf.fmu.build import ensure_fmus
from fmu_hinf.interop.ssp import export_ssp, uniform_step


def ecos_cli_run(ssp: Path, scenario, folder: Path) -> np.ndarray:
    import ecospy
    executable = Path(ecospy.__file__).parent / "binaries" / "ecos"
    executable.chmod(executable.stat().st_mode | stat.S_IXUSR)
    subprocess.run([str(executable), "simulate", "--path", str(ssp), "--stopTime", repr(scenario.Tf),
                    "--stepSize", repr(uniform_step(scenario))], cwd=folder, check=True, capture_output=True,
                   env={"PATH": "/usr/bin:/bin", "HOME": str(folder)})
    lines = (folder / f"{scenario.name}.csv").read_text().splitlines()
    names = [name.strip() for name in lines[0].split(", ")]
    rows = np.array([[float(cell) for cell in line.split(", ")] for line in lines[1:]])
    return np.column_stack([rows[:, names.index(f"plant::x[{i}][REAL]")] for i in range(1, scenario.n + 1)])


def ecospy_run(ssp: Path, scenario, steps: int) -> np.ndarray:
    from ecospy import EcosSimulation
    rows = []
    with EcosSimulation(step_size=uniform_step(scenario), ssp_path=str(ssp)) as simulation:
        simulation.init()
        for k in range(steps + 1):
            if k:
                simulation.step(1)
            rows.append([simulation.get_real(f"plant::x[{i}]") for i in range(1, scenario.n + 1)])
        simulation.terminate()
    return np.array(rows)


def libcosim_run(ssp: Path, scenario, steps: int) -> np.ndarray:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(uniform_step(scenario) * 1e9)))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    plant = execution.slave_index_from_instance_name("plant")
    names = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
             for v in execution.slave_variables(plant)}
    references = [names[f"x[{i}]"] for i in range(1, scenario.n + 1)]
    rows = [scenario.plant.x0]
    for _ in range(steps):
        execution.step(1)
        rows.append(observer.last_real_values(plant, references))
    return np.array(rows)


def main() -> None:
    warnings.filterwarnings("ignore")
    arguments = [argument for argument in sys.argv[1:] if argument != "--native"]
    native = "--native" in sys.argv[1:]
    scenario = load_scenario(arguments[0] if arguments else "example2")
    fmus = ensure_fmus(scenario, native=native)
    ours = {ordering: run_cosimulation(scenario, fmus, exogenous="fmu", ordering=ordering).trajectory.x[0]
            for ordering in ("gauss-seidel", "jacobi")}
    steps = ours["jacobi"].shape[0] - 1
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        ssp = export_ssp(scenario, folder / f"{scenario.name}.ssp", fmus)
        runs = {"ecos CLI (CSV, 6 decimals)": ecos_cli_run(ssp, scenario, folder),
                "ecospy (Python API, doubles)": ecospy_run(ssp, scenario, steps),
                "libcosimpy (observer, doubles)": libcosim_run(ssp, scenario, steps)}
    print(f"{scenario.name} ({fmus.variant} FMUs): max |x − x_master| over {steps} steps")
    print(f"  {'master':32s} {'vs Gauss-Seidel':>16s} {'vs Jacobi':>12s}")
    for label, x in runs.items():
        start = 1 if label.startswith("libcosim") else 0  # its observer has no values before the first step
        print(f"  {label:32s} {np.abs(x[start:] - ours['gauss-seidel'][start:]).max():16.3g} "
              f"{np.abs(x[start:] - ours['jacobi'][start:]).max():12.3g}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    main()
