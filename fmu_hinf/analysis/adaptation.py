"""Measuring the adapting controller: tracking after a change against no adaptation and an oracle, the
detection delay, the bumps of u, and the false-alarm rate when nothing changes.

:func:`adaptation_study` runs one scenario with reference changes three ways on the same paths (the
same Brownian and noise streams): the tN design kept to the end, the adapting controller, and an
oracle that is told each change and switches at its time to the design for the true new Ar
(:func:`oracle_switches`). :func:`false_alarm_study` runs the adapting controller on a scenario
without changes and counts its alarms.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np

from ..core.adaptation import detection_threshold, window_statistics
from ..core.errors import InputError
from ..core.grid import time_tolerance
from ..core.scenario import Scenario
from ..core.validation import as_count
from ..dynamics.controller import Gains
from ..synthesis.pipeline import design_for_reference
from .engine import simulate

METHODS = ("no adaptation", "adaptation", "oracle")


def oracle_switches(scenario: Scenario) -> tuple:
    """``((time, Gains), …)``: at each change, the design for the change's true Ar and B3."""
    switches = []
    for time, Ar, B3 in scenario.reference_segments[1:]:
        design = design_for_reference(scenario.plant, Ar, B3, scenario.Q, scenario.R, scenario.rho, scenario.design)
        switches.append((time, Gains(design.K2, design.K3, design.P2, design.P3)))
    return tuple(switches)


def _segments(scenario: Scenario) -> list[tuple[float, float]]:
    """[start, end) of the time after each change."""
    starts = [change.time for change in scenario.changes]
    return list(zip(starts, starts[1:] + [scenario.Tf]))


def _segment_e2(trajectory, segments) -> np.ndarray:
    """(paths, segments): (1/T)∫|e|² dt over each segment, left-point rule (the zero-order hold's)."""
    t, e = trajectory.t, trajectory.e
    h = np.diff(t)
    values = np.empty((trajectory.paths, len(segments)))
    for column, (start, end) in enumerate(segments):
        inside = (t[:-1] >= start - time_tolerance(start)) & (t[:-1] < end - time_tolerance(end))
        values[:, column] = (h[inside] * (e[:, :-1][:, inside] ** 2).sum(axis=-1)).sum(axis=1) / h[inside].sum()
    return values


