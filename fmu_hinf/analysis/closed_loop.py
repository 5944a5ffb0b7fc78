"""The closed loop of x̃ = [x; xr], written once: what every executor of a designed controller consumes.

From a scenario and a design, :func:`closed_loop` gives, per stage, the
continuous-time data of the closed loop (drift and diffusion of x̃ with the
stage's gain — and a worst-case disturbance — folded in, the input maps of the
open-loop disturbances, the quadratic forms of e'Qe, u'Ru and |v|², the
certificate matrix), and on the grid the disturbance values and the reference
where it is the same on every path. :func:`step_maps` turns it into the
per-step maps of the discrete scheme the simulations run — Milstein or
Euler–Maruyama for the plant with u (and v*) held over the step, the exact step
for the reference, the replayed samples in stage 1::

    x̃⁺ = M0 x̃ + c0 + (M1 x̃ + c1) ΔW + (M2 x̃ + c2)(ΔW² − h)

The compiled Monte Carlo kernel executes these maps, the exact moments
propagate their expectations, and the numpy engine (which runs the hybrid
controller itself) is the reference both are tested against.

Examples
--------
>>> from fmu_hinf import design_scenario, load_scenario
>>> scenario = load_scenario("example1")
>>> loop = closed_loop(scenario, design_scenario(scenario))
>>> loop.stages[1].drift.round(4).tolist()        # stage 2: Ã + B̃K2 on [x; xr]
[[-2.2935, 0.339], [0.0, -1.5789]]
>>> maps = step_maps(loop)
>>> maps.M0.shape[1:], maps.c0.shape == (loop.times.size - 1, 2)
((2, 2), True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..core.systems import disturbance_blocks, error_map
from ..dynamics.controller import stage_gain, stage_schedule
from ..dynamics.sde import ReferenceModel, replay, within_observation

MODELS = ("simulated", "design")
DISTURBANCES = ("scenario", "worst-case")


@dataclass(frozen=True)
class StageLoop:
    """The closed loop of x̃ on one stage: ``dx̃ = (F x̃ + B̃1 v) dt + (N x̃ + B̃2 v) dW`` with v the open-loop part.

    Attributes
    ----------
    stage : int
    gain : (nu, 2n) ndarray
        ``u = gain · x̃``: 0, K2 or K3 [I, −I].
    worst_gain : (nv, 2n) ndarray or None
        ``v = worst_gain · x̃`` for the worst-case disturbance (zero in stage 1); None otherwise.
    open_drift, open_diffusion : (2n, 2n) ndarray
        Ã and Ã1 of the stage's model (the reference block is the true Ar in
        stage 1, the model's Ar after tN).
    control_input : (2n, nu) ndarray
        B̃.
    input_drift, input_diffusion : (2n, nv) ndarray
        B̃1 and B̃2.
    error_weight : (2n, 2n) ndarray
        Q̃, so that e'Qe = x̃'Q̃x̃.
    R : (nu, nu) ndarray
    P : (2n, 2n) ndarray or None
        The certificate matrix of the stage (P2, P3); None in stage 1.
    """

    stage: int
    gain: np.ndarray
    worst_gain: np.ndarray | None
    open_drift: np.ndarray
    open_diffusion: np.ndarray
    control_input: np.ndarray
    input_drift: np.ndarray
    input_diffusion: np.ndarray
    error_weight: np.ndarray
    R: np.ndarray
    P: np.ndarray | None

    @property
    def feedback_drift(self) -> np.ndarray:
        """B̃ · gain (+ B̃1 · worst_gain): what the feedback adds to the drift."""
        drift = self.control_input @ self.gain
        return drift if self.worst_gain is None else drift + self.input_drift @ self.worst_gain

    @property
    def feedback_diffusion(self) -> np.ndarray:
        """B̃2 · worst_gain: what a worst-case disturbance adds to the diffusion (zero otherwise)."""
        if self.worst_gain is None:
            return np.zeros_like(self.open_diffusion)
        return self.input_diffusion @ self.worst_gain

    @property
    def drift(self) -> np.ndarray:
        """F = Ã + B̃ · gain (+ B̃1 · worst_gain)."""
        return self.open_drift + self.feedback_drift

    @property
    def diffusion(self) -> np.ndarray:
        """N = Ã1 (+ B̃2 · worst_gain)."""
        return self.open_diffusion + self.feedback_diffusion

    @property
    def control_weight(self) -> np.ndarray:
        """gain' R gain, so that u'Ru = x̃' · control_weight · x̃."""
        return self.gain.T @ self.R @ self.gain

    @property
    def disturbance_weight(self) -> np.ndarray | None:
        """worst_gain' worst_gain, so that |v*|² = x̃' · disturbance_weight · x̃ (None without a worst case)."""
        return None if self.worst_gain is None else self.worst_gain.T @ self.worst_gain


