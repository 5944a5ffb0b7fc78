"""What a changing reference and an adapting controller are: the scenario's changes, the adaptation
options, and the change detector's threshold.

The detector (run by :mod:`fmu_hinf.dynamics.adaptation`) predicts each new sample of xr with its
model, ``r = xr(s_{k+1}) − Φ̂ xr(s_k)``, and after each design it first *calibrates*: the mean r̄ and
the covariance S of the next ``calibration`` residuals. Then it tests windows of ``window`` residuals
with

    T = Σ_window (r − r̄)' S⁻¹ (r − r̄)

and raises an alarm when T exceeds a threshold. For independent Gaussian residuals of any mean and
covariance, T has one distribution that depends only on (n, calibration, window): it is pivotal, so
the threshold with ``P(T > threshold) = false_alarm`` is computed once, by simulating that
distribution (:func:`detection_threshold`) — it counts the uncertainty of r̄ and S, which a χ²
threshold would not.

Examples
--------
>>> round(detection_threshold(1, 20, 4, 0.01), 2)      # a χ² with 4 degrees of freedom would say 13.28
18.88
>>> AdaptationOptions(false_alarm=1.5)
Traceback (most recent call last):
...
fmu_hinf.core.errors.InputError: adaptation.false_alarm: must lie in (0, 1), got 1.5
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .errors import InputError
from .estimation import gram_rank, one_step_transition
from .messages import CALIBRATION_SIZE, RANK_LIMIT, RELEARN_DIFFERENCES, UNIT_INTERVAL
from .settings import NUMERICS
from .streams import plain_generator
from .validation import as_count, as_matrix, as_number, as_positive, as_square, as_vector

THRESHOLD_DRAWS = NUMERICS.threshold_draws
"""Simulated windows behind a threshold: the false-alarm rate it gives is within about ±1.6 % of the
asked one (relative, one standard error) at 0.01."""

THRESHOLD_SEED = NUMERICS.threshold_seed
"""The fixed seed of the threshold's simulation, so that every executor computes the same threshold."""


CALIBRATING, MONITORING, RELEARNING = 1, 2, 3
DETECTOR_MODES = {0: "before tN", CALIBRATING: "calibrating", MONITORING: "monitoring", RELEARNING: "re-learning"}
"""The change detector's modes by code (the controller FMU's ``detector_mode``)."""

CHANGE_KEYS = ("time", "Ar", "B3", "xr")
"""The keys of one reference change in a scenario file."""


@dataclass(frozen=True)
class ReferenceChange:
    """From ``time`` on, the reference follows ``dxr/dt = Ar xr + B3 v3`` with these matrices.

    The controller is not told: it sees only xr. ``B3`` None keeps the one before; ``xr`` (optional)
    is a new reference state at ``time`` — a set-point generator that starts its next phase elsewhere.
    """

    time: float
    Ar: np.ndarray
    B3: np.ndarray | None = None
    xr: np.ndarray | None = None

    def to_spec(self) -> dict:
        """The scenario-file table of the change (inverse of :func:`reference_change`)."""
        return {key: value.tolist() if isinstance(value, np.ndarray) else value
                for key in CHANGE_KEYS if (value := getattr(self, key)) is not None}


def reference_change(field: str, spec, n: int, nv3: int) -> ReferenceChange:
    """A change from its scenario-file table ``{time, Ar, B3, xr}``, checked (``field`` names it in errors)."""
    if isinstance(spec, ReferenceChange):
        spec = spec.to_spec()
    if not isinstance(spec, dict):
        raise InputError(field, f"must be a table with time, Ar and optionally B3 and xr, got {spec!r}")
    unknown = sorted(set(spec) - set(CHANGE_KEYS))
    if unknown:
        raise InputError(f"{field}.{unknown[0]}", f"is not a key of a reference change ({', '.join(CHANGE_KEYS)})")
    for key in ("time", "Ar"):
        if key not in spec:
            raise InputError(f"{field}.{key}", "is required")
    B3, xr = spec.get("B3"), spec.get("xr")
    return ReferenceChange(as_number(f"{field}.time", spec["time"]), as_square(f"{field}.Ar", spec["Ar"], n),
                           None if B3 is None else as_matrix(f"{field}.B3", B3, (n, nv3)),
                           None if xr is None else as_vector(f"{field}.xr", xr, n))