def _rms(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RMS over paths of per-path mean squares, with its delta-method standard error."""
    mean = values.mean(axis=0)
    rms = np.sqrt(mean)
    return rms, values.std(axis=0, ddof=1) / np.sqrt(values.shape[0]) / (2 * rms)


def adaptation_study(scenario: Scenario, paths: int = 1000, *, chunk: int = 250, progress=None) -> dict:
    """The adapting controller against no adaptation and the oracle on a scenario whose reference changes.

    Parameters
    ----------
    scenario : Scenario
        With ``reference.changes``; its adaptation options are used (switched on here).
    paths : int
    chunk : int
        Paths simulated at once (bounds the memory).
    progress : callable, optional
        Called with a line of text after each chunk of each method.

    Returns
    -------
    dict
        ``segments`` ([start, end) after each change); per method ``rms`` and ``rms_se`` of |e| on each
        segment; ``delay``: per change the median and 90th percentile of the time from the change to the
        first alarm after it and the fraction of paths that raised one before the next change; ``alarms``,
        ``redesigns``, ``refused`` per path (means); ``jump_u`` (median, largest) and ``transient_u`` (median)
        of the re-designs, see Notes.

    Notes
    -----
    ``jump_u`` is the largest change of u from one step to the next while a re-designed gain takes over
    (``adaptation.blend``); ``transient_u`` is how far u then moves under the new gain alone within one
    calibration period. A switch is bumpless in the sense of ``docs/adaptation.md`` when the first is no
    larger than the second.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> result = adaptation_study(load_scenario("example4"), 2)
    >>> rms = {name: values["rms"][0] for name, values in result["methods"].items()}
    >>> bool(rms["no adaptation"] > 2 * rms["adaptation"]), round(result["delay"][0]["median"], 6)
    (True, 0.1)
    """
    if not scenario.changes:
        raise InputError("reference.changes", "the study needs a scenario whose reference changes")
    paths, chunk = as_count("paths", paths, minimum=2), as_count("chunk", chunk)
    adapting = scenario.replace(adapt=True)
    still = scenario.replace(adapt=False)
    switches = oracle_switches(scenario)
    segments = _segments(scenario)
    e2 = {method: [] for method in METHODS}
    first_alarm = np.full((paths, len(segments)), np.nan)
    counts = {"alarms": [], "redesigns": [], "refused": []}
    jumps, transients = [], []
    period = adapting.adapting.period * adapting.adapting.calibration
    for first in range(0, paths, chunk):
        block = min(chunk, paths - first)
        runs = {"no adaptation": simulate(still, block, first_path=first),
                "oracle": simulate(still, block, first_path=first, switches=switches),
                "adaptation": simulate(adapting, block, first_path=first)}
        for method, trajectory in runs.items():
            e2[method].append(_segment_e2(trajectory, segments))
        adaptation = runs["adaptation"].adaptation
        counts["alarms"].append(adaptation.alarms)
        counts["redesigns"].append(adaptation.redesigns)
        counts["refused"].append(adaptation.refusals)
        trajectory = runs["adaptation"]
        for event in adaptation.events:
            if event.kind == "alarm":
                for column, (start, end) in enumerate(segments):
                    row = first + event.path
                    if start - time_tolerance(start) <= event.time < end and np.isnan(first_alarm[row, column]):
                        first_alarm[row, column] = event.time - start
            elif event.kind == "redesign":
                bump, transient = _bump_and_transient(trajectory, event.path, event.time, adapting.adapting.blend,
                                                      period)
                jumps.append(bump)
                transients.append(transient)
        if progress is not None:
            progress(f"{first + block:,} of {paths:,} paths")
    result = {"paths": paths, "segments": segments, "methods": {}}
    for method in METHODS:
        rms, se = _rms(np.concatenate(e2[method]))
        result["methods"][method] = {"rms": rms.tolist(), "rms_se": se.tolist()}
    delays = []
    for column in range(len(segments)):
        detected = first_alarm[:, column][~np.isnan(first_alarm[:, column])]
        delays.append({"detected": float(detected.size / paths),
                       "median": float(np.median(detected)) if detected.size else None,
                       "p90": float(np.percentile(detected, 90)) if detected.size else None})
    result["delay"] = delays
    result.update({name: float(np.concatenate(values).mean()) for name, values in counts.items()})
    result["jump_u"] = {"median": float(np.median(jumps)), "max": float(np.max(jumps))} if jumps else None
    result["transient_u"] = {"median": float(np.median(transients))} if transients else None
    return result


def _bump_and_transient(trajectory, path: int, time: float, blend: float, period: float) -> tuple[float, float]:
    """On one path around a switch at t_s: the largest change of u from one step to the next while the gain
    moves (over [t_s − h, t_s + blend]), and the transient of the new gain alone after it,
    max |u(t) − u(t_e)| over [t_s + blend, t_e], t_e = t_s + blend + ``period``."""
    t, u = trajectory.t[:-1], trajectory.u[path]
    first = lambda moment: int(np.searchsorted(t, moment - time_tolerance(moment)))  # noqa: E731 (grid point at it)
    start, settled = first(time), first(time + blend)
    end = min(first(time + blend + period), t.size - 1)
    bump = float(np.linalg.norm(np.diff(u[max(start - 1, 0):settled + 1], axis=0), axis=-1).max())
    transient = float(np.linalg.norm(u[settled:end + 1] - u[end], axis=-1).max())
    return bump, transient


def false_alarm_study(scenario: Scenario, paths: int = 1000, *, chunk: int = 250, progress=None) -> dict:
    """Alarms of the change detector on a scenario whose reference never changes.

    The detector runs with ``redesign`` off, so every window after the calibration is tested against the
    tN model: the fraction of windows that raise an alarm estimates the per-window false-alarm rate the
    scenario asks for.

    Returns
    -------
    dict
        ``rate`` (alarms per tested window), ``asked`` (the false_alarm option), ``tests``, ``alarms``,
        ``interval``: where the measured rate falls with probability 0.95 when the model is right
        (:func:`null_rate_interval`: the windows of one path share its calibration, so they are not
        independent); ``binomial_interval``: the interval if every window were independent;
        ``paths_with_alarm``; ``tests_per_path`` (to pool runs: :func:`pooled_false_alarms`).

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> from fmu_hinf.core.signals import parse_signal
    >>> scenario = load_scenario("example1")
    >>> noisy = scenario.replace(disturbances={**scenario.disturbances, "v3": parse_signal(
    ...     "v3", {"kind": "noise", "intensity": 0.05, "bandwidth": 50.0}, 1)})
    >>> result = false_alarm_study(noisy, 50)
    >>> result["tests"], result["asked"]
    (950, 0.01)
    """
    if scenario.changes:
        raise InputError("reference.changes", "the false-alarm study needs a reference that never changes")
    paths, chunk = as_count("paths", paths, minimum=2), as_count("chunk", chunk)
    monitor = _monitoring(scenario)
    alarmed, tested = [], []
    for first in range(0, paths, chunk):
        block = min(chunk, paths - first)
        adaptation = simulate(monitor, block, first_path=first).adaptation
        alarmed.append(adaptation.alarms)
        tested.append(adaptation.tests)
        if progress is not None:
            progress(f"{first + block:,} of {paths:,} paths")
    alarmed, tested = np.concatenate(alarmed).astype(float), np.concatenate(tested).astype(float)
    options = monitor.adapting
    asked, rate = options.false_alarm, alarmed.sum() / tested.sum()
    binomial = np.sqrt(asked * (1 - asked) / tested.sum())
    return {"scenario": scenario.name, "seed": scenario.seed, "paths": paths, "asked": asked,
            "tests": int(tested.sum()), "alarms": int(alarmed.sum()), "rate": float(rate),
            "interval": null_rate_interval(scenario.n, options, tested.astype(int)),
            "binomial_interval": [asked - 1.96 * binomial, asked + 1.96 * binomial],
            "paths_with_alarm": float((alarmed > 0).mean()), "tests_per_path": tested.astype(int).tolist()}


def _monitoring(scenario: Scenario) -> Scenario:
    """The scenario with its detector on and re-designs off: every window is tested against the tN model."""
    return scenario.replace(adaptation=dataclasses.replace(scenario.adaptation, enabled=True, redesign=False))


def pooled_false_alarms(scenario: Scenario, studies: list[dict]) -> dict:
    """Several :func:`false_alarm_study` results of one scenario (other seeds) as one study: ``rate``, ``tests``,
    ``alarms`` over all their paths and the pooled rate's ``interval`` (:func:`null_rate_interval`)."""
    tests = np.concatenate([study["tests_per_path"] for study in studies])
    alarms = sum(study["alarms"] for study in studies)
    return {"tests": int(tests.sum()), "alarms": int(alarms), "rate": alarms / max(int(tests.sum()), 1),
            "interval": null_rate_interval(scenario.n, _monitoring(scenario).adapting, tests)}


def null_rate_interval(n: int, options, tests: np.ndarray, *, simulated_paths: int | None = None,
                       replications: int = 4000, seed: int = 20251215) -> list[float]:
    """The central 95 % of the pooled false-alarm rate when the model is right, for paths that test
    ``tests[p]`` windows each against one calibration.

    The windows of one path share its calibration, so they are not independent; the paths are. The number
    of alarms of a path that tests t windows has one law, since the detector's statistic is pivotal: it is
    simulated once with standard normals (``simulated_paths`` paths per distinct t, kept for the process),
    and the pooled rate's law follows by drawing every path's count from it, ``replications`` times.
    The simulated law's own mean is uncertain by its standard deviation over √simulated_paths, which the
    drawn interval does not include; so the default, at least 100 000 and ten times the paths pooled, keeps
    that below a third of the interval's spread (a tenth of its variance).

    Examples
    --------
    >>> from fmu_hinf.core.adaptation import AdaptationOptions
    >>> options = AdaptationOptions(enabled=True).resolved(1, 21, 0.05, 0.01)
    >>> low, high = null_rate_interval(1, options, np.full(1000, 19))
    >>> bool(low < 0.01 < high), bool(high - low < 0.005)
    (True, True)
    """
    tests = np.asarray(tests, dtype=int)
    if simulated_paths is None:
        simulated_paths = max(100_000, 10 * int((tests > 0).sum()))
    generator = np.random.Generator(np.random.PCG64(seed))
    totals = np.zeros(replications)
    for count in np.unique(tests[tests > 0]):
        law = _null_alarm_counts(n, options.calibration, options.window, options.false_alarm, int(count),
                                 simulated_paths, seed)
        paths = int((tests == count).sum())
        rows = max(1, 4_000_000 // paths)  # draws of at most 4 million counts at a time
        for first in range(0, replications, rows):
            block = min(rows, replications - first)
            totals[first:first + block] += law[generator.integers(0, law.size, (block, paths))].sum(axis=1)
    rates = totals / max(int(tests.sum()), 1)
    return [float(value) for value in np.quantile(rates, [0.025, 0.975])]


@lru_cache(maxsize=16)
def _null_alarm_counts(n: int, calibration: int, window: int, false_alarm: float, tests: int, paths: int,
                       seed: int) -> np.ndarray:
    """Alarms of ``paths`` simulated paths that each test ``tests`` windows against their own calibration of
    standard normals (the law of one path's count when the model is right)."""
    generator = np.random.Generator(np.random.PCG64([seed, n, calibration, window, tests]))
    threshold = detection_threshold(n, calibration, window, false_alarm)
    counts = np.zeros(paths, dtype=np.int64)
    block = max(1, 2_000_000 // ((calibration + tests * window) * n))
    for first in range(0, paths, block):
        size = min(block, paths - first)
        draws = generator.standard_normal((size, calibration + tests * window, n))
        for j in range(tests):
            start = calibration + j * window
            counts[first:first + size] += window_statistics(draws[:, :calibration],
                                                            draws[:, start:start + window]) > threshold
    counts.flags.writeable = False
    return counts
