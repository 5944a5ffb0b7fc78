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

    @staticmethod
    def of(block: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """A chunk's own count, mean and centred sum of squares (what :meth:`merge` takes)."""
        mean = block.mean(axis=0)
        deviations = block - mean
        return block.shape[0], mean, deviations.T @ deviations

    def merge(self, count: int, mean: np.ndarray, centred: np.ndarray) -> None:
        """Take in the statistics of a chunk of paths (from :meth:`of`)."""
        delta, total = mean - self.mean, self.count + count
        self.centred += centred + np.outer(delta, delta) * (self.count * count / total)
        self.mean = self.mean + delta * (count / total)
        self.count = total

    def add(self, block: np.ndarray) -> None:
        """Take in a chunk's measurements ((paths, 18))."""
        self.merge(*self.of(block))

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
    design: Design | None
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


@dataclass(frozen=True)
class MonteCarloPlan:
    """What every chunk of a Monte Carlo run needs, made once (:func:`plan_monte_carlo`) and picklable, so a
    chunk runs the same in this process or in another.

    The unit of work is the chunk of paths starting at each multiple of ``chunk``: its statistics depend on
    its paths alone (each path has its own stream, and the compiled kernel's partial sums are fixed by the
    number of paths, not by the threads that compute them), and merging them in chunk order
    (:class:`MonteCarloMerge`) gives the same bits however the chunks were spread over processes.
    """

    scenario: Scenario
    paths: int
    chunk: int
    seed: int
    scheme: str
    antithetic: bool
    second_moments: bool
    fast: bool
    """Whether the compiled kernel runs (else the numpy engine)."""
    design: Design | None
    """The gains every path sees; None when the controller designs them at tN (the numpy engine without a given
    design; see :attr:`shares_first_design`)."""
    loop: object = None
    maps: object = None

    @property
    def shares_first_design(self) -> bool:
        """Whether the chunks after the first are given the design the first chunk's controller made at tN (the
        numpy engine without a given design). An adapting controller instead designs in every chunk, as it
        does on every path: it cannot start from given gains."""
        return self.design is None and not self.scenario.adaptation.enabled

    @property
    def inside(self) -> bool:
        """Whether the kernel draws the increments itself."""
        return self.fast and kernel.generated(self.scenario.n)

    @property
    def firsts(self) -> range:
        """The first path of each chunk."""
        return range(0, self.paths, self.chunk)

    def size(self, first: int) -> int:
        """The paths of the chunk that starts at path ``first``."""
        return min(self.chunk, self.paths - first)


@dataclass(frozen=True)
class ChunkStatistics:
    """What one chunk of paths contributes (:func:`chunk_statistics`): the mean and centred sum of squares of
    its per-path measurements (:data:`PER_PATH`), its sums of x̃ (and x̃x̃') per grid point, an adapting
    controller's counts, and the design its controller made at tN (None where the plan gave the design)."""

    first: int
    count: int
    mean: np.ndarray
    centred: np.ndarray
    sum_z: np.ndarray
    sum_zz: np.ndarray | None
    counts: dict | None
    design: Design


@single_threaded
def plan_monte_carlo(scenario: Scenario, paths: int, *, seed: int | None = None, scheme: str | None = None,
                     antithetic: bool = False, chunk: int = 10_000, design: Design | None = None,
                     engine: str = "auto", second_moments: bool = True) -> MonteCarloPlan:
    """Check the arguments of :func:`run_monte_carlo` (which has their description) and make the plan its chunks
    share: the design at tN for the compiled kernel, its closed loop and step maps.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> plan = plan_monte_carlo(load_scenario("example1"), 2500, chunk=1000)
    >>> list(plan.firsts), plan.size(2000)
    ([0, 1000, 2000], 500)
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
    seed = scenario.seed if seed is None else seed
    loop = maps = None
    if fast:
        times = scenario.grid()
        if design is None:
            design = design_on_common_reference(scenario, times, common_reference(scenario))
        loop = closed_loop(scenario, design)
        maps = step_maps(loop, scheme)
    return MonteCarloPlan(scenario, paths, chunk, seed, scheme, bool(antithetic), bool(second_moments), fast, design,
                          loop, maps)


def prepare_kernel(plan: MonteCarloPlan, notify=None) -> None:
    """Compile the plan's kernel, or load it from the cache, before the paths (``notify`` is told which)."""
    if plan.fast:
        kernel.prepare(plan.loop, plan.maps, second_moments=plan.second_moments, notify=notify)


@single_threaded
def chunk_statistics(plan: MonteCarloPlan, first: int, design: Design | None = None, *,
                     buffer: np.ndarray | None = None) -> ChunkStatistics:
    """Simulate the chunk of paths that starts at path ``first`` and return what it contributes.

    ``design`` is the first chunk's, for the chunks after it where the plan has none
    (:attr:`MonteCarloPlan.shares_first_design`); ``buffer`` is room for the increments to reuse from chunk to
    chunk (where the kernel does not draw them itself).
    """
    scenario, times, n = plan.scenario, plan.scenario.grid(), plan.scenario.n
    design = design if plan.shares_first_design else plan.design
    block = plan.size(first)
    if not plan.inside:
        inputs = exogenous_inputs(scenario, times, block, seed=plan.seed, first_path=first, antithetic=plan.antithetic,
                                  dW_out=None if buffer is None else buffer[:block])
    counts = None
    if plan.fast:
        increments = {"streams": (plan.seed, first, block, plan.antithetic)} if plan.inside else {"dW": inputs.dW}
        integrals, z_tN, z_T1, final_x2, sum_z, sum_zz = kernel.accumulate(
            plan.loop, plan.maps, second_moments=plan.second_moments, **increments)
    else:
        gains = None if design is None else Gains(design.K2, design.K3, design.P2, design.P3)
        controller = HybridController.for_scenario(scenario, gains)
        accumulator = Accumulator(times, block, n, scenario.Q, scenario.R, second_moments=plan.second_moments)
        integrate(scenario, controller, times, inputs, accumulator, paths=block, scheme=plan.scheme)
        design = design or controller.design
        if scenario.adaptation.enabled:
            counts = dict.fromkeys(("alarms", "redesigns", "refused", "paths_with_alarm", "paths_redesigned"), 0)
            adaptation = controller.adaptation
            if adaptation is not None:
                for name, values in (("alarms", adaptation.alarms), ("redesigns", adaptation.redesigns),
                                     ("refused", adaptation.refusals), ("paths_with_alarm", adaptation.alarms > 0),
                                     ("paths_redesigned", adaptation.redesigns > 0)):
                    counts[name] += int(np.sum(values))
        integrals, z_tN, z_T1 = accumulator.integrals, accumulator.z_tN, accumulator.z_T1
        final_x2, sum_z, sum_zz = accumulator.final_x2, accumulator.sum_z, accumulator.sum_zz
    measurements = PathStatistics.measurements(integrals, ((z_tN @ design.P2) * z_tN).sum(axis=1),
                                               ((z_T1 @ design.P3) * z_T1).sum(axis=1), final_x2)
    return ChunkStatistics(first, *PathStatistics.of(measurements), sum_z, sum_zz if plan.second_moments else None,
                           counts, None if plan.design is not None else design)


class MonteCarloMerge:
    """The chunks' statistics merged one by one, in chunk order (floating-point merging depends on the order):
    the same bits whichever processes computed them."""

    def __init__(self, plan: MonteCarloPlan):
        steps, n = plan.scenario.grid().size - 1, plan.scenario.n
        self.plan, self.design, self.statistics = plan, plan.design, PathStatistics()
        self.sum_z = np.zeros((steps + 1, 2 * n))
        self.sum_zz = np.zeros((steps + 1, 2 * n, 2 * n)) if plan.second_moments else None
        self.counts = (dict.fromkeys(("alarms", "redesigns", "refused", "paths_with_alarm", "paths_redesigned"), 0)
                       if plan.scenario.adaptation.enabled else None)
        self._next = iter(plan.firsts)

    def add(self, chunk: ChunkStatistics) -> None:
        """Take in the next chunk (they come in chunk order)."""
        expected = next(self._next, None)
        if chunk.first != expected:
            raise AssertionError(f"chunks merge in chunk order: expected the chunk at path {expected}, got "
                                 f"{chunk.first}")
        self.sum_z += chunk.sum_z
        if self.sum_zz is not None:
            self.sum_zz += chunk.sum_zz
        self.statistics.merge(chunk.count, chunk.mean, chunk.centred)
        if self.counts is not None and chunk.counts is not None:
            for name, value in chunk.counts.items():
                self.counts[name] += value
        self.design = self.design or chunk.design

    def result(self) -> MonteCarlo:
        """The run's statistics, once every chunk is in."""
        plan, paths = self.plan, self.plan.paths
        if self.statistics.count != paths:
            raise AssertionError(f"{self.statistics.count} of {paths} paths merged")
        times = plan.scenario.grid()
        require_finite("the Monte Carlo mean of x̃", times, self.sum_z)
        stage = stage_schedule(times, plan.scenario.tN, plan.scenario.T1)
        return MonteCarlo(paths, times, stage, self.sum_z / paths, None if self.sum_zz is None else self.sum_zz / paths,
                          self.statistics.mean, self.statistics.centred / (paths - 1), self.design,
                          None if self.counts is None else {name: value / paths for name, value in self.counts.items()})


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
        Paths per chunk (bounds the memory). The chunks are also the unit of work of a run spread over
        processes (``fmu-hinf montecarlo --scheduler``), which gives the same bits as this function with the
        same ``chunk``.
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
    plan = plan_monte_carlo(scenario, paths, seed=seed, scheme=scheme, antithetic=antithetic, chunk=chunk,
                            design=design, engine=engine, second_moments=second_moments)
    prepare_kernel(plan, notify)
    if progress is not None:
        progress(0)
    merge = MonteCarloMerge(plan)
    # a kernel that draws the increments itself needs no buffer for them; otherwise the kernel is done with a
    # chunk's increments when it returns, so the chunks share one buffer
    steps = scenario.grid().size - 1
    buffer = np.empty((min(plan.chunk, plan.paths), steps)) if plan.fast and not plan.inside else None
    for first in plan.firsts:
        merge.add(chunk_statistics(plan, first, merge.design, buffer=buffer))
        if progress is not None:
            progress(plan.size(first))
    return merge.result()
