"""The adapting controller after tN: detect a change of the reference, re-learn it, re-design, switch.

One :class:`Adaptation` runs a batch of paths (one for an FMU), each on its own samples of xr:

1. **calibrating** — after each design, the residuals ``r = xr(s_{k+1}) − Φ̂ xr(s_k)`` of the next
   ``calibration`` samples (period ``period``) give their mean and covariance;
2. **monitoring** — each window of ``window`` residuals gives the statistic T of
   :func:`~fmu_hinf.core.adaptation.window_statistics`; T above the threshold is an alarm;
3. **re-learning** (unless ``redesign`` is off: then the alarms are only counted) — from the alarm on, ``samples`` fresh samples are recorded; then Theorem 1 on them
   gives Âr, Theorems 2 and 3 give K2 and K3, and the path switches to them only if the window has
   rank ``min_rank`` and both certificates pass — over ``blend`` seconds, the gain moving linearly from
   the old to the new one. Either way the detector takes the fresh window's Φ̂ and calibrates again.

The stage schedule does not change: before T1 the law is K2 [x; xr], from T1 on K3 (x − xr), with the
path's gains in force; while re-learning the last certified gains stay (see ``docs/adaptation.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..core.adaptation import (CALIBRATING, MONITORING, RELEARNING, ROUNDING_FLOOR, AdaptationOptions, window_fit,
                               window_statistics)
from ..core.errors import InputError, NumericalError
from ..core.estimation import one_step_transition
from ..core.grid import same_time, time_tolerance
from ..core.messages import CERTIFICATE_FAILED, FRESH_RANK
from ..synthesis.pipeline import design_from_samples
from .law import batch_control


@dataclass(frozen=True)
class Event:
    """Something the adapting controller did on one path.

    Attributes
    ----------
    path : int
        The path's index in its batch.
    time : float
    kind : {"alarm", "redesign", "refused"}
    detail : dict
        alarm: the statistic, the threshold and how many windows the model had passed (this one
        included); redesign: Âr, the certificates, the jump of u; refused: why.
    """

    path: int
    time: float
    kind: str
    detail: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"path": self.path, "time": self.time, "kind": self.kind, "detail": self.detail}


_ARRAYS = ("K2", "K3", "K2_from", "K3_from", "blend_start", "Ar_hat", "Phi", "mode", "residuals", "calibrated",
           "window", "in_window", "fresh", "fresh_times", "in_fresh", "previous", "alarms", "redesigns", "refusals",
           "tests", "design_time", "window_start", "window_samples", "statistic")


class Adaptation:
    """The per-path part of an adapting hybrid controller, from its tN design on.

    Parameters
    ----------
    controller : HybridController
        Supplies the plant, weights, ρ and design options, and the tN design in its memory.
    options : AdaptationOptions
        Resolved for the scenario (every default filled in).
    t : float
        tN.
    xr : (P, n) ndarray
        The reference at tN on each path (the first sample the detector predicts from).
    """

    def __init__(self, controller, options: AdaptationOptions, t: float, xr: np.ndarray):
        memory = controller.memory
        self.controller, self.options = controller, options
        self.threshold = options.threshold(controller.plant.n)
        paths, n = xr.shape
        each = lambda array: np.repeat(np.asarray(array, dtype=float)[None], paths, axis=0)  # noqa: E731
        self.K2, self.K3, self.Ar_hat = each(memory.K2), each(memory.K3), each(memory.Ar_hat)
        # a re-designed gain takes over from the one before it (K*_from) from blend_start on
        self.K2_from, self.K3_from = self.K2.copy(), self.K3.copy()
        self.blend_start = np.full(paths, -np.inf)
        self.Phi = each(_detector_model(memory.sample_times, memory.samples, memory.Ar_hat, options.period))
        self.mode = np.full(paths, CALIBRATING)
        self.residuals = np.zeros((paths, options.calibration, n))
        self.calibrated = np.zeros(paths, dtype=int)
        self.window = np.zeros((paths, options.window, n))
        self.in_window = np.zeros(paths, dtype=int)
        self.fresh = np.zeros((paths, options.samples, n))
        self.fresh_times = np.zeros((paths, options.samples))
        self.in_fresh = np.zeros(paths, dtype=int)
        self.previous = xr.astype(float).copy()
        self.previous_time = float(t)
        self.alarms, self.redesigns, self.refusals = (np.zeros(paths, dtype=int) for _ in range(3))
        self.tests = np.zeros(paths, dtype=int)  # windows tested against the current model
        self.design_time = np.full(paths, float(t))
        self.window_start = np.full(paths, float(memory.sample_times[0]))
        self.window_samples = np.full(paths, len(memory.sample_times))
        self.statistic = np.zeros(paths)
        self.summaries = [dict(memory.design_summary) for _ in range(paths)]  # of the design in force, per path
        self.events: list[Event] = []

    # -- the law -----------------------------------------------------------------------------
    def control(self, t: float, stage: int, x: np.ndarray, xr: np.ndarray) -> np.ndarray:
        """u at t on every path (x, xr: (P, n)) with the path's gains."""
        K2, K3 = self.gains(t)
        return batch_control(stage, K2, K3, x, xr)

    def gains(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The gains in force at t: the path's certified ones, or on their way to them from the old ones."""
        blend = self.options.blend
        if blend == 0 or not np.any(t < self.blend_start + blend):
            return self.K2, self.K3
        weight = np.clip((t - self.blend_start) / blend, 0.0, 1.0)[:, None, None]
        # a path whose blend is over has its certified gain exactly, not K_from + 1·(K − K_from)
        return tuple(np.where(weight < 1, start + weight * (end - start), end)
                     for start, end in ((self.K2_from, self.K2), (self.K3_from, self.K3)))

    # -- the samples ---------------------------------------------------------------------------
    def observe(self, t: float, x: np.ndarray, xr: np.ndarray, stage: int) -> None:
        """Take the sample at t if one is due (x, xr: (P, n)); test, re-learn and re-design as it says."""
        due = self.previous_time + self.options.period
        if t < due - time_tolerance(due):
            return
        even = same_time(t - self.previous_time, self.options.period)
        # a residual over an uneven gap (a grid that a master cut short) is not the model's one-step error
        residual = xr - np.einsum("pij,pj->pi", self.Phi, self.previous)
        calibrating, monitoring = self.mode == CALIBRATING, self.mode == MONITORING
        if even:
            self._calibrate(calibrating, residual)
            self._test(monitoring, residual, t)
        relearning = np.flatnonzero(self.mode == RELEARNING)
        slots = self.in_fresh[relearning]
        self.fresh[relearning, slots] = xr[relearning]
        self.fresh_times[relearning, slots] = t
        self.in_fresh[relearning] += 1
        for path in relearning[self.in_fresh[relearning] == self.options.samples]:
            self._redesign(int(path), t, x[path], xr[path], stage)
        self.previous, self.previous_time = xr.astype(float).copy(), float(t)

    def _calibrate(self, calibrating: np.ndarray, residual: np.ndarray) -> None:
        paths = np.flatnonzero(calibrating)
        self.residuals[paths, self.calibrated[paths]] = residual[paths]
        self.calibrated[paths] += 1
        done = paths[self.calibrated[paths] == self.options.calibration]
        self.mode[done], self.in_window[done] = MONITORING, 0

    def _test(self, monitoring: np.ndarray, residual: np.ndarray, t: float) -> None:
        paths = np.flatnonzero(monitoring)
        self.window[paths, self.in_window[paths]] = residual[paths]
        self.in_window[paths] += 1
        full = paths[self.in_window[paths] == self.options.window]
        if not full.size:
            return
        floor = (ROUNDING_FLOOR * np.abs(self.previous[full]).max(axis=-1)) ** 2
        statistic = window_statistics(self.residuals[full], self.window[full], floor)
        self.statistic[full], self.in_window[full] = statistic, 0
        self.tests[full] += 1
        for path, value in zip(full[statistic > self.threshold], statistic[statistic > self.threshold]):
            self.alarms[path] += 1
            if self.options.redesign:
                self.mode[path], self.in_fresh[path] = RELEARNING, 0
            self.events.append(Event(int(path), float(t), "alarm", {
                "statistic": float(value), "threshold": self.threshold, "tests": int(self.tests[path])}))

    # -- the re-design ---------------------------------------------------------------------------
    def _redesign(self, path: int, t: float, x: np.ndarray, xr: np.ndarray, stage: int) -> None:
        controller, options = self.controller, self.options
        times, samples = self.fresh_times[path].copy(), self.fresh[path].T.copy()
        # the rank comes first: a window that min_rank refuses is not estimated (the native controller's order)
        Phi, rank = window_fit(samples)
        reason, design = None, None
        if rank < options.min_rank:
            reason = FRESH_RANK % (rank, options.min_rank)
        else:
            try:  # Theorem 1 on the fresh window (a window of less than full rank that min_rank accepts warns)
                design = design_from_samples(controller.plant, controller.B3, controller.Q, controller.R,
                                             controller.rho, times, samples, controller.options, with_rho_min=False)
                failed = [name for name, stage_design in (("Theorem 2", design.stage2), ("Theorem 3", design.stage3))
                          if not stage_design.certificate.passed]
                if failed:
                    reason = CERTIFICATE_FAILED % " and ".join(failed)
            except (InputError, NumericalError) as exc:
                reason = str(exc)
        if reason is None:
            K2, K3 = self.gains(t)
            self.K2_from[path], self.K3_from[path], self.blend_start[path] = K2[path], K3[path], t
            self.K2[path], self.K3[path], self.Ar_hat[path] = design.K2, design.K3, design.estimate.Ar_hat
            jump = float(np.linalg.norm(self._law(stage, path, x, xr) - self._law(stage, path, x, xr, "_from")))
            self.redesigns[path] += 1
            self.design_time[path], self.window_start[path] = t, times[0]
            self.window_samples[path] = times.size
            self.summaries[path] = design.summary()
            self.events.append(Event(path, float(t), "redesign", {
                "Ar_hat": design.estimate.Ar_hat.tolist(), "unblended_jump_u": jump, "window_start": float(times[0]),
                **self.summaries[path]}))
        else:
            self.refusals[path] += 1
            self.events.append(Event(path, float(t), "refused", {"reason": reason}))
        self.Phi[path] = Phi
        self.mode[path], self.calibrated[path], self.tests[path] = CALIBRATING, 0, 0

    def _law(self, stage: int, path: int, x: np.ndarray, xr: np.ndarray, which: str = "") -> np.ndarray:
        """u of one path with its certified gains (``which = "_from"``: the gains the blend starts from)."""
        K2, K3 = getattr(self, "K2" + which)[path:path + 1], getattr(self, "K3" + which)[path:path + 1]
        return batch_control(stage, K2, K3, x[None], xr[None])[0]

    # -- state ----------------------------------------------------------------------------------
    def to_json(self) -> dict:
        """Everything the adaptation holds, exactly (floats survive JSON's repr round trip)."""
        return {**{name: getattr(self, name).tolist() for name in _ARRAYS}, "previous_time": self.previous_time,
                "summaries": self.summaries, "events": [event.to_json() for event in self.events]}

    def restore(self, data: dict) -> None:
        for name in _ARRAYS:
            current = getattr(self, name)
            setattr(self, name, np.array(data[name], dtype=current.dtype).reshape(current.shape))
        self.previous_time = float(data["previous_time"])
        self.summaries = [dict(summary) for summary in data["summaries"]]
        self.events = [Event(**event) for event in data["events"]]


def _detector_model(sample_times, samples, Ar_hat, period: float) -> np.ndarray:
    """Φ̂ for the detector after tN: the one-step fit of the learning window when its spacing is the
    detector's period, else ``expm(Âr · period)``."""
    steps = np.diff(np.asarray(sample_times, dtype=float))
    if steps.size and all(same_time(step, period) for step in steps):
        return one_step_transition(np.column_stack(samples))
    return scipy.linalg.expm(np.asarray(Ar_hat, dtype=float) * period)
