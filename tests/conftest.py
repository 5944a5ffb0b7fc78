"""Shared fixtures: the built-in scenarios, their augmented systems and designs, and built FMUs."""

import re
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_hinf.app.scenario_files import load_scenario
from fmu_hinf.core.estimation import estimate_difference
from fmu_hinf.core.systems import AugmentedSystem

EXAMPLES = ("example1", "example2", "example3")


def augmented(name: str) -> AugmentedSystem:
    scenario = load_scenario(name)
    estimate = estimate_difference(scenario.times, scenario.Xr)
    return AugmentedSystem(scenario.plant, estimate.Ar_hat, scenario.B3, scenario.Q, scenario.R)


@pytest.fixture(scope="session")
def scenarios():
    return {name: load_scenario(name) for name in EXAMPLES}


@pytest.fixture(scope="session")
def systems():
    return {name: augmented(name) for name in EXAMPLES}


@pytest.fixture(scope="session")
def designs(scenarios):
    from fmu_hinf.synthesis.pipeline import design_scenario
    return {name: design_scenario(scenario) for name, scenario in scenarios.items()}


@pytest.fixture(autouse=True)
def _quiet_solver_warnings():
    # cvxpy warns about "inaccurate" solutions; every result is re-certified, which the tests check
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module="cvxpy")
        yield


def random_stable(n: int, rng: np.random.Generator, margin: float = 0.5) -> np.ndarray:
    A = rng.standard_normal((n, n))
    return A - (np.linalg.eigvals(A).real.max() + margin) * np.eye(n)


@pytest.fixture(scope="session")
def built(tmp_path_factory, scenarios):
    """The four FMUs of each built-in example, built once per test session."""
    from fmu_hinf.fmu.build import build_fmus
    return {name: build_fmus(scenario, tmp_path_factory.mktemp(name)) for name, scenario in scenarios.items()}


NATIVE = ((2, "native-fmi2"), (3, "native-fmi3"))


@pytest.fixture(scope="session")
def built_native(tmp_path_factory, scenarios):
    """The native FMUs of each built-in example, FMI 2.0 and 3.0: ``{(name, fmi): BuiltFmus}``.

    Built without validation; ``test_native_fmus`` validates every one of them once. They carry this machine's
    binary only (what runs here); ``test_platforms`` builds every platform.
    """
    from fmu_hinf.fmu.build import build_fmus
    from fmu_hinf.fmu.platforms import host_platform
    return {(name, fmi): build_fmus(scenario, tmp_path_factory.mktemp(f"{name}-native-fmi{fmi}"), native=True,
                                    fmi=fmi, check=False, platforms=[host_platform(fmi)])
            for name, scenario in scenarios.items() for fmi, _ in NATIVE}


@pytest.fixture(scope="session", params=["python", "native-fmi2", "native-fmi3"])
def every_variant(request):
    """Each kind of FMU in turn: ``{name: BuiltFmus}`` of the built-in examples."""
    if request.param == "python":
        return request.getfixturevalue("built")
    fmi = int(request.param[-1])
    native = request.getfixturevalue("built_native")
    return {name: native[name, fmi] for name in EXAMPLES}


def renamed_plant(source: Path, target: Path, renames: dict) -> Path:
    """A copy of a plant FMU whose variables carry other names: an FMU as someone else might have built it."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as copy:
        for item in original.infolist():
            data = original.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode("utf-8")
                for ours, theirs in renames.items():
                    text = re.sub(f'name="{re.escape(ours)}"', f'name="{theirs}"', text)
                data = text.encode("utf-8")
            copy.writestr(item, data)
    return target


def assert_same_statistics(run, reference):
    """Two Monte Carlo runs of the same paths agree to 1e-12 (every measurement, its spread, the moments)."""
    scale = np.abs(reference.path_mean)
    assert np.all(np.abs(run.path_mean - reference.path_mean) <= 1e-12 * np.maximum(scale, scale.max() * 1e-3))
    spread = np.sqrt(np.outer(np.diag(reference.path_covariance), np.diag(reference.path_covariance)))
    # a measurement the same on every path (∫|v|²) has a covariance of rounding only, ~1e-16 of its square
    rounding = 1e-14 * np.outer(np.abs(reference.path_mean), np.abs(reference.path_mean))
    assert np.all(np.abs(run.path_covariance - reference.path_covariance) <= 1e-11 * spread + rounding)
    assert np.allclose(run.second, reference.second, rtol=1e-12, atol=1e-14)
