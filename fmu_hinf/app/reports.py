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


def format_design(design: Design, title: str = "", scenario: Scenario | None = None) -> str:
    """A readable table of a design: estimate, diagnostics, gains, ρ and certificate margins (and the units of
    Âr and the gains, from the ``scenario``'s units)."""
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
    units = None if scenario is None else gain_units(scenario)
    if units:
        lines.append(units)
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


def results_folder(folder, scenario: Scenario, field: str = "output", command: str = "run") -> Path:
    """The folder a run will write into, checked before the work starts.

    It must be a folder this process can create and write, and not hold another scenario's results (the
    ``source`` its summary names): a copy of ``example1.toml`` that keeps ``name = "example1"`` must not
    overwrite the built-in's results. Nor another command's: the ``summary.json`` of ``montecarlo -o`` says
    ``"command": "montecarlo"`` (one without the key is a ``run``'s), and neither takes over the other's folder.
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
    previous = _previous_summary(folder)
    owner = previous.get("source", "")
    if owner and scenario.source and owner != scenario.source:
        raise InputError(field, f"{folder} holds the results of another scenario ({owner}); choose another "
                                f"folder with -o, or remove that one")
    writer = previous.get("command", "run") if previous else command
    if writer != command:
        raise InputError(field, f"{folder} holds the results of `fmu-hinf {writer}`; choose another folder with -o, "
                                f"or remove that one")
    return folder


def _owned_results(folder: Path, previous: dict, data: dict) -> dict:
    """Write the summary (aside, then moved into place) with the files a run wrote, and remove what the previous
    run there wrote and this one did not write again; returns the summary as written."""
    files = data["files"]
    path = folder / SUMMARY
    files["summary"] = str(path)
    staged = folder / f"{SUMMARY}.part"
    staged.write_text(json.dumps(json_safe(data), indent=2, allow_nan=False), encoding="utf-8")
    os.replace(staged, path)
    written = {Path(name).resolve() for name in files.values()}
    for name in previous.values() if isinstance(previous, dict) else ():
        stale = Path(name)
        if stale.resolve() not in written and stale.resolve().parent == folder.resolve() and stale.is_file():
            stale.unlink()
    return data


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
    note = None if result.fork is None else fork_note(result.fork, not np.any(data["K3"]))
    return _owned_results(folder, previous, {**data, "notes": [note] if note else [], "files": files})


def _write_table(path: Path, columns: list[str], rows: list[dict]) -> str:
    """A CSV of ``rows`` (each number in the shortest form that reads back as the same double, an unknown value
    empty), written aside and moved into place."""
    import csv
    cell = lambda value: "" if value is None else repr(float(value)) if isinstance(value, (float, np.floating)) \
        else value  # noqa: E731
    staged = path.with_name(path.name + ".part")
    with open(staged, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows([cell(row.get(column)) for column in columns] for row in rows)
    os.replace(staged, path)
    return str(path)


STAGE_COLUMNS = ("stage", "start", "end", "mean_e", "mean_e_se", "rms_e", "rms_e_se", "rms_e_scheme", "rms_e_exact",
                 "star_lhs_mc", "star_lhs_mc_se", "star_rhs_mc", "star_rhs_mc_se", "star_lhs_scheme", "star_rhs_scheme",
                 "star_lhs_exact", "star_rhs_exact", "star_lhs_theorem", "star_rhs_theorem")
"""The columns of a Monte Carlo run's ``stages.csv``: one row per stage ((★) is stated for stages 2 and 3)."""

FORK_COLUMNS = ("alternative", "label", "window", "rms_e", "rms_e_se", "rms_e_scheme", "rms_e_continuous", "rms_u",
                "rms_u_se")
"""The columns of ``fork_alternatives.csv``: one row per alternative and stage window."""

COMPARISON_COLUMNS = ("comparison", "window", "first", "second", "rms_first", "rms_second", "difference",
                      "difference_se", "difference_se_unpaired", "low", "high", "low_unpaired", "high_unpaired",
                      "ratio", "ratio_se", "p_first_better", "p_low", "p_high", "difference_scheme",
                      "difference_continuous", "z_scheme", "question")
