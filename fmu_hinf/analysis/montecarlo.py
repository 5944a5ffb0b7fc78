"""Monte Carlo over many paths with streamed statistics (memory independent of the number of paths)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.threads import single_threaded
from ..core.validation import as_count, check_memory
from ..dynamics.controller import Gains, HybridController, stage_schedule
from ..synthesis.pipeline import Design
from . import kernel
from .closed_loop import closed_loop, common_reference, step_maps
from .engine import Accumulator, integrate
from .noise import exogenous_inputs
from .performance import QUANTITIES, require_finite, rms, stage_durations, star_sides

ENGINES = ("auto", "numpy", "numba")


@dataclass(frozen=True)
class MonteCarlo:
    """Statistics of ``paths`` simulated paths.

    Attributes
    ----------
    paths : int
    t : (K+1,) ndarray
    stage : (K,) ndarray
    mean, second : (K+1, 2n), (K+1, 2n, 2n) ndarray
        Sample mean and second moment of x̃ per grid point (``second`` is None
        when not accumulated).
    integrals : (5, paths, 3) ndarray
        Per path and stage, the integrals of
        :data:`~fmu_hinf.analysis.performance.QUANTITIES`.
    zPz_tN, zPz_T1 : (paths,) ndarray
        ``x̃(tN)'P2x̃(tN)`` and ``x̃(T1)'P3x̃(T1)`` per path.
    final_x2 : (paths,) ndarray
        ``|x(Tf)|²`` per path.
    design : Design
    """

    paths: int
    t: np.ndarray
    stage: np.ndarray
    mean: np.ndarray
    second: np.ndarray | None
    integrals: np.ndarray
    zPz_tN: np.ndarray
    zPz_T1: np.ndarray
    final_x2: np.ndarray
    design: Design

    @property
    def durations(self) -> np.ndarray:
        """Length of each stage."""
        return stage_durations(self.t, self.stage)

    def integral(self, name: str) -> np.ndarray:
        """(paths, 3): one of :data:`~fmu_hinf.analysis.performance.QUANTITIES` per path and stage."""
        return self.integrals[QUANTITIES.index(name)]

    def expectation(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sample mean over paths and its standard error (axis 0)."""
        values = np.asarray(values)
        return values.mean(axis=0), values.std(axis=0, ddof=1) / np.sqrt(self.paths)

    def stage_mean_e(self) -> tuple[np.ndarray, np.ndarray]:
        """Time-averaged |e| per stage, averaged over paths, with standard errors."""
        return self.expectation(self.integral("abs_e") / self.durations)

    def stage_rms_e(self) -> tuple[np.ndarray, np.ndarray]:
        """``sqrt(E (1/T_s)∫_s |e|² dt)`` per stage, with delta-method standard errors."""
        mean_square, se = self.expectation(self.integral("e2") / self.durations)
        value = rms(mean_square, 1.0)
        return value, se / (2 * value)

    def star(self, rho: float, stage: int, effort: bool) -> tuple[tuple[float, float], tuple[float, float]]:
        """((LHS, se), (RHS, se)) of (★) on stage 2 or 3 (see :mod:`~fmu_hinf.analysis.performance`)."""
        lhs, rhs = star_sides(self.integrals, self.zPz_tN if stage == 2 else self.zPz_T1, rho, stage, effort)
        return tuple(map(float, self.expectation(lhs))), tuple(map(float, self.expectation(rhs)))


def design_on_common_reference(scenario: Scenario, times: np.ndarray, xr: np.ndarray) -> Design:
    """What the controller designs at tN when every path observes the reference ``xr``."""
    controller = HybridController.for_scenario(scenario)
    for k, t in enumerate(times):
        controller.control(t, scenario.plant.x0, xr[k])
        if controller.design is not None:
            return controller.design
    raise AssertionError("the grid has no point at tN")  # the communication grid always lands on tN


