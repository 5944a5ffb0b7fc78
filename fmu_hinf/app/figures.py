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

from ..analysis.performance import Z95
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
    files["certificates"] = _certificate_figure(plt, folder / "certificates.png", result.controller, title)
    return files


def _certificate_figure(plt, path: Path, controller: dict, title: str) -> str:
    """The design's certificates as the controller reported them: the largest eigenvalues of H1(P2) and H2(P3),
    which must not be above 0, and the smallest of M(P) = ρ²I − B̃2'PB̃2, which must be above 0."""
    figure, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    panels = ((axes[0], ("cert2_max_eig", "cert3_max_eig"), ("λmax H1(P2)\n(Theorem 2)", "λmax H2(P3)\n(Theorem 3)"),
               "largest eigenvalue of H (must be ≤ 0)"),
              (axes[1], ("cert2_min_eig_M", "cert3_min_eig_M"), ("λmin M(P2)", "λmin M(P3)"),
               "smallest eigenvalue of M(P) = ρ²I − B̃2'PB̃2 (must be > 0)"))
    for axis, keys, names, heading in panels:
        values = [float(controller[key]) for key in keys]
        good = [value <= 0 for value in values] if "max" in keys[0] else [value > 0 for value in values]
        axis.bar(names, values, color=["tab:green" if ok else "tab:red" for ok in good], width=0.5)
        axis.axhline(0.0, color="k", linewidth=1)
        for x, value in enumerate(values):
            axis.annotate(f"{value:.3g}", (x, value), xytext=(0, 4 if value >= 0 else -12), textcoords="offset points",
                          ha="center", fontsize="small")
        axis.margins(y=0.25)
        bottom, top = axis.get_ylim()
        axis.set_ylim(min(bottom, -0.1 * top), max(top, -0.1 * bottom))  # 0 inside the axes, whatever the signs
        axis.set(title=heading)
        axis.title.set_fontsize("medium")
    figure.suptitle(f"certificates of the design at tN (ρ of K3: {float(controller['rho_K3']):.6g}) — {title}")
    return _save(figure, path)


def _schedule(t, stage, scenario: Scenario):
    """What :func:`_time_axis` reads, for a Monte Carlo run: the grid, its stages and the reference's changes."""
    return SimpleNamespace(t=np.asarray(t), stage=np.asarray(stage), marks=tuple((c.time, "change")
                                                                              for c in scenario.changes))


