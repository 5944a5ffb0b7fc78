"""The interface of the four FMUs, written once: every variable, its shape, start value, meaning and code.

Each :class:`Interface` is the only source of one FMU's variables. The Python
slaves register them from it, the build writes their start values from it (a
variable without one is a build error), the native FMUs are generated from
it, the host side reads the names it connects from it, and the FMU reference
in the documentation is printed from it (``tools/fmu_reference.py``).

Array variables carry FMI 2.0 scalar names, 1-based: ``x[1]``, ``A[1,2]``.

Examples
--------
>>> CONTROLLER.variable("u").depends_on
('x', 'xr')
>>> [name for name, _ in element_names("A", (2, 2))]
['A[1,1]', 'A[1,2]', 'A[2,1]', 'A[2,2]']
>>> PLANT.variable("scheme").full_description()
'SDE scheme: 1 = milstein (Milstein, strong order 1), 2 = em (Euler-Maruyama, strong order 1/2)'
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable
from xml.etree import ElementTree

import numpy as np

from ..core.adaptation import DETECTOR_MODES
from ..core.options import CHOICES, ESTIMATOR, METHOD, SCHEME, THEOREM3

CONFIG_FILE = "fmu_hinf_config.json"
"""The configuration a Python-source FMU reads from its resources folder: dimensions, start values, experiment."""

DIMENSIONS: dict[str, Callable] = {
    "n": lambda s: s.n,
    "nu": lambda s: s.plant.nu,
    "nv1": lambda s: s.plant.nv1,
    "nv2": lambda s: s.plant.nv2,
    "nv3": lambda s: s.B3.shape[1],
    "nv": lambda s: s.nv,
    "n2": lambda s: 2 * s.n,
    "samples": lambda s: int(s.times.size),
    "changes": lambda s: len(s.changes),
    "adaptive": lambda s: int(s.adaptation.enabled),
}
"""The dimension names a variable's shape may use, and how a scenario fixes them (``changes``: the reference's
changes; ``adaptive``: 1 for an adapting controller, else 0)."""

SIGNAL_DIMENSIONS = {"x": "n", "xr": "n", "e": "n", "u": "nu", "v1": "nv1", "v2": "nv2", "v3": "nv3", "v": "nv"}
"""The dimension that counts a signal's components (the axis of a variable along which its unit may change)."""

FEATURES = {"changes": "with reference changes", "adaptive": "with adaptation"}
"""The dimensions a variable may require to be non-zero, and what that means for the FMU's variable list."""

SI_BASES = {"s": {"s": "1"}, "m": {"m": "1"}, "kg": {"kg": "1"}, "A": {"A": "1"}, "K": {"K": "1"},
            "mol": {"mol": "1"}, "cd": {"cd": "1"}, "rad": {"rad": "1"}, "N": {"kg": "1", "m": "1", "s": "-2"},
            "m/s": {"m": "1", "s": "-1"}, "rad/s": {"rad": "1", "s": "-1"}, "V": {"kg": "1", "m": "2", "s": "-3",
                                                                                  "A": "-1"}}
"""SI base-unit exponents of the units a model description can state exactly; any other unit a scenario
names is declared without a BaseUnit (FMI allows that: the unit is then known by name only)."""

@dataclass(frozen=True)
class Bound:
    """What a parameter's value must exceed (``strict``) or reach: a number, or the last element of another
    variable (``"t_obs"``: tN). Both variants of an FMU refuse a value outside it with the same message,
    :meth:`refusal`; the native FMUs' check is generated from it (``fmu_hinf.fmu.native``).

    Examples
    --------
    >>> Bound(0.0, strict=True, reason="must be > 0").refusal("rho", 0.0, 0.0)
    'rho = 0 rejected: must be > 0'
    """

    limit: float | str
    strict: bool
    reason: str
    """What the refusal says after ``NAME = VALUE rejected: ``; ``{limit}`` stands for the limit's value."""

    def holds(self, value: float, limit: float) -> bool:
        return value > limit if self.strict else value >= limit

    def refusal(self, name: str, value: float, limit: float) -> str:
        """The message of a refused value (numbers as C's ``%g`` writes them, which Python's ``g`` matches)."""
        return f"{name} = {value:g} rejected: {self.reason.format(limit=f'{limit:g}')}"


