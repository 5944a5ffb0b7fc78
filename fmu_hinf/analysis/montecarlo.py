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
from .closed_loop import closed_loop, common_reference, require_single_model, step_maps
from .engine import Accumulator, integrate
from .noise import exogenous_inputs
from .performance import QUANTITIES, require_finite, rms, stage_durations, star_sides

ENGINES = ("auto", "numpy", "numba")
MAX_PATHS = 2 ** 31 - 1
"""The most paths of a run: path k draws the stream every executor draws for path k, FMUs included."""


PER_PATH = ("integrals", "zPz_tN", "zPz_T1", "final_x2")
"""What is measured on each path, in this order: the 15 stage integrals (:data:`QUANTITIES` × stages,
row-major), ``x̃(tN)'P2x̃(tN)``, ``x̃(T1)'P3x̃(T1)`` and ``|x(Tf)|²``. Every statistic reported is a linear
function of it, so its mean and covariance over the paths — kept while the chunks stream by — are all that
a run keeps: memory does not grow with the number of paths."""

_SIZE = len(QUANTITIES) * 3 + 3
_INTEGRAL, _ZPZ_TN, _ZPZ_T1, _FINAL = slice(0, len(QUANTITIES) * 3), _SIZE - 3, _SIZE - 2, _SIZE - 1


