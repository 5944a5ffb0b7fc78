"""Results of a co-simulation: the CSV, the JSON summary and the figures (layer 5)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .disturbances import SIGNALS
from .jsonsafe import json_safe
from .master import Cosimulation
from .scenario import Scenario

STAGE_COLOURS = {1: "#f2f2f2", 2: "#e3eefc", 3: "#e6f5e6"}


def _names(base: str, size: int) -> list[str]:
    return [f"{base}[{i + 1}]" for i in range(size)]


def csv_columns(scenario: Scenario) -> list[str]:
    plant = scenario.plant
    return (["time"] + _names("x", plant.n) + _names("xr", plant.n) + _names("u", plant.nu) + _names("e", plant.n)
            + ["stage", "dW"] + [name for signal in SIGNALS
                                 for name in _names(signal, scenario.disturbances[signal].size)])


def write_csv(path, result: Cosimulation, scenario: Scenario) -> Path:
    """The recorded points in the FMI cross-check CSV layout (``fmpy.util.read_csv`` reads it).

    Control, stage, increment and disturbances are those of the step starting
    at each point; the last point (Tf) repeats the last step's values.
    """
    tr = result.trajectory
    held = lambda values: np.concatenate([values, values[-1:]])  # noqa: E731
    table = np.column_stack([tr.t, tr.x, tr.xr, held(tr.u), tr.e, held(tr.stage.astype(float)), held(tr.dW),
                             held(tr.v)])
    path = Path(path)
    header = ",".join(f'"{name}"' for name in csv_columns(scenario))
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.17g")
    return path


def summary(result: Cosimulation, scenario: Scenario, files: dict | None = None) -> dict:
    """The JSON summary of a run."""
    return {
        "scenario": scenario.name, "title": scenario.title, "seed": result.seed, "ordering": result.ordering,
        "exogenous": result.exogenous, "stage_rms_e": result.stage_rms_e(), "switches": result.switches,
        **result.controller, "fork": result.fork, "wall_time": result.wall_time, "steps": result.steps,
        "steps_per_second": result.steps_per_second, "files": files or {},
        "warnings": [m.text for m in result.messages if m.status >= 1],
    }


def _shade_stages(axis, tr) -> None:
    starts = tr.t[:-1]
    for stage in (1, 2, 3):
        mask = tr.stage == stage
        if np.any(mask):
            axis.axvspan(starts[mask][0], tr.t[1:][mask][-1], color=STAGE_COLOURS[stage], zorder=0,
                         label=f"stage {stage}")


def write_figures(folder, result: Cosimulation, scenario: Scenario) -> dict:
    """Four PNGs: u(t) by stage; x and xr per component; |e(t)| with the stages shaded; v and W(t)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    tr = result.trajectory
    title = f"{scenario.name} (seed {result.seed}, {result.ordering})"
    files = {}

    figure, axis = plt.subplots(figsize=(8, 4))
    for stage in (1, 2, 3):
        mask = np.r_[tr.stage == stage, False]
        for k in range(tr.u.shape[1]):
            axis.step(tr.t[mask], tr.u[mask[:-1], k], where="post",
                      label=f"u[{k + 1}], stage {stage}" if tr.u.shape[1] <= 3 else None)
    axis.set(xlabel="t", ylabel="u", title=f"control by stage — {title}")
    axis.legend(fontsize="small", ncol=3)
    files["control"] = _save(figure, folder / "control.png")

    n = scenario.n
    figure, axes = plt.subplots(n, 1, figsize=(8, 1.8 * n + 1), sharex=True, squeeze=False)
    for i, axis in enumerate(axes[:, 0]):
        axis.plot(tr.t, tr.x[:, i], label=f"x[{i + 1}]")
        axis.plot(tr.t, tr.xr[:, i], "--", label=f"xr[{i + 1}]")
        axis.legend(fontsize="small", loc="upper right")
    axes[-1, 0].set_xlabel("t")
    axes[0, 0].set_title(f"plant and reference — {title}")
    files["states"] = _save(figure, folder / "states.png")

    figure, axis = plt.subplots(figsize=(8, 4))
    _shade_stages(axis, tr)
    axis.semilogy(tr.t, np.maximum(np.linalg.norm(tr.e, axis=1), 1e-12), color="k", label="|e|")
    axis.set(xlabel="t", ylabel="|e| = |x − xr|", title=f"tracking error — {title}")
    axis.legend(fontsize="small")
    files["error"] = _save(figure, folder / "error.png")

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    offset = 0
    for signal in SIGNALS:
        size = scenario.disturbances[signal].size
        for k in range(size):
            top.step(tr.t[:-1], tr.v[:, offset + k], where="post", label=f"{signal}[{k + 1}]")
        offset += size
    top.set(ylabel="v", title=f"disturbances and Brownian motion — {title}")
    top.legend(fontsize="small", ncol=3)
    bottom.plot(tr.t, np.concatenate([[0.0], np.cumsum(tr.dW)]), color="k")
    bottom.set(xlabel="t", ylabel="W(t)")
    files["disturbances"] = _save(figure, folder / "disturbances.png")
    return files


def _save(figure, path: Path) -> str:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(figure)
    return str(path)


def write_results(folder, result: Cosimulation, scenario: Scenario, *, plots: bool = True) -> dict:
    """CSV, figures and the JSON summary into ``folder``; returns the summary."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {"csv": str(write_csv(folder / "trajectory.csv", result, scenario))}
    if plots:
        files.update(write_figures(folder, result, scenario))
    data = summary(result, scenario, files)
    path = folder / "summary.json"
    path.write_text(json.dumps(json_safe({**data, "files": {**files, "summary": str(path)}}), indent=2,
                               allow_nan=False), encoding="utf-8")
    return {**data, "files": {**files, "summary": str(path)}}
