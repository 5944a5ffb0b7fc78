"""``fmu-hinf regress``: every built-in scenario through the fmpy master, against stored references.

Two runs per scenario, because the two halves of the pipeline are conditioned
differently:

* **pinned** — the controller is given the reference's K2 and K3
  (``use_given_gains``); the plant, reference, noise and stage logic are then
  compared to the stored trajectory *exactly*: max |Δ| ≤ 10⁻⁹ per signal.
* **full** — the controller records, estimates and designs by itself. Its
  design is compared where it is well conditioned (Âr, K2: 10⁻⁹; the ρ the
  stage-3 gain attains: 10⁻⁶ relative — the effort-weighted K3 lies in a flat
  valley and is only reported), and its trajectory is checked against the
  reference with ``fmpy.util.validate_signal`` bands (no point outside).

A regression is any failed comparison; the report says which signal and by
how much, and the command exits non-zero. ``--update`` re-baselines.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.jsonsafe import json_safe
from ..core.scenario import Scenario
from ..cosim.master import Master, run_cosimulation
from ..cosim.results import write_csv
from ..fmu.build import DEFAULT_FOLDER, default_folder, ensure_fmus, variant_name

REFERENCE_FOLDER = Path(__file__).resolve().parent / "regression"
TRAJECTORY_TOLERANCE = 1e-9
DESIGN_TOLERANCE = 1e-9
RHO_RTOL = 1e-6
SIGNALS = ("x", "xr", "u", "e", "stage")
"""The signals of the stored trajectories that are compared."""


@dataclass
class ScenarioReport:
    """Per-signal results of one scenario; trajectory groups are summarised when all of them pass."""

    scenario: str
    lines: list = field(default_factory=list)
    failures: int = 0
    groups: dict = field(default_factory=dict)

    def add(self, passed: bool, text: str, group: str | None = None) -> None:
        self.failures += 0 if passed else 1
        if group is None:
            self.lines.append(f"  {'ok  ' if passed else 'FAIL'}  {text}")
        else:
            self.groups.setdefault(group, []).append((passed, text))

    def summary_lines(self) -> list[str]:
        lines = []
        for group, entries in self.groups.items():
            failed = [text for passed, text in entries if not passed]
            if failed:
                lines += [f"  FAIL  {text}" for text in failed]
            else:
                lines.append(f"  ok    {group}: all {len(entries)} signals")
        return lines + self.lines


def _table(path: Path) -> np.ndarray:
    from fmpy.util import read_csv
    return read_csv(path)


def _columns(table: np.ndarray) -> list[str]:
    return [name for name in table.dtype.names[1:] if name.split("[")[0] in SIGNALS]


def _compare_exact(report: ScenarioReport, label: str, result: np.ndarray, reference: np.ndarray) -> None:
    for name in _columns(reference):
        difference = float(np.abs(result[name] - reference[name]).max())
        report.add(difference <= TRAJECTORY_TOLERANCE,
                   f"{label} {name:8s} max |Δ| = {difference:.3g} (≤ {TRAJECTORY_TOLERANCE:g})",
                   group=f"{label} run, trajectory equal to the reference within {TRAJECTORY_TOLERANCE:g}")


def _compare_bands(report: ScenarioReport, result: np.ndarray, reference: np.ndarray) -> None:
    from fmpy.util import validate_signal
    time, reference_time = result["time"], reference["time"]
    for name in _columns(reference):
        _, _, _, outliers = validate_signal(t=time, y=result[name], t_ref=reference_time, y_ref=reference[name])
        share = float(np.mean(outliers))
        report.add(share == 0.0, f"full   {name:8s} {100 * share:.2f}% of points outside the validate_result band",
                   group="full run, trajectory inside the validate_result bands")


def _design(result) -> dict:
    return {key: result.controller[key] for key in ("Ar_hat", "K2", "K3", "rho_K3", "cert2_max_eig",
                                                     "cert3_max_eig")}


def _compare_design(report: ScenarioReport, design: dict, reference: dict) -> None:
    for key in ("Ar_hat", "K2"):
        difference = float(np.abs(np.array(design[key]) - np.array(reference[key])).max())
        report.add(difference <= DESIGN_TOLERANCE, f"design {key:8s} max |Δ| = {difference:.3g} (≤ {DESIGN_TOLERANCE:g})")
    relative = abs(design["rho_K3"] - reference["rho_K3"]) / reference["rho_K3"]
    report.add(relative <= RHO_RTOL, f"design rho_K3   relative Δ = {relative:.3g} (≤ {RHO_RTOL:g})")
    spread = float(np.abs(np.array(design["K3"]) - np.array(reference["K3"])).max())
    report.lines.append(f"  info  design K3       max |Δ| = {spread:.3g} (not compared: flat optimum)")
    for key in ("cert2_max_eig", "cert3_max_eig"):
        report.add(design[key] <= 0, f"design {key} = {design[key]:.3g} (≤ 0)")


def _pinned_run(scenario, fmus, design: dict):
    parameters = {"controller": {"use_given_gains": True, "K2_given": np.array(design["K2"]),
                                 "K3_given": np.array(design["K3"])}}
    with Master(scenario, fmus) as master:
        master.initialize(parameters=parameters)
        trajectory, _ = master.run()
    return trajectory


def _as_table(trajectory, scenario) -> np.ndarray:
    """A recorded trajectory as the structured array read_csv gives for the same CSV."""
    import tempfile
    with tempfile.TemporaryDirectory() as folder:
        return _table(write_csv(Path(folder) / "run.csv", trajectory, scenario))


def regress(scenarios: list[Scenario], *, update: bool = False, folder: Path = REFERENCE_FOLDER,
            build_folder=DEFAULT_FOLDER, native: bool = False, fmi: int = 2) -> list[ScenarioReport]:
    """Run the regression for the given scenarios against the references stored under their names.

    Parameters
    ----------
    scenarios : list of Scenario
        Normally the built-in scenarios.
    update : bool
        Re-baseline: write the references instead of comparing.
    folder : path
        Where the references are.
    build_folder : path
        Where the FMUs are built or reused (one subfolder per scenario and variant: ``NAME``,
        ``NAME-native-fmi2``, ...).
    native, fmi : bool, int
        Run the native FMUs of that FMI version instead of the Python-source ones, against the same
        references.
    """
    reports = []
    variant = variant_name(native=native, fmi=fmi)
    for scenario in scenarios:
        name = scenario.name
        fmus = ensure_fmus(scenario, default_folder(scenario, variant, build_folder), native=native, fmi=fmi)
        result = run_cosimulation(scenario, fmus)
        design = _design(result)
        csv_path, json_path = folder / f"{name}.csv", folder / f"{name}.json"
        report = ScenarioReport(name)
        if update:
            folder.mkdir(parents=True, exist_ok=True)
            write_csv(csv_path, result.trajectory, scenario)
            json_path.write_text(json.dumps(json_safe({"scenario": name, "seed": scenario.seed, **design}), indent=2),
                                 encoding="utf-8")
            report.lines.append(f"  new   reference written: {csv_path.name}, {json_path.name}")
            reports.append(report)
            continue
        if not csv_path.exists():
            report.add(False, f"no reference {csv_path} (run fmu-hinf regress --update)")
            reports.append(report)
            continue
        reference = _table(csv_path)
        reference_design = json.loads(json_path.read_text(encoding="utf-8"))
        _compare_exact(report, "pinned", _as_table(_pinned_run(scenario, fmus, reference_design), scenario), reference)
        _compare_design(report, design, reference_design)
        _compare_bands(report, _as_table(result.trajectory, scenario), reference)
        reports.append(report)
    return reports


def format_reports(reports: list[ScenarioReport]) -> str:
    lines = []
    for report in reports:
        verdict = "passes" if not report.failures else f"REGRESSED ({report.failures} failed)"
        lines.append(f"{report.scenario}: {verdict}")
        lines += report.summary_lines()
    return "\n".join(lines)
