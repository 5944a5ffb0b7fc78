"""The numpy engine: grid, stages, replay, reproducibility, and the compiled kernel as an executor of the same loop."""

import numpy as np
import pytest

from conftest import assert_same_statistics
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.analysis.noise import brownian_increments
from fmu_hinf.dynamics.controller import Gains, stage_at


def test_grid_lands_on_every_event_and_shortens_instead_of_skipping(scenarios):
    scenario = scenarios["example1"].replace(h=0.03, T1=3.01)
    grid = scenario.grid()
    for event in list(scenario.times) + [scenario.T1, scenario.Tf]:
        assert np.any(grid == event), event
    steps = np.diff(grid)
    assert steps.max() <= 0.03 + 1e-12 and steps.min() > 0


def test_stage_boundaries_are_grid_points_and_stages_switch_there(scenarios, designs):
    scenario = scenarios["example2"]
    run = simulate(scenario, 2, gains=Gains(designs["example2"].K2, designs["example2"].K3))
    first2 = np.argmax(run.stage == 2)
    first3 = np.argmax(run.stage == 3)
    assert run.t[first2] == scenario.tN and run.t[first3] == scenario.T1
    assert set(run.stage[:first2]) == {1} and set(run.stage[first2:first3]) == {2} and set(run.stage[first3:]) == {3}


def test_stage_one_replays_the_samples_and_applies_no_control(scenarios, designs):
    scenario = scenarios["example3"]
    run = simulate(scenario, 1, gains=Gains(designs["example3"].K2, designs["example3"].K3))
    at_samples = np.searchsorted(run.t, scenario.times)
    assert np.array_equal(run.xr[0, at_samples].T, scenario.Xr)
    assert np.all(run.u[0, run.stage == 1] == 0)


def test_control_is_held_from_the_start_of_each_step(scenarios, designs):
    design = designs["example1"]
    run = simulate(scenarios["example1"], 1)
    k = np.argmax(run.stage == 2) + 7
    z = np.r_[run.x[0, k], run.xr[0, k]]
    assert np.allclose(run.u[0, k], design.K2 @ z, rtol=1e-12)
    k = np.argmax(run.stage == 3) + 3
    assert np.allclose(run.u[0, k], design.K3 @ (run.x[0, k] - run.xr[0, k]), rtol=1e-12)


def test_the_controller_designs_what_the_design_pipeline_designs(scenarios, designs):
    run = simulate(scenarios["example1"], 1)
    assert np.array_equal(run.design.K2, designs["example1"].K2)
    assert np.array_equal(run.design.K3, designs["example1"].K3)


def test_same_seed_gives_identical_arrays(scenarios, designs):
    gains = Gains(designs["example2"].K2, designs["example2"].K3)
    first, second = (simulate(scenarios["example2"], 4, seed=5, gains=gains) for _ in range(2))
    for name in ("x", "xr", "u", "v", "dW"):
        assert np.array_equal(getattr(first, name), getattr(second, name))
    assert not np.array_equal(first.x, simulate(scenarios["example2"], 4, seed=6, gains=gains).x)


def test_path_k_does_not_depend_on_how_many_paths_or_which_chunk(scenarios, designs):
    scenario = scenarios["example2"]
    steps = np.diff(scenario.grid())
    many = brownian_increments(7, steps, 1000)
    assert np.array_equal(brownian_increments(7, steps, 10), many[:10])
    assert np.array_equal(brownian_increments(7, steps, 5, first_path=995), many[995:])
    gains = Gains(designs["example2"].K2, designs["example2"].K3)
    ten = simulate(scenario, 10, seed=7, gains=gains)
    chunk = simulate(scenario, 3, seed=7, first_path=4, gains=gains)
    assert np.array_equal(ten.x[4:7], chunk.x)


def test_monte_carlo_statistics_do_not_depend_on_the_chunking(scenarios, designs):
    one = run_monte_carlo(scenarios["example1"], 600, chunk=600, engine="numpy", design=designs["example1"])
    several = run_monte_carlo(scenarios["example1"], 600, chunk=250, engine="numpy", design=designs["example1"])
    # the same paths, merged in another order: the same statistics to the rounding of the merge
    assert np.allclose(one.path_mean, several.path_mean, rtol=1e-13, atol=0)
    assert np.allclose(one.path_covariance, several.path_covariance, rtol=1e-11, atol=1e-13 * np.abs(
        one.path_covariance).max())
    assert np.allclose(one.second, several.second, rtol=1e-13)