@dataclass(frozen=True)
class AdaptationOptions:
    """How the controller watches its reference model after tN (the ``[adaptation]`` table).

    Attributes
    ----------
    enabled : bool
        Off by default: the controller then trusts its tN design to the end, as the paper's does.
    false_alarm : float
        Probability that one test window raises an alarm while the model is right.
    window : int
        Residuals per test.
    calibration : int
        Residuals after each design from which the detector learns their mean and covariance (more
        than n + 1).
    samples : int or None
        Samples of xr in the fresh window an alarm starts (default: as many as the scenario observes
        before tN).
    min_rank : int or None
        Smallest rank of the fresh window's Gram matrix a re-design accepts (default n).
    period : float or None
        Sampling period of xr after tN (default: the last observation step); a multiple of h.
    blend : float or None
        Seconds over which a re-designed gain takes over from the old one, linearly, so that u does not
        jump (default: one period; 0 switches at once).
    redesign : bool
        Re-learn and re-design on an alarm (default); false only counts the alarms, every window tested
        against the tN model (a monitor, and how the false-alarm rate is measured).
    """

    enabled: bool = False
    false_alarm: float = 0.01
    window: int = 4
    calibration: int = 20
    samples: int | None = None
    min_rank: int | None = None
    period: float | None = None
    blend: float | None = None
    redesign: bool = True

    def __post_init__(self):
        for name in ("enabled", "redesign"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"adaptation.{name}", f"must be true or false, got {getattr(self, name)!r}")
        alpha = as_number("adaptation.false_alarm", self.false_alarm)
        if not 0 < alpha < 1:
            raise InputError("adaptation.false_alarm", UNIT_INTERVAL % alpha)
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        set_("false_alarm", alpha)
        set_("window", as_count("adaptation.window", self.window))
        set_("calibration", as_count("adaptation.calibration", self.calibration, minimum=NUMERICS.min_calibration))
        if self.samples is not None:
            set_("samples", as_count("adaptation.samples", self.samples, minimum=NUMERICS.min_relearn_samples))
        if self.min_rank is not None:
            set_("min_rank", as_count("adaptation.min_rank", self.min_rank))
        if self.period is not None:
            set_("period", as_positive("adaptation.period", self.period))
        if self.blend is not None:
            set_("blend", as_positive("adaptation.blend", self.blend, allow_zero=True))

    def resolved(self, n: int, observed: int, last_step: float, h: float | None) -> "AdaptationOptions":
        """The options with every default filled in for a scenario, checked against it.

        ``observed``: samples before tN; ``last_step``: the last observation step; ``h``: the communication step
        (None where it is not known — an FMU, whose options were resolved when it was built).
        """
        samples = observed if self.samples is None else self.samples
        min_rank = n if self.min_rank is None else self.min_rank
        period = last_step if self.period is None else self.period
        if h is not None:
            stride = period / h
            if self.enabled and (abs(stride - round(stride)) > 1e-9 * max(1.0, stride) or round(stride) < 1):
                raise InputError("adaptation.period", f"must be a multiple of the communication step h = {h:g} (the "
                                                      f"controller samples xr at communication points), got "
                                                      f"{period:g}")
            # the period the communication points keep: a whole number of steps (0.05, not 0.050000000000000044)
            period = max(round(stride), 1) * h
        resolved = AdaptationOptions(self.enabled, self.false_alarm, self.window, self.calibration, samples, min_rank,
                                     period, period if self.blend is None else self.blend, self.redesign)
        if self.enabled:  # a scenario that does not adapt is not held to what adapting would need
            resolved.check(n)
        return resolved

    def check(self, n: int) -> None:
        """Refuse, by field, resolved options that cannot work for n states."""
        if self.calibration <= n + 1:
            raise InputError("adaptation.calibration", CALIBRATION_SIZE % (n + 1, self.calibration))
        if self.min_rank > n:
            raise InputError("adaptation.min_rank", RANK_LIMIT % (n, self.min_rank))
        if self.samples - 1 < self.min_rank:
            raise InputError("adaptation.samples", RELEARN_DIFFERENCES % (self.samples, self.samples - 1,
                                                                           self.min_rank))

    def threshold(self, n: int) -> float:
        """The detector's threshold for n states (see :func:`detection_threshold`)."""
        return detection_threshold(n, self.calibration, self.window, self.false_alarm)