def write_montecarlo_figures(folder, scenario: Scenario, summary: dict, band: dict) -> dict:
    """A Monte Carlo run's PNGs: both sides of (★) per stage, the band of |e| over time and, with a fork, the
    fork's comparison. Returns ``{figure: path}``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder = Path(folder)
    title = f"{scenario.name} ({summary['paths']:,} paths, seed {summary['seed']}, {summary['scheme']})"
    files = {"star": _star_figure(plt, folder / "star.png", summary, title),
             "band": _band_figure(plt, folder / "error_band.png", scenario, summary, band, title)}
    if summary["fork"] is not None:
        files["fork"] = _fork_paths_figure(plt, folder / "fork.png", scenario, summary["fork"], title)
    return files


def _star_figure(plt, path: Path, summary: dict, title: str) -> str:
    """(★) on stages 2 and 3: the Monte Carlo's sides with 95 % intervals beside the exact moments' (of the scheme
    the Monte Carlo runs, of the continuous-time loop, and of the theorem's setting)."""
    figure, axes = plt.subplots(1, len(summary["star_stages"]), figsize=(11, 4), squeeze=False)
    sources = (("scheme", "s", "tab:blue", f"{summary['scheme']} scheme, exact moments"),
               ("exact", "D", "tab:orange", "continuous-time loop, exact moments"),
               ("theorem", "^", "0.45", "theorem's setting (Âr, feedback on x̃(t))"))
    for index, (stage, axis) in enumerate(zip(summary["star_stages"], axes[0])):
        for position, side in enumerate(("lhs", "rhs")):
            value, se = summary[f"star_{side}_mc"][index], summary[f"star_{side}_mc_se"][index]
            axis.errorbar([position - 0.15], [value], yerr=[Z95 * se], fmt="o", color="k", capsize=4,
                          label="Monte Carlo, 95 % interval" if position == 0 else None)
            for offset, (key, marker, colour, name) in enumerate(sources, start=1):
                exact = summary[f"star_{side}_{key}"][index]
                if exact is not None:
                    axis.plot([position - 0.15 + 0.1 * offset], [exact], marker, color=colour,
                              label=name if position == 0 else None)
        axis.set_xticks([0, 1], ["left side\nE∫(e'Qe [+ u'Ru]) dt", "right side\nE[x̃'Px̃] + ρ²E∫|v|² dt"])
        axis.set_xlim(-0.6, 1.6)
        axis.set_ylim(bottom=0)
        axis.set(title=f"(★) on stage {stage}", ylabel="s × [e'Qe + u'Ru]")
    _legend(axes[0, -1])
    figure.suptitle(f"both sides of (★) — {title}")
    return _save(figure, path)


def _band_figure(plt, path: Path, scenario: Scenario, summary: dict, band: dict, title: str) -> str:
    """|e| over time: the quantiles and the mean across the first paths, the RMS across all of them."""
    from ..dynamics.controller import stage_schedule
    t = band["t"]
    schedule = _schedule(t, stage_schedule(t, scenario.tN, scenario.T1), scenario)
    q = band["quantiles"]
    low, high = min(q), max(q)
    inner = sorted(q)[1], sorted(q)[-2]
    # linear above, logarithmic below: the later stages' errors are a small fraction of stage 1's
    figure, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for axis, scale in zip(axes, ("linear", "log")):
        _time_axis(axis, schedule, scenario)
        floor = (lambda values: np.maximum(values, 1e-300)) if scale == "log" else (lambda values: values)
        axis.fill_between(t, floor(q[low]), floor(q[high]), color="tab:blue", alpha=0.18, linewidth=0,
                          label=f"{low:.0%}–{high:.0%} of the first {band['paths']:,} paths")
        axis.fill_between(t, floor(q[inner[0]]), floor(q[inner[1]]), color="tab:blue", alpha=0.35, linewidth=0,
                          label=f"{inner[0]:.0%}–{inner[1]:.0%}")
        if 0.5 in q:
            axis.plot(t, q[0.5], color="tab:blue", linewidth=1, label="median")
        axis.plot(t, band["mean"], color="k", linewidth=1, label="mean |e|")
        if band["rms_all"] is not None:
            axis.plot(t, band["rms_all"], "--", color="tab:red", linewidth=1.2,
                      label=f"RMS |e| over all {summary['paths']:,} paths")
        axis.set_yscale(scale)
        if scale == "linear":
            axis.set_ylim(bottom=0)
            axis.set_xlabel("")
        else:
            # no lower than four decades below the largest |e|: a path that passes through e = 0 would stretch it
            axis.set_ylim(bottom=max(float(np.min(q[low][q[low] > 0], initial=np.inf)), 1e-4 * float(q[high].max())) / 2)
        axis.set(ylabel=label("|e|", scenario, "e") + (" (log)" if scale == "log" else ""))
    axes[0].set_title(f"|e| across paths — {title}")
    _legend(axes[0])
    return _save(figure, path)


def _fork_paths_figure(plt, path: Path, scenario: Scenario, fork: dict, title: str) -> str:
    """Per stage window, each alternative's RMS |e| with its 95 % interval (and the exact moments'); below, each
    comparison's ratio with its paired and its unpaired 95 % interval."""
    figure = plt.figure(figsize=(13, 8))
    grid = figure.add_gridspec(2, 3, height_ratios=(1, 1.1))
    names = list(fork["alternatives"])
    for w in range(3):
        axis = figure.add_subplot(grid[0, w])
        for k, name in enumerate(names):
            entry = fork["alternatives"][name]
            axis.bar(k, entry["rms_e"][w], yerr=Z95 * entry["rms_e_se"][w], color=_colour(k), capsize=3,
                     label=entry["label"] if w == 2 else None)
            if entry["rms_e_scheme"] is not None:
                axis.plot(k, entry["rms_e_scheme"][w], "_", color="k", markersize=14, markeredgewidth=2,
                          label="exact moments (scheme)" if w == 2 and k == 0 else None)
        start, end = fork["windows"][w]
        axis.set_xticks(range(len(names)), names, rotation=30, fontsize="small")
        axis.set(title=f"stage window {w + 1}: [{start:g}, {end:g}] s", ylabel=label("RMS |e|", scenario, "e"))
        if w == 2:
            _legend(axis)
    axis = figure.add_subplot(grid[1, :])
    rows = fork["comparisons"]
    for y, row in enumerate(rows):
        ratio, se = row["ratio"], row["ratio_se"]
        # the unpaired interval of the ratio, from the difference's: what two independent runs would give
        unpaired = se * row["difference_se_unpaired"] / row["difference_se"] if row["difference_se"] > 0 else 0.0
        axis.errorbar([ratio], [y], xerr=[Z95 * unpaired], fmt="none", ecolor="0.7", elinewidth=6,
                      label="unpaired 95 % interval (independent noise)" if y == 0 else None)
        axis.errorbar([ratio], [y], xerr=[Z95 * se], fmt="o", color="k", capsize=4,
                      label="paired 95 % interval (the same noise)" if y == 0 else None)
        if row.get("ratio_scheme") is not None:
            axis.plot([row["ratio_scheme"]], [y], "|", color="tab:blue", markersize=14, markeredgewidth=2,
                      label="exact moments (scheme)" if y == 0 else None)
    axis.axvline(1.0, color="tab:red", linewidth=1)
    axis.set_yticks(range(len(rows)), [f"{row['first']} / {row['second']}, window {row['window']}" for row in rows],
                    fontsize="small")
    axis.invert_yaxis()
    axis.set(xlabel="ratio of RMS |e| (below 1: the hybrid is better)",
             title="the hybrid against each alternative, on the same paths")
    _legend(axis)
    figure.suptitle(f"paired forks — {title}")
    return _save(figure, path)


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