POSITIVE = Bound(0.0, strict=True, reason="must be > 0")
NON_NEGATIVE = Bound(0.0, strict=False, reason="must be >= 0")

CAUSALITIES = ("parameter", "input", "output")
TYPES = ("Real", "Integer", "Boolean")


@dataclass(frozen=True)
class Variable:
    """One variable of an FMU (an array variable stands for all its elements).

    Attributes
    ----------
    name : str
    shape : tuple of str
        Dimension names from :data:`DIMENSIONS`; () for a scalar.
    type : {"Real", "Integer", "Boolean"}
    causality : {"parameter", "input", "output"}
    description : str
    start : callable
        ``start(scenario)`` gives the start value (broadcast to the shape).
    variability : str, optional
        Default: ``fixed`` for parameters, ``continuous`` for Real outputs and
        inputs, ``discrete`` otherwise.
    depends_on : tuple of str
        The inputs an output depends on directly (direct feedthrough).
    option : str, optional
        The :data:`~fmu_hinf.core.options.CHOICES` entry an Integer parameter codes.
    unit : str, optional
        A unit the variable always has (``s`` for times).
    signal : str, optional
        The scenario signal whose unit the variable carries (``x``, ``u``, ``v1`` …, see
        :meth:`~fmu_hinf.core.scenario.Scenario.unit`).
    summary : bool
        An output that describes the design (reported by the master).
    requires : str, optional
        A dimension of :data:`FEATURES`: the FMU has the variable only when it is non-zero (the parameters
        of the reference's changes, the adaptation's parameters and outputs).
    bound : Bound, optional
        What a parameter's value must exceed or reach; both variants refuse others with the same message.
    """

    name: str
    shape: tuple
    type: str
    causality: str
    description: str
    start: Callable
    variability: str | None = None
    depends_on: tuple = ()
    option: str | None = None
    unit: str | None = None
    signal: str | None = None
    summary: bool = False
    requires: str | None = None
    bound: Bound | None = None

    def __post_init__(self):
        if self.requires is not None and self.requires not in FEATURES:
            raise ValueError(f"{self.name}: requires unknown feature {self.requires!r}")
        if self.type not in TYPES or self.causality not in CAUSALITIES:
            raise ValueError(f"{self.name}: type {self.type!r} or causality {self.causality!r} is not one of "
                             f"{TYPES} / {CAUSALITIES}")
        unknown = [dimension for dimension in self.shape if dimension not in DIMENSIONS]
        if unknown:
            raise ValueError(f"{self.name}: unknown dimension {unknown[0]!r}")

    @property
    def fmi_variability(self) -> str:
        if self.variability:
            return self.variability
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"

    def full_description(self) -> str:
        """The description, with the meaning of the codes of an option."""
        return f"{self.description}: {CHOICES[self.option].legend()}" if self.option else self.description

    def element_description(self, index: tuple) -> str:
        """The description of one element (``index`` 0-based, ``()`` for a scalar): which component it is."""
        if not index:
            return self.full_description()
        if len(index) == 1:
            return f"{self.full_description()} (component {index[0] + 1})"
        if len(index) == 3:
            return f"{self.full_description()} (change {index[0] + 1}, row {index[1] + 1}, column {index[2] + 1})"
        return f"{self.full_description()} (row {index[0] + 1}, column {index[1] + 1})"

    def present(self, sizes: dict) -> bool:
        """Whether an FMU of these dimensions has the variable."""
        return self.requires is None or sizes[self.requires] > 0

    def dimensions(self, sizes: dict) -> tuple[int, ...]:
        return tuple(sizes[dimension] for dimension in self.shape)

    def unit_in(self, scenario, index: tuple = ()) -> str | None:
        """The unit in a scenario of the element at ``index`` (the unit of its signal's component there), or,
        without ``index``, the unit all its elements share; None when there is none (or they differ)."""
        if self.unit or not self.signal:
            return self.unit
        component = index[self.shape.index(SIGNAL_DIMENSIONS[self.signal])] if index else None
        return scenario.unit(self.signal, component)


