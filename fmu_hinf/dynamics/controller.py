"""The hybrid three-stage control law (SPEC §6) as a small state machine.

Used unchanged by the controller FMU (one state vector per call) and by the
many-path driver (a batch of paths per call)::

    u = 0                 t < tN       record xr at the sample times
    u = K2 [x; xr]        tN ≤ t < T1  (at tN: estimate Âr, design K2 and K3)
    u = K3 (x − xr)       T1 ≤ t

The value returned at a communication point t is held over [t, t + h]
(zero-order hold), so the interval (tN, tN + h] already uses K2.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..core.adaptation import AdaptationOptions
from ..core.errors import InputError, SamplingWarning
from ..core.messages import LATE_SAMPLE
from ..core.grid import same_time, time_tolerance
from ..core.options import DesignOptions
from ..core.scenario import Scenario
from ..core.systems import Plant, worst_case_gain
from ..synthesis.pipeline import Design, design_from_samples
from .adaptation import Adaptation
from .law import stage_input


def stage_at(t: float, tN: float, T1: float) -> int:
    """Stage of the step that starts at t: 1 before tN, 2 from tN, 3 from T1.

    Examples
    --------
    >>> [stage_at(t, 1.0, 3.0) for t in (0.99, 1.0 - 1e-12, 2.5, 3.0)]
    [1, 2, 2, 3]
    """
    tolerance = time_tolerance(t)
    if t < tN - tolerance:
        return 1
    return 2 if t < T1 - tolerance else 3


def stage_schedule(times, tN: float, T1: float) -> np.ndarray:
    """The stage of every step of a grid (the steps start at ``times[:-1]``)."""
    return np.array([stage_at(t, tN, T1) for t in np.asarray(times)[:-1]], dtype=int)


def stage_control(stage: int, K2, K3, x, xr, nu: int) -> np.ndarray:
    """The hybrid law of SPEC §6: u = 0, ``K2 [x; xr]`` or ``K3 (x − xr)`` by stage.

    ``x`` and ``xr`` are one state (n,) or a batch (paths, n); ``nu`` is the
    number of controls (the gains are not known in stage 1).
    """
    if stage == 1:
        return np.zeros(np.shape(x)[:-1] + (nu,))
    return stage_input(stage, x, xr) @ (K2 if stage == 2 else K3).T


def stage_gain(stage: int, K2, K3, n: int, nu: int) -> np.ndarray:
    """The law as one matrix on x̃ = [x; xr] (u = G x̃), read off :func:`stage_control` itself."""
    basis = np.eye(2 * n)
    return stage_control(stage, np.asarray(K2, dtype=float), np.asarray(K3, dtype=float), basis[:, :n],
                         basis[:, n:], nu).T


@dataclass(frozen=True)
class Gains:
    """Precomputed stage gains, for hosts that cannot synthesise (no SDP, no time at tN).

    ``P2``/``P3`` are only needed for the worst-case disturbance.
    """

    K2: np.ndarray
    K3: np.ndarray
    P2: np.ndarray | None = None
    P3: np.ndarray | None = None


@dataclass
class ControllerMemory:
    """Everything the controller remembers: what an FMU must save and restore."""

    sample_times: list = field(default_factory=list)
    samples: list = field(default_factory=list)
    stage: int = 1
    K2: np.ndarray | None = None
    K3: np.ndarray | None = None
    L2: np.ndarray | None = None
    L3: np.ndarray | None = None
    Ar_hat: np.ndarray | None = None
    design_summary: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        plain = lambda value: None if value is None else np.asarray(value).tolist()  # noqa: E731
        return {"sample_times": list(self.sample_times), "samples": [plain(s) for s in self.samples],
                "stage": self.stage, "K2": plain(self.K2), "K3": plain(self.K3), "L2": plain(self.L2),
                "L3": plain(self.L3), "Ar_hat": plain(self.Ar_hat), "design_summary": self.design_summary}

    @classmethod
    def from_json(cls, data: dict) -> "ControllerMemory":
        array = lambda value: None if value is None else np.array(value, dtype=float)  # noqa: E731
        return cls(list(data["sample_times"]), [np.array(s, dtype=float) for s in data["samples"]],
                   int(data["stage"]), array(data["K2"]), array(data["K3"]), array(data["L2"]), array(data["L3"]),
                   array(data["Ar_hat"]), dict(data["design_summary"]))


def _one_reference(xr: np.ndarray) -> np.ndarray:
    """The one reference every path of a batch observes in stage 1 (a copy), or an error if they differ:
    the many-path driver designs once for all paths. After tN the paths' references may differ."""
    if xr.ndim > 1:
        if np.ptp(xr, axis=0).max() > 0:
            raise InputError("reference", "the paths observe different references in stage 1; the many-path "
                                          "driver designs once for all paths (use replay or a deterministic v3)")
        xr = xr[0]
    return xr.copy()


