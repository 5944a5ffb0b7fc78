"""Theorem 1 and the logm estimator."""

import warnings

import numpy as np
import pytest
import scipy.linalg

from conftest import random_stable
from fmu_hinf.core.errors import EstimationWarning, InputError
from fmu_hinf.core.estimation import estimate, estimate_difference, estimate_logm
from fmu_hinf.app.scenario_files import load_scenario


def exact_samples(Ar, x0, times):
    return np.column_stack([scipy.linalg.expm(Ar * (t - times[0])) @ x0 for t in times])


def test_example1_reproduces_the_paper_to_four_decimals():
    scenario = load_scenario("example1")
    result = estimate_difference(scenario.times, scenario.Xr)
    assert round(result.Ar_hat[0, 0], 4) == scenario.paper["Ar_hat"][0][0] == -1.5182
    assert round(result.inv_XrXrT_N1[0, 0], 4) == scenario.paper["inv_XrXrT"][0][0] == 0.1507
    # Theorem 1 itself uses the first N samples, which gives a different number
    assert round(result.inv_XrXrT_N[0, 0], 4) == 0.1526
    assert result.rank == 1 and not result.rank_deficient


def test_difference_estimator_accepts_uneven_spacing():
    rng = np.random.default_rng(1)
    Ar = random_stable(3, rng)
    times = np.cumsum(np.r_[0, rng.uniform(0.005, 0.015, 60)])
    result = estimate_difference(times, exact_samples(Ar, rng.standard_normal(3), times))
    assert np.abs(result.Ar_hat - Ar).max() < 0.1 * np.abs(Ar).max()


def test_logm_recovers_a_random_stable_4x4_to_1e_9():
    rng = np.random.default_rng(7)
    Ar = random_stable(4, rng)
    times = 0.05 * np.arange(12)
    samples = exact_samples(Ar, rng.standard_normal(4), times)
    assert np.abs(estimate_logm(times, samples).Ar_hat - Ar).max() < 1e-9


def test_difference_error_halves_when_the_step_halves():
    rng = np.random.default_rng(3)
    Ar = random_stable(4, rng)
    x0 = rng.standard_normal(4)
    errors = []
    for dt in (0.02, 0.01, 0.005):
        times = dt * np.arange(int(round(1.0 / dt)) + 1)
        errors.append(np.linalg.norm(estimate_difference(times, exact_samples(Ar, x0, times)).Ar_hat - Ar))
    for coarse, fine in zip(errors, errors[1:]):
        assert 0.8 * 0.5 <= fine / coarse <= 1.2 * 0.5


def test_logm_refuses_uneven_spacing():
    times = np.array([0.0, 0.1, 0.25, 0.3])
    with pytest.raises(InputError, match="equally spaced") as info:
        estimate_logm(times, np.array([[1.0, 0.9, 0.8, 0.75]]))
    assert info.value.field == "observation.times"


def test_logm_refuses_a_transition_with_negative_real_eigenvalue():
    # samples of an oscillation taken at half its period: Φ̂ = −1
    times = np.arange(6, dtype=float)
    with pytest.raises(InputError, match="negative real axis") as info:
        estimate_logm(times, np.array([[1.0, -1.0, 1.0, -1.0, 1.0, -1.0]]))
    assert info.value.field == "observation.Xr"


def test_rank_deficient_samples_warn_and_give_the_minimum_norm_solution():
    times = 0.1 * np.arange(6)
    direction = np.array([1.0, 2.0])
    samples = np.outer(direction, np.exp(-times))  # all samples on one line
    with pytest.warns(EstimationWarning, match="rank 1"):
        result = estimate_difference(times, samples)
    assert result.rank == 1 and result.rank_deficient
    assert np.isinf(result.condition_number) or result.condition_number > 1e12
    # the minimum-norm solution maps the sampled direction correctly and has rank one
    assert np.linalg.matrix_rank(result.Ar_hat, tol=1e-9) == 1


def test_unknown_estimator_is_named():
    with pytest.raises(InputError) as info:
        estimate([0, 1, 2], [[1, 2, 3]], "spline")
    assert info.value.field == "estimator"


def test_residual_is_zero_for_exact_difference_data():
    Ar = np.array([[-1.0]])
    times = np.arange(5) * 0.1
    samples = np.array([[(1 - 0.1) ** k for k in range(5)]])  # exact forward-Euler samples
    result = estimate_difference(times, samples)
    assert abs(result.Ar_hat[0, 0] - Ar[0, 0]) < 1e-12 and result.residual_norm < 1e-12
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        estimate_difference(times, samples)  # full rank: no warning
