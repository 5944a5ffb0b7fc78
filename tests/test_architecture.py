"""The architecture: layers that import downward only, one public API, one exception tree."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import fmu_hinf
from fmu_hinf.core import errors

ROOT = Path(__file__).resolve().parents[1]


def lint_imports(cwd: Path) -> subprocess.CompletedProcess:
    # the lint-imports command, in this interpreter (a console script may belong to another one)
    code = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    return subprocess.run([sys.executable, "-c", code, "--no-cache"], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_the_import_contracts_hold():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert "0 broken" in result.stdout


def test_an_upward_import_breaks_the_layers_contract(tmp_path):
    # the same contracts on a copy of the tree in which the core imports the command line
    for name in ("fmu_hinf", "fmus"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__", "*.nb?"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    with open(tmp_path / "fmu_hinf" / "core" / "grid.py", "a") as handle:
        handle.write("\nfrom ..app import cli  # noqa: E402,F401\n")
    result = lint_imports(tmp_path)
    assert result.returncode != 0
    assert "The layers of fmu_hinf import downward only BROKEN" in result.stdout
    assert "fmu_hinf.core.grid -> fmu_hinf.app.cli" in result.stdout


def test_importing_the_package_loads_no_fmi_plotting_or_compiler_code():
    code = ("import sys, fmu_hinf; fmu_hinf.load_scenario('example1'); "
            "print(sorted(m for m in ('fmpy', 'pythonfmu', 'matplotlib', 'numba', 'cvxpy', 'distributed') "
            "if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_the_host_side_runs_without_pythonfmu():
    code = "import sys, fmu_hinf.cosim.master, fmu_hinf.interop.ssp; print('pythonfmu' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_help_lists_the_public_api():
    result = subprocess.run([sys.executable, "-c", "import fmu_hinf; help(fmu_hinf)"], capture_output=True,
                            text=True, timeout=120, env={"PAGER": "cat", "TERM": "dumb", "PATH": "/usr/bin:/bin"})
    assert result.returncode == 0, result.stderr
    for name in ("load_scenario", "design_scenario", "simulate", "run_monte_carlo", "exact_moments", "build_fmus",
                 "run_cosimulation", "export_ssp", "InputError", "FmuHinfError"):
        assert name in result.stdout, name


@pytest.mark.parametrize("name", sorted(set(fmu_hinf.__all__) - {"__version__"}))
def test_every_public_name_resolves_and_is_documented_with_an_example(name):
    value = getattr(fmu_hinf, name)
    doc = value.__doc__ or ""
    assert doc.strip(), name
    if callable(value) and not isinstance(value, type):
        assert "Examples" in doc and ">>>" in doc, f"{name} has no runnable example"


def test_there_is_one_root_exception_and_input_errors_are_value_errors():
    for name in ("InputError", "NumericalError", "CertificateError", "BuildError", "CosimulationError"):
        assert issubclass(getattr(errors, name), errors.FmuHinfError), name
    assert issubclass(errors.InputError, ValueError) and not issubclass(errors.NumericalError, ValueError)
    from fmu_hinf.synthesis.lmi import LmiFailure
    from fmu_hinf.synthesis.lyapunov import LyapunovFailure
    from fmu_hinf.synthesis.riccati import RiccatiFailure
    assert all(issubclass(failure, errors.NumericalError) for failure in (LmiFailure, LyapunovFailure, RiccatiFailure))


def test_a_solution_that_fails_its_certificate_is_a_numerical_error_not_an_input_error(systems):
    import numpy as np
    from fmu_hinf.synthesis.certificates import certify_theorem2, require_passed
    certificate = certify_theorem2(systems["example1"], 0.3 * np.eye(2), 0.9)
    with pytest.raises(errors.CertificateError, match="P2: the returned solution failed its certificate") as info:
        require_passed(certificate, "P2")
    assert not isinstance(info.value, ValueError)


def test_a_build_without_a_compiler_is_a_build_error(scenarios, tmp_path, monkeypatch):
    from fmu_hinf.fmu.build import compile_shim
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc here
    with pytest.raises(errors.BuildError, match="no C compiler"):
        compile_shim(tmp_path / "shim.so", "inner.so")


def test_library_functions_name_a_scenario_given_by_name():
    with pytest.raises(errors.InputError, match="expected a Scenario") as info:
        fmu_hinf.simulate("example1")
    assert info.value.field == "scenario"


def test_the_quick_subset_holds_no_doctest_that_builds_fmus():
    # the doctests of build.py, master.py and ssp.py built FMUs inside `-m "not slow"`
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "not slow", "fmu_hinf"],
                          cwd=root, capture_output=True, text=True, timeout=300)
    collected = [line for line in done.stdout.splitlines() if "::" in line]
    assert collected and not any(name in line for line in collected
                                 for name in ("build.build_fmus", "master.run_cosimulation", "ssp.export_ssp"))
    everything = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "fmu_hinf/fmu/build.py"],
                                cwd=root, capture_output=True, text=True, timeout=300)
    assert "fmu_hinf.fmu.build.build_fmus" in everything.stdout  # still in the full suite


def test_the_types_a_python_user_handles_are_exported_and_every_exception_is_under_the_root():
    for name in ("Plant", "MonteCarlo", "Moments", "Cosimulation", "BuiltFmus", "ClosedLoop", "InfeasibleRho",
                 "SamplingWarning", "monte_carlo_summary", "run_fork", "Fork"):
        assert name in fmu_hinf.__all__ and getattr(fmu_hinf, name) is not None, name
    from fmu_hinf.app.sweep import _DesignFailed
    from fmu_hinf.fmu.slave import Rejected
    assert issubclass(Rejected, errors.FmuHinfError) and issubclass(_DesignFailed, errors.FmuHinfError)


def test_a_bad_argument_of_a_public_function_is_an_input_error_naming_it(designs):
    import numpy as np
    from fmu_hinf.analysis.performance import star_sides
    from fmu_hinf.synthesis.lyapunov import solve_generalized_lyapunov
    with pytest.raises(errors.InputError) as info:
        solve_generalized_lyapunov(-np.eye(2), np.zeros((2, 2)), np.eye(2), method="bogus")
    assert info.value.field == "method"
    with pytest.raises(errors.InputError) as info:
        star_sides(np.zeros((5, 3)), 0.0, 1.0, 1, False)
    assert info.value.field == "stage"