ROUNDING_FLOOR = NUMERICS.rounding_floor
"""Residuals below this fraction of the reference's size count as rounding: the covariance the detector
standardises with is at least ``(ROUNDING_FLOOR · |xr|)²`` in every direction. A reference without noise
(residuals of rounding only) then raises no alarm until its model is wrong by more than that."""


def window_statistics(calibration: np.ndarray, window: np.ndarray, floor=0.0) -> np.ndarray:
    """``T = Σ_window (r − r̄)' S⁻¹ (r − r̄)`` for batches: calibration (..., M, n), window (..., w, n).

    r̄ and S (divisor M − 1) come from the calibration residuals, S with ``floor`` (a number, or one per
    batch entry) added on its diagonal; S⁻¹ by a solve, not an inverse. What is added is at least n·ε of
    S's largest variance, the resolution of S itself: calibration residuals that span fewer than n
    directions (a reference driven by fewer inputs than it has states, or not by noise at all) give a
    singular S, and a floor below that resolution would vanish in the sum.

    Examples
    --------
    >>> flat = np.zeros((20, 2)); flat[:, 0] = np.linspace(-1.0, 1.0, 20)   # no spread in the 2nd direction
    >>> round(float(window_statistics(flat, np.array([[0.5, 0.0]]))), 3)
    0.645
    >>> bool(window_statistics(flat, np.array([[0.5, 1e-3]])) > 1e6)   # off the calibration's span: an alarm
    True
    """
    n = calibration.shape[-1]
    mean = calibration.mean(axis=-2, keepdims=True)
    deviations = calibration - mean
    covariance = np.swapaxes(deviations, -1, -2) @ deviations / (calibration.shape[-2] - 1)
    resolution = n * np.finfo(float).eps * np.diagonal(covariance, axis1=-2, axis2=-1).max(axis=-1)
    added = np.maximum(np.asarray(floor, dtype=float), resolution)
    covariance = covariance + added[..., None, None] * np.eye(n)
    centred = window - mean
    solved = np.linalg.solve(covariance, np.swapaxes(centred, -1, -2))
    return np.einsum("...wi,...iw->...", centred, solved)


@lru_cache(maxsize=64)
def detection_threshold(n: int, calibration: int, window: int, false_alarm: float) -> float:
    """The threshold with ``P(T > threshold) = false_alarm`` for independent Gaussian residuals.

    T (see :func:`window_statistics`) does not depend on the residuals' mean or covariance, so its
    distribution is simulated once with standard normals (:data:`THRESHOLD_DRAWS` windows, fixed seed):
    the same threshold in every executor and every FMU.

    With a long calibration T tends to a χ² with n·window degrees of freedom; with the short ones a
    detector can afford, the χ² quantile would raise false alarms several times as often as asked.
    """
    n, calibration, window = int(n), int(calibration), int(window)
    generator = plain_generator(THRESHOLD_SEED)
    chunk = max(1, min(THRESHOLD_DRAWS, 4_000_000 // ((calibration + window) * n)))
    values = []
    for first in range(0, THRESHOLD_DRAWS, chunk):
        draws = generator.standard_normal((min(chunk, THRESHOLD_DRAWS - first), calibration + window, n))
        values.append(window_statistics(draws[:, :calibration], draws[:, calibration:]))
    return float(np.quantile(np.concatenate(values), 1.0 - float(false_alarm)))


def window_fit(samples) -> tuple[np.ndarray, int]:
    """Φ̂ of a window of samples (columns, ``n × S``) and the rank of the Gram matrix ``X₋X₋'`` of all but its
    last: what an adapting controller checks (``min_rank``) before it re-designs on a fresh window, and then
    predicts with (see :func:`~fmu_hinf.core.estimation.one_step_transition`).

    Examples
    --------
    >>> Phi, rank = window_fit(np.array([[1.0, 0.5, 0.25], [2.0, 1.0, 0.5]]))   # one direction only
    >>> rank, bool(np.allclose(Phi @ [1.0, 2.0], [0.5, 1.0]))
    (1, True)
    """
    samples = np.asarray(samples, dtype=float)
    return one_step_transition(samples), gram_rank(samples[:, :-1])