@single_threaded
def run_monte_carlo(scenario: Scenario, paths: int, *, seed: int | None = None, scheme: str | None = None,
                    antithetic: bool = False, chunk: int = 10_000, design: Design | None = None,
                    engine: str = "auto", second_moments: bool = True, progress=None) -> MonteCarlo:
    """Simulate ``paths`` paths in chunks and stream the statistics.

    Parameters
    ----------
    scenario : Scenario
    paths : int
    seed : int, optional
        Overrides the scenario's seed.
    scheme : {"milstein", "em"}, optional
        Overrides the scenario's scheme.
    antithetic : bool
        Antithetic Brownian pairs.
    chunk : int
        Paths per chunk (bounds the memory).
    design : Design, optional
        The gains; by default the controller records its samples and designs
        at tN as a real one does, and every path then sees that controller.
    engine : {"auto", "numpy", "numba"}
        ``"numpy"``: the reference executor (:func:`fmu_hinf.analysis.engine.integrate`);
        ``"numba"``: the compiled kernel, for a reference common to all paths
        and deterministic disturbances; ``"auto"``: the kernel where it applies.
    second_moments : bool
        Accumulate ``Σ x̃x̃'`` at every grid point (the costliest statistic).
    progress : callable, optional
        Called with the number of paths of each finished chunk.

    Returns
    -------
    MonteCarlo

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> mc = run_monte_carlo(load_scenario("example1"), 200)
    >>> rms, se = mc.stage_rms_e()
    >>> bool(rms[0] > rms[1] > rms[2])
    True
    """
    if not isinstance(scenario, Scenario):
        raise InputError("scenario", f"expected a Scenario (see fmu_hinf.load_scenario), got {type(scenario).__name__}")
    scheme = scheme or scenario.scheme
    if engine not in ENGINES:
        raise InputError("engine", f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    paths, chunk = as_count("paths", paths, minimum=2, why="a standard error needs two"), as_count("chunk", chunk)
    steps, n = scenario.grid().size - 1, scenario.n
    # per path: 5 integrals × 3 stages and 3 quadratic forms; per chunk: the increments and the states
    check_memory("paths", 8.0 * (18 * paths + min(chunk, paths) * (steps + 1) * (3 * n + scenario.nv + 2)),
                 f"{paths} paths of {steps} steps")
    fast = engine == "numba" or (engine == "auto" and kernel.available() and scenario.deterministic)
    if fast and not scenario.deterministic:
        raise InputError("engine", "the numba kernel needs deterministic disturbances and no worst case")
    if fast and not kernel.available():
        raise InputError("engine", "numba is not installed (pip install numba)")
    times = scenario.grid()
    steps = times.size - 1
    n = scenario.n
    sum_z = np.zeros((steps + 1, 2 * n))
    sum_zz = np.zeros((steps + 1, 2 * n, 2 * n)) if second_moments else None
    integrals, z_tN, z_T1, final_x2 = [], [], [], []
    loop = maps = None
    # the kernel is done with a chunk's increments when it returns, so the chunks share one buffer
    dW_buffer = np.empty((min(chunk, paths), steps)) if fast else None
    for first in range(0, paths, chunk):
        block = min(chunk, paths - first)
        inputs = exogenous_inputs(scenario, times, block, seed=seed, first_path=first, antithetic=antithetic,
                                  dW_out=None if dW_buffer is None else dW_buffer[:block])
        if fast:
            if loop is None:
                if design is None:
                    design = design_on_common_reference(scenario, times, common_reference(scenario))
                loop = closed_loop(scenario, design)
                maps = step_maps(loop, scheme)
            block_integrals, block_tN, block_T1, block_x2, block_z, block_zz = kernel.accumulate(
                loop, maps, inputs.dW, second_moments=second_moments)
        else:
            gains = None if design is None else Gains(design.K2, design.K3, design.P2, design.P3)
            controller = HybridController.for_scenario(scenario, gains)
            accumulator = Accumulator(times, block, n, scenario.Q, scenario.R, second_moments=second_moments)
            integrate(scenario, controller, times, inputs, accumulator, paths=block, scheme=scheme)
            design = design or controller.design
            block_integrals, block_tN, block_T1 = accumulator.integrals, accumulator.z_tN, accumulator.z_T1
            block_x2, block_z, block_zz = accumulator.final_x2, accumulator.sum_z, accumulator.sum_zz
        sum_z += block_z
        if second_moments:
            sum_zz += block_zz
        integrals.append(block_integrals)
        z_tN.append(block_tN)
        z_T1.append(block_T1)
        final_x2.append(block_x2)
        if progress is not None:
            progress(block)
    z_tN, z_T1 = np.concatenate(z_tN), np.concatenate(z_T1)
    require_finite("the Monte Carlo mean of x̃", times, sum_z)
    stage = stage_schedule(times, scenario.tN, scenario.T1)
    return MonteCarlo(paths, times, stage, sum_z / paths, None if sum_zz is None else sum_zz / paths,
                      np.concatenate(integrals, axis=1), ((z_tN @ design.P2) * z_tN).sum(axis=1),
                      ((z_T1 @ design.P3) * z_T1).sum(axis=1), np.concatenate(final_x2), design)