@dataclass(frozen=True)
class Interface:
    """One FMU's variables and what describes it.

    Attributes
    ----------
    role : str
        ``plant``, ``reference``, ``exogenous`` or ``controller``.
    model_identifier : str
    description : str
    variables : tuple of Variable
    resources : callable, optional
        ``resources(scenario)``: configuration the model reads that is not a
        variable (the disturbance signals of the ExogenousSource).
    """

    role: str
    model_identifier: str
    description: str
    variables: tuple
    resources: Callable | None = field(default=None, compare=False)

    def variable(self, name: str) -> Variable:
        for variable in self.variables:
            if variable.name == name:
                return variable
        raise KeyError(f"{self.model_identifier} has no variable {name!r}")

    def variables_for(self, sizes: dict) -> tuple:
        """The variables an FMU of these dimensions has (see :attr:`Variable.requires`)."""
        return tuple(v for v in self.variables if v.present(sizes))

    def names(self, causality: str | None = None) -> list[str]:
        return [v.name for v in self.variables if causality is None or v.causality == causality]

    @property
    def summary_outputs(self) -> tuple[str, ...]:
        """The outputs that describe the design."""
        return tuple(v.name for v in self.variables if v.summary)

    @property
    def feedthrough(self) -> bool:
        """True when some output depends directly on an input."""
        return any(v.depends_on for v in self.variables)

    def units(self, scenario) -> dict[str, str]:
        """``{variable: unit}`` for the variables whose elements share one unit in a scenario (an FMI 3.0 array
        has one unit)."""
        return {v.name: unit for v in self.variables_for(dimensions(scenario)) if (unit := v.unit_in(scenario))}

    def element_units(self, scenario) -> dict[str, str]:
        """``{element: unit}`` (``x[2]``: its component's unit) for every element that has one in a scenario."""
        sizes = dimensions(scenario)
        return {name: unit for v in self.variables_for(sizes) for name, index in element_names(v.name, v.dimensions(sizes))
                if (unit := v.unit_in(scenario, index))}

    def start_values(self, scenario) -> dict:
        """The start value of every variable the scenario's FMU has, as arrays of the variable's shape."""
        sizes = dimensions(scenario)
        values = {}
        for variable in self.variables_for(sizes):
            dtype = {"Real": float, "Integer": int, "Boolean": bool}[variable.type]
            raw = variable.start(scenario)
            if raw is None:
                raise ValueError(f"{variable.name} has no start value")
            start = np.asarray(raw, dtype=dtype)
            if variable.type == "Real" and not np.all(np.isfinite(start)):
                raise ValueError(f"the start value of {variable.name} is not finite")
            shape = variable.dimensions(sizes)
            try:
                values[variable.name] = np.broadcast_to(start, shape).copy()
            except ValueError:
                raise ValueError(f"the start value of {variable.name} has shape {start.shape}, the variable "
                                 f"{shape}") from None
        return values


def dimensions(scenario) -> dict[str, int]:
    """The sizes of every dimension name for a scenario."""
    return {name: int(size(scenario)) for name, size in DIMENSIONS.items()}


def unit_definitions(units) -> ElementTree.Element:
    """The ``UnitDefinitions`` element (FMI 2.0 and 3.0 alike) declaring each unit once."""
    definitions = ElementTree.Element("UnitDefinitions")
    for unit in sorted(set(units)):
        declared = ElementTree.SubElement(definitions, "Unit", name=unit)
        if unit in SI_BASES:
            ElementTree.SubElement(declared, "BaseUnit", **SI_BASES[unit])
    return definitions


