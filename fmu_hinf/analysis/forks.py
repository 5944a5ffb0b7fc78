"""Paired forks over many paths: what each stage of the hybrid controller buys, on the same noise.

The hybrid controller is run beside the controllers it is meant to beat, every one of them on the same
paths — path k draws the same Brownian increments and noise in every executor — so that their difference
on a path is what the law changed, not what the noise did:

``hybrid``
    the paper's controller: u = 0 until tN, K2 [x; xr] until T1, K3 (x − xr) after;
``stay2``
    the fork at T1: the same until T1, then K2 [x; xr] to the end (no switch to stage 3);
``open``
    the fork at tN: u = 0 to the end (it stays in stage 1, the open loop);
``oracle``
    the controller designed from the true Ar (``Scenario.Ar_true``, and each change's Ar when the reference
    changes) and applied from t0: K2 [x; xr] until T1, K3 (x − xr) after — what neither observing nor
    learning costs;
``known_ar``
    the same design on the hybrid's schedule (u = 0 until tN): what learning Ar from the samples costs.

Each alternative is one closed loop on the same stage windows
(:func:`~fmu_hinf.analysis.closed_loop.closed_loop` with its ``gains``), run by the compiled kernel on the
same streams (one kernel for all of them: :meth:`~fmu_hinf.analysis.kernel.Structure.union`), or, where the
kernel does not apply (band-limited noise, a reference that changes), by the numpy engine on the same
inputs. Per path the run measures each alternative's ∫|e|² and ∫u'Ru on each stage window and, for each
:data:`COMPARISONS` entry, whether the first alternative's mean square is below the second's; the mean and
covariance of these measurements are merged chunk by chunk (:class:`~fmu_hinf.analysis.montecarlo.PathStatistics`),
so memory does not grow with the paths, and the covariance between two alternatives' measurements is what
makes the paired interval of their difference narrow.

The exact moments give the same comparison without Monte Carlo where they apply (one reference for all
paths, known disturbances): each alternative's mean squares are second moments of its own loop, so their
difference is exact from the loops taken one by one (:func:`fork_moments`). The spread of the per-path
difference — the width of the paired interval — is a fourth moment, which they do not give: the Monte Carlo
gives the interval, and the moments its centre to check it against.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.errors import FmuHinfError, InputError
from ..core.grid import time_tolerance
from ..core.scenario import Scenario
from ..core.threads import single_threaded
from ..core.validation import as_count, check_memory
from ..dynamics.controller import stage_at, stage_gain, stage_schedule
from ..dynamics.sde import replay
from ..synthesis.pipeline import Design, design_for_reference
from . import kernel
from .closed_loop import closed_loop, common_reference, step_maps
from .engine import Accumulator, integrate
from .montecarlo import MAX_PATHS, PathStatistics, design_on_common_reference
from .noise import exogenous_inputs
from .performance import QUANTITIES, Z95, stage_durations

ALTERNATIVES = ("hybrid", "stay2", "open", "oracle", "known_ar")
"""The controllers a fork runs, in this order (see the module's text)."""

LABELS = {"hybrid": "hybrid (stage 3 from T1)", "stay2": "stays in stage 2 after T1",
          "open": "stays in stage 1 after tN (u = 0)", "oracle": "oracle: true Ar, control from t0",
          "known_ar": "true Ar on the hybrid's schedule"}
"""How the alternatives are named in tables and figures."""


@dataclass(frozen=True)
class Comparison:
    """The hybrid controller against one alternative on one stage window."""

    name: str
    first: str
    second: str
    window: int
    question: str


COMPARISONS = (
    Comparison("T1", "hybrid", "stay2", 3, "stage 3 vs staying in stage 2"),
    Comparison("tN", "hybrid", "open", 2, "stage 2 vs staying in stage 1"),
    Comparison("tN", "hybrid", "open", 3, "stages 2, 3 vs staying in stage 1"),
    Comparison("learning", "hybrid", "known_ar", 2, "learnt Âr vs true Ar"),
    Comparison("learning", "hybrid", "known_ar", 3, "learnt Âr vs true Ar"),
    Comparison("oracle", "hybrid", "oracle", 1, "hybrid vs oracle"),
    Comparison("oracle", "hybrid", "oracle", 2, "hybrid vs oracle"),
    Comparison("oracle", "hybrid", "oracle", 3, "hybrid vs oracle"),
)
"""What a fork reports: for each, the two RMS |e| on the window, their paired difference and ratio, and the
probability that the first is below the second on a path."""

MEASURED = ("e2", "uRu")
"""Per alternative and stage window: the integrals of |e|² and of u'Ru (in this order, windows 1–3 each)."""


@dataclass(frozen=True)
class Law:
    """A controller as stage gains on x̃ = [x; xr]: ``u = gains[s − 1] x̃`` on stage window s, and from each
    ``switches`` time on the gains given there (an oracle told when the reference changes)."""

    gains: tuple
    switches: tuple = ()

    def at(self, t: float) -> tuple:
        """The three stage gains in force at time t."""
        gains = self.gains
        for time, later in self.switches:
            if t >= time - time_tolerance(time):
                gains = later
        return gains


class _LawController:
    """A :class:`Law` where the numpy engine expects a controller (:func:`~fmu_hinf.analysis.engine.integrate`)."""

    def __init__(self, law: Law, tN: float, T1: float):
        self.law, self.tN, self.T1 = law, tN, T1

    def control(self, t: float, x, xr):
        gain = self.law.at(t)[stage_at(t, self.tN, self.T1) - 1]
        return np.concatenate([x, np.broadcast_to(xr, x.shape)], axis=-1) @ gain.T


def _hybrid_gains(design, n: int, nu: int, *, act_in_stage1: bool = False, stay: int | None = None) -> tuple:
    """The three stage gains of a design's hybrid law; ``act_in_stage1`` applies stage 2's law from t0 (the
    oracle), ``stay`` = 1 or 2 keeps that stage's law to the end."""
    gains = [stage_gain(s, design.K2, design.K3, n, nu) for s in (1, 2, 3)]
    if act_in_stage1:
        gains[0] = gains[1]
    if stay is not None:
        gains[stay:] = [gains[stay - 1]] * (3 - stay)
    return tuple(gains)


def fork_laws(scenario: Scenario, design: Design) -> tuple[dict, dict, dict]:
    """The laws of :data:`ALTERNATIVES` for a scenario and its tN design.

    Returns
    -------
    (dict, dict, dict)
        ``{alternative: Law}``; ``{alternative: reason}`` for those that have none (an oracle whose design
        is infeasible); and ``{"oracle": Design}`` (the oracle's design from t0) when there is one.
    """
    n, nu = scenario.n, scenario.plant.nu
    laws = {"hybrid": Law(_hybrid_gains(design, n, nu)), "stay2": Law(_hybrid_gains(design, n, nu, stay=2)),
            "open": Law(_hybrid_gains(design, n, nu, stay=1))}
    missing, designs = {}, {}
    try:
        segments = [(time, design_for_reference(scenario.plant, Ar, B3, scenario.Q, scenario.R, scenario.rho,
                                                scenario.design)) for time, Ar, B3 in scenario.reference_segments]
    except FmuHinfError as exc:  # an infeasible ρ for the true Ar, a non-Hurwitz one: the rest still compares
        reason = f"no design for the true Ar: {exc}"
        missing = {"oracle": reason, "known_ar": reason}
    else:
        designs["oracle"] = segments[0][1]
        for name, first in (("oracle", True), ("known_ar", False)):
            gains = [_hybrid_gains(one, n, nu, act_in_stage1=first) for _, one in segments]
            laws[name] = Law(gains[0], tuple((time, later) for (time, _), later in zip(segments[1:], gains[1:])))
    return {name: laws[name] for name in ALTERNATIVES if name in laws}, missing, designs


@dataclass(frozen=True)
class Fork:
    """The alternatives of a fork over ``paths`` paths of the same noise.

    Attributes
    ----------
    scenario : str
    paths, seed : int
    scheme : str
    antithetic : bool
    executor : {"numba", "numpy"}
        Which ran the loops: the compiled kernel, or the numpy engine.
    alternatives : tuple of str
        Those run, in the order of :data:`ALTERNATIVES`.
    missing : dict
        ``{alternative: reason}`` for those that could not be run.
    durations : (3,) ndarray
        The lengths of the stage windows (s).
    windows : tuple of (float, float)
        Each window's start and end (s).
    mean, covariance : ndarray
        Mean and sample covariance over the paths of the per-path measurements: per alternative (in order),
        the ∫|e|² on windows 1–3, then the ∫u'Ru on windows 1–3; then one indicator per entry of
        :attr:`comparisons`.
    comparisons : tuple of Comparison
        The entries of :data:`COMPARISONS` whose alternatives ran.
    design : Design
        The hybrid's tN design.
    oracle_design : Design or None
    """

    scenario: str
    paths: int
    seed: int
    scheme: str
    antithetic: bool
    executor: str
    alternatives: tuple
    missing: dict
    durations: np.ndarray
    windows: tuple
    mean: np.ndarray
    covariance: np.ndarray
    comparisons: tuple
    design: Design
    oracle_design: Design | None = None
    laws: dict = field(default_factory=dict, repr=False)

    def _index(self, alternative: str, quantity: str, window: int) -> int:
        if alternative not in self.alternatives:
            raise InputError("alternative", f"{alternative!r} did not run: "
                                            f"{self.missing.get(alternative, 'not one of ' + ', '.join(ALTERNATIVES))}")
        return (self.alternatives.index(alternative) * len(MEASURED) + MEASURED.index(quantity)) * 3 + window - 1

    def mean_square(self, alternative: str, window: int, quantity: str = "e2") -> tuple[float, float]:
        """``E (1/T)∫|e|²`` (or ∫u'Ru) on a window, with its standard error."""
        i = self._index(alternative, quantity, window)
        duration = self.durations[window - 1]
        return (float(self.mean[i] / duration),
                float(np.sqrt(max(self.covariance[i, i], 0.0) / self.paths) / duration))

    def rms(self, alternative: str, window: int, quantity: str = "e2") -> tuple[float, float]:
        """RMS |e| (the square root of :meth:`mean_square`) on a window, with its delta-method standard error."""
        value, se = self.mean_square(alternative, window, quantity)
        root = float(np.sqrt(value))
        return root, (se / (2 * root) if root > 0 else 0.0)

    def compare(self, comparison: Comparison) -> dict:
        """The two RMS |e| of a comparison, their difference with its paired and unpaired standard errors,
        their ratio with its paired standard error, and ``P(first < second)`` on a path with its 95 % (Wilson)
        interval."""
        i, j = (self._index(name, "e2", comparison.window) for name in (comparison.first, comparison.second))
        duration = self.durations[comparison.window - 1]
        a, b = self.mean[i] / duration, self.mean[j] / duration
        cov = self.covariance[np.ix_([i, j], [i, j])] / duration ** 2 / self.paths
        ra, rb = np.sqrt(a), np.sqrt(b)
        gradient = np.array([1 / (2 * ra), -1 / (2 * rb)]) if ra > 0 and rb > 0 else np.zeros(2)
        paired = float(np.sqrt(max(gradient @ cov @ gradient, 0.0)))
        unpaired = float(np.sqrt(max(gradient ** 2 @ np.diag(cov), 0.0)))
        ratio = float(ra / rb) if rb > 0 else float("nan")
        # ratio = sqrt(a/b): its relative error is half that of a/b
        relative = np.array([1 / a, -1 / b]) if a > 0 and b > 0 else np.zeros(2)
        ratio_se = float(ratio / 2 * np.sqrt(max(relative @ cov @ relative, 0.0))) if b > 0 else float("nan")
        p = float(self.mean[self._indicator(comparison)])
        return {"comparison": comparison.name, "question": comparison.question, "window": comparison.window,
                "first": comparison.first, "second": comparison.second,
                "rms_first": float(ra), "rms_second": float(rb),
                "difference": float(ra - rb), "difference_se": paired, "difference_se_unpaired": unpaired,
                "interval": [float(ra - rb - Z95 * paired), float(ra - rb + Z95 * paired)],
                "interval_unpaired": [float(ra - rb - Z95 * unpaired), float(ra - rb + Z95 * unpaired)],
                "ratio": ratio, "ratio_se": ratio_se,
                "p_first_better": p, "p_interval": wilson_interval(p, self.paths)}

    def _indicator(self, comparison: Comparison) -> int:
        return len(self.alternatives) * len(MEASURED) * 3 + self.comparisons.index(comparison)


def wilson_interval(p: float, count: int, z: float = Z95) -> list[float]:
    """The Wilson score interval of a proportion ``p`` observed on ``count`` independent paths (it stays inside
    [0, 1] and does not shrink to a point at 0 or 1, as the normal approximation does).

    Examples
    --------
    >>> [round(value, 4) for value in wilson_interval(1.0, 1000)]
    [0.9962, 1.0]
    """
    centre = (p + z * z / (2 * count)) / (1 + z * z / count)
    half = z / (1 + z * z / count) * np.sqrt(p * (1 - p) / count + z * z / (4 * count * count))
    # at p = 0 or 1 the interval ends at p itself, where rounding would leave it a hair inside
    return [float(min(p, max(0.0, centre - half))), float(max(p, min(1.0, centre + half)))]


def _stage1_reference(scenario: Scenario, times: np.ndarray) -> np.ndarray:
    """The reference every path observes up to tN: the common reference, or the replayed samples."""
    if scenario.deterministic:
        return common_reference(scenario)
    if not scenario.replay:
        random = next(name for name, signal in scenario.disturbances.items() if signal.is_random or signal.is_feedback)
        raise InputError(f"disturbances.{random}", "a fork designs once for all paths, so every path must observe "
                                                   "the same reference up to tN: replay the samples "
                                                   "(reference.replay = true) or make the disturbances deterministic")
    last = int(np.argmax(stage_schedule(times, scenario.tN, scenario.T1) >= 2))
    return np.array([replay(scenario.times, scenario.Xr, t) for t in times[:last + 1]])


def check_fork(scenario: Scenario, engine: str = "auto") -> bool:
    """Refuse, by field, what a fork cannot compare; True when the compiled kernel runs it."""
    if not isinstance(scenario, Scenario):
        raise InputError("scenario", f"expected a Scenario (see fmu_hinf.load_scenario), got {type(scenario).__name__}")
    if scenario.adaptation.enabled:
        raise InputError("adaptation.enabled", "a fork compares fixed laws on the same noise; an adapting controller "
                                               "re-designs on every path (compare it with tools/bench_adaptation.py)")
    if scenario.worst_case:
        raise InputError("disturbances.v1", "the worst-case disturbance is a feedback of one design's P; each "
                                            "alternative of a fork would meet another disturbance, not the same noise")
    if engine not in ("auto", "numpy", "numba"):
        raise InputError("engine", f"unknown engine {engine!r}; choose one of auto, numpy, numba")
    fast = engine == "numba" or (engine == "auto" and kernel.available() and scenario.deterministic
                                 and scenario.single_model)
    if fast and not (scenario.deterministic and scenario.single_model):
        field_name = "reference.changes" if scenario.changes else "disturbances"
        raise InputError(field_name, "the compiled kernel needs one reference for all paths and deterministic "
                                     "disturbances; the numpy engine runs this fork (engine = numpy)")
    if fast and not kernel.available():
        raise InputError("engine", "numba is not installed (pip install numba)")
    return fast


@single_threaded
def run_fork(scenario: Scenario, paths: int, *, seed: int | None = None, scheme: str | None = None,
             antithetic: bool = False, chunk: int = 10_000, design: Design | None = None, engine: str = "auto",
             threads: int | None = None, progress=None, notify=None) -> Fork:
    """Run the hybrid controller and its alternatives on the same ``paths`` paths, streaming the statistics.

    Parameters
    ----------
    scenario : Scenario
        Not adapting, not under the worst-case disturbance; its reference may change (the numpy engine runs it
        then, and the oracle switches to each change's design at the change).
    paths : int
    seed : int, optional
        Overrides the scenario's seed.
    scheme : {"milstein", "em"}, optional
    antithetic : bool
    chunk : int
        Paths per chunk (bounds the memory).
    design : Design, optional
        The hybrid's gains (default: what the controller designs at tN from the reference it observes).
    engine : {"auto", "numpy", "numba"}
        As for :func:`~fmu_hinf.analysis.montecarlo.run_monte_carlo`.
    threads : int, optional
        Threads of the compiled kernel (default: numba's).
    progress : callable, optional
        Called with 0 when the paths start, then with the paths of each finished chunk (all alternatives).
    notify : callable, optional
        Called with one line when the compiled kernel is compiled or loaded first.

    Returns
    -------
    Fork

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> fork = run_fork(load_scenario("example1"), 500)
    >>> at_T1 = fork.compare(COMPARISONS[0])
    >>> at_T1["first"], at_T1["second"], bool(at_T1["ratio"] < 1)
    ('hybrid', 'stay2', True)
    >>> bool(at_T1["difference_se"] < at_T1["difference_se_unpaired"])
    True
    """
    fast = check_fork(scenario, engine)
    paths, chunk = as_count("paths", paths, minimum=2, why="a standard error needs two"), as_count("chunk", chunk)
    if paths > MAX_PATHS:
        raise InputError("paths", f"at most {MAX_PATHS:,} (a path's index is an FMI Integer), got {paths:,}")
    scheme = scheme or scenario.scheme
    seed = scenario.seed if seed is None else seed
    times = scenario.grid()
    steps, n = times.size - 1, scenario.n
    block = min(chunk, paths)
    inside = fast and kernel.generated(n)
    per_path = (0 if inside else steps) + (0 if fast else (steps + 1) * (3 * n + scenario.nv + 1))
    check_memory("chunk", 8.0 * block * (per_path + 64), f"chunks of {block:,} paths of {steps} steps")
    if design is None:
        design = design_on_common_reference(scenario, times, _stage1_reference(scenario, times))
    laws, missing, designs = fork_laws(scenario, design)
    names = tuple(laws)
    comparisons = tuple(c for c in COMPARISONS if c.first in laws and c.second in laws)
    loops = {}
    if fast:
        for name, law in laws.items():
            loop = closed_loop(scenario, design, gains=law.gains)
            loops[name] = (loop, step_maps(loop, scheme))
        union = kernel.Structure.union(kernel.structure(*pair) for pair in loops.values()) if inside else None
        kernel.prepare(*loops["hybrid"], second_moments=False, structure=union, notify=notify)
    statistics = PathStatistics(len(names) * len(MEASURED) * 3 + len(comparisons))
    e2, uRu = QUANTITIES.index("e2"), QUANTITIES.index("uRu")
    if progress is not None:
        progress(0)
    for first in range(0, paths, chunk):
        block = min(chunk, paths - first)
        inputs = None if inside else exogenous_inputs(scenario, times, block, seed=seed, first_path=first,
                                                      antithetic=antithetic)
        columns = {}
        for name, law in laws.items():
            if fast:
                loop, maps = loops[name]
                increments = {"streams": (seed, first, block, antithetic)} if inside else {"dW": inputs.dW}
                integrals = kernel.accumulate(loop, maps, second_moments=False, threads=threads, structure=union,
                                              **increments)[0]
            else:
                accumulator = Accumulator(times, block, n, scenario.Q, scenario.R, second_moments=False)
                integrate(scenario, _LawController(law, scenario.tN, scenario.T1), times, inputs, accumulator,
                          paths=block, scheme=scheme)
                integrals = accumulator.integrals
            columns[name] = integrals[[e2, uRu]].transpose(1, 0, 2).reshape(block, -1)  # (paths, e2 1–3, uRu 1–3)
        wins = [(columns[c.first][:, c.window - 1] < columns[c.second][:, c.window - 1]).astype(float)
                for c in comparisons]
        statistics.add(np.column_stack([columns[name] for name in names] + wins))
        if progress is not None:
            progress(block)
    stage = stage_schedule(times, scenario.tN, scenario.T1)
    windows = tuple((float(times[:-1][stage == s][0]), float(times[1:][stage == s][-1])) for s in (1, 2, 3))
    return Fork(scenario.name, paths, seed, scheme, antithetic, "numba" if fast else "numpy", names, missing,
                stage_durations(times, stage), windows, statistics.mean, statistics.covariance, comparisons, design,
                designs.get("oracle"), laws)


def fork_moments(scenario: Scenario, fork: Fork) -> dict:
    """The fork's mean squares by exact moments: of the scheme the Monte Carlo runs (what it estimates, bias
    included) and of the continuous-time loop (control held over each step).

    Returns
    -------
    dict
        ``{"scheme": {alternative: {"e2": [3], "uRu": [3]}}, "continuous": {…}}`` — each the per-window
        ``E (1/T)∫·`` (left-point sums over the grid, as the Monte Carlo accumulates them) — or
        ``{"note": reason}`` where the moments do not apply (a reference that changes, band-limited noise).
    """
    from .moments import exact_moments, scheme_moments
    if not (scenario.single_model and scenario.deterministic):
        return {"note": "the exact moments need one reference for all paths and deterministic disturbances "
                        + ("(this reference changes)" if scenario.changes else "(this scenario has band-limited noise)")}
    result = {"scheme": {}, "continuous": {}}
    for name in fork.alternatives:
        law = fork.laws[name]
        for label, moments in (("scheme", scheme_moments(scenario, fork.design, scheme=fork.scheme, gains=law.gains)),
                               ("continuous", exact_moments(scenario, fork.design, gains=law.gains))):
            result[label][name] = {quantity: (moments.integral(quantity, riemann=True) / fork.durations).tolist()
                                   for quantity in MEASURED}
    return result


def fork_summary(scenario: Scenario, fork: Fork, moments: dict | None = None) -> dict:
    """Every figure of a fork as plain data: per alternative and window the RMS |e| and RMS of u (R-weighted)
    with their standard errors, each comparison (:meth:`Fork.compare`), and the same from the exact moments
    with the Monte Carlo's distance to them in paired standard errors.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> scenario = load_scenario("example1")
    >>> summary = fork_summary(scenario, run_fork(scenario, 300))
    >>> row = summary["comparisons"][0]
    >>> row["comparison"], row["window"], abs(row["z_scheme"]) < 3
    ('T1', 3, True)
    """
    moments = fork_moments(scenario, fork) if moments is None else moments
    exact = "note" not in moments
    alternatives = {}
    for name in fork.alternatives:
        entry = {"label": LABELS[name]}
        for quantity, key in (("e2", "rms_e"), ("uRu", "rms_u")):
            values = [fork.rms(name, w, quantity) for w in (1, 2, 3)]
            entry[key], entry[f"{key}_se"] = [v for v, _ in values], [se for _, se in values]
            for label in ("scheme", "continuous"):
                entry[f"{key}_{label}"] = (np.sqrt(moments[label][name][quantity]).tolist() if exact else None)
        alternatives[name] = entry
    comparisons = []
    for comparison in fork.comparisons:
        row = fork.compare(comparison)
        w = comparison.window - 1
        for label in ("scheme", "continuous"):
            if exact:
                a, b = (np.sqrt(moments[label][name]["e2"][w]) for name in (comparison.first, comparison.second))
                row[f"difference_{label}"], row[f"ratio_{label}"] = float(a - b), float(a / b) if b > 0 else None
            else:
                row[f"difference_{label}"] = row[f"ratio_{label}"] = None
        se = row["difference_se"]
        row["z_scheme"] = float((row["difference"] - row["difference_scheme"]) / se) if exact and se > 0 else None
        comparisons.append(row)
    return {"paths": fork.paths, "seed": fork.seed, "scheme": fork.scheme, "antithetic": fork.antithetic,
            "executor": fork.executor, "windows": [list(window) for window in fork.windows],
            "durations": fork.durations.tolist(), "alternatives": alternatives, "missing": fork.missing,
            "comparisons": comparisons, "moments_note": moments.get("note"),
            "K3_is_zero": bool(not np.any(fork.design.K3)), "K3_norm": float(np.linalg.norm(fork.design.K3, 2)),
            "theorem3": fork.design.stage3.objective,
            "rho_K3": fork.design.stage3.rho_K3, "rho_open_loop": fork.design.stage3.rho_open_loop}