"""The columns of ``fork_comparisons.csv``: one row per comparison (:data:`~fmu_hinf.analysis.forks.COMPARISONS`)."""


def _table_units(summary: dict) -> dict:
    """``{file: {column: unit}}`` for the columns of the Monte Carlo tables that have a unit."""
    units = summary["units"]
    e, star = units["stage_rms_e"], units["star"]
    stages = {"start": "s", "end": "s", **{name: e for name in STAGE_COLUMNS if "_e" in name and e},
              **{name: star for name in STAGE_COLUMNS if name.startswith("star_")}}
    alternatives = {**{name: e for name in FORK_COLUMNS if name.startswith("rms_e") and e},
                    **{name: units["fork_rms_u"] for name in ("rms_u", "rms_u_se") if units["fork_rms_u"]}}
    comparisons = {name: e for name in COMPARISON_COLUMNS if e and (name.startswith(("rms_", "difference"))
                                                                   or name in ("low", "high", "low_unpaired",
                                                                               "high_unpaired"))}
    return {"stages.csv": stages, "error_band.csv": {"time": "s", **{name: e for name in _band_columns() if e and
                                                                     name != "time"}},
            "fork_alternatives.csv": alternatives, "fork_comparisons.csv": comparisons}


def _band_columns() -> list[str]:
    """The columns of ``error_band.csv``: time, the mean of |e| and its quantiles across the band's paths (q05 is
    the 5 % quantile), and the RMS of |e| across all the run's paths."""
    from ..analysis.band import QUANTILES
    return ["time", "mean", *(f"q{round(q * 100):02d}" for q in QUANTILES), "rms_all_paths"]


def _stage_rows(summary: dict) -> list[dict]:
    rows = []
    for s in (1, 2, 3):
        row = {"stage": s, "start": summary["windows"][s - 1][0], "end": summary["windows"][s - 1][1]}
        for name in ("mean_e", "mean_e_se", "rms_e", "rms_e_se", "rms_e_scheme", "rms_e_exact"):
            row[name] = summary[f"stage_{name}"][s - 1]
        if s in summary["star_stages"]:
            index = summary["star_stages"].index(s)
            row.update({name: summary[name][index] for name in STAGE_COLUMNS if name.startswith("star_")})
        rows.append(row)
    return rows


def _fork_rows(fork: dict) -> tuple[list[dict], list[dict]]:
    alternatives = []
    for name, entry in fork["alternatives"].items():
        for w in range(3):
            alternatives.append({"alternative": name, "label": entry["label"], "window": w + 1,
                                 **{key: (entry[key][w] if entry[key] is not None else None)
                                    for key in FORK_COLUMNS[3:]}})
    comparisons = []
    for row in fork["comparisons"]:
        comparisons.append({**row, "low": row["interval"][0], "high": row["interval"][1],
                            "low_unpaired": row["interval_unpaired"][0], "high_unpaired": row["interval_unpaired"][1],
                            "p_low": row["p_interval"][0], "p_high": row["p_interval"][1]})
    return alternatives, comparisons


