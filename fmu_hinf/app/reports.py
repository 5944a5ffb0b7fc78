"""What the command line prints and writes: the design table, and a run's CSV, JSON summary and figures."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..core.errors import InputError
from ..core.jsonsafe import json_safe
from ..core.scenario import Scenario
from ..analysis.trajectory import Trajectory
from ..cosim.master import Cosimulation
from ..cosim.results import read_csv, summary, write_csv
from ..synthesis.pipeline import Design
from .figures import write_figures


def format_design(design: Design, title: str = "") -> str:
    """A readable table of a design: estimate, diagnostics, gains, ρ and certificate margins."""
    fmt = lambda matrix: np.array2string(np.asarray(matrix), precision=4, suppress_small=True,  # noqa: E731
                                         max_line_width=100)
    est, s3 = design.estimate, design.stage3
    lines = [title] if title else []
    lines += [
        f"Theorem 1 estimate ({est.method}):",
        f"  Âr =\n{_indent(fmt(est.Ar_hat))}",
        f"  rank(Xr Xr') = {est.rank} of {est.Ar_hat.shape[0]}   condition number = {est.condition_number:.4g}"
        f"   residual = {est.residual_norm:.4g}",
        f"  (Xr Xr')⁻¹ from the first N samples =\n{_indent(fmt(est.inv_XrXrT_N))}",
        f"  (Xr Xr')⁻¹ from all N+1 samples (as the paper prints it) =\n{_indent(fmt(est.inv_XrXrT_N1))}",
        f"Theorem 2 (state feedback, {design.stage2.method}: {design.stage2.detail}):",
        f"  ρ = {design.rho:.6g}" + (f"   smallest feasible ρ = {design.rho_min:.6g}" if design.rho_min is not None else ""),
        f"  K2 =\n{_indent(fmt(design.K2))}",
        f"  {design.stage2.certificate.summary()}",
        f"Theorem 3 (error feedback, {s3.objective}, {s3.method}):",
        f"  K3 =\n{_indent(fmt(s3.K3))}",
        f"  smallest ρ of this K3 = {s3.rho_K3:.6g}   of K3 = 0 (open loop) = {s3.rho_open_loop:.6g}",
        f"  {s3.certificate.summary()}",
        f"  {s3.note}",
        "time: " + ", ".join(f"{part} {seconds * 1e3:.0f} ms" for part, seconds in design.seconds.items()),
    ]
    return "\n".join(lines)


def _indent(text: str, prefix: str = "    ") -> str:
    return "\n".join(prefix + line for line in text.splitlines())


SUMMARY = "summary.json"
TRAJECTORY = "trajectory.csv"


def _previous_summary(folder: Path) -> dict:
    try:
        data = json.loads((folder / SUMMARY).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def results_folder(folder, scenario: Scenario, field: str = "output") -> Path:
    """The folder a run will write into, checked before the work starts.

    It must be a folder this process can create and write, and not hold another scenario's results (the
    ``source`` its summary names): a copy of ``example1.toml`` that keeps ``name = "example1"`` must not
    overwrite the built-in's results.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(field, f"{folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(field, f"cannot create {folder}: {exc.strerror}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(field, f"{folder} is not writable")
    owner = _previous_summary(folder).get("source", "")
    if owner and scenario.source and owner != scenario.source:
        raise InputError(field, f"{folder} holds the results of another scenario ({owner}); choose another "
                                f"folder with -o, or remove that one")
    return folder


def write_results(folder, result: Cosimulation, scenario: Scenario, *, plots: bool = True,
                  error_scale: str = "linear") -> dict:
    """CSV, figures and the JSON summary into ``folder``; returns the summary.

    A run owns its folder's outputs: what the previous run there wrote (its summary lists it) and this one
    does not write again, figures left by a run with plots for instance, is removed.
    """
    folder = results_folder(folder, scenario)
    previous = _previous_summary(folder).get("files", {})
    files = {"csv": str(write_csv(folder / TRAJECTORY, result.trajectory, scenario))}
    if plots:
        files.update(write_figures(folder, result, scenario, error_scale=error_scale))
    data = summary(result, scenario, files)
    path = folder / SUMMARY
    files["summary"] = str(path)
    staged = folder / f"{SUMMARY}.part"
    staged.write_text(json.dumps(json_safe({**data, "files": files}), indent=2, allow_nan=False), encoding="utf-8")
    os.replace(staged, path)
    written = {Path(name).resolve() for name in files.values()}
    for name in previous.values() if isinstance(previous, dict) else ():
        stale = Path(name)
        if stale.resolve() not in written and stale.resolve().parent == folder.resolve() and stale.is_file():
            stale.unlink()
    return {**data, "files": files}


class StageWindow(NamedTuple):
    """The stretch of a run in one stage, as the controller reported it: from ``start`` to ``stop`` (s)."""

    stage: int
    start: float
    stop: float


