"""One closed loop, several executors: the FMUs, the numpy engine, the compiled kernel and the exact moments agree."""

import numpy as np
import pytest

from conftest import assert_same_statistics

from fmu_hinf.analysis.closed_loop import closed_loop, step_maps
from fmu_hinf.analysis.engine import Recorder, integrate, simulate
from fmu_hinf.analysis.moments import scheme_moments
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.analysis.noise import exogenous_inputs
from fmu_hinf.cosim.master import run_cosimulation
from fmu_hinf.dynamics.controller import Gains, HybridController


def engine_path(scenario, design, scheme, *, zero_noise=False):
    """One path of the numpy engine (the controller given the design's gains)."""
    times = scenario.grid()
    inputs = exogenous_inputs(scenario, times, 1)
    if zero_noise:
        inputs.dW[:] = 0.0
    recorder = Recorder(times, 1, scenario.n, scenario.plant.nu, scenario.nv)
    integrate(scenario, HybridController.for_scenario(scenario, Gains(design.K2, design.K3)), times, inputs,
              recorder, paths=1, scheme=scheme)
    recorder.trajectory.dW[:] = inputs.dW
    return recorder.trajectory


@pytest.mark.slow
@pytest.mark.parametrize("name", ["example1", "example3"])
def test_the_fmus_the_engine_the_kernel_and_the_moments_execute_the_same_loop(built, scenarios, designs, name):
    scenario, design = scenarios[name], designs[name]
    # the FMUs through the master (the controller designs by itself) and the engine: the same path
    cosim = run_cosimulation(scenario, built[name]).trajectory
    engine = simulate(scenario, 1)
    scale = np.abs(engine.x).max()
    assert np.abs(cosim.x - engine.x).max() <= 1e-12 * scale and np.abs(cosim.u - engine.u).max() <= 1e-12 * scale
    # the compiled kernel, executing the closed loop's step maps, and the engine: the same statistics
    numpy_run = run_monte_carlo(scenario, 200, engine="numpy", design=design)
    kernel_run = run_monte_carlo(scenario, 200, engine="numba", design=design)
    assert_same_statistics(kernel_run, numpy_run)
    # the exact mean of the scheme and the engine: Euler–Maruyama's mean is its noise-free path
    path = engine_path(scenario, design, "em", zero_noise=True)
    z = np.concatenate([path.x[0], path.xr[0]], axis=1)
    assert np.abs(scheme_moments(scenario, design, scheme="em").mean - z).max() <= 1e-12 * np.abs(z).max()


def test_the_step_maps_reproduce_one_engine_step_for_every_stage(scenarios, designs):
    scenario, design = scenarios["example2"], designs["example2"]
    loop = closed_loop(scenario, design)
    maps = step_maps(loop, "milstein")
    trajectory = engine_path(scenario, design, "milstein")
    z = np.concatenate([trajectory.x[0], trajectory.xr[0]], axis=1)
    h, dW = np.diff(trajectory.t), trajectory.dW[0]
    for k in (3, int(np.argmax(loop.stage == 2)) + 5, int(np.argmax(loop.stage == 3)) + 5):
        m = maps.index[k]
        predicted = (maps.M0[m] @ z[k] + maps.c0[k] + (maps.M1[m] @ z[k] + maps.c1[k]) * dW[k]
                     + (maps.M2[m] @ z[k] + maps.c2[k]) * (dW[k] ** 2 - h[k]))
        assert np.allclose(predicted, z[k + 1], rtol=1e-13, atol=1e-14), k


def test_each_stage_loop_folds_its_gain_into_the_drift(scenarios, designs):
    scenario, design = scenarios["example2"], designs["example2"]
    n = scenario.n
    loop = closed_loop(scenario, design, model="design")
    second, third = loop.stages[1], loop.stages[2]
    system = design.system
    assert np.allclose(second.drift, system.A + system.B @ design.K2)
    assert np.allclose(third.drift, system.error_feedback_drift(design.K3))
    assert np.allclose(third.control_weight, system.C.T @ design.K3.T @ scenario.R @ design.K3 @ system.C)
    assert np.array_equal(loop.stages[0].drift[n:, n:], scenario.Ar_true)  # stage 1 observes the true reference


@pytest.mark.parametrize("name", ["example1", "example2", "example3"])
def test_the_exact_mean_of_euler_maruyama_is_its_noise_free_path(scenarios, designs, name):
    # E ΔW = 0 and the scheme is affine in the state: the mean follows the path with ΔW ≡ 0
    scenario, design = scenarios[name], designs[name]
    path = engine_path(scenario, design, "em", zero_noise=True)
    z = np.concatenate([path.x[0], path.xr[0]], axis=1)
    assert np.abs(scheme_moments(scenario, design, scheme="em").mean - z).max() <= 1e-12 * np.abs(z).max()
