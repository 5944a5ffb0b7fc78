"""The figures of a co-simulation run (matplotlib, PNG), readable without the code.

Every time plot shades the three stages, marks tN and T1 (and the reference's changes and the
controller's re-designs, when there are any), labels its axes
with units (the scenario's ``[units]``; time in s) and keeps its legend
outside the data. A component keeps one colour throughout: the stage is told
by the shading, not by the line.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.signals import SIGNALS

if TYPE_CHECKING:  # the command line reads ERROR_SCALES without loading the master
    from ..cosim.master import Cosimulation

STAGE_COLOURS = {1: "#eeeeee", 2: "#dce9fa", 3: "#dff2df"}
STAGE_NAMES = {1: "stage 1: observe", 2: "stage 2: state feedback", 3: "stage 3: error feedback"}
ERROR_SCALES = ("linear", "log")
"""How the |e| figure's vertical axis is drawn: linear with each stage's RMS drawn over it, or logarithmic."""


def _colour(k: int):
    from matplotlib import colormaps
    return colormaps["tab10"](k % 10)


def label(symbol: str, scenario: Scenario, signal: str | None = None, component: int | None = None) -> str:
    """An axis or legend label with the unit of ``signal`` (default: the symbol's own) — of its ``component``
    (0-based) when given, else the unit its components share —, ``"x [m]"`` or just ``"x"``.

    Examples
    --------
    >>> from fmu_hinf.app.scenario_files import load_scenario
    >>> scenario = load_scenario("example1").replace(units={"x": "m"})
    >>> label("|e|", scenario, "e"), label("u", scenario)
    ('|e| [m]', 'u')
    >>> moving = load_scenario("example3").replace(units={"x": ["m"] * 3 + ["m/s"] * 3})
    >>> label("component 4", moving, "x", 3), label("|e|", moving, "e")
    ('component 4 [m/s]', '|e|')
    """
    unit = scenario.unit(signal or symbol, component)
    return f"{symbol} [{unit}]" if unit else symbol


def _component_label(signal: str, k: int, scenario: Scenario) -> str | None:
    """A legend entry ``u[2] [N]``: with the component's unit where the components' units differ (the axis then
    carries none), without where they share it (the axis does)."""
    name = f"{signal}[{k + 1}]"
    return name if scenario.unit(signal) else label(name, scenario, signal, k)


MARKS = {"change": ("#b2182b", "--"), "re-design": ("#1a9850", "-."), "refused": ("#7f3b08", ":")}
"""How the reference's changes and the adapting controller's re-designs are drawn: (colour, line style)."""


def _one_path(trajectory, marks=()):
    """The trajectory's first path as (K+1, n) arrays, the layout the plots index, with the events to mark."""
    return SimpleNamespace(t=trajectory.t, x=trajectory.x[0], xr=trajectory.xr[0], u=trajectory.u[0],
                           v=trajectory.v[0], dW=trajectory.dW[0], e=trajectory.e[0], stage=trajectory.stage,
                           marks=tuple(marks))


def event_marks(result: Cosimulation, scenario: Scenario) -> list[tuple[float, str]]:
    """``[(time, kind), …]``: the reference's changes and each re-design (or refused one) the master logged."""
    marks = [(change.time, "change") for change in scenario.changes]
    before = {"redesign_count": 0, "refused_count": 0}
    for entry in result.adaptation:
        for name, kind in (("redesign_count", "re-design"), ("refused_count", "refused")):
            if entry[name] > before[name]:
                marks.append((entry["time"], kind))
            before[name] = entry[name]
    return marks


def _time_axis(axis, tr, scenario: Scenario, *, shade: bool = True, start: float | None = None) -> None:
    """Stage shading (from the stages the controller reported), tN and T1 marked, the time label."""
    starts, ends = tr.t[:-1], tr.t[1:]
    start = tr.t[0] if start is None else start
    if shade:
        for stage in (1, 2, 3):
            mask = tr.stage == stage
            if np.any(mask):
                axis.axvspan(starts[mask][0], ends[mask][-1], color=STAGE_COLOURS[stage], zorder=0,
                             label=STAGE_NAMES[stage])
    for time, name in ((scenario.tN, "tN"), (scenario.T1, "T1")):
        if time < start:
            continue
        axis.axvline(time, color="0.35", linestyle=":", linewidth=1, zorder=1)
        axis.annotate(f"{name} = {time:g} s", (time, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                      textcoords="offset points", fontsize="x-small", color="0.3")
    labelled = set()
    for time, kind in getattr(tr, "marks", ()):
        if time < start:
            continue
        colour, style = MARKS[kind]
        axis.axvline(time, color=colour, linestyle=style, linewidth=1.2, zorder=1,
                     label=None if kind in labelled else {"change": "reference changes"}.get(kind, kind))
        labelled.add(kind)
    axis.set_xlim(start, tr.t[-1])
    axis.set_xlabel("t [s]")


def _legend(axis, **options) -> None:
    """The legend to the right of the axes, never over the data."""
    axis.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **options)


def write_figures(folder, result: Cosimulation, scenario: Scenario, *, error_scale: str = "linear") -> dict:
    """The run's PNGs: control, states, error, disturbances and (with a fork) the fork at T1.

    Parameters
    ----------
    folder : path
    result : Cosimulation
    scenario : Scenario
    error_scale : {"linear", "log"}
        The |e| figure's vertical axis (see :data:`ERROR_SCALES`).

    Returns
    -------
    dict
        ``{figure: path}``.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    tr = _one_path(result.trajectory, event_marks(result, scenario))
    title = f"{scenario.name} (seed {result.seed}, {result.ordering})"
    files = {}

    figure, axis = plt.subplots(figsize=(9, 4))
    _time_axis(axis, tr, scenario)
    for k in range(tr.u.shape[1]):
        axis.step(tr.t, np.r_[tr.u[:, k], tr.u[-1, k]], where="post", color=_colour(k),
                  label=_component_label("u", k, scenario))
    axis.set(ylabel=label("u", scenario), title=f"control — {title}")
    _legend(axis)
    files["control"] = _save(figure, folder / "control.png")

    n = scenario.n
    figure, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 1.2), sharex=True, squeeze=False)
    for i, axis in enumerate(axes[:, 0]):
        _time_axis(axis, tr, scenario)
        axis.plot(tr.t, tr.x[:, i], color=_colour(i), label=f"x[{i + 1}]")
        axis.plot(tr.t, tr.xr[:, i], "--", color=_colour(i), alpha=0.8, label=f"xr[{i + 1}]")
        axis.plot(scenario.times, scenario.Xr[i], "o", color="k", markersize=3, label="observed samples")
        axis.set_ylabel(label(f"component {i + 1}", scenario, "x", i))
        _legend(axis)
        if i < n - 1:
            axis.set_xlabel("")
    axes[0, 0].set_title(f"plant x (solid) and reference xr (dashed) — {title}")
    files["states"] = _save(figure, folder / "states.png")

    files["error"] = _error_figure(plt, folder / "error.png", tr, scenario, title, error_scale, result)

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    _time_axis(top, tr, scenario)
    offset = 0
    for signal in SIGNALS:
        size = scenario.disturbances[signal].size
        for k in range(size):
            top.step(tr.t[:-1], tr.v[:, offset + k], where="post", color=_colour(offset + k),
                     label=label(f"{signal}[{k + 1}]", scenario, signal, k))
        offset += size
    top.set(ylabel="v", title=f"disturbances and Brownian motion — {title}")
    top.set_xlabel("")
    _legend(top)
    _time_axis(bottom, tr, scenario)
    bottom.plot(tr.t, np.concatenate([[0.0], np.cumsum(tr.dW)]), color="k", label="W(t)")
    bottom.set(ylabel="W(t) [√s]")
    _legend(bottom)
    files["disturbances"] = _save(figure, folder / "disturbances.png")

    if result.stay is not None and result.fork is not None:
        files["fork"] = _fork_figure(plt, folder / "fork.png", tr, _one_path(result.stay), scenario, title,
                                     result.fork)
    return files


def _error_figure(plt, path: Path, tr, scenario: Scenario, title: str, scale: str, result: Cosimulation) -> str:
    if scale not in ERROR_SCALES:
        raise InputError("error_scale", f"must be one of {', '.join(ERROR_SCALES)}, got {scale!r}")
    figure, axis = plt.subplots(figsize=(9, 4))
    _time_axis(axis, tr, scenario)
    magnitude = np.linalg.norm(tr.e, axis=1)
    if scale == "log":
        # a zero crossing is a spike on a log axis; the floor keeps it finite
        axis.semilogy(tr.t, np.maximum(magnitude, 1e-12), color="k", linewidth=1, label="|e|")
    else:
        axis.plot(tr.t, magnitude, color="k", linewidth=1, label="|e|")
    ends = tr.t[1:]
    for stage, value in zip((1, 2, 3), result.stage_rms_e()):
        mask = tr.stage == stage
        if np.any(mask) and np.isfinite(value):
            axis.hlines(value, tr.t[:-1][mask][0], ends[mask][-1], color="tab:red", linewidth=2,
                        label="RMS |e| of the stage" if stage == 1 else None)
    axis.set(ylabel=label("|e| = |x − xr|", scenario, "e"), title=f"tracking error — {title}")
    _legend(axis)
    return _save(figure, path)


def _fork_figure(plt, path: Path, scheduled, stay, scenario: Scenario, title: str, fork: dict) -> str:
    """Stage 3 from T1 against staying in stage 2, under the same noise: what the error feedback buys."""
    after = scheduled.t >= fork["T1"] - 1e-12
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for axis in (top, bottom):
        _time_axis(axis, scheduled, scenario, shade=False, start=fork["T1"])
    for tr, style, name in ((scheduled, "-", "stage 3 (error feedback)"), (stay, "--", "stays in stage 2")):
        rms = fork["stage3" if tr is scheduled else "stay_in_stage2"]["rms_e"]
        top.plot(tr.t[after], np.linalg.norm(tr.e[after], axis=1), style, color="k" if tr is scheduled else
                 "tab:blue", label=f"{name}: RMS {rms:.4g}")
        for k in range(tr.u.shape[1]):
            steps = after[:-1]
            bottom.step(tr.t[:-1][steps], tr.u[steps, k], style, where="post", color=_colour(k),
                        label=f"{_component_label('u', k, scenario)}, {name}")
    top.set(ylabel=label("|e|", scenario, "e"),
            title=f"fork at T1 = {fork['T1']:g} s under the same noise: RMS ratio {fork['ratio_rms']:.3f} — {title}")
    top.set_xlabel("")
    bottom.set(ylabel=label("u", scenario))
    _legend(top)
    _legend(bottom)
    return _save(figure, path)


def _save(figure, path: Path) -> str:
    figure.tight_layout()
    figure.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(figure)
    return str(path)
