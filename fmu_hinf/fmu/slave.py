"""The base of every fmu-hinf Python-source FMU slave: a guarded pythonfmu ``Fmi2Slave``.

The slave classes in ``fmus/`` derive from :class:`GuardedSlave`, which

* registers the slave's variables from its :class:`~fmu_hinf.fmu.interface.Interface`,
  with FMI array names ``x[1]``, ``A[1,2]``, descriptions, and start values taken
  from the configuration the build writes into the FMU's resources (every
  variable must have one there);
* refuses a value outside an option's codes;
* catches every exception at every entry point pythonfmu calls, logs the
  traceback through the FMI logger with the status it means, and returns
  normally — a rejected value (a NaN input, a bad parameter) is logged with
  ``fmi2Discard`` or ``fmi2Error`` and not stored; the FMU binary (see
  ``fmi_shim.c``) turns what was logged into the status of the call;
* saves hidden state (arrays, random generators, sample buffers, gains) in the
  FMU state next to the registered variables;
* writes ``ModelStructure/Outputs`` with the true input dependencies.
"""

from __future__ import annotations

import json
import math
import traceback
import warnings
from pathlib import Path

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from ..core.errors import FmuHinfError
from ..core.grid import same_time
from ..core.messages import FIXED_SET, NOT_A_CODE, NOT_A_VALUE, NOT_FINITE_OUTPUT, OUTPUT_SET
from ..core.options import CHOICES
from ..core.validation import LARGEST
from .interface import CONFIG_FILE, Interface, Variable, base_name, element_names, unit_definitions

__all__ = ["Fmi2Status", "GuardedSlave", "Rejected"]

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
PHASE_TEXT = {"instantiated": "instantiated", "initialization": "in initialization mode", "stepping": "stepping",
              "terminated": "terminated"}


class Rejected(FmuHinfError):
    """A value or a call the slave refuses; logged with ``status``, the call goes on."""

    def __init__(self, message: str, status: Fmi2Status = Fmi2Status.error):
        super().__init__(message)
        self.status = status