class PathStatistics:
    """Mean and covariance of the per-path measurements, merged chunk by chunk (Chan, Golub and LeVeque's
    pairwise update: exact, with no sum of squares to cancel). ``size`` measurements per path: by default
    those of :data:`PER_PATH`."""

    def __init__(self, size: int = _SIZE):
        self.count, self.mean, self.centred = 0, np.zeros(size), np.zeros((size, size))

    @property
    def covariance(self) -> np.ndarray:
        """The sample covariance of the measurements over the paths so far."""
        return self.centred / (self.count - 1)

    def add(self, block: np.ndarray) -> None:
        count = block.shape[0]
        mean = block.mean(axis=0)
        deviations = block - mean
        delta, total = mean - self.mean, self.count + count
        self.centred += deviations.T @ deviations + np.outer(delta, delta) * (self.count * count / total)
        self.mean = self.mean + delta * (count / total)
        self.count = total

    @staticmethod
    def measurements(integrals, zPz_tN, zPz_T1, final_x2) -> np.ndarray:
        """(paths, 18): a chunk's measurements in the order of :data:`PER_PATH`."""
        paths = final_x2.shape[0]
        return np.column_stack([np.moveaxis(integrals, 1, 0).reshape(paths, -1), zPz_tN, zPz_T1, final_x2])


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
    path_mean, path_covariance : (18,), (18, 18) ndarray
        Mean and sample covariance over the paths of the per-path measurements (:data:`PER_PATH`).
    design : Design
        The tN design (of an adapting controller: the one every path starts from).
    adaptation : dict or None
        An adapting controller's means per path of ``alarms``, ``redesigns``, ``refused``, and the
        fractions ``paths_with_alarm`` and ``paths_redesigned``; None when it does not adapt.
    """

    paths: int
    t: np.ndarray
    stage: np.ndarray
    mean: np.ndarray
    second: np.ndarray | None
    path_mean: np.ndarray
    path_covariance: np.ndarray
    design: Design
    adaptation: dict | None = None

    @property
    def durations(self) -> np.ndarray:
        """Length of each stage."""
        return stage_durations(self.t, self.stage)

    def estimate(self, coefficients) -> tuple[np.ndarray, np.ndarray]:
        """Mean over the paths of ``coefficients · measurements`` and its standard error (``coefficients``:
        (18,) or (m, 18))."""
        coefficients = np.asarray(coefficients, dtype=float)
        variance = np.einsum("...i,ij,...j->...", coefficients, self.path_covariance, coefficients)
        return coefficients @ self.path_mean, np.sqrt(np.maximum(variance, 0.0) / self.paths)

    def integral(self, name: str, stages=None) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard error of one of :data:`QUANTITIES` per stage ((3,) each), or summed over
        ``stages`` (a tuple of stage numbers; then scalars)."""
        coefficients = np.zeros((3, _SIZE))
        for column in range(3):
            coefficients[column, QUANTITIES.index(name) * 3 + column] = 1.0
        if stages is not None:
            coefficients = coefficients[[stage - 1 for stage in stages]].sum(axis=0)
        return self.estimate(coefficients)

    def final_x2(self) -> tuple[float, float]:
        """Mean and standard error of ``|x(Tf)|²``."""
        coefficients = np.zeros(_SIZE)
        coefficients[_FINAL] = 1.0
        return tuple(map(float, self.estimate(coefficients)))

    def stage_mean_e(self) -> tuple[np.ndarray, np.ndarray]:
        """Time-averaged |e| per stage, averaged over paths, with standard errors."""
        mean, se = self.integral("abs_e")
        return mean / self.durations, se / self.durations

    def stage_rms_e(self) -> tuple[np.ndarray, np.ndarray]:
        """``sqrt(E (1/T_s)∫_s |e|² dt)`` per stage, with delta-method standard errors."""
        mean, se = self.integral("e2")
        value = rms(mean / self.durations, 1.0)
        return value, se / self.durations / (2 * value)

    def star(self, rho: float, stage: int, effort: bool) -> tuple[tuple[float, float], tuple[float, float]]:
        """((LHS, se), (RHS, se)) of (★) on stage 2 or 3 (see :mod:`~fmu_hinf.analysis.performance`)."""
        # (★)'s sides are linear in the measurements: read their coefficients off the basis of measurements
        basis = np.eye(_SIZE)
        integrals = np.moveaxis(basis[:, _INTEGRAL].reshape(_SIZE, len(QUANTITIES), 3), 0, 1)
        lhs, rhs = star_sides(integrals, basis[:, _ZPZ_TN if stage == 2 else _ZPZ_T1], rho, stage, effort)
        return tuple(map(float, self.estimate(lhs))), tuple(map(float, self.estimate(rhs)))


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
                    engine: str = "auto", second_moments: bool = True, progress=None, notify=None) -> MonteCarlo:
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
        Called with the number of paths of each finished chunk, and with 0 when the paths start (after the
        design and the compiled kernel's compilation or loading).
    notify : callable, optional
        Called with one line when the compiled kernel is compiled or loaded from numba's cache first.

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
    if paths > MAX_PATHS:
        raise InputError("paths", f"at most {MAX_PATHS:,} (a path's index is an FMI Integer, which the "
                                  f"ExogenousSource FMU's 'path' carries), got {paths:,}")
    steps, n = scenario.grid().size - 1, scenario.n
    fast = engine == "numba" or (engine == "auto" and kernel.available() and scenario.deterministic
                                 and scenario.single_model)
    if fast:
        require_single_model(scenario)
    if fast and not scenario.deterministic:
        raise InputError("engine", "the numba kernel needs deterministic disturbances and no worst case")
    if fast and not kernel.available():
        raise InputError("engine", "numba is not installed (pip install numba)")
    inside = fast and kernel.generated(n)
    # only a chunk is ever held (the paths' statistics are streamed): its measurements, and its increments
    # unless the kernel draws them itself, and for the numpy engine its states and disturbances too
    per_path = 2 * _SIZE + (0 if inside else steps) + (0 if fast else (steps + 1) * (3 * n + scenario.nv + 1))
    block = min(chunk, paths)
    check_memory("chunk", 8.0 * block * per_path, f"chunks of {block:,} paths of {steps} steps")
    times = scenario.grid()
    steps = times.size - 1
    n = scenario.n
    sum_z = np.zeros((steps + 1, 2 * n))
    sum_zz = np.zeros((steps + 1, 2 * n, 2 * n)) if second_moments else None
    statistics = PathStatistics()
    seed = scenario.seed if seed is None else seed
    # a kernel that draws the increments itself needs no buffer for them; otherwise the kernel is done with a
    # chunk's increments when it returns, so the chunks share one buffer
    dW_buffer = np.empty((min(chunk, paths), steps)) if fast and not inside else None
    counts = ({"alarms": 0, "redesigns": 0, "refused": 0, "paths_with_alarm": 0, "paths_redesigned": 0}
              if scenario.adaptation.enabled else None)
    if fast:
        if design is None:
            design = design_on_common_reference(scenario, times, common_reference(scenario))
        loop = closed_loop(scenario, design)
        maps = step_maps(loop, scheme)
        kernel.prepare(loop, maps, second_moments=second_moments, notify=notify)
    if progress is not None:
        progress(0)
    for first in range(0, paths, chunk):
        block = min(chunk, paths - first)
        if not inside:
            inputs = exogenous_inputs(scenario, times, block, seed=seed, first_path=first, antithetic=antithetic,
                                      dW_out=None if dW_buffer is None else dW_buffer[:block])
        if fast:
            increments = {"streams": (seed, first, block, antithetic)} if inside else {"dW": inputs.dW}
            block_integrals, block_tN, block_T1, block_x2, block_z, block_zz = kernel.accumulate(
                loop, maps, second_moments=second_moments, **increments)
        else:
            gains = None if design is None else Gains(design.K2, design.K3, design.P2, design.P3)
            controller = HybridController.for_scenario(scenario, gains)
            accumulator = Accumulator(times, block, n, scenario.Q, scenario.R, second_moments=second_moments)
            integrate(scenario, controller, times, inputs, accumulator, paths=block, scheme=scheme)
            design = design or controller.design
            if counts is not None and controller.adaptation is not None:
                adaptation = controller.adaptation
                for name, values in (("alarms", adaptation.alarms), ("redesigns", adaptation.redesigns),
                                     ("refused", adaptation.refusals), ("paths_with_alarm", adaptation.alarms > 0),
                                     ("paths_redesigned", adaptation.redesigns > 0)):
                    counts[name] += int(np.sum(values))
            block_integrals, block_tN, block_T1 = accumulator.integrals, accumulator.z_tN, accumulator.z_T1
            block_x2, block_z, block_zz = accumulator.final_x2, accumulator.sum_z, accumulator.sum_zz
        sum_z += block_z
        if second_moments:
            sum_zz += block_zz
        statistics.add(PathStatistics.measurements(block_integrals, ((block_tN @ design.P2) * block_tN).sum(axis=1),
                                                   ((block_T1 @ design.P3) * block_T1).sum(axis=1), block_x2))
        if progress is not None:
            progress(block)
    require_finite("the Monte Carlo mean of x̃", times, sum_z)
    stage = stage_schedule(times, scenario.tN, scenario.T1)
    return MonteCarlo(paths, times, stage, sum_z / paths, None if sum_zz is None else sum_zz / paths,
                      statistics.mean, statistics.centred / (paths - 1), design,
                      None if counts is None else {name: value / paths for name, value in counts.items()})