def test_antithetic_pairs_mirror_the_increments():
    dW = brownian_increments(3, np.full(20, 0.01), 6, antithetic=True)
    assert np.array_equal(dW[1], -dW[0]) and np.array_equal(dW[5], -dW[4])
    assert not np.array_equal(dW[2], -dW[0])


def test_stage_at_uses_a_relative_tolerance():
    assert stage_at(1.0 - 1e-12, 1.0, 3.0) == 2
    assert stage_at(0.99, 1.0, 3.0) == 1
    assert stage_at(3.0, 1.0, 3.0) == 3


@pytest.mark.parametrize("name", ["example1", "example3"])
@pytest.mark.parametrize("scheme", ["milstein", "em"])
def test_compiled_kernel_equals_the_numpy_engine_to_1e_12(scenarios, designs, name, scheme):
    numpy_run = run_monte_carlo(scenarios[name], 300, scheme=scheme, engine="numpy", design=designs[name])
    kernel_run = run_monte_carlo(scenarios[name], 300, scheme=scheme, engine="numba", design=designs[name])
    assert_same_statistics(kernel_run, numpy_run)


@pytest.mark.parametrize("name", ["example2", "example3"])
def test_the_generated_kernel_equals_the_general_one_and_a_path_is_the_same_whatever_the_chunking(
        scenarios, designs, name):
    from fmu_hinf.analysis import kernel
    from fmu_hinf.analysis.closed_loop import closed_loop, step_maps
    from fmu_hinf.analysis.noise import exogenous_inputs
    scenario = scenarios[name]
    loop = closed_loop(scenario, designs[name])
    maps = step_maps(loop)
    dW = exogenous_inputs(scenario, scenario.grid(), 300).dW
    unrolled, general = (kernel.accumulate(loop, maps, dW, unrolled=flag) for flag in (True, False))
    # example2's generated kernel computing every product too (the benchmark's baseline; each kernel
    # compiles for about a minute on a fresh machine, so example3's is left to the benchmark)
    dense = kernel.accumulate(loop, maps, dW, structural_zeros=False) if name == "example2" else general
    for fast, every_product, reference in zip(unrolled, dense, general):
        assert np.all(np.abs(fast - reference) <= 1e-12 * np.abs(reference).max())
        assert np.all(np.abs(every_product - reference) <= 1e-12 * np.abs(reference).max())
    # paths 0 … 299 in one call, and as 37 + 263 (blocks, threads and vector lanes all fall elsewhere)
    first, rest = kernel.accumulate(loop, maps, dW[:37]), kernel.accumulate(loop, maps, dW[37:])
    np.testing.assert_array_equal(np.concatenate([first[0], rest[0]], axis=1), unrolled[0])
    for part in (1, 2, 3):  # x̃(tN), x̃(T1), |x(Tf)|²
        np.testing.assert_array_equal(np.concatenate([first[part], rest[part]]), unrolled[part])


def test_the_kernel_leaves_out_exactly_the_coefficients_that_are_zero_at_every_step_and_stage():
    from fmu_hinf.analysis.kernel import Structure, _unrolled_source
    M = np.zeros((2, 2, 2))
    M[1, 0, 1] = 0.5  # nonzero at one step only: kept
    gains = np.zeros((3, 1, 2))
    gains[2, 0, 0] = -1.0  # nonzero in stage 3 only: kept
    structure = Structure.of(M, np.zeros((2, 2, 2)), np.zeros((2, 2, 2)), np.ones((5, 2)), np.zeros((5, 2)),
                             np.zeros((5, 2)), gains, np.zeros((5, 1)), np.eye(2), np.eye(1))
    assert structure.M0 == ((False, True), (False, False)) and structure.Kx == ((True, False),)
    assert structure.Q == ((True, False), (False, True)) and structure.b1 == (False, False)
    source = _unrolled_source(2, 1, structure)
    step = [line.strip() for line in source.splitlines() if line.strip().startswith("x[") and ", p]" in line]
    # no noise terms at all (M1, M2, b1, b2 zero); x0 keeps its bias and the one entry of M0
    assert step == ["x[0, p] = (f0 + a0_1 * y1)", "x[1, p] = (f1)"]
    assert "eqe = e0 * (Q0_0 * e0) + e1 * (Q1_1 * e1)" in source and "u0 = k0_0 * y0" in source


