"""Shared fixtures: the built-in scenarios and their augmented systems."""

import warnings

import numpy as np
import pytest

from fmu_hinf.estimation import estimate_difference
from fmu_hinf.scenario import load_scenario
from fmu_hinf.systems import AugmentedSystem

EXAMPLES = ("example1", "example2", "example3")


def augmented(name: str) -> AugmentedSystem:
    scenario = load_scenario(name)
    estimate = estimate_difference(scenario.times, scenario.Xr)
    return AugmentedSystem(scenario.plant, estimate.Ar_hat, scenario.B3, scenario.Q, scenario.R)


@pytest.fixture(scope="session")
def systems():
    return {name: augmented(name) for name in EXAMPLES}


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
def built(tmp_path_factory):
    """The four FMUs of each built-in example, built once per test session."""
    from fmu_hinf.build import build_fmus
    return {name: build_fmus(name, tmp_path_factory.mktemp(name)) for name in EXAMPLES}
