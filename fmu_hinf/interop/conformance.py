"""``fmu-hinf check``: an FMU or an SSP through the checks other tools will make.

For an FMU: ``fmpy.validation.validate_fmu``, ``fmutool -check`` (PyPI
``fmu-manipulation-toolbox``) and a short smoke co-simulation in fmpy. For an
SSP: schema validation with ``fmpy.ssp.ssd.read_ssd``, every FMU inside through
the FMU checks, and a smoke run with ``fmpy.ssp.simulation``.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

SMOKE_STEPS = 10


@dataclass(frozen=True)
class Check:
    """One check on one file; ``target`` is the file as the user named it (an FMU inside an SSP:
    ``package.ssp:resources/Model.fmu``), so that files of the same name in different folders are told apart."""

    name: str
    target: str
    passed: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.passed else 'FAIL'}  {self.name:22s} {self.target}: {self.detail}"


def _validate(path: Path, label: str) -> Check:
    from fmpy.validation import validate_fmu
    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # noqa: BLE001 - a file fmpy cannot even read is a failed check
        return Check("validate_fmu", label, False, f"cannot be read: {exc}")
    return Check("validate_fmu", label, not problems, "; ".join(problems) if problems else "no problems")


def _fmutool(path: Path, label: str) -> Check:
    executable = shutil.which("fmutool")
    if executable is None:
        return Check("fmutool -check", label, False, "fmutool not found (pip install fmu-manipulation-toolbox)")
    result = subprocess.run([executable, "-input", str(path), "-check"], capture_output=True, text=True, timeout=300)
    lines = [line.split("|", 1) for line in (result.stdout + result.stderr).splitlines() if "|" in line]
    # fmutool exits 0 even when it finds errors, and an FMU it cannot read is a CRITICAL line: read both
    errors = [text.strip() for level, text in lines if level.strip() in ("ERROR", "CRITICAL")]
    if result.returncode != 0 and not errors:
        errors = [f"fmutool ended with status {result.returncode}"]
    if errors:
        return Check("fmutool -check", label, False, "; ".join(errors))
    verdict = next((text.strip() for _, text in lines if "compliant with" in text), "no errors reported")
    return Check("fmutool -check", label, True, verdict)


def _smoke_fmu(path: Path, label: str) -> Check:
    from fmpy import read_model_description, simulate_fmu
    try:
        description = read_model_description(str(path))
        experiment = description.defaultExperiment
        start = float(experiment.startTime or 0.0) if experiment else 0.0
        step = float(experiment.stepSize or 0.01) if experiment else 0.01
        result = simulate_fmu(str(path), start_time=start, stop_time=start + SMOKE_STEPS * step, step_size=step,
                              output_interval=step)
    except Exception as exc:  # noqa: BLE001 - any failure of the smoke run is the finding
        return Check("smoke co-simulation", label, False, str(exc).splitlines()[0])
    return Check("smoke co-simulation", label, True, f"{len(result)} output points in fmpy")


def check_fmu(path, label: str | None = None) -> list[Check]:
    """validate_fmu, fmutool -check and a smoke run of one FMU (``label``: how the lines name it)."""
    path = Path(path)
    label = str(path) if label is None else label
    return [_validate(path, label), _fmutool(path, label), _smoke_fmu(path, label)]


def check_ssp(path) -> list[Check]:
    from fmpy.ssp.ssd import read_ssd
    from fmpy.ssp.simulation import simulate_ssp

    path = Path(path)
    try:
        ssd = read_ssd(str(path))
    except Exception as exc:  # noqa: BLE001
        return [Check("read_ssd (schema)", str(path), False, str(exc).splitlines()[0])]
    checks = [Check("read_ssd (schema)", str(path), True,
                    f"{len(ssd.system.elements)} components, {len(ssd.system.connections)} connections")]
    with tempfile.TemporaryDirectory(prefix="fmu_hinf_check_") as folder:
        with zipfile.ZipFile(path) as archive:
            for name in archive.namelist():
                if name.startswith("resources/") and name.endswith(".fmu"):
                    archive.extract(name, folder)
                    checks += check_fmu(Path(folder) / name, f"{path}:{name}")
    try:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = simulate_ssp(str(path), stop_time=SMOKE_STEPS * 0.01, step_size=0.01)
        checks.append(Check("smoke co-simulation", str(path), True, f"{len(result)} points in fmpy.ssp.simulation"))
    except Exception as exc:  # noqa: BLE001
        checks.append(Check("smoke co-simulation", str(path), False, str(exc).splitlines()[0]))
    return checks


def check(path) -> list[Check]:
    """The checks for an .fmu or an .ssp file."""
    from ..core.errors import InputError
    path = Path(path)
    if not path.exists():
        raise InputError("path", f"{str(path)!r} does not exist")
    if path.suffix == ".ssp":
        return check_ssp(path)
    if path.suffix == ".fmu":
        return check_fmu(path)
    raise InputError("path", f"{path}: expected an .fmu or an .ssp file")