def element_names(name: str, shape: tuple[int, ...]) -> list[tuple[str, tuple]]:
    """FMI names of an array's elements, 1-based: ``x[1]``, ``A[1,2]``; a scalar keeps its name."""
    if not shape:
        return [(name, ())]
    return [(f"{name}[{','.join(str(i + 1) for i in index)}]", index) for index in np.ndindex(*shape)]


def base_name(element: str) -> str:
    """``A[1,2]`` → ``A``."""
    return element.split("[", 1)[0]


def _zero(_scenario):
    return 0.0


def _plant_matrix(name: str, description: str) -> Variable:
    return Variable(name, ("n", {"A": "n", "B": "nu", "B1": "nv1", "A1": "n", "B2": "nv2"}[name]), "Real",
                    "parameter", description, lambda s: getattr(s.plant, name))


def _plant_model() -> tuple:
    """The plant matrices, which the plant FMU simulates and the controller designs with."""
    return (_plant_matrix("A", "drift matrix A of the plant"),
            _plant_matrix("B", "control input matrix B"),
            _plant_matrix("B1", "drift disturbance matrix B1"),
            _plant_matrix("A1", "state diffusion matrix A1 (multiplies x dW)"),
            _plant_matrix("B2", "diffusion disturbance matrix B2 (multiplies v2 dW)"))


def _observation_times(description: str) -> Variable:
    return Variable("t_obs", ("samples",), "Real", "parameter", description, lambda s: s.times, unit="s")


PLANT = Interface("plant", "StochasticPlant", "Linear Ito plant dx = (Ax + Bu + B1 v1)dt + (A1 x + B2 v2)dW", (
    *_plant_model(),
    Variable("x0", ("n",), "Real", "parameter", "initial state x(t0)", lambda s: s.plant.x0, signal="x"),
    Variable("scheme", (), "Integer", "parameter", "SDE scheme", lambda s: SCHEME.code(s.scheme), option="scheme"),
    Variable("u", ("nu",), "Real", "input", "control u, held over the coming step", _zero, signal="u"),
    Variable("v1", ("nv1",), "Real", "input", "drift disturbance v1, held over the coming step", _zero,
             signal="v1"),
    Variable("v2", ("nv2",), "Real", "input", "diffusion disturbance v2, held over the coming step", _zero,
             signal="v2"),
    Variable("dW", (), "Real", "input", "Brownian increment W(t+h) - W(t) over the coming step, N(0, h)", _zero),
    Variable("x", ("n",), "Real", "output", "plant state x", lambda s: s.plant.x0, signal="x"),
))

REFERENCE = Interface("reference", "ReferenceTrajectory",
                      "Reference dxr/dt = Ar xr + B3 v3 with optional replay of the observed samples", (
    Variable("Ar", ("n", "n"), "Real", "parameter", "true reference matrix Ar (unknown to the controller)",
             lambda s: s.Ar_true),
    Variable("B3", ("n", "nv3"), "Real", "parameter", "reference disturbance matrix B3", lambda s: s.B3),
    Variable("xr0", ("n",), "Real", "parameter", "initial reference state xr(t0)", lambda s: s.xr0, signal="xr"),
    Variable("replay", (), "Boolean", "parameter", "replay the observed samples up to tN (linear between sample "
                                                   "times), then follow Ar", lambda s: s.replay),
    _observation_times("observation times t0 ... tN (replay only)"),
    Variable("Xr_obs", ("n", "samples"), "Real", "parameter", "observed reference samples, one column per "
                                                             "observation time (replay only)", lambda s: s.Xr,
             signal="xr"),
    Variable("change_times", ("changes",), "Real", "parameter", "times of the reference's changes (increasing, "
                                                                 "after tN)", lambda s: [c.time for c in s.changes],
             unit="s", requires="changes"),
    Variable("Ar_changes", ("changes", "n", "n"), "Real", "parameter", "reference matrix Ar from each change on",
             lambda s: [c.Ar for c in s.changes], requires="changes"),
    Variable("B3_changes", ("changes", "n", "nv3"), "Real", "parameter", "reference disturbance matrix B3 from each "
                                                                         "change on",
             lambda s: [B3 for _, _, B3 in s.reference_segments[1:]], requires="changes"),
    Variable("reset_changes", ("changes",), "Boolean", "parameter", "whether the reference jumps to xr_changes at "
                                                                    "the change", lambda s: [c.xr is not None
                                                                                            for c in s.changes],
             requires="changes"),
    Variable("xr_changes", ("changes", "n"), "Real", "parameter", "the state the reference jumps to at a change "
                                                                 "(reset_changes)",
             lambda s: [np.zeros(s.n) if c.xr is None else c.xr for c in s.changes], signal="xr", requires="changes"),
    Variable("v3", ("nv3",), "Real", "input", "reference disturbance v3, held over the coming step", _zero,
             signal="v3"),
    Variable("xr", ("n",), "Real", "output", "reference state xr", lambda s: s.xr0, signal="xr"),
))


