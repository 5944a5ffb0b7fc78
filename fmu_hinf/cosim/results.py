"""What a co-simulation leaves behind as data: the CSV in the FMI cross-check layout and the JSON summary."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..analysis.trajectory import Trajectory
from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..fmu.interface import element_names
from .master import Cosimulation, engine_agreement


def columns(n: int, nu: int, disturbances: dict) -> list[str]:
    """The CSV's header for n states, nu controls and ``{signal: size}`` disturbances: time, x, xr, u, e,
    stage, dW and the disturbances (FMI element names)."""
    names = lambda base, size: [name for name, _ in element_names(base, (size,))]  # noqa: E731
    return (["time"] + names("x", n) + names("xr", n) + names("u", nu) + names("e", n) + ["stage", "dW"]
            + [name for signal in SIGNALS for name in names(signal, disturbances[signal])])


def csv_columns(scenario: Scenario) -> list[str]:
    """The CSV's header of a scenario's run (:func:`columns`)."""
    return columns(scenario.n, scenario.plant.nu, {signal: scenario.disturbances[signal].size for signal in SIGNALS})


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


def read_csv(path) -> tuple[list[str], np.ndarray, Trajectory]:
    """The header, the table and the trajectory of a CSV that :func:`write_csv` wrote (its inverse, to the last bit).

    Raises
    ------
    InputError
        On ``trajectory.csv`` for a file that cannot be read, that has another layout (another tool's CSV) or
        values that are not a run's (not numbers, times that do not increase, a stage other than 1, 2, 3).
    """
    path = Path(path)
    field = path.name
    try:
        with open(path, encoding="utf-8") as handle:
            header = [name.strip().strip('"') for name in handle.readline().rstrip("\n").split(",")]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(field, f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    count = lambda base: sum(name.startswith(base + "[") for name in header)  # noqa: E731
    expected = columns(count("x"), count("u"), {signal: count(signal) for signal in SIGNALS})
    if header != expected or not count("x") or not count("u"):
        raise InputError(field, f"{path} is not the trajectory of an fmu-hinf run: its columns are "
                                f"{', '.join(header[:12])}{', …' if len(header) > 12 else ''}; a run writes time, "
                                f"x[1..n], xr[1..n], u[1..nu], e[1..n], stage, dW, v1[..], v2[..], v3[..]")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InputError(field, f"{path} holds something other than numbers: {str(exc).splitlines()[0]}") from None
    if table.shape[0] < 2 or table.shape[1] != len(header):
        raise InputError(field, f"{path} has {table.shape[0]} rows of {table.shape[1]} values; a run writes at least "
                                f"two rows (t0 and Tf) of {len(header)}")
    t, stage = table[:, 0], table[:-1, header.index("stage")]
    if not np.all(np.diff(t) > 0):
        raise InputError(field, f"{path}: the times do not increase from row to row")
    if not np.all(np.isin(stage, (1.0, 2.0, 3.0))):
        raise InputError(field, f"{path}: a stage other than 1, 2 or 3")
    n, nu = count("x"), count("u")
    block = lambda first, size: table[:, first:first + size][None]  # noqa: E731 - one path
    x, xr, u = block(1, n), block(1 + n, n), block(1 + 2 * n, nu)[:, :-1]
    start_v = header.index("dW") + 1
    trajectory = Trajectory(t.copy(), x.copy(), xr.copy(), u.copy(), block(start_v, len(header) - start_v)[:, :-1].copy(),
                            table[None, :-1, start_v - 1].copy(), stage.astype(int))
    return header, table, trajectory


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
        **({"plant": result.plant} if result.plant is not None else {}),
        **({"fork_note": result.fork_note} if result.fork_note else {}),
    }
