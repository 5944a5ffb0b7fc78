"""A scenario: a plant, a reference, weights, observations, stage times and disturbances.

A :class:`Scenario` is a validated value object; every field is checked when
it is built. Scenario *files* (TOML) and the built-in examples are read by
:mod:`fmu_hinf.app.scenario_files`.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .adaptation import AdaptationOptions, reference_change
from .errors import InputError
from .grid import communication_grid
from .options import SCHEME, DesignOptions
from .signals import SIGNALS, Signal
from .systems import Plant
from .validation import as_increasing, as_matrix, as_positive, as_seed, as_square, as_symmetric

MAX_STEPS = 1_000_000
"""The most communication steps from t0 to Tf a scenario may take."""

BUILT_IN = "built-in "
"""How :attr:`Scenario.source` begins for a built-in scenario (``built-in example1``)."""

UNIT_SIGNALS = ("x", "u", "v1", "v2", "v3")
"""The signals a scenario may give a unit; xr and e = x − xr are in the unit of x (time is always in s)."""

_UNIT_NAME = re.compile(r"[^\s\"'<>&]{1,32}")


@dataclass(frozen=True)
class Scenario:
    """Everything a run needs, validated on construction.

    Attributes
    ----------
    name, title : str
    plant : Plant
    B3 : (n, nv3) ndarray
        Reference disturbance input.
    Ar_true : (n, n) ndarray
        The reference matrix used to *simulate* xr (unknown to the controller).
    replay : bool
        Stage 1 reproduces the observed samples (linear interpolation between
        sample times); after tN the reference follows ``Ar_true``.
    Q, R : ndarray
        Weights; Q ≥ 0 (n × n), R > 0 (nu × nu).
    rho : float
        Attenuation level ρ > 0.
    times, Xr : ndarray
        Observation times t0 … tN and samples (n × (N+1)).
    T1, Tf, h : float
        Switch to stage 3, final time, communication step.
    disturbances : dict
        ``{"v1": Signal, "v2": Signal, "v3": Signal}``.
    seed : int
    scheme : {"milstein", "em"}
    design : DesignOptions
    paper : dict
        Values the paper reports (for reproduction checks), if any.
    units : dict
        ``{signal: unit}`` for signals of :data:`UNIT_SIGNALS` (``{"x": "m", "u": "N"}``): declared on the FMU
        variables, written beside the CSV and on the figures' axes. A signal without one has no unit.
    changes : tuple of ReferenceChange
        Times after tN at which the simulated reference switches to new dynamics (the controller is not
        told), in increasing order.
    adaptation : AdaptationOptions
        Whether and how the controller detects a change and re-designs, as given (:attr:`adapting` has
        every default filled in for the scenario).
    source : str
        Where the scenario came from: ``built-in NAME``, a file's absolute path, or empty (made in code). It names
        the default output folders and tells whose results a folder holds; it takes no part in equality.
    """

    name: str
    title: str
    plant: Plant
    B3: np.ndarray
    Ar_true: np.ndarray
    replay: bool
    Q: np.ndarray
    R: np.ndarray
    rho: float
    times: np.ndarray
    Xr: np.ndarray
    T1: float
    Tf: float
    h: float
    disturbances: dict
    seed: int = 0
    scheme: str = SCHEME.default
    design: DesignOptions = field(default_factory=DesignOptions)
    paper: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    changes: tuple = ()
    adaptation: AdaptationOptions = field(default_factory=AdaptationOptions)
    source: str = field(default="", compare=False)
    adapting: AdaptationOptions = field(init=False, repr=False, compare=False)
    """The adaptation options with every default filled in for this scenario (what the controller uses)."""

    def __post_init__(self):
        n = self.plant.n
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        set_("B3", as_matrix("reference.B3", self.B3, (n, None)))
        set_("Ar_true", as_square("reference.Ar", self.Ar_true, n))
        if not isinstance(self.replay, (bool, np.bool_)):
            raise InputError("reference.replay", f"must be true or false, got {self.replay!r}")
        set_("Q", as_symmetric("weights.Q", self.Q, n, definite="psd"))
        set_("R", as_symmetric("weights.R", self.R, self.plant.nu, definite="pd"))
        set_("rho", as_positive("rho", self.rho))
        times = as_increasing("observation.times", self.times)
        set_("times", times)
        set_("Xr", as_matrix("observation.Xr", self.Xr, (n, times.size)))
        if times.size - 1 < n:
            raise InputError("observation.Xr", f"N = {times.size - 1} difference samples for n = {n} states; "
                                               f"Theorem 1 needs N ≥ n (at least {n + 1} observed states)")
        tN = times[-1]
        set_("T1", as_positive("stages.T1", self.T1))
        set_("Tf", as_positive("stages.Tf", self.Tf))
        set_("h", as_positive("stages.h", self.h))
        if not self.T1 > tN:
            raise InputError("stages.T1", f"must be later than tN = {tN:g} (the last observation time), got {self.T1:g}")
        if not self.Tf > self.T1:
            raise InputError("stages.Tf", f"must be later than T1 = {self.T1:g}, got {self.Tf:g}")
        if self.h > self.Tf - times[0]:
            raise InputError("stages.h", f"the communication step {self.h:g} exceeds the horizon")
        steps = (self.Tf - times[0]) / self.h
        if steps > MAX_STEPS:
            raise InputError("stages.h", f"h = {self.h:g} from t0 = {times[0]:g} to Tf = {self.Tf:g} is {steps:.3g} "
                                         f"steps; at most {MAX_STEPS:,} (every run keeps every step)")
        SCHEME.check(self.scheme)
        set_("seed", as_seed("seed", self.seed))
        set_("units", _checked_units(self.units, {"x": n, "u": self.plant.nu, "v1": self.plant.nv1,
                                                   "v2": self.plant.nv2, "v3": self.B3.shape[1]}))
        if not isinstance(self.design, DesignOptions):
            raise InputError("design", f"must be DesignOptions, got {type(self.design).__name__}")
        expected = dict(zip(SIGNALS, (self.plant.nv1, self.plant.nv2, self.B3.shape[1])))
        if set(self.disturbances) != set(SIGNALS):
            raise InputError("disturbances", f"needs exactly the signals {', '.join(SIGNALS)}")
        for name, signal in self.disturbances.items():
            if not isinstance(signal, Signal) or signal.size != expected[name]:
                raise InputError(f"disturbances.{name}", f"must be a signal with {expected[name]} components")
        feedback = [name for name, signal in self.disturbances.items() if signal.is_feedback]
        if feedback and len(feedback) != len(SIGNALS):
            raise InputError(f"disturbances.{feedback[0]}", "the worst-case disturbance v* = M(P)⁻¹(B̃1'P + B̃2'PÃ1)x̃ "
                                                           "is one feedback for v = [v1; v2; v3]: choose it for all three "
                                                           "signals or for none")
        set_("changes", self._checked_changes())
        if not isinstance(self.adaptation, AdaptationOptions):
            raise InputError("adaptation", f"must be AdaptationOptions, got {type(self.adaptation).__name__}")
        set_("adapting", self.adaptation.resolved(n, times.size, float(times[-1] - times[-2]), self.h))
        if self.adaptation.enabled and self.worst_case:
            raise InputError("adaptation.enabled", "the worst-case disturbance is a feedback of the tN design's P2 "
                                                   "and P3; an adapting controller has other P on every path")

    def _checked_changes(self) -> tuple:
        if not isinstance(self.changes, (list, tuple)):
            raise InputError("reference.changes", f"must be a list of tables {{time, Ar, B3, xr}}, got "
                                                  f"{self.changes!r}")
        changes, previous = [], self.tN
        for index, spec in enumerate(self.changes, start=1):
            field_name = f"reference.changes[{index}]"
            change = reference_change(field_name, spec, self.n, self.B3.shape[1])
            if not change.time > previous:
                raise InputError(f"{field_name}.time", f"must be later than {previous:g} (tN, then the change before "
                                                       f"it), got {change.time:g}")
            if not change.time < self.Tf:
                raise InputError(f"{field_name}.time", f"must be before Tf = {self.Tf:g}, got {change.time:g}")
            changes.append(change)
            previous = change.time
        return tuple(changes)

    # -- derived quantities ---------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def folder_name(self) -> str:
        """The name of the scenario's default output folders: its file's stem (two files that carry the same
        ``name`` do not share folders), else its name."""
        if self.source and not self.source.startswith(BUILT_IN):
            return Path(self.source).stem
        return self.name

    def unit(self, signal: str, component: int | None = None) -> str | None:
        """The unit of a signal (``x``, ``xr``, ``e``, ``u``, ``v1`` …, ``v`` = [v1; v2; v3]), or None.

        ``component`` (0-based) asks for one component's; without it, the unit every component shares (None
        when they differ).

        Examples
        --------
        >>> from fmu_hinf import load_scenario
        >>> scenario = load_scenario("example3").replace(units={"x": ["m"] * 3 + ["m/s"] * 3, "u": "N"})
        >>> scenario.unit("e", 3), scenario.unit("x"), scenario.unit("u"), scenario.unit("u", 0)
        ('m/s', None, 'N', 'N')
        """
        if signal in ("xr", "e"):
            signal = "x"
        if signal == "v":
            units = [self.unit(name, k) for name in SIGNALS for k in range(self.disturbances[name].size)]
        else:
            value = self.units.get(signal)
            units = list(value) if isinstance(value, tuple) else None
            if units is None:
                return value
        if component is not None:
            return units[component]
        return units[0] if units and len(set(units)) == 1 else None

    @property
    def t0(self) -> float:
        return float(self.times[0])

    @property
    def tN(self) -> float:
        return float(self.times[-1])

    @property
    def nv(self) -> int:
        """Size of v = [v1; v2; v3]."""
        return sum(signal.size for signal in self.disturbances.values())

    @property
    def worst_case(self) -> bool:
        """True when the disturbance is the worst-case feedback v*."""
        return self.disturbances["v1"].is_feedback

    @property
    def deterministic(self) -> bool:
        """True when every disturbance is a function of time (no band-limited noise, no worst case):
        the reference is then the same on every path."""
        return not self.worst_case and not any(signal.is_random for signal in self.disturbances.values())

    @property
    def single_model(self) -> bool:
        """True when one closed loop describes stages 2 and 3: the reference never changes and the
        controller never re-designs (what the compiled kernel and the exact moments assume)."""
        return not self.changes and not self.adaptation.enabled

    @property
    def reference_segments(self) -> tuple:
        """``((t, Ar, B3), …)``: the simulated reference's matrices from t0 and from each change on (a change
        without B3 keeps the one before)."""
        segments = [(self.t0, self.Ar_true, self.B3)]
        for change in self.changes:
            segments.append((change.time, change.Ar, segments[-1][2] if change.B3 is None else change.B3))
        return tuple(segments)

    @property
    def xr0(self) -> np.ndarray:
        return self.Xr[:, 0].copy()

    def grid(self) -> np.ndarray:
        """The communication grid (see :func:`fmu_hinf.core.grid.communication_grid`)."""
        return communication_grid(self.times, self.T1, self.Tf, self.h)

    def replace(self, **fields) -> "Scenario":
        """A copy with some fields changed, validated again (``rho``, ``T1``, ``seed``, design options …;
        ``adapt=True`` turns the adaptation on)."""
        design_changes = {key: fields.pop(key) for key in list(fields) if key in DesignOptions.__dataclass_fields__}
        if design_changes:
            fields["design"] = dataclasses.replace(self.design, **design_changes)
        if "adapt" in fields:
            fields["adaptation"] = dataclasses.replace(fields.get("adaptation", self.adaptation),
                                                       enabled=fields.pop("adapt"))
        return dataclasses.replace(self, **fields)


def _checked_units(units, sizes: dict) -> dict:
    """``{signal: unit}``, a unit being one name for every component or a tuple of one name per component."""
    if not isinstance(units, dict):
        raise InputError("units", f"must be a table of signal = \"unit\" or [\"unit\", …], got {units!r}")
    checked = {}
    for signal, unit in units.items():
        if signal not in UNIT_SIGNALS:
            raise InputError(f"units.{signal}", f"unknown signal; units may be given for {', '.join(UNIT_SIGNALS)} "
                                                "(xr and e share the unit of x, time is in s)")
        names = [unit] if isinstance(unit, str) else unit
        if not isinstance(names, (list, tuple)) or not all(isinstance(name, str) and _UNIT_NAME.fullmatch(name)
                                                           for name in names):
            raise InputError(f"units.{signal}", f"must be a unit name of 1 to 32 characters without spaces, quotes "
                                                f"or <>&, or a list of them, got {unit!r}")
        if not isinstance(unit, str) and len(unit) != sizes[signal]:
            raise InputError(f"units.{signal}", f"a list gives one unit per component: {signal} has "
                                                f"{sizes[signal]}, the list {len(unit)} (a single name is the unit of "
                                                f"every component)")
        checked[signal] = unit if isinstance(unit, str) else tuple(unit)
    return checked
