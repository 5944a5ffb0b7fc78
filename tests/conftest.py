"""Shared fixtures: the built-in scenarios, their augmented systems and designs, and built FMUs."""

import warnings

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