def _signal_specs(scenario) -> dict:
    from ..core.signals import signal_to_spec
    return {"disturbances": {name: signal_to_spec(signal) for name, signal in scenario.disturbances.items()}}


SOURCE = Interface("exogenous", "ExogenousSource", "Brownian increments and disturbances from the fmu-hinf generator", (
    Variable("seed", (), "Integer", "parameter", "seed of the run's SeedSequence", lambda s: s.seed,
             bound=NON_NEGATIVE),
    Variable("path", (), "Integer", "parameter", "path index: which Brownian stream of the seed", lambda s: 0,
             bound=NON_NEGATIVE),
    Variable("antithetic", (), "Boolean", "parameter", "odd paths use the negated increments of the even path "
                                                       "before them", lambda s: False),
    Variable("h", (), "Real", "parameter", "nominal communication step; the last step before an event is "
                                           "shortened to land on it", lambda s: s.h, unit="s",
             bound=Bound(0.0, strict=True, reason="the communication step must be > 0")),
    _observation_times("observation times t0 ... tN (events of the grid)"),
    Variable("T1", (), "Real", "parameter", "switch to stage 3 (an event of the grid)", lambda s: s.T1, unit="s"),
    Variable("Tf", (), "Real", "parameter", "final time (an event of the grid)", lambda s: s.Tf, unit="s"),
    Variable("dW", (), "Real", "output", "Brownian increment over the step that starts now, N(0, step)", _zero),
    Variable("v1", ("nv1",), "Real", "output", "drift disturbance v1 (zero for the worst case: the controller's "
                                               "v_worst)", _zero, signal="v1"),
    Variable("v2", ("nv2",), "Real", "output", "diffusion disturbance v2", _zero, signal="v2"),
    Variable("v3", ("nv3",), "Real", "output", "reference disturbance v3", _zero, signal="v3"),
), resources=_signal_specs)

_FEEDTHROUGH = ("x", "xr")


_ADAPTATION_PARAMETERS = (
    ("false_alarm", "false_alarm", "Real", "probability that one test window raises an alarm while the model is "
                                           "right", None),
    ("detection_window", "window", "Integer", "residuals per test of the change detector", None),
    ("calibration", "calibration", "Integer", "residuals after each design that calibrate the detector (> n + 1)",
     None),
    ("relearn_samples", "samples", "Integer", "fresh samples of xr an alarm collects before re-designing", None),
    ("min_rank", "min_rank", "Integer", "smallest rank of the fresh samples a re-design accepts", None),
    ("sample_period", "period", "Real", "sampling period of xr after tN (a multiple of the step)", "s"),
    ("blend", "blend", "Real", "seconds over which a re-designed gain takes over from the old one", "s"),
    ("redesign", "redesign", "Boolean", "re-learn and re-design on an alarm (false: only count the alarms)", None))

ADAPTATION_FIELDS = {name: field for name, field, *_ in _ADAPTATION_PARAMETERS}
"""An adapting controller's parameter → the :class:`~fmu_hinf.core.adaptation.AdaptationOptions` field it
carries."""


