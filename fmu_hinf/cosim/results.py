"""What a co-simulation leaves behind as data: the CSV in the FMI cross-check layout and the JSON summary."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..analysis.trajectory import Trajectory
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..fmu.interface import element_names
from .master import Cosimulation, engine_agreement


def csv_columns(scenario: Scenario) -> list[str]:
    """The CSV's header: time, x, xr, u, e, stage, dW and the disturbances (FMI element names)."""
    plant = scenario.plant
    names = lambda base, size: [name for name, _ in element_names(base, (size,))]  # noqa: E731
    return (["time"] + names("x", plant.n) + names("xr", plant.n) + names("u", plant.nu) + names("e", plant.n)
            + ["stage", "dW"] + [name for signal in SIGNALS for name in names(signal, scenario.disturbances[signal].size)])


def csv_units(scenario: Scenario) -> dict[str, str]:
    """``{column: unit}`` for the CSV's columns that have one: time in s, each signal's component as the scenario
    says."""
    units = {"time": "s"}
    for column in csv_columns(scenario)[1:]:
        signal, _, index = column.partition("[")
        unit = scenario.unit(signal, int(index.rstrip("]")) - 1 if index else None)
        if unit:
            units[column] = unit
    return units


def write_csv(path, trajectory: Trajectory, scenario: Scenario) -> Path:
    """One path of a trajectory in the FMI cross-check CSV layout (``fmpy.util.read_csv`` reads it).

    Control, stage, increment and disturbances are those of the step starting
    at each point; the last point (Tf) repeats the last step's values.
    """
    held = lambda values: np.concatenate([values, values[-1:]])  # noqa: E731
    table = np.column_stack([trajectory.t, trajectory.x[0], trajectory.xr[0], held(trajectory.u[0]),
                             trajectory.e[0], held(trajectory.stage.astype(float)), held(trajectory.dW[0]),
                             held(trajectory.v[0])])
    path = Path(path)
    header = ",".join(f'"{name}"' for name in csv_columns(scenario))
    # each number in its shortest form that reads back as the same double; written aside, then moved into
    # place, so an interrupted run never leaves half a file
    lines = [header] + [",".join(repr(value) for value in row) for row in table.tolist()]
    staged = path.with_name(path.name + ".part")
    staged.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(staged, path)
    return path


def summary(result: Cosimulation, scenario: Scenario, files: dict | None = None) -> dict:
    """The JSON summary of a run."""
    return {
        "scenario": scenario.name, "source": scenario.source, "title": scenario.title, "fmus": result.variant,
        "seed": result.seed,
        "ordering": result.ordering, "exogenous": result.exogenous, "stage_rms_e": result.stage_rms_e(), "switches": result.switches,
        **result.controller, "fork": result.fork, "wall_time": result.wall_time, "steps": result.steps,
        "steps_per_second": result.steps_per_second, "files": files or {}, "units": csv_units(scenario),
        "warnings": [m.text for m in result.messages if m.status >= 1],
        **({"adaptation": {"log": result.adaptation, **engine_agreement(scenario, result)}}
           if scenario.adaptation.enabled else {}),
    }
