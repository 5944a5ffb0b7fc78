"""The many-path driver: the whole three-stage closed loop for many paths at once.

One integration loop (:func:`integrate`) steps the plant, the reference and the
hybrid controller on the communication grid; an observer either records every
path (:class:`Recorder`) or streams the statistics a Monte Carlo study needs
(:class:`Accumulator`), so memory stays bounded however many paths are run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import as_count
from .control import Gains, HybridController, stage_at
from .disturbances import SIGNALS
from .scenario import Scenario, load_scenario
from .sde import ReferenceModel, plant_step, reference_next
from .streams import brownian_increments


def communication_grid(scenario: Scenario) -> np.ndarray:
    """Communication points t0 … Tf, step h, landing exactly on every sample time, T1 and Tf.

    Between consecutive events the step is h, except the last one before an
    event, which is shortened to land on it (never skipped).
    """
    events = np.unique(np.concatenate([scenario.times, [scenario.T1, scenario.Tf]]))
    points = [events[:1]]
    for start, stop in zip(events[:-1], events[1:]):
        count = max(1, int(np.ceil((stop - start) / scenario.h - 1e-9)))
        inner = start + scenario.h * np.arange(1, count)
        points.append(np.concatenate([inner, [stop]]))
    return np.concatenate(points)


@dataclass(frozen=True)
class Inputs:
    """Exogenous inputs on the grid for a block of paths.

    ``dW`` is (paths, K); each ``v`` entry is (K, nv) when the signal is the
    same on every path, (paths, K, nv) when it is random (band-limited noise),
    and zeros for the worst case (the controller supplies it as a feedback).
    """

    dW: np.ndarray
    v: dict

    def at(self, name: str, k: int) -> np.ndarray:
        values = self.v[name]
        return values[:, k] if values.ndim == 3 else values[k]


def exogenous_inputs(scenario: Scenario, times: np.ndarray, paths: int = 1, *, seed: int | None = None,
                     first_path: int = 0, antithetic: bool = False, dW_out: np.ndarray | None = None) -> Inputs:
    """Brownian increments and disturbances for paths ``first_path …`` (the master uses the same).

    ``dW_out``: a (paths, K) buffer for the increments (see `brownian_increments`)."""
    seed = scenario.seed if seed is None else seed
    dW = brownian_increments(seed, np.diff(times), paths, first_path=first_path, antithetic=antithetic, out=dW_out)
    starts = times[:-1]
    v = {}
    for name in SIGNALS:
        signal = scenario.disturbances[name]
        if signal.is_random:
            v[name] = np.stack([signal.values(starts, seed=seed, path=first_path + p) for p in range(paths)])
        else:
            v[name] = signal.values(starts)
    return Inputs(dW, v)


class Recorder:
    """Keeps every path: x, xr, u, v and the stage per step."""

    def __init__(self, steps: int, paths: int, n: int, nu: int, nv: int):
        self.x = np.empty((paths, steps + 1, n))
        self.xr = np.empty((paths, steps + 1, n))
        self.u = np.empty((paths, steps, nu))
        self.v = np.empty((paths, steps, nv))
        self.stage = np.empty(steps, dtype=int)

    def step(self, k, t, h, stage, x, xr, u, v):
        self.x[:, k], self.xr[:, k], self.u[:, k], self.v[:, k], self.stage[k] = x, xr, u, v, stage

    def final(self, k, x, xr):
        self.x[:, k], self.xr[:, k] = x, xr


class Accumulator:
    """Streams what Monte Carlo needs: per-step moments and per-path stage integrals.

    Per step: the sums over paths of x̃ and (with ``second_moments``) of x̃x̃'.
    Per path and stage (left-point rule, consistent with the zero-order
    hold): ∫|e|, ∫|e|², ∫e'Qe, ∫u'Ru, ∫|v|²; x̃ at tN and at T1; |x(Tf)|².
    """

    QUANTITIES = ("abs_e", "e2", "eQe", "uRu", "v2")

    def __init__(self, steps: int, paths: int, n: int, Q: np.ndarray, R: np.ndarray, *,
                 second_moments: bool = True):
        self.Q, self.R = Q, R
        self.sum_z = np.zeros((steps + 1, 2 * n))
        self.sum_zz = np.zeros((steps + 1, 2 * n, 2 * n)) if second_moments else None
        self.integrals = np.zeros((len(self.QUANTITIES), paths, 3))
        self.z_tN = self.z_T1 = None
        self.stage = np.empty(steps, dtype=int)
        self.final_x2 = np.zeros(paths)

    def _moments(self, k, x, xr):
        z = np.concatenate([x, xr], axis=-1)
        self.sum_z[k] += z.sum(axis=0)
        if self.sum_zz is not None:
            self.sum_zz[k] += z.T @ z
        return z

    def step(self, k, t, h, stage, x, xr, u, v):
        z = self._moments(k, x, xr)
        if self.z_tN is None and stage >= 2:
            self.z_tN = z.copy()
        if self.z_T1 is None and stage == 3:
            self.z_T1 = z.copy()
        e = x - xr
        e2 = (e * e).sum(axis=1)
        column = stage - 1
        self.integrals[:, :, column] += h * np.stack([np.sqrt(e2), e2, ((e @ self.Q) * e).sum(axis=1),
                                                      ((u @ self.R) * u).sum(axis=1), (v * v).sum(axis=1)])
        self.stage[k] = stage

    def final(self, k, x, xr):
        self._moments(k, x, xr)
        self.final_x2 = (x * x).sum(axis=1)


def integrate(scenario: Scenario, controller: HybridController, times: np.ndarray, inputs: Inputs, observer,
              *, paths: int, scheme: str | None = None, control_delay: int = 0) -> None:
    """Step the closed loop over the grid for a block of paths, reporting each step to ``observer``.

    Parameters
    ----------
    control_delay : {0, 1}
        1 applies on [t_k, t_{k+1}] the control computed at t_{k−1} (zero on
        the first step) — what a Jacobi master does to a direct-feedthrough
        controller.
    """
    plant, scheme = scenario.plant, scheme or scenario.scheme
    reference = ReferenceModel(scenario.Ar_true, scenario.B3)
    split = np.cumsum([scenario.disturbances[name].size for name in SIGNALS])[:-1]
    x = np.tile(plant.x0, (paths, 1))
    xr = np.tile(scenario.xr0, (paths, 1))
    previous_u = np.zeros((paths, plant.nu))
    for k in range(times.size - 1):
        t, h = times[k], times[k + 1] - times[k]
        u = controller.control(t, x, xr)
        if control_delay:
            u, previous_u = previous_u, u
        stage = stage_at(t, controller.tN, controller.T1)
        if scenario.worst_case:
            v = controller.disturbance(x, xr)
            v1, v2, v3 = np.split(v, split, axis=-1)
        else:
            v1, v2, v3 = (np.broadcast_to(inputs.at(name, k), (paths, scenario.disturbances[name].size))
                          for name in SIGNALS)
            v = np.concatenate([v1, v2, v3], axis=-1)
        observer.step(k, t, h, stage, x, xr, u, v)
        x = plant_step(plant, x, u, v1, v2, inputs.dW[:, k], h, scheme)
        xr = advance_reference(scenario, reference, times, k, xr, v3)
    observer.final(times.size - 1, x, xr)


def advance_reference(scenario: Scenario, reference: ReferenceModel, times: np.ndarray, k: int, xr, v3):
    """xr at ``times[k+1]`` (see :func:`fmu_hinf.sde.reference_next`)."""
    observation = (scenario.times, scenario.Xr) if scenario.replay else None
    return reference_next(reference, xr, v3, times[k + 1] - times[k], times[k + 1], observation)


def common_reference(scenario: Scenario, times: np.ndarray, inputs: Inputs) -> np.ndarray:
    """The reference on the grid when it is the same on every path (no worst case, deterministic v3)."""
    reference = ReferenceModel(scenario.Ar_true, scenario.B3)
    xr = np.empty((times.size, scenario.n))
    xr[0] = scenario.xr0
    for k in range(times.size - 1):
        xr[k + 1] = advance_reference(scenario, reference, times, k, xr[k], inputs.v["v3"][k])
    return xr


@dataclass(frozen=True)
class Trajectories:
    """Every path of one run.

    Attributes
    ----------
    t : (K+1,)
    x, xr, e : (paths, K+1, n)
    u : (paths, K, nu)
        Control held over each step.
    v : (paths, K, nv)
        ``[v1; v2; v3]`` held over each step.
    dW : (paths, K)
    stage : (K,)
        Stage of each step.
    controller : HybridController
        With its design (``controller.design``) after tN.
    """

    t: np.ndarray
    x: np.ndarray
    xr: np.ndarray
    u: np.ndarray
    v: np.ndarray
    dW: np.ndarray
    stage: np.ndarray
    controller: HybridController

    @property
    def e(self) -> np.ndarray:
        return self.x - self.xr


def stage_rms_e(t: np.ndarray, e: np.ndarray, stage: np.ndarray) -> list[float]:
    """RMS |e| on each stage of one path, left-point rule (the zero-order hold's); NaN for a stage with no step.

    ``t`` (K+1,), ``e`` (K+1, n), ``stage`` (K,).
    """
    h = np.diff(t)
    weighted = (e[:-1] ** 2).sum(axis=1) * h
    return [float(np.sqrt(weighted[stage == s].sum() / h[stage == s].sum())) if np.any(stage == s)
            else float("nan") for s in (1, 2, 3)]


def simulate(scenario, paths: int = 1, *, seed: int | None = None, scheme: str | None = None,
             first_path: int = 0, antithetic: bool = False, gains: Gains | None = None,
             control_delay: int = 0) -> Trajectories:
    """Simulate ``paths`` paths of the closed loop and keep them all.

    Path k uses the Brownian stream ``(seed, k)``: the same numbers whatever
    ``paths`` and ``first_path`` are (see :mod:`fmu_hinf.streams`).
    """
    scenario = load_scenario(scenario)
    paths, first_path = as_count("paths", paths), as_count("first_path", first_path, minimum=0)
    times = communication_grid(scenario)
    inputs = exogenous_inputs(scenario, times, paths, seed=seed, first_path=first_path, antithetic=antithetic)
    controller = HybridController.for_scenario(scenario, gains)
    recorder = Recorder(times.size - 1, paths, scenario.n, scenario.plant.nu,
                        sum(signal.size for signal in scenario.disturbances.values()))
    integrate(scenario, controller, times, inputs, recorder, paths=paths, scheme=scheme, control_delay=control_delay)
    return Trajectories(times, recorder.x, recorder.xr, recorder.u, recorder.v, inputs.dW, recorder.stage, controller)