def test_example3s_kernel_leaves_out_the_rows_the_noise_does_not_reach(scenarios, designs):
    from fmu_hinf.analysis import kernel
    from fmu_hinf.analysis.closed_loop import closed_loop, step_maps
    loop = closed_loop(scenarios["example3"], designs["example3"])
    structure = kernel.structure(loop, step_maps(loop))
    # positions integrate velocities: rows 0–2 of M0 have two entries, the noise reaches rows 3–5 only
    assert [sum(row) for row in structure.M0] == [2, 2, 2, 6, 6, 6]
    assert [sum(row) for row in structure.M1] == [0, 0, 0, 6, 6, 6] == [sum(row) for row in structure.M2]
    assert structure.b1 == (False,) * 3 + (True,) * 3 and structure.flops() < 0.7 * kernel.Structure.dense(6, 3).flops()


@pytest.mark.parametrize("antithetic", [False, True])
def test_the_kernel_drawing_its_own_increments_draws_each_paths_stream_bit_for_bit(scenarios, designs, antithetic):
    from fmu_hinf.analysis import kernel
    from fmu_hinf.analysis.closed_loop import closed_loop, step_maps
    from fmu_hinf.analysis.noise import exogenous_inputs
    scenario = scenarios["example2"]
    loop = closed_loop(scenario, designs["example2"])
    maps = step_maps(loop)
    dW = exogenous_inputs(scenario, scenario.grid(), 301, first_path=41, antithetic=antithetic).dW
    drawn = kernel.accumulate(loop, maps, dW)
    inside = kernel.accumulate(loop, maps, streams=(scenario.seed, 41, 301, antithetic))
    for got, want in zip(inside[:4], drawn[:4]):  # every path's integrals and states
        np.testing.assert_array_equal(got, want)


def test_the_kernel_designs_on_the_common_reference_what_the_engine_designs(scenarios, designs):
    run = run_monte_carlo(scenarios["example1"], 64, engine="numba")
    assert np.array_equal(run.design.K2, designs["example1"].K2)


def test_control_delay_shifts_the_control_by_one_step(scenarios, designs):
    gains = Gains(designs["example1"].K2, designs["example1"].K3)
    prompt, delayed = simulate(scenarios["example1"], 1, gains=gains), \
        simulate(scenarios["example1"], 1, gains=gains, control_delay=1)
    assert np.all(delayed.u[0, 0] == 0)
    k = np.argmax(prompt.stage == 2)
    # the first stage-2 step of the delayed run still applies the stage-1 value (zero)
    assert np.all(delayed.u[0, k] == 0) and np.any(prompt.u[0, k] != 0)
    assert np.allclose(delayed.u[0, k + 1], gains.K2 @ np.r_[delayed.x[0, k], delayed.xr[0, k]], rtol=1e-12)


@pytest.mark.slow
def test_a_kernel_compiled_in_this_process_gives_the_bits_of_the_one_loaded_from_the_cache(tmp_path):
    # the first run on a fresh machine compiles the kernel, every later one (and every dask worker) loads it from
    # numba's cache: the two must compute the same bits (with every fast-math flag they were 1e-15 apart)
    import os
    import subprocess
    import sys
    program = ("from fmu_hinf import load_scenario, run_monte_carlo\n"
               "result = run_monte_carlo(load_scenario('example1'), 3000, chunk=1000)\n"
               "print([float(v).hex() for v in [*result.mean.ravel(), *result.path_covariance.ravel()]])\n")
    environment = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"), OPENBLAS_NUM_THREADS="1")
    runs = [subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, env=environment,
                           cwd=tmp_path, timeout=600) for _ in range(2)]
    assert [run.returncode for run in runs] == [0, 0], [run.stderr[-500:] for run in runs]
    compiled, loaded = (run.stdout for run in runs)
    assert compiled == loaded