class HybridController:
    """The hybrid H∞ tracking controller.

    Parameters
    ----------
    plant : Plant
    B3, Q, R : array_like
    rho : float
    observation_times : (N+1,) array_like
        When xr is observed; the last is tN.
    T1 : float
        Switch from state feedback to error feedback.
    options : DesignOptions
    gains : Gains, optional
        Skip the synthesis at tN and use these.
    worst_case : bool
        Also provide the worst-case disturbance ``v* = M(P)⁻¹(B̃1'P + B̃2'PÃ1)x̃``
        (P2 in stage 2, P3 in stage 3, zero in stage 1).
    adaptation : AdaptationOptions, optional
        Resolved options of an adapting controller (see :mod:`fmu_hinf.dynamics.adaptation`); None
        or disabled: the tN design is kept to the end.
    switches : sequence of (time, Gains), optional
        Gains that replace the tN design from each time on — an oracle told when the reference changes
        and what it becomes (the benchmark adaptation is measured against).

    Notes
    -----
    A sample is recorded at the first communication point at or after each
    observation time, with the time it was actually taken; the Theorem 1
    estimator accepts uneven spacing, so a master whose grid misses a sample
    time gives a slightly different, still consistent, estimate. The first
    sample taken late raises a :class:`~fmu_hinf.core.errors.SamplingWarning`
    saying by how much.
    """

    def __init__(self, plant: Plant, B3, Q, R, rho: float, observation_times, T1: float,
                 options: DesignOptions | None = None, gains: Gains | None = None, worst_case: bool = False,
                 adaptation: AdaptationOptions | None = None, switches=()):
        self.plant, self.B3, self.Q, self.R, self.rho = plant, np.asarray(B3, float), Q, R, float(rho)
        self.observation_times = np.asarray(observation_times, dtype=float)
        self.tN, self.T1 = float(self.observation_times[-1]), float(T1)
        self.options, self.gains, self.worst_case = options or DesignOptions(), gains, worst_case
        self.adaptation_options = adaptation if adaptation is not None and adaptation.enabled else None
        if self.adaptation_options is not None and (gains is not None or worst_case):
            raise InputError("adaptation.enabled", "an adapting controller designs its own gains on every path: not "
                                                   "with precomputed gains or the worst-case disturbance")
        self.switches = tuple((float(time), gains) for time, gains in switches)
        if self.switches and self.adaptation_options is not None:
            raise InputError("switches", "an oracle's gain switches and an adapting controller exclude each other")
        self.memory = ControllerMemory()
        self.design: Design | None = None
        self.adaptation: Adaptation | None = None

    @classmethod
    def for_scenario(cls, scenario: Scenario, gains: Gains | None = None, switches=()) -> "HybridController":
        return cls(scenario.plant, scenario.B3, scenario.Q, scenario.R, scenario.rho, scenario.times,
                   scenario.T1, scenario.design, gains, scenario.worst_case, scenario.adapting, switches)

    # -- the law ----------------------------------------------------------------------
    def control(self, t: float, x, xr) -> np.ndarray:
        """The control held over [t, t + h]; records samples and designs as time passes.

        ``x`` and ``xr`` are one state (n,) or a batch (paths, n). In a batch all
        paths must observe the same reference (a deterministic xr in stage 1).
        """
        x, xr = np.asarray(x, dtype=float), np.asarray(xr, dtype=float)
        self._observe(t, xr)
        stage = stage_at(t, self.tN, self.T1)
        if stage > 1 and self.memory.K2 is None:
            self._design()
        self.memory.stage = stage
        if stage == 1 or self.adaptation_options is None:
            K2, K3 = self.memory.K2, self.memory.K3
            for time, gains in self.switches:
                if t >= time - time_tolerance(time):
                    K2, K3 = gains.K2, gains.K3
            return stage_control(stage, K2, K3, x, xr, self.plant.nu)
        batch_x = np.atleast_2d(x)
        batch_xr = np.broadcast_to(np.atleast_2d(xr), batch_x.shape)
        if self.adaptation is None:
            self.adaptation = Adaptation(self, self.adaptation_options, t, batch_xr)
        else:
            self.adaptation.observe(t, batch_x, batch_xr, stage)
        u = self.adaptation.control(t, stage, batch_x, batch_xr)
        return u if x.ndim > 1 else u[0]

    def disturbance(self, x, xr) -> np.ndarray:
        """The worst-case disturbance v* for the current stage (zeros in stage 1)."""
        x, xr = np.asarray(x, dtype=float), np.asarray(xr, dtype=float)
        nv = self.plant.nv1 + self.plant.nv2 + self.B3.shape[1]
        gain = {2: self.memory.L2, 3: self.memory.L3}.get(self.memory.stage)
        if gain is None:
            return np.zeros(x.shape[:-1] + (nv,))
        return np.concatenate([x, np.broadcast_to(xr, x.shape)], axis=-1) @ gain.T

    # -- what happens at the sample times and at tN --------------------------------------
    def _observe(self, t: float, xr: np.ndarray) -> None:
        memory = self.memory
        if memory.sample_times and same_time(t, memory.sample_times[-1]) and memory.K2 is None:
            # evaluated again at the same time (newer inputs): the newer value is the observation
            memory.samples[-1] = _one_reference(xr)
            return
        recorded = len(memory.sample_times)
        if recorded >= self.observation_times.size:
            return
        due = self.observation_times[recorded]
        if t >= due - time_tolerance(due):
            # a master that accumulates t += h arrives at 0.20000000000000004: that is the sample time,
            # and recording it as such keeps the estimate (and the flat stage-3 design) identical
            on_time = same_time(t, due)
            if not on_time and np.array_equal(memory.sample_times, self.observation_times[:recorded]):
                warnings.warn(LATE_SAMPLE % (recorded, due, t, t - due), SamplingWarning, stacklevel=3)
            memory.sample_times.append(float(due) if on_time else float(t))
            memory.samples.append(_one_reference(xr))

    def _design(self) -> None:
        memory = self.memory
        if self.gains is not None:
            memory.K2, memory.K3 = np.asarray(self.gains.K2, float), np.asarray(self.gains.K3, float)
            memory.design_summary = {"source": "precomputed gains"}
            if self.worst_case:
                if self.gains.P2 is None or self.gains.P3 is None:
                    raise InputError("gains", "the worst-case disturbance needs P2 and P3 with precomputed gains")
                memory.L2 = worst_case_gain(self.plant, self.B3, self.gains.P2, self.rho)
                memory.L3 = worst_case_gain(self.plant, self.B3, self.gains.P3, self.rho)
            return
        if len(memory.samples) < self.observation_times.size:
            raise InputError("observation", f"only {len(memory.samples)} of {self.observation_times.size} samples "
                                            "were recorded before tN")
        design = design_from_samples(self.plant, self.B3, self.Q, self.R, self.rho,
                                     np.array(memory.sample_times), np.column_stack(memory.samples),
                                     self.options, with_rho_min=False)
        self.design = design
        memory.K2, memory.K3, memory.Ar_hat = design.K2, design.K3, design.estimate.Ar_hat
        memory.L2, memory.L3 = design.worst_case_gain(2), design.worst_case_gain(3)
        memory.design_summary = design.summary()
