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
    """One check on one file."""

    name: str
    target: str
    passed: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.passed else 'FAIL'}  {self.name:22s} {self.target}: {self.detail}"


def _validate(path: Path) -> Check:
    from fmpy.validation import validate_fmu
    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # noqa: BLE001 - a file fmpy cannot even read is a failed check
        return Check("validate_fmu", path.name, False, f"cannot be read: {exc}")
    return Check("validate_fmu", path.name, not problems, "; ".join(problems) if problems else "no problems")


def _fmutool(path: Path) -> Check:
    executable = shutil.which("fmutool")
    if executable is None:
        return Check("fmutool -check", path.name, False, "fmutool not found (pip install fmu-manipulation-toolbox)")
    result = subprocess.run([executable, "-input", str(path), "-check"], capture_output=True, text=True, timeout=300)
    output = result.stdout + result.stderr
    # fmutool exits 0 even when it finds errors: read its ERROR lines
    errors = [line.split("|", 1)[-1].strip() for line in output.splitlines() if line.startswith("ERROR")]
    passed = result.returncode == 0 and not errors
    verdict = next((line.split("|", 1)[-1].strip() for line in output.splitlines() if "compliant with" in line),
                   "no errors reported")
    return Check("fmutool -check", path.name, passed, "; ".join(errors) if errors else verdict)


def _smoke_fmu(path: Path) -> Check:
    from fmpy import read_model_description, simulate_fmu
    try:
        description = read_model_description(str(path))
        experiment = description.defaultExperiment
        start = float(experiment.startTime or 0.0) if experiment else 0.0
        step = float(experiment.stepSize or 0.01) if experiment else 0.01
        result = simulate_fmu(str(path), start_time=start, stop_time=start + SMOKE_STEPS * step, step_size=step,
                              output_interval=step)
    except Exception as exc:  # noqa: BLE001 - any failure of the smoke run is the finding
        return Check("smoke co-simulation", path.name, False, str(exc).splitlines()[0])
    return Check("smoke co-simulation", path.name, True, f"{len(result)} output points in fmpy")


def check_fmu(path) -> list[Check]:
    path = Path(path)
    return [_validate(path), _fmutool(path), _smoke_fmu(path)]


def check_ssp(path) -> list[Check]:
    from fmpy.ssp.ssd import read_ssd
    from fmpy.ssp.simulation import simulate_ssp

    path = Path(path)
    try:
        ssd = read_ssd(str(path))
    except Exception as exc:  # noqa: BLE001
        return [Check("read_ssd (schema)", path.name, False, str(exc).splitlines()[0])]
    checks = [Check("read_ssd (schema)", path.name, True,
                    f"{len(ssd.system.elements)} components, {len(ssd.system.connections)} connections")]
    with tempfile.TemporaryDirectory(prefix="fmu_hinf_check_") as folder:
        with zipfile.ZipFile(path) as archive:
            for name in archive.namelist():
                if name.startswith("resources/") and name.endswith(".fmu"):
                    archive.extract(name, folder)
                    checks += check_fmu(Path(folder) / name)
    try:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = simulate_ssp(str(path), stop_time=SMOKE_STEPS * 0.01, step_size=0.01)
        checks.append(Check("smoke co-simulation", path.name, True, f"{len(result)} points in fmpy.ssp.simulation"))
    except Exception as exc:  # noqa: BLE001
        checks.append(Check("smoke co-simulation", path.name, False, str(exc).splitlines()[0]))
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
    raise InputError("path", f"{path.name}: expected an .fmu or an .ssp file")