@dataclass(frozen=True)
class RunResult:
    """A results folder of ``fmu-hinf run``, read back (:func:`load_result`).

    Attributes
    ----------
    folder : Path
    columns : tuple of str
        The CSV's header: ``time``, ``x[1]`` …, ``xr[i]``, ``u[j]``, ``e[i]``, ``stage``, ``dW``, ``v1[k]`` ….
    table : (K+1, columns) ndarray
        The CSV's rows, each number the double the run computed.
    units : dict
        ``{column: unit}`` for the columns that have one (``time`` is in s; the rest as the scenario's
        ``[units]`` says, per component).
    summary : dict
        ``summary.json`` as the run wrote it (the scenario, the switches, RMS |e| by stage, the design, the
        fork at T1, …).
    windows : tuple of StageWindow
        Each stage from the time the controller reported it to the next switch (the last to Tf).
    trajectory : Trajectory
        The run as one path (x, xr at every point; u, v, dW and the stage over every step).
    figures : dict
        The figures the run wrote that are in the folder: name (``states``, ``error``, …) → path.
    """

    folder: Path
    columns: tuple
    table: np.ndarray
    units: dict
    summary: dict
    windows: tuple
    trajectory: Trajectory
    figures: dict

    def __getitem__(self, column: str) -> np.ndarray:
        """One column of the CSV, ``result["x[1]"]``."""
        if column not in self.columns:
            raise InputError("column", f"{column!r} is not a column of {self.folder / TRAJECTORY}; they are "
                                       f"{', '.join(self.columns)}")
        return self.table[:, self.columns.index(column)]

    @property
    def time(self) -> np.ndarray:
        return self.table[:, 0]

    def unit(self, column: str) -> str:
        """The unit of a column, ``""`` when it has none."""
        self[column]  # a column that does not exist is named as such
        return self.units.get(column, "")

    def label(self, column: str) -> str:
        """An axis label with the unit: ``"x[1] [m]"``, or the name alone."""
        unit = self.unit(column)
        return f"{column} [{unit}]" if unit else column


def _summary_field(data: dict, key: str, kind, path: Path):
    if key not in data or not isinstance(data[key], kind):
        raise InputError(SUMMARY, f"{path} has no {key!r} of the right type: not the summary of an fmu-hinf run")
    return data[key]


def load_result(folder) -> RunResult:
    """Read a results folder that ``fmu-hinf run`` wrote: the trajectory with its units, the summary, the stage
    windows and the figures.

    Parameters
    ----------
    folder : path
        The run's folder (``results/NAME/`` by default), holding ``trajectory.csv`` and ``summary.json``.

    Returns
    -------
    RunResult

    Raises
    ------
    InputError
        On ``folder`` for a folder that does not exist or lacks one of the two files, and on
        ``trajectory.csv`` or ``summary.json`` for a file that is not what a run writes (another tool's CSV,
        a JSON without the run's fields), saying why.

    Examples
    --------
    >>> import tempfile
    >>> try:
    ...     load_result(tempfile.gettempdir())
    ... except InputError as error:
    ...     print(error.field)
    folder
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("folder", f"{folder} is not a folder")
    for name in (TRAJECTORY, SUMMARY):
        if not (folder / name).is_file():
            raise InputError("folder", f"{folder} has no {name}: not a results folder of fmu-hinf run")
    path = folder / SUMMARY
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(SUMMARY, f"cannot read {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise InputError(SUMMARY, f"{path} is not a JSON object: not the summary of an fmu-hinf run")
    units = _summary_field(data, "units", dict, path)
    switches = _summary_field(data, "switches", list, path)
    columns, table, trajectory = read_csv(folder / TRAJECTORY)
    unknown = sorted(set(units) - set(columns))
    if unknown:
        raise InputError(SUMMARY, f"{path} gives units of {', '.join(unknown)}, which {TRAJECTORY} does not have: "
                                  f"the two files are not of the same run")
    try:
        starts = [(int(switch["stage"]), float(switch["time"])) for switch in switches]
    except (KeyError, TypeError, ValueError):
        raise InputError(SUMMARY, f"{path}: each switch needs a time and a stage") from None
    stops = [start for _, start in starts[1:]] + [float(table[-1, 0])]
    windows = tuple(StageWindow(stage, start, stop) for (stage, start), stop in zip(starts, stops))
    files = data.get("files", {}) if isinstance(data.get("files"), dict) else {}
    # the summary names the files where the run wrote them; the folder may have moved since
    figures = {name: folder / Path(written).name for name, written in files.items()
               if str(written).endswith(".png") and (folder / Path(written).name).is_file()}
    return RunResult(folder, tuple(columns), table, dict(units), data, windows, trajectory, figures)