@dataclass(frozen=True)
class ClosedLoop:
    """The closed loop of a designed controller on the communication grid.

    Attributes
    ----------
    scenario : Scenario
    design : Design
    model : {"simulated", "design"}
        Whether the reference follows the true Ar or the estimate Âr after tN.
    worst_case : bool
        Whether v is the worst-case feedback v* (then ``v`` is zero).
    times : (K+1,) ndarray
    stage : (K,) ndarray of int
    stages : tuple of StageLoop
        Stages 1, 2, 3 (``stages[s − 1]``).
    v : (K, nv) ndarray or None
        The open-loop disturbance held over each step (zero with the worst
        case); None when it is random (band-limited noise).
    reference : (J+1, n) ndarray
        The reference at grid points 0 … J, where it is the same on every
        path: the whole grid when the loop is deterministic, else up to tN.
    effort : bool
        Whether the stage-3 design is effort-weighted.
    """

    scenario: Scenario
    design: object
    model: str
    worst_case: bool
    times: np.ndarray
    stage: np.ndarray
    stages: tuple
    v: np.ndarray | None
    reference: np.ndarray
    effort: bool

    @property
    def n(self) -> int:
        return self.scenario.n

    @property
    def deterministic(self) -> bool:
        """One reference for all paths and no random inputs but dW."""
        return not self.worst_case and self.v is not None

    def loop(self, k: int) -> StageLoop:
        """The stage loop of step k."""
        return self.stages[self.stage[k] - 1]

    def reference_model(self, stage: int) -> ReferenceModel:
        """The reference the stage's loop follows (the true Ar in stage 1)."""
        A = self.stages[stage - 1].open_drift
        n = self.n
        return ReferenceModel(A[n:, n:], self.scenario.B3)

    def replayed(self, k: int) -> bool:
        """True when the reference at the end of step k is a replayed sample."""
        return _replayed(self.scenario, self.times[k + 1])


