"""Shared fixtures: the built-in scenarios, their augmented systems and designs, and built FMUs."""

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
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


def renamed_plant(source: Path, target: Path, renames: dict, attributes: dict | None = None) -> Path:
    """A copy of a plant FMU whose variables carry other names (and whose model description gives ``attributes``
    other values): an FMU as someone else might have built it."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as copy:
        for item in original.infolist():
            data = original.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode("utf-8")
                for ours, theirs in renames.items():
                    text = re.sub(f'name="{re.escape(ours)}"', f'name="{theirs}"', text)
                for attribute, value in (attributes or {}).items():
                    text = re.sub(f'{attribute}="[^"]*"', f'{attribute}="{value}"', text)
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


PREPARE_PLATFORMS = Path(__file__).parent / "native" / "prepare_platforms.py"
PLATFORM_BUILD = pytest.StashKey[dict]()


def start_platform_build(config) -> dict:
    """Start tests/native/prepare_platforms.py in the background, once a session: {"process", "folder"}."""
    if PLATFORM_BUILD not in config.stash:
        folder = Path(tempfile.mkdtemp(prefix="fmu_hinf_platforms_"))
        with open(folder / "log", "w") as log:
            process = subprocess.Popen([sys.executable, str(PREPARE_PLATFORMS), str(folder)], stdout=log,
                                       stderr=subprocess.STDOUT, start_new_session=True)
        config.stash[PLATFORM_BUILD] = {"process": process, "folder": folder}
    return config.stash[PLATFORM_BUILD]


def pytest_collection_finish(session):
    # the platform tests' builds start now, beside the tests before them: on a fresh machine zig first builds each
    # target's C libraries, minutes that the other tests, which leave the second core idle, cover
    if any(item.path.name == "test_platforms.py" and item.get_closest_marker("slow") for item in session.items):
        start_platform_build(session.config)


def pytest_sessionfinish(session):
    build = session.config.stash.get(PLATFORM_BUILD, None)
    if build is not None:
        if build["process"].poll() is None:  # an interrupted or partial session: stop what it started
            os.killpg(build["process"].pid, signal.SIGTERM)
            build["process"].wait()
        shutil.rmtree(build["folder"], ignore_errors=True)