def write_montecarlo_results(folder, scenario: Scenario, summary: dict, band: dict, *, plots: bool = True) -> dict:
    """A Monte Carlo run's files in ``folder``: ``summary.json``, ``stages.csv``, ``error_band.csv``, with a fork
    ``fork_alternatives.csv`` and ``fork_comparisons.csv``, and the figures; returns the summary as written.

    The folder is checked as a run's is (:func:`results_folder`), every file is written aside and moved into
    place, and what the previous Monte Carlo run there wrote and this one does not write again is removed.
    """
    from .figures import write_montecarlo_figures
    folder = results_folder(folder, scenario, command="montecarlo")
    previous = _previous_summary(folder).get("files", {})
    files = {"stages": _write_table(folder / "stages.csv", list(STAGE_COLUMNS), _stage_rows(summary))}
    columns = _band_columns()
    quantiles = list(band["quantiles"].values())
    rms_all = band["rms_all"] if band["rms_all"] is not None else [None] * band["t"].size
    files["error_band"] = _write_table(folder / "error_band.csv", columns, [
        dict(zip(columns, (t, mean, *(q[k] for q in quantiles), rms_all[k])))
        for k, (t, mean) in enumerate(zip(band["t"], band["mean"]))])
    if summary["fork"] is not None:
        alternatives, comparisons = _fork_rows(summary["fork"])
        files["fork_alternatives"] = _write_table(folder / "fork_alternatives.csv", list(FORK_COLUMNS), alternatives)
        files["fork_comparisons"] = _write_table(folder / "fork_comparisons.csv", list(COMPARISON_COLUMNS),
                                                 comparisons)
    if plots:
        files.update(write_montecarlo_figures(folder, scenario, summary, band))
    data = {"command": "montecarlo", "source": scenario.source, **summary, "band_paths": band["paths"],
            "table_units": _table_units(summary), "files": files}
    return _owned_results(folder, previous, data)


def in_unit(text: str, unit: str | None) -> str:
    """``"0.0412 m"``, or the text alone where there is no unit."""
    return f"{text} {unit}" if unit else text


def mixed_units_note(scenario: Scenario) -> str | None:
    """A line saying that |e| mixes units, when the components of x have different ones (else None)."""
    units = [scenario.unit("x", i) for i in range(scenario.n)]
    if scenario.unit("x") is not None or not any(units):
        return None
    return (f"(|e| adds the squares of components in {', '.join(unit or '—' for unit in units)}: it has no one unit; "
            f"the per-component figures carry theirs)")


def gain_units(scenario: Scenario) -> str | None:
    """The units of Âr, K2 and K3 in one line (None when the scenario gives no units)."""
    x, u = scenario.unit("x"), scenario.unit("u")
    if not any(scenario.unit("x", i) for i in range(scenario.n)) and not any(
            scenario.unit("u", a) for a in range(scenario.plant.nu)):
        return None
    if x is not None and u is not None:
        return f"units: x in {x}, u in {u}; Âr in 1/s, K2 and K3 in {u}/{x}"
    x_list = ", ".join(scenario.unit("x", i) or "—" for i in range(scenario.n))
    u_list = ", ".join(scenario.unit("u", a) or "—" for a in range(scenario.plant.nu))
    return (f"units: x in ({x_list}), u in ({u_list}); Âr[i, j] in unit(x[i])/(unit(x[j])·s), K2[a, j] and "
            f"K3[a, j] in unit(u[a])/unit(x[j]) (K2's last n columns act on xr, in the units of x)")


def format_fork(fork: dict, scenario: Scenario) -> str:
    """A Monte Carlo fork as text: each alternative's RMS |e| per stage window, then each comparison."""
    from ..analysis.forks import LABELS
    e = scenario.unit("e")
    windows = "   ".join(f"[{start:g}, {end:g}] s" for start, end in fork["windows"])
    lines = [f"paired forks on the same {fork['paths']:,} paths ({fork['executor']}): RMS |e|{in_unit('', e and f'[{e}]')}"
             f" ± se by stage window   {windows}"]
    for name, entry in fork["alternatives"].items():
        cells = "   ".join(f"{value:.5g} ± {se:.2g}" for value, se in zip(entry["rms_e"], entry["rms_e_se"]))
        exact = entry["rms_e_scheme"]
        lines.append(f"  {entry['label']:34s} {cells}" + (f"   (exact: {', '.join(f'{v:.5g}' for v in exact)})"
                                                          if exact else ""))
    for name, reason in fork["missing"].items():
        lines.append(f"  {LABELS[name]:34s} not run: {reason}")
    lines.append(f"  {'comparison':34s} window  {in_unit('difference', e and f'[{e}]')}, paired 95 % (unpaired)"
                 "          ratio     P(hybrid better)        exact difference (z)")
    for row in fork["comparisons"]:
        low, high = row["interval"]
        loose = row["interval_unpaired"]
        p_low, p_high = row["p_interval"]
        exact = "" if row["difference_scheme"] is None else f"{row['difference_scheme']:+.4g} ({row['z_scheme']:+.2f})"
        lines.append(f"  {row['question']:34s} {row['window']:^6d}  {row['difference']:+.4g} [{low:+.3g}, {high:+.3g}]"
                     f" ({loose[0]:+.2g}, {loose[1]:+.2g})   {row['ratio']:.4f}   {row['p_first_better']:.3f} "
                     f"[{p_low:.3f}, {p_high:.3f}]   {exact}")
    if fork["moments_note"]:
        lines.append(f"  exact moments: {fork['moments_note']}")
    note = fork_note(fork, fork["K3_is_zero"])
    if note:
        lines.append(f"  note: {note}")
    return "\n".join(lines)