def closed_loop(scenario: Scenario, design, *, model: str = "simulated", disturbance: str = "scenario",
                gains=None) -> ClosedLoop:
    """The closed loop of a scenario under a design.

    Parameters
    ----------
    scenario : Scenario
    design : Design
        The gains K2, K3 with P2, P3 (and Âr for ``model="design"``).
    model : {"simulated", "design"}
        ``"simulated"``: the reference follows the true Ar, as in a
        simulation; ``"design"``: it follows Âr after tN, the model the
        certificates are about.
    disturbance : {"scenario", "worst-case"}
        The scenario's signals, or the worst case v* (P2 in stage 2, P3 in stage 3).
    gains : sequence of three (nu, 2n) array_like, optional
        ``u = gains[s − 1] · x̃`` on stage s instead of the hybrid law of the design (0, K2 [x; xr], K3 (x − xr)):
        another controller on the same stage windows, such as one that stays in stage 2 after T1
        (:mod:`~fmu_hinf.analysis.forks`). Not with the worst case, whose v* is the design's.

    Returns
    -------
    ClosedLoop

    Examples
    --------
    >>> from fmu_hinf import design_scenario, load_scenario
    >>> scenario = load_scenario("example1")
    >>> loop = closed_loop(scenario, design_scenario(scenario), model="design")
    >>> [stage.P is None for stage in loop.stages], loop.deterministic
    ([True, False, False], True)
    """
    require_single_model(scenario)
    if model not in MODELS:
        raise InputError("model", f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    if disturbance not in DISTURBANCES:
        raise InputError("disturbance", f"unknown disturbance {disturbance!r}; choose one of {', '.join(DISTURBANCES)}")
    plant, n = scenario.plant, scenario.n
    worst = disturbance == "worst-case" or scenario.worst_case
    if gains is not None:
        if worst:
            raise InputError("disturbance", "the worst case v* is that of the design's own law; another law has another")
        gains = [np.asarray(gain, dtype=float) for gain in gains]
        if len(gains) != 3 or any(gain.shape != (plant.nu, 2 * n) for gain in gains):
            raise InputError("gains", f"three stage gains of shape ({plant.nu}, {2 * n}) on x̃ = [x; xr]")
    times = scenario.grid()
    stage = stage_schedule(times, scenario.tN, scenario.T1)
    A1, B1, B2 = disturbance_blocks(plant, scenario.B3)
    C = error_map(n)
    error_weight = C.T @ scenario.Q @ C
    control_input = np.vstack([plant.B, np.zeros((n, plant.nu))])
    estimate = design.estimate.Ar_hat if model == "design" else scenario.Ar_true
    stages = []
    for s in (1, 2, 3):
        Ar = scenario.Ar_true if s == 1 else estimate
        open_drift = np.block([[plant.A, np.zeros((n, n))], [np.zeros((n, n)), Ar]])
        worst_gain = None
        if worst:
            worst_gain = np.zeros((scenario.nv, 2 * n)) if s == 1 else design.worst_case_gain(s)
        gain = stage_gain(s, design.K2, design.K3, n, plant.nu) if gains is None else gains[s - 1]
        stages.append(StageLoop(s, gain, worst_gain, open_drift, A1.copy(),
                                control_input, B1, B2, error_weight, scenario.R,
                                None if s == 1 else (design.P2 if s == 2 else design.P3)))
    random = any(signal.is_random for signal in scenario.disturbances.values()) and not worst
    v = None
    if worst:
        v = np.zeros((stage.size, scenario.nv))
    elif not random:
        v = np.concatenate([scenario.disturbances[name].values(times[:-1]) for name in SIGNALS], axis=1)
    deterministic = v is not None and not worst
    last = times.size - 1 if deterministic else int(np.argmax(stage >= 2))
    reference = _reference(scenario, times, stage, v, estimate, last)
    return ClosedLoop(scenario, design, model, worst, times, stage, tuple(stages), v, reference,
                      design.stage3.objective == "effort")


def require_single_model(scenario: Scenario) -> None:
    """Refuse a scenario whose reference changes or whose controller re-designs: no one loop per stage describes it."""
    if not scenario.single_model:
        field = "reference.changes" if scenario.changes else "adaptation.enabled"
        raise InputError(field, "a reference that changes or a controller that re-designs has no single closed loop "
                                "per stage (what the compiled kernel and the exact moments take); the numpy engine "
                                "simulates it")


def common_reference(scenario: Scenario) -> np.ndarray:
    """The simulated reference on the whole grid, for a scenario whose reference is the same on every path.

    Stage 1 replays the samples (when the scenario says so); after that the
    reference follows the true Ar. No design is needed: the controller does
    not act on the reference.
    """
    require_single_model(scenario)
    if not scenario.deterministic:
        raise InputError("disturbances", "the reference differs per path with band-limited noise or the worst case")
    times = scenario.grid()
    v = np.concatenate([scenario.disturbances[name].values(times[:-1]) for name in SIGNALS], axis=1)
    return _reference(scenario, times, stage_schedule(times, scenario.tN, scenario.T1), v, scenario.Ar_true,
                      times.size - 1)


def _reference(scenario: Scenario, times, stage, v, Ar_after_tN, last: int) -> np.ndarray:
    """The reference at grid points 0 … last: replayed samples, the true Ar in stage 1, ``Ar_after_tN`` later."""
    nv3 = scenario.B3.shape[1]
    models = {1: ReferenceModel(scenario.Ar_true, scenario.B3), 2: ReferenceModel(Ar_after_tN, scenario.B3)}
    xr = np.empty((last + 1, scenario.n))
    xr[0] = scenario.xr0
    for k in range(last):
        if _replayed(scenario, times[k + 1]):
            xr[k + 1] = replay(scenario.times, scenario.Xr, times[k + 1])
        else:
            v3 = np.zeros(nv3) if v is None else v[k, scenario.nv - nv3:]
            xr[k + 1] = models[min(int(stage[k]), 2)].step(xr[k], v3, times[k + 1] - times[k])
    return xr


def _replayed(scenario: Scenario, t: float) -> bool:
    """True when the reference at t is a replayed sample (see :func:`fmu_hinf.dynamics.sde.reference_next`)."""
    return scenario.replay and within_observation(t, scenario.tN)


@dataclass(frozen=True)
class StepMaps:
    """The discrete scheme on the grid: ``x̃⁺ = M0 x̃ + c0 + (M1 x̃ + c1) ΔW + (M2 x̃ + c2)(ΔW² − h)``.

    Attributes
    ----------
    index : (K,) ndarray of int
        Which of the distinct maps step k uses (they depend on the stage, the
        step size and whether the reference is replayed).
    M0, M1, M2 : (m, 2n, 2n) ndarray
        The distinct maps.
    c0, c1, c2 : (K, 2n) ndarray
        The open-loop inputs of each step (c1, c2 are None where v is random).
    h : (K,) ndarray
    """

    index: np.ndarray
    M0: np.ndarray
    M1: np.ndarray
    M2: np.ndarray
    c0: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    h: np.ndarray


def _noise_parts(step, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, c) with ``step(ΔW) = a + b ΔW + c (ΔW² − h)``, read off the step at ΔW = 0, ±1.

    Both schemes are polynomials of degree two in ΔW, so three evaluations give the parts
    exactly (up to rounding); c is zero for Euler–Maruyama.
    """
    zero, plus, minus = step(0.0), step(1.0), step(-1.0)
    c = (plus + minus - 2 * zero) / 2
    return zero + c * h, (plus - minus) / 2, c


def step_maps(loop: ClosedLoop, scheme: str | None = None) -> StepMaps:
    """The per-step maps of the scheme (default: the scenario's) for a loop with known disturbances.

    The plant rows are read off the plant's own step function
    (:func:`fmu_hinf.dynamics.sde.plant_step`, the one the FMUs run) with the stage's law and
    worst-case disturbance as inputs, the reference rows off the exact reference step: the maps
    describe the scheme, they do not write it a second time.
    """
    from ..core.options import SCHEME
    from ..dynamics.sde import plant_step
    scheme = SCHEME.check(scheme or loop.scenario.scheme, "scheme")
    if loop.v is None:
        raise InputError("disturbances", "the step maps need the disturbances on the grid; band-limited noise "
                                         "differs per path (use the numpy engine)")
    scenario, n, plant = loop.scenario, loop.n, loop.scenario.plant
    nv1, nv2 = plant.nv1, plant.nv2
    split = [nv1, nv1 + nv2]
    h = np.diff(loop.times)
    keys, maps = {}, []
    index = np.empty(h.size, dtype=int)
    c0, c1, c2 = (np.zeros((h.size, 2 * n)) for _ in range(3))
    models = {s: loop.reference_model(s) for s in (1, 2, 3)}
    basis = np.eye(2 * n)

    def plant_parts(stage_loop, z, v, step):
        """The noise parts of the plant step from states z (rows), with the stage's u and the given v."""
        u = z @ stage_loop.gain.T
        if stage_loop.worst_gain is not None:
            v = v + z @ stage_loop.worst_gain.T
        v1, v2, _ = np.split(v, split, axis=-1)
        return _noise_parts(lambda dW: plant_step(plant, z[:, :n], u, v1, v2, dW, step, scheme), step)

    for k, step in enumerate(h):
        stage_loop = loop.loop(k)
        replayed = loop.replayed(k)
        key = (int(loop.stage[k]), float(step), replayed)
        if key not in keys:
            M0, M1, M2 = (np.zeros((2 * n, 2 * n)) for _ in range(3))
            for M, part in zip((M0, M1, M2), plant_parts(stage_loop, basis, np.zeros((2 * n, scenario.nv)), step)):
                M[:n] = part.T
            if not replayed:
                Phi, Gamma = models[key[0]].propagator(step)
                M0[n:, n:] = Phi
                if stage_loop.worst_gain is not None:
                    M0[n:] += Gamma @ stage_loop.worst_gain[split[1]:]
            keys[key] = len(maps)
            maps.append((M0, M1, M2))
        index[k] = keys[key]
        v = loop.v[k]
        for c, part in zip((c0, c1, c2), plant_parts(stage_loop, np.zeros((1, 2 * n)), v[None], step)):
            c[k, :n] = part[0]
        if replayed:
            c0[k, n:] = replay(scenario.times, scenario.Xr, loop.times[k + 1])
        else:
            c0[k, n:] = models[key[0]].propagator(step)[1] @ v[split[1]:]
    M0, M1, M2 = (np.array([entry[i] for entry in maps]) for i in range(3))
    return StepMaps(index, M0, M1, M2, c0, c1, c2, h)