class GuardedSlave(Fmi2Slave):
    """Base class: configuration, variable table, guarded entry points, hidden state."""

    INTERFACE: Interface

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = self.INTERFACE.model_identifier
        config_path = Path(self.resources or ".") / CONFIG_FILE
        self.config = json.loads(config_path.read_text(encoding="utf-8"))
        self.description = self.config.get("description", self.description)
        if "default_experiment" in self.config:
            experiment = self.config["default_experiment"]
            self.default_experiment = DefaultExperiment(experiment["start"], experiment["stop"], experiment["step"])
        self.time = 0.0
        self.phase = "instantiated"
        self.values: dict[str, np.ndarray] = {}
        self._fmi_index: dict[str, int] = {}
        present = self.INTERFACE.variables_for(self.config["dimensions"])
        self._table = {variable.name: variable for variable in present}
        for variable in present:
            self._register(variable)

    # -- the variable table ---------------------------------------------------------------
    def shape_of(self, variable: Variable) -> tuple[int, ...]:
        return variable.dimensions(self.config["dimensions"])

    def _register(self, variable: Variable) -> None:
        shape = self.shape_of(variable)
        dtype = float if variable.type == "Real" else int if variable.type == "Integer" else bool
        starts = self.config["start"]
        if variable.name not in starts:
            raise KeyError(f"{CONFIG_FILE} gives no start value for {variable.name}")
        self.values[variable.name] = np.array(np.broadcast_to(np.asarray(starts[variable.name], dtype=dtype), shape),
                                              dtype=dtype)
        causality = getattr(Fmi2Causality, variable.causality)
        for fmi_name, index in element_names(variable.name, shape):
            kwargs = dict(causality=causality, variability=getattr(Fmi2Variability, variable.fmi_variability),
                          description=variable.element_description(index),
                          getter=self._getter(variable.name, index, dtype),
                          setter=self._setter(variable, index, dtype, fmi_name))
            if variable.causality == "output":
                kwargs["initial"] = Fmi2Initial.exact
            self.register_variable(_TYPES[variable.type](fmi_name, **kwargs), nested=False)
            self._fmi_index[fmi_name] = len(self.vars)

    def _getter(self, name: str, index: tuple, dtype):
        def get():
            self.before_output(name)
            return dtype(self.values[name][index])
        return get

    def _setter(self, variable: Variable, index: tuple, dtype, fmi_name: str):
        """The setter of one element: ``setter.check(value)`` refuses a value (raises :class:`Rejected`) without
        setting anything; ``setter(value)`` checks, then sets."""
        def check(value):
            if variable.causality == "output":
                raise Rejected(OUTPUT_SET % (fmi_name, self.INTERFACE.model_identifier))
            if variable.fmi_variability == "fixed" and self.phase in ("stepping", "terminated"):
                raise Rejected(FIXED_SET % fmi_name)
            if self.phase == "terminated":
                raise Rejected("Set refused: the FMU is terminated; reset it first")
            if dtype is float and not (math.isfinite(value) and abs(value) <= LARGEST):
                raise Rejected(NOT_A_VALUE % (fmi_name, value, LARGEST, self.values[variable.name][index].item()),
                               Fmi2Status.discard)
            if variable.option is not None and value not in range(1, len(CHOICES[variable.option].values) + 1):
                raise Rejected(NOT_A_CODE % (fmi_name, value, CHOICES[variable.option].legend()))
            bound = variable.bound
            if bound is not None:
                limit = bound.limit if not isinstance(bound.limit, str) else float(self.values[bound.limit].flat[-1])
                if not bound.holds(value, limit):
                    raise Rejected(bound.refusal(variable.name, value, limit))
            self.check_value(variable, index, value)

        def set_(value):
            check(value)
            self.values[variable.name][index] = value
            self.after_set(variable, index)
        set_.check = check
        return set_

    def assign(self, name: str, value) -> None:
        """Write a variable's value in place (its shape and type stay those of the table)."""
        self.values[name][...] = value

    def check_value(self, variable: Variable, index: tuple, value) -> None:
        """Raise :class:`Rejected` to refuse a value (subclasses check their parameters)."""

    def after_set(self, variable: Variable, index: tuple) -> None:
        """Called after one element of a variable changed (e.g. to note when inputs were given)."""

    def before_output(self, name: str) -> None:
        """Called before an output is read (e.g. to evaluate a direct feedthrough)."""

    # -- what subclasses implement ----------------------------------------------------------
    def configure(self) -> None:
        """Build the numerical objects from the parameters (after initialization, after a restore)."""

    def start(self) -> None:
        """Set the outputs at the start time, after :meth:`configure` (leaving initialization mode)."""

    def step(self, t: float, h: float) -> None:
        """Advance from t to t + h; raise :class:`Rejected` to refuse."""
        raise NotImplementedError

    def hidden_state(self) -> dict:
        """JSON-able state that is not a registered variable."""
        return {}

    def restore_hidden(self, hidden: dict) -> None:
        """Inverse of :meth:`hidden_state`."""

    # -- logging and guarding -------------------------------------------------------------
    def report(self, message: str, status: Fmi2Status = Fmi2Status.error) -> None:
        # the FMI logger treats the message as a printf format: double every '%'
        self.log(message.replace("%", "%%"), status)

    def _guard(self, what: str, action, fallback=None):
        try:
            # a Python warning (an EstimationWarning at tN) goes through the FMI logger, not to the host's stderr
            # (reported even when the action then fails: the warning is often the reason)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    return action()
                finally:
                    for warning in caught:
                        self.report(str(warning.message), Fmi2Status.warning)
        except Rejected as rejected:
            self.report(str(rejected), rejected.status)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a logged fmi2Error
            detail = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            self.report(f"{what} failed: {exc}\n{detail}")
        return fallback

    def _require(self, call: str, phases: tuple[str, ...], when: str) -> None:
        if self.phase not in phases:
            raise Rejected(f"{call} refused: it is allowed {when}, and the FMU is {PHASE_TEXT[self.phase]}")

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        def setup():
            self._require("fmi2SetupExperiment", ("instantiated",), "after instantiation or reset only")
            self.time = float(start_time)
        self._guard("fmi2SetupExperiment", setup)

    def enter_initialization_mode(self):
        def enter():
            self._require("fmi2EnterInitializationMode", ("instantiated",), "after instantiation or reset only")
            self.phase = "initialization"
        self._guard("fmi2EnterInitializationMode", enter)

    def exit_initialization_mode(self):
        def initialize():
            self._require("fmi2ExitInitializationMode", ("initialization",), "in initialization mode only")
            self.configure()
            self.start()
            self.phase = "stepping"
        self._guard("fmi2ExitInitializationMode", initialize)

    def terminate(self):
        def end():
            self._require("fmi2Terminate", ("initialization", "stepping"), "after initialization only")
            self.phase = "terminated"
        self._guard("fmi2Terminate", end)

    def do_step(self, current_time, step_size):
        def advance():
            self._require("fmi2DoStep", ("stepping",), "after initialization only")
            if not (step_size > 0 and math.isfinite(step_size)):
                raise Rejected(f"fmi2DoStep refused: the communication step size must be > 0 and finite, got "
                               f"{step_size!r}")
            if not same_time(current_time, self.time):
                raise Rejected(f"fmi2DoStep refused: the step starts at t = {current_time!r}, but the FMU is at "
                               f"t = {self.time!r} (steps must follow each other)")
            self.step(float(current_time), float(step_size))
            self._require_finite_outputs(float(current_time) + float(step_size))
            self.time = float(current_time) + float(step_size)
            return True
        return bool(self._guard("fmi2DoStep", advance, False))

    def _require_finite_outputs(self, t: float) -> None:
        """A unit whose state overflowed says so and stops (the native FMUs say the same)."""
        for variable in self._table.values():
            if variable.causality == "output" and variable.type == "Real" and not np.all(np.isfinite(
                    self.values[variable.name])):
                raise Rejected(NOT_FINITE_OUTPUT % (variable.name, t, self.modelName))

    def _setter_loop(self, vrs, values, kind):
        # all or none, as the native FMUs: every value is checked before any is set
        checked = [self._guard(f"fmi2Set{kind}({self.vars[vr].name})",
                               lambda vr=vr, value=value: self.vars[vr].setter.check(value) or True, False)
                   for vr, value in zip(vrs, values)]
        if all(checked):
            for vr, value in zip(vrs, values):
                self._guard(f"fmi2Set{kind}({self.vars[vr].name})", lambda vr=vr, value=value: self.vars[vr].setter(value))

    def set_real(self, vrs, values):
        self._setter_loop(vrs, values, "Real")

    def set_integer(self, vrs, values):
        self._setter_loop(vrs, values, "Integer")

    def set_boolean(self, vrs, values):
        self._setter_loop(vrs, values, "Boolean")

    def get_real(self, vrs):
        return self._guard("fmi2GetReal", lambda: Fmi2Slave.get_real(self, vrs), [0.0] * len(vrs))

    def get_integer(self, vrs):
        return self._guard("fmi2GetInteger", lambda: Fmi2Slave.get_integer(self, vrs), [0] * len(vrs))

    def get_boolean(self, vrs):
        return self._guard("fmi2GetBoolean", lambda: Fmi2Slave.get_boolean(self, vrs), [False] * len(vrs))

    def _get_fmu_state(self):
        def capture():
            return {"values": {name: array.tolist() for name, array in self.values.items()},
                    "time": self.time, "phase": self.phase, "hidden": self.hidden_state()}
        return self._guard("fmi2GetFMUstate", capture, {})

    def _set_fmu_state(self, state):
        def restore():
            for name, array in state["values"].items():
                self.values[name] = np.array(array, dtype=self.values[name].dtype).reshape(self.values[name].shape)
            self.time, self.phase = state["time"], state["phase"]
            self.configure()
            self.restore_hidden(state["hidden"])
        self._guard("fmi2SetFMUstate", restore)

    # -- the model description -------------------------------------------------------------
    def to_xml(self, model_options=dict()):
        root = super().to_xml(model_options)
        names = [variable.name for variable in self.vars.values()]
        # pythonfmu writes starts with 16 significant digits, which does not round-trip a double
        # (0.15000000000000002 became "0.15"); masters that apply the start values must get ours exactly
        units = self.config.get("units", {})
        for element, variable in zip(root.findall("ModelVariables/ScalarVariable"), self.vars.values()):
            real = element.find("Real")
            if real is not None and real.get("start") is not None:
                real.set("start", repr(float(variable.getter())))
            unit = units.get(variable.name)
            if real is not None and unit:
                real.set("unit", unit)
        if units:  # FMI 2.0 orders UnitDefinitions right after the CoSimulation element
            children = list(root)
            root.insert(children.index(root.find("CoSimulation")) + 1, unit_definitions(units.values()))
        outputs = root.find("ModelStructure/Outputs")
        if outputs is not None:
            for unknown in outputs.findall("Unknown"):
                fmi_name = names[int(unknown.get("index")) - 1]
                variable = self._table[base_name(fmi_name)]
                inputs = [self._fmi_index[element] for source in variable.depends_on
                          for element, _ in element_names(source, self.shape_of(self._table[source]))]
                unknown.set("dependencies", " ".join(str(index) for index in inputs))
                if inputs:
                    unknown.set("dependenciesKind", " ".join("dependent" for _ in inputs))
        return root
