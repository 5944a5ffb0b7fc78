"""The numpy engine: the hybrid controller itself, run on many paths at once — the reference executor.

One integration loop (:func:`integrate`) steps the plant (the FMU's step
functions), the reference and the hybrid controller (which records its
samples and designs at tN, as the FMU does) on the communication grid. An
observer either records every path (:class:`Recorder`, giving a
:class:`~fmu_hinf.analysis.trajectory.Trajectory`) or streams the statistics
a Monte Carlo study needs (:class:`Accumulator`), so memory stays bounded
however many paths are run.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..core.threads import single_threaded
from ..core.validation import as_count, check_memory
from ..dynamics.controller import Gains, HybridController, stage_at
from ..dynamics.sde import ReferenceSchedule, plant_step
from .noise import Inputs, exogenous_inputs
from .performance import QUANTITIES, integrands
from .trajectory import Trajectory


class Recorder:
    """Keeps every path: x, xr, u, v and the stage per step, in a Trajectory."""

    def __init__(self, times: np.ndarray, paths: int, n: int, nu: int, nv: int):
        self.trajectory = Trajectory.empty(times, paths, n, nu, nv)

    def step(self, k, stage, x, xr, u, v):
        tr = self.trajectory
        tr.x[:, k], tr.xr[:, k], tr.u[:, k], tr.v[:, k], tr.stage[k] = x, xr, u, v, stage

    def final(self, k, x, xr):
        self.trajectory.x[:, k], self.trajectory.xr[:, k] = x, xr


class Accumulator:
    """Streams what Monte Carlo needs: per-step moments and per-path stage integrals.

    Per grid point: the sums over paths of x̃ and (with ``second_moments``) of
    x̃x̃'. Per path and stage: the integrals of
    :data:`~fmu_hinf.analysis.performance.QUANTITIES` (left-point rule, the
    zero-order hold's); x̃ at tN and at T1; |x(Tf)|².
    """

    def __init__(self, times: np.ndarray, paths: int, n: int, Q: np.ndarray, R: np.ndarray, *,
                 second_moments: bool = True):
        self.h, self.Q, self.R = np.diff(times), Q, R
        self.sum_z = np.zeros((times.size, 2 * n))
        self.sum_zz = np.zeros((times.size, 2 * n, 2 * n)) if second_moments else None
        self.integrals = np.zeros((len(QUANTITIES), paths, 3))
        self.z_tN = self.z_T1 = None
        self.final_x2 = np.zeros(paths)

    def _moments(self, k, x, xr):
        z = np.concatenate([x, xr], axis=-1)
        self.sum_z[k] += z.sum(axis=0)
        if self.sum_zz is not None:
            self.sum_zz[k] += z.T @ z
        return z

    def step(self, k, stage, x, xr, u, v):
        z = self._moments(k, x, xr)
        if self.z_tN is None and stage >= 2:
            self.z_tN = z.copy()
        if self.z_T1 is None and stage == 3:
            self.z_T1 = z.copy()
        self.integrals[:, :, stage - 1] += self.h[k] * integrands(x, xr, u, v, self.Q, self.R)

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
    reference = ReferenceSchedule.for_scenario(scenario)
    observation = (scenario.times, scenario.Xr) if scenario.replay else None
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
        observer.step(k, stage, x, xr, u, v)
        x = plant_step(plant, x, u, v1, v2, inputs.dW[:, k], h, scheme)
        xr = reference.next(xr, v3, t, h, observation)
    observer.final(times.size - 1, x, xr)


@single_threaded
def simulate(scenario: Scenario, paths: int = 1, *, seed: int | None = None, scheme: str | None = None,
             first_path: int = 0, antithetic: bool = False, gains: Gains | None = None,
             control_delay: int = 0, switches=()) -> Trajectory:
    """Simulate ``paths`` paths of the three-stage closed loop and keep them all.

    The hybrid controller records its samples, estimates Âr and designs K2 and
    K3 at tN (unless ``gains`` are given), exactly as the controller FMU does.

    Parameters
    ----------
    scenario : Scenario
    paths : int
        Number of paths.
    seed : int, optional
        Overrides the scenario's seed.
    scheme : {"milstein", "em"}, optional
        Overrides the scenario's scheme.
    first_path : int
        Index of the first path: path k uses the Brownian stream ``(seed, k)``,
        the same numbers whatever ``paths`` and ``first_path`` are.
    antithetic : bool
        Odd paths use the negated increments of the even path before them.
    gains : Gains, optional
        Skip the synthesis at tN and use these.
    control_delay : {0, 1}
        1 delays the control by one step (what a Jacobi master does).
    switches : sequence of (time, Gains), optional
        Gains that replace the design from each time on (an oracle, see
        :class:`~fmu_hinf.dynamics.controller.HybridController`).

    Returns
    -------
    Trajectory
        Every path, with the controller's design.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> run = simulate(load_scenario("example1"), paths=2)
    >>> run.x.shape, run.stage_rms_e().shape
    ((2, 601, 1), (2, 3))
    >>> bool((run.stage_rms_e()[:, 0] > run.stage_rms_e()[:, 2]).all())
    True
    """
    if not isinstance(scenario, Scenario):
        raise InputError("scenario", f"expected a Scenario (see fmu_hinf.load_scenario), got {type(scenario).__name__}")
    paths, first_path = as_count("paths", paths), as_count("first_path", first_path, minimum=0)
    steps = scenario.grid().size - 1
    # every path is kept: the trajectory and the inputs drawn for it
    check_memory("paths", 16.0 * paths * (steps + 1) * (2 * scenario.n + scenario.plant.nu + scenario.nv + 1),
                 f"{paths} kept paths of {steps} steps")
    times = scenario.grid()
    inputs = exogenous_inputs(scenario, times, paths, seed=seed, first_path=first_path, antithetic=antithetic)
    controller = HybridController.for_scenario(scenario, gains, switches)
    recorder = Recorder(times, paths, scenario.n, scenario.plant.nu, scenario.nv)
    integrate(scenario, controller, times, inputs, recorder, paths=paths, scheme=scheme, control_delay=control_delay)
    trajectory = recorder.trajectory
    trajectory.dW[:] = inputs.dW
    trajectory.design, trajectory.adaptation = controller.design, controller.adaptation
    return trajectory
