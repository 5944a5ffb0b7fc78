"""The figures of a co-simulation run (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..cosim.master import Cosimulation

STAGE_COLOURS = {1: "#f2f2f2", 2: "#e3eefc", 3: "#e6f5e6"}


def _one_path(trajectory):
    """The trajectory's first path as (K+1, n) arrays, the layout the plots index."""
    from types import SimpleNamespace
    return SimpleNamespace(t=trajectory.t, x=trajectory.x[0], xr=trajectory.xr[0], u=trajectory.u[0],
                           v=trajectory.v[0], dW=trajectory.dW[0], e=trajectory.e[0], stage=trajectory.stage)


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
    tr = _one_path(result.trajectory)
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
