"""Monte Carlo over many paths with streamed statistics, next to the exact moments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import as_count
from .control import Gains, HybridController, stage_at
from .design import Design
from .disturbances import SIGNALS
from .engine import Accumulator, common_reference, communication_grid, exogenous_inputs, integrate
from .errors import InputError
from .scenario import Scenario, load_scenario


@dataclass(frozen=True)
class MonteCarlo:
    """Statistics of ``paths`` simulated paths.

    Attributes
    ----------
    paths : int
    t : (K+1,)
    stage : (K,)
    mean, second : (K+1, 2n), (K+1, 2n, 2n)
        Sample mean and second moment of x̃ per grid point.
    integrals : dict
        Per path (paths, 3): ``abs_e``, ``e2``, ``eQe``, ``uRu``, ``v2`` per stage.
    zPz_tN, zPz_T1 : (paths,)
        ``x̃(tN)'P2x̃(tN)`` and ``x̃(T1)'P3x̃(T1)`` per path.
    final_x2 : (paths,)
        ``|x(Tf)|²`` per path.
    durations : (3,)
        Length of each stage.
    design : Design
    """

    paths: int
    t: np.ndarray
    stage: np.ndarray
    mean: np.ndarray
    second: np.ndarray
    integrals: dict
    zPz_tN: np.ndarray
    zPz_T1: np.ndarray
    final_x2: np.ndarray
    durations: np.ndarray
    design: Design

    def stage_mean_e(self) -> tuple[np.ndarray, np.ndarray]:
        """Time-averaged |e| per stage, averaged over paths, with standard errors."""
        per_path = self.integrals["abs_e"] / self.durations
        return per_path.mean(axis=0), per_path.std(axis=0, ddof=1) / np.sqrt(self.paths)

    def stage_rms_e(self) -> tuple[np.ndarray, np.ndarray]:
        """``sqrt(E (1/T_s)∫_s |e|² dt)`` per stage, with delta-method standard errors."""
        per_path = self.integrals["e2"] / self.durations
        mean_square = per_path.mean(axis=0)
        rms = np.sqrt(mean_square)
        return rms, per_path.std(axis=0, ddof=1) / np.sqrt(self.paths) / (2 * rms)

    def expectation(self, values: np.ndarray) -> tuple[float, float]:
        """Sample mean and its standard error."""
        return float(values.mean()), float(values.std(ddof=1) / np.sqrt(self.paths))

    def star(self, rho: float, stage: int, effort: bool) -> tuple[tuple[float, float], tuple[float, float]]:
        """((LHS, se), (RHS, se)) of (★) on stage 2 or 3.

        The stage-3 left side includes u'Ru when the design is effort-weighted
        (the performance its P3 certifies, which bounds the plain one).
        """
        column = stage - 1
        lhs = self.integrals["eQe"][:, column] + (self.integrals["uRu"][:, column] if stage == 2 or effort else 0)
        start = self.zPz_tN if stage == 2 else self.zPz_T1
        rhs = start + rho ** 2 * self.integrals["v2"][:, column]
        return self.expectation(lhs), self.expectation(rhs)


ENGINES = ("auto", "numpy", "numba")


def kernel_supports(scenario: Scenario) -> bool:
    """The compiled kernel needs one reference for all paths and deterministic disturbances."""
    return not scenario.worst_case and not any(signal.is_random for signal in scenario.disturbances.values())


def design_on_common_reference(scenario: Scenario, times: np.ndarray, xr: np.ndarray) -> Design:
    """What the controller designs at tN when every path observes the reference ``xr``."""
    controller = HybridController.for_scenario(scenario)
    for k, t in enumerate(times):
        controller.control(t, scenario.plant.x0, xr[k])
        if controller.design is not None:
            return controller.design
    raise AssertionError("the grid has no point at tN")  # communication_grid always includes tN


def _kernel_block(scenario: Scenario, design: Design, times: np.ndarray, xr: np.ndarray, inputs, scheme: str,
                  second_moments: bool):
    from . import kernel

    n, C = scenario.n, np.hstack([np.eye(scenario.n), -np.eye(scenario.n)])
    stages = np.array([stage_at(t, scenario.tN, scenario.T1) for t in times[:-1]])
    gains = np.stack([np.zeros((scenario.plant.nu, 2 * n)), design.K2, design.K3 @ C])
    ur = np.einsum("kij,kj->ki", gains[stages - 1][:, :, n:], xr[:-1])
    v = np.concatenate([inputs.v[name] for name in SIGNALS], axis=1)
    plant = scenario.plant
    return kernel.accumulate(
        x0=plant.x0, xr=xr, h=np.diff(times), stage=stages, Kx=gains[:, :, :n], ur=ur, A=plant.A, B=plant.B,
        A1=plant.A1, drift_bias=inputs.v["v1"] @ plant.B1.T, diffusion_bias=inputs.v["v2"] @ plant.B2.T,
        dW=inputs.dW, Q=scenario.Q, R=scenario.R, v2_sum=(v * v).sum(axis=1), milstein=scheme == "milstein",
        second_moments=second_moments)


def run_monte_carlo(scenario, paths: int, *, seed: int | None = None, scheme: str | None = None,
                    antithetic: bool = False, chunk: int = 10_000, design: Design | None = None,
                    engine: str = "auto", second_moments: bool = True, progress=None) -> MonteCarlo:
    """Simulate ``paths`` paths in chunks and stream the statistics (memory independent of ``paths``).

    Parameters
    ----------
    engine : {"auto", "numpy", "numba"}
        ``"numpy"``: the reference driver (:func:`fmu_hinf.engine.integrate`);
        ``"numba"``: the compiled kernel (:mod:`fmu_hinf.kernel`), for a
        reference common to all paths and deterministic disturbances;
        ``"auto"``: the kernel when it is installed and applies.
    second_moments : bool
        Accumulate ``Σ x̃x̃'`` at every grid point (the costliest statistic).

    Notes
    -----
    Without ``design``, the controller records its samples and designs at tN as
    a real one does (on the first chunk, or on the common reference); every
    path then sees that same controller.
    """
    from . import kernel

    scenario = load_scenario(scenario)
    scheme = scheme or scenario.scheme
    if engine not in ENGINES:
        raise InputError("engine", f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    paths, chunk = as_count("paths", paths), as_count("chunk", chunk)
    fast = engine == "numba" or (engine == "auto" and kernel.available() and kernel_supports(scenario))
    if fast and not kernel_supports(scenario):
        raise InputError("engine", "the numba kernel needs deterministic disturbances and no worst case")
    if fast and not kernel.available():
        raise InputError("engine", "numba is not installed (pip install numba)")
    times = communication_grid(scenario)
    steps = times.size - 1
    n = scenario.n
    sum_z = np.zeros((steps + 1, 2 * n))
    sum_zz = np.zeros((steps + 1, 2 * n, 2 * n)) if second_moments else None
    per_path = {name: [] for name in Accumulator.QUANTITIES}
    z_tN, z_T1, final_x2 = [], [], []
    xr_common = None
    # the kernel is done with a chunk's increments when it returns, so the chunks share one buffer
    dW_buffer = np.empty((min(chunk, paths), steps)) if fast else None
    for first in range(0, paths, chunk):
        block = min(chunk, paths - first)
        inputs = exogenous_inputs(scenario, times, block, seed=seed, first_path=first, antithetic=antithetic,
                                  dW_out=None if dW_buffer is None else dW_buffer[:block])
        if fast:
            if xr_common is None:
                xr_common = common_reference(scenario, times, inputs)
                design = design or design_on_common_reference(scenario, times, xr_common)
            integrals, block_tN, block_T1, block_x2, block_z, block_zz = _kernel_block(
                scenario, design, times, xr_common, inputs, scheme, second_moments)
        else:
            gains = None if design is None else Gains(design.K2, design.K3, design.P2, design.P3)
            controller = HybridController.for_scenario(scenario, gains)
            accumulator = Accumulator(steps, block, n, scenario.Q, scenario.R, second_moments=second_moments)
            integrate(scenario, controller, times, inputs, accumulator, paths=block, scheme=scheme)
            design = design or controller.design
            integrals, block_tN, block_T1 = accumulator.integrals, accumulator.z_tN, accumulator.z_T1
            block_x2, block_z, block_zz = accumulator.final_x2, accumulator.sum_z, accumulator.sum_zz
        sum_z += block_z
        if second_moments:
            sum_zz += block_zz
        for index, name in enumerate(Accumulator.QUANTITIES):
            per_path[name].append(integrals[index])
        z_tN.append(block_tN)
        z_T1.append(block_T1)
        final_x2.append(block_x2)
        if progress is not None:
            progress(block)
    z_tN, z_T1 = np.concatenate(z_tN), np.concatenate(z_T1)
    durations = np.array([scenario.tN - scenario.t0, scenario.T1 - scenario.tN, scenario.Tf - scenario.T1])
    stage = np.array([stage_at(t, scenario.tN, scenario.T1) for t in times[:-1]])
    return MonteCarlo(paths, times, stage, sum_z / paths, None if sum_zz is None else sum_zz / paths,
                      {name: np.concatenate(values) for name, values in per_path.items()},
                      ((z_tN @ design.P2) * z_tN).sum(axis=1), ((z_T1 @ design.P3) * z_T1).sum(axis=1),
                      np.concatenate(final_x2), durations, design)
