"""What the command line prints and writes: the design table, and a run's CSV, JSON summary and figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.jsonsafe import json_safe
from ..core.scenario import Scenario
from ..cosim.master import Cosimulation
from ..cosim.results import summary, write_csv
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


def write_results(folder, result: Cosimulation, scenario: Scenario, *, plots: bool = True) -> dict:
    """CSV, figures and the JSON summary into ``folder``; returns the summary."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {"csv": str(write_csv(folder / "trajectory.csv", result.trajectory, scenario))}
    if plots:
        files.update(write_figures(folder, result, scenario))
    data = summary(result, scenario, files)
    path = folder / "summary.json"
    path.write_text(json.dumps(json_safe({**data, "files": {**files, "summary": str(path)}}), indent=2,
                               allow_nan=False), encoding="utf-8")
    return {**data, "files": {**files, "summary": str(path)}}