def _adaptation_parameters() -> tuple:
    """The adaptation options (``[adaptation]``) as parameters of an adapting controller."""
    option = lambda name: (lambda s: getattr(s.adapting, name))  # noqa: E731
    return tuple(Variable(name, (), kind, "parameter", description, option(field), requires="adaptive", unit=unit)
                 for name, field, kind, description, unit in _ADAPTATION_PARAMETERS)


def _adaptation_outputs() -> tuple:
    """What an adapting controller reports (they change when the inputs complete a sample time, as u does)."""
    return tuple(Variable(name, (), kind, "output", description, start, depends_on=_FEEDTHROUGH, requires="adaptive",
                          unit=unit) for name, kind, description, start, unit in (
        ("alarm_count", "Integer", "alarms raised by the change detector so far", lambda s: 0, None),
        ("redesign_count", "Integer", "re-designs whose certificates passed and whose gains took over", lambda s: 0,
         None),
        ("refused_count", "Integer", "re-designs refused (rank, infeasible rho or a failed certificate): the last "
                                     "certified gains stay", lambda s: 0, None),
        ("design_time", "Real", "when the gains in force were designed (tN, or the last re-design; -1 before tN)",
         lambda s: -1.0, "s"),
        ("window_start", "Real", "time of the first sample of the window the gains in force were learnt from (-1 "
                                 "before tN)", lambda s: -1.0, "s"),
        ("window_samples", "Integer", "samples in that window", lambda s: 0, None),
        ("detector_mode", "Integer", "change detector: " + ", ".join(f"{code} = {mode}" for code, mode in
                                                                   DETECTOR_MODES.items()), lambda s: 0, None),
        ("detector_statistic", "Real", "the last window's test statistic (alarm above the threshold)", _zero, None)))