def fork_note(fork: dict, K3_is_zero: bool) -> str | None:
    """What to say when stage 3 is no better than staying in stage 2 (None when it is better) — for a Monte Carlo
    fork (``fork`` as :func:`~fmu_hinf.analysis.forks.fork_summary` gives it) or one path's (a run's ``fork``)."""
    if "comparisons" in fork:
        row = next((row for row in fork["comparisons"] if row["comparison"] == "T1"), None)
        if row is None or row["interval"][0] < 0:
            return None
        where = (f"over {fork['paths']:,} paths stage 3 is no better than staying in stage 2 (RMS ratio "
                 f"{row['ratio']:.4f}, 95 % interval of the difference [{row['interval'][0]:+.3g}, "
                 f"{row['interval'][1]:+.3g}])")
    else:
        if fork["ratio_rms"] < 1:
            return None
        where = (f"on this path stage 3 is no better than staying in stage 2 (RMS ratio {fork['ratio_rms']:.3f}; "
                 f"one path — `fmu-hinf montecarlo SCENARIO --fork --paths 10000` gives the many-path comparison)")
    why = ""
    if K3_is_zero:
        why = ("; K3 = 0: the open loop already attains ρ in stage 3, so the min-norm design applies no control "
               "there (`--theorem3 effort`, or design.theorem3 = \"effort\", designs a gain)")
    return where + why + "; see docs/stages.md"


def format_sweep_forks(points: list[dict], names: list[str], paths: int) -> str:
    """The fork measures of a sweep's grid points as text: per point ‖K3‖ and, per comparison, the RMS ratio (the
    hybrid over the alternative) with its 95 % interval and the fraction of paths the hybrid is better on."""
    from ..analysis.performance import Z95
    from .sweep import FORK_COMPARISONS, FORK_TITLES
    lines = [f"  paired forks over {paths:,} paths per task: RMS ratio [95 %] and P(hybrid better)",
             "  " + "".join(f"{name:>10}" for name in names) + f"  {'‖K3‖':>8}"
             + "".join(f"  {FORK_TITLES[f'{n}_{w}'] + f' ({w})':>30}" for n, w in FORK_COMPARISONS)]
    for point in points:
        fork = point.get("fork")
        cells = []
        for name, window in FORK_COMPARISONS:
            entry = None if fork is None else fork[f"{name}_{window}"]
            if entry is None or not np.isfinite(entry["ratio"]):
                cells.append(f"{'—':>30}")
                continue
            half = Z95 * entry["ratio_se"]
            cells.append(f"{entry['ratio']:.4f} [{entry['ratio'] - half:.4f}, {entry['ratio'] + half:.4f}] "
                         f"{entry['p']:.2f}".rjust(30))
        norm = "—" if fork is None or not np.isfinite(fork["k3_norm"]) else f"{fork['k3_norm']:.4g}"
        lines.append("  " + "".join(f"{point['parameters'][name]!s:>10}" for name in names) + f"  {norm:>8}"
                     + "".join(f"  {cell}" for cell in cells))
    return "\n".join(lines)
