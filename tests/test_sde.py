"""Step functions: strong order on geometric Brownian motion, batch = single, reference steps."""

import numpy as np
import pytest
import scipy.linalg

from fmu_hinf.dynamics.sde import ReferenceModel, euler_maruyama_step, milstein_step, replay
from fmu_hinf.core.systems import Plant

A_GBM, B_GBM, T = -1.0, 0.8, 1.0
GBM = Plant(A=[[A_GBM]], B=[[0.0]], B1=[[0.0]], A1=[[B_GBM]], B2=[[0.0]], x0=[1.0])


def strong_errors(step, levels=(3, 4, 5, 6, 7), paths=4000, seed=11):
    rng = np.random.default_rng(seed)
    fine = 2 ** (levels[-1] + 3)
    dW_fine = rng.standard_normal((paths, fine)) * np.sqrt(T / fine)
    exact = np.exp((A_GBM - B_GBM ** 2 / 2) * T + B_GBM * dW_fine.sum(axis=1))
    zero = np.zeros((paths, 1))
    errors, sizes = [], []
    for level in levels:
        count = 2 ** level
        h = T / count
        dW = dW_fine.reshape(paths, count, -1).sum(axis=2)
        x = np.ones((paths, 1))
        for k in range(count):
            x = step(GBM, x, zero, zero, zero, dW[:, k], h)
        errors.append(np.mean(np.abs(x[:, 0] - exact)))
        sizes.append(h)
    return np.polyfit(np.log(sizes), np.log(errors), 1)[0]


def test_euler_maruyama_has_strong_order_one_half():
    assert 0.4 <= strong_errors(euler_maruyama_step) <= 0.6


def test_milstein_has_strong_order_one():
    assert 0.9 <= strong_errors(milstein_step) <= 1.1


@pytest.mark.parametrize("step", [euler_maruyama_step, milstein_step])
def test_a_batch_step_equals_single_steps(step):
    rng = np.random.default_rng(2)
    plant = Plant(A=rng.standard_normal((3, 3)), B=rng.standard_normal((3, 2)), B1=rng.standard_normal((3, 1)),
                  A1=rng.standard_normal((3, 3)), B2=rng.standard_normal((3, 2)), x0=np.zeros(3))
    x, u = rng.standard_normal((5, 3)), rng.standard_normal((5, 2))
    v1, v2, dW = rng.standard_normal(1), rng.standard_normal(2), rng.standard_normal(5)
    batch = step(plant, x, u, np.tile(v1, (5, 1)), np.tile(v2, (5, 1)), dW, 0.01)
    for p in range(5):
        assert np.allclose(step(plant, x[p], u[p], v1, v2, dW[p], 0.01), batch[p], rtol=0, atol=1e-15)


def test_reference_step_is_exact_for_constant_input():
    rng = np.random.default_rng(4)
    Ar, B3 = rng.standard_normal((3, 3)) - 2 * np.eye(3), rng.standard_normal((3, 2))
    xr, v3, h = rng.standard_normal(3), rng.standard_normal(2), 0.37
    model = ReferenceModel(Ar, B3)
    # closed form: x(h) = e^{Ar h} x + Ar⁻¹ (e^{Ar h} − I) B3 v3
    expected = scipy.linalg.expm(Ar * h) @ xr + np.linalg.solve(Ar, (scipy.linalg.expm(Ar * h) - np.eye(3)) @ B3 @ v3)
    assert np.allclose(model.step(xr, v3, h), expected, rtol=1e-13, atol=1e-14)


def test_replay_hits_the_samples_and_interpolates_between():
    times = np.array([0.0, 0.1, 0.2])
    samples = np.array([[1.0, 3.0, 2.0], [0.0, -1.0, 1.0]])
    assert np.array_equal(replay(times, samples, 0.1), samples[:, 1])
    assert np.allclose(replay(times, samples, 0.15), [2.5, 0.0])
