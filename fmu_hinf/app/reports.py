"""What the command line prints and writes: the design table, and a run's CSV, JSON summary and figures."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..core.errors import InputError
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


SUMMARY = "summary.json"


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
    files = {"csv": str(write_csv(folder / "trajectory.csv", result.trajectory, scenario))}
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