CONTROLLER = Interface("controller", "HybridHinfController",
                       "Hybrid partially data-driven H-infinity tracking controller (Theorems 1-3)", (
    *_plant_model(),
    Variable("B3", ("n", "nv3"), "Real", "parameter", "reference disturbance matrix B3", lambda s: s.B3),
    Variable("Q", ("n", "n"), "Real", "parameter", "tracking-error weight Q >= 0", lambda s: s.Q),
    Variable("R", ("nu", "nu"), "Real", "parameter", "control weight R > 0", lambda s: s.R),
    Variable("rho", (), "Real", "parameter", "attenuation level rho > 0", lambda s: s.rho, bound=POSITIVE),
    Variable("T1", (), "Real", "parameter", "switch from state feedback (stage 2) to error feedback (stage 3); "
                                            "tunable, so a master can fork a run at T1", lambda s: s.T1,
             variability="tunable", unit="s",
             # stage 2 would be skipped without a word
             bound=Bound("t_obs", strict=True, reason="the switch to stage 3 must come after tN = {limit}, the last "
                                                      "observation time")),
    _observation_times("observation times t0 ... tN; the last is tN"),
    Variable("method", (), "Integer", "parameter", "synthesis route", lambda s: METHOD.code(s.design.method),
             option="method"),
    Variable("estimator", (), "Integer", "parameter", "Theorem 1 estimator",
             lambda s: ESTIMATOR.code(s.design.estimator), option="estimator"),
    Variable("theorem3", (), "Integer", "parameter", "Theorem 3 design", lambda s: THEOREM3.code(s.design.theorem3),
             option="theorem3"),
    Variable("discount", (), "Real", "parameter", "discount alpha >= 0 (for a non-Hurwitz Ar_hat)",
             lambda s: s.design.discount, bound=NON_NEGATIVE),
    Variable("margin", (), "Real", "parameter", "design margin: H(P) = -margin * norm(Q) * I",
             lambda s: s.design.margin, bound=NON_NEGATIVE),
    Variable("use_given_gains", (), "Boolean", "parameter", "skip the synthesis at tN and use K2_given, K3_given "
                                                            "(hosts without a solver)", lambda s: False),
    Variable("K2_given", ("nu", "n2"), "Real", "parameter", "precomputed stage-2 gain (use_given_gains)", _zero),
    Variable("K3_given", ("nu", "n"), "Real", "parameter", "precomputed stage-3 gain (use_given_gains)", _zero),
    Variable("P2_given", ("n2", "n2"), "Real", "parameter", "precomputed P2 for v_worst (use_given_gains; zero: "
                                                            "no v_worst)", _zero),
    Variable("P3_given", ("n2", "n2"), "Real", "parameter", "precomputed P3 for v_worst (use_given_gains)", _zero),
    *_adaptation_parameters(),
    Variable("x", ("n",), "Real", "input", "measured plant state x", lambda s: s.plant.x0, signal="x"),
    Variable("xr", ("n",), "Real", "input", "measured reference state xr", lambda s: s.xr0, signal="xr"),
    Variable("u", ("nu",), "Real", "output", "control u for the coming step", _zero, depends_on=_FEEDTHROUGH,
             signal="u"),
    Variable("v_worst", ("nv",), "Real", "output", "worst-case disturbance v* = [v1; v2; v3] for the coming step "
                                                   "(zero in stage 1 and for an adapting controller)", _zero,
             depends_on=_FEEDTHROUGH, signal="v"),
    # the rest change when the inputs complete a communication point (the samples at tN, the design), so they
    # depend on the inputs as u does
    Variable("stage", (), "Integer", "output", "stage: 1 = observe (u = 0), 2 = state feedback, 3 = error feedback",
             lambda s: 1, depends_on=_FEEDTHROUGH),
    Variable("samples_recorded", (), "Integer", "output", "reference samples recorded so far", lambda s: 0,
             depends_on=_FEEDTHROUGH),
    Variable("Ar_hat", ("n", "n"), "Real", "output", "Theorem 1 estimate of Ar (zero before tN)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("K2", ("nu", "n2"), "Real", "output", "stage-2 gain: u = K2 [x; xr] (zero before tN)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("K3", ("nu", "n"), "Real", "output", "stage-3 gain: u = K3 (x - xr) (zero before tN)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("cert2_max_eig", (), "Real", "output", "largest eigenvalue of H1(P2) (must be <= 0)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("cert3_max_eig", (), "Real", "output", "largest eigenvalue of H2(P3) (must be <= 0)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("cert2_min_eig_M", (), "Real", "output", "smallest eigenvalue of rho^2 I - B2'P2B2 (must be > 0)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("cert3_min_eig_M", (), "Real", "output", "smallest eigenvalue of rho^2 I - B2'P3B2 (must be > 0)", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    Variable("rho_K3", (), "Real", "output", "smallest rho the stage-3 gain attains", _zero,
             depends_on=_FEEDTHROUGH, summary=True),
    *_adaptation_outputs(),
))

INTERFACES = {interface.role: interface for interface in (PLANT, REFERENCE, SOURCE, CONTROLLER)}
"""The four FMUs by role."""


@dataclass(frozen=True)
class BuiltFmus:
    """A set of the four FMUs of one scenario, by role (``plant``, ``reference``, ``exogenous``, ``controller``).

    Attributes
    ----------
    scenario : str
        The scenario's name.
    folder : Path
    paths : dict
        Role → path of the ``.fmu``.
    variant : str
        ``python`` (Python-source FMUs with the status shim), ``python-plain``, ``native-fmi2`` or ``native-fmi3``.
    platforms : tuple
        The binaries folders every FMU carries (``linux64``, ``win64`` …; empty: not recorded).
    missing_platforms : dict
        Native FMUs: folder → why the build left that platform out (the toolchain cannot build it).
    """

    scenario: str
    folder: Path
    paths: dict
    variant: str = "python"
    platforms: tuple = ()
    missing_platforms: dict = field(default_factory=dict)

    @property
    def fmi_version(self) -> int:
        return 3 if self.variant == "native-fmi3" else 2

    def __getitem__(self, role: str) -> Path:
        return self.paths[role]
