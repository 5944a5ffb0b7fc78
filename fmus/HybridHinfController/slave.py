"""HybridHinfController: records xr in stage 1, estimates Âr and designs K2, K3 at tN, switches at T1."""

import numpy as np

# imported here, not when first needed: a second instance of this FMU shares this module, and the
# first instance's extraction folder (where it was found) may be gone by then
import fmu_hinf.synthesis.lmi  # noqa: F401  (the LMI route; cvxpy itself is imported only when it runs)
from fmu_hinf.core.adaptation import AdaptationOptions
from fmu_hinf.core.errors import InputError
from fmu_hinf.core.messages import GIVEN_GAINS_ADAPTING, REJECTED
from fmu_hinf.core.options import ESTIMATOR, METHOD, THEOREM3, DesignOptions
from fmu_hinf.core.systems import Plant
from fmu_hinf.dynamics.adaptation import Adaptation
from fmu_hinf.dynamics.controller import ControllerMemory, Gains, HybridController
from fmu_hinf.fmu.interface import ADAPTATION_FIELDS, CONTROLLER
from fmu_hinf.fmu.slave import GuardedSlave, Rejected


class HybridHinfController(GuardedSlave):
    """The self-contained hybrid H-infinity tracking controller.

    Its outputs answer a complete set of inputs. Read at a communication point
    t after every input has been given at t, they are u(t) from x(t), xr(t)
    (a Gauss–Seidel master: set, then read); read before that, they are the
    answer at the previous point (a Jacobi master, or one that transfers its
    connections in any other order) — a one-step delay, never a mix of new
    and old inputs, never a stale sample. ``do_step`` at t answers at t with
    the inputs it holds, so no sample time is skipped.
    """

    INTERFACE = CONTROLLER

    def __init__(self, **kwargs):
        self.controller = None
        super().__init__(**kwargs)
        self.given_at = {}
        self.evaluated = None

    def check_value(self, variable, index, value):
        if variable.requires == "adaptive":
            try:
                self.adaptation_options({**self.values, variable.name: value})
            except InputError as error:
                raise Rejected(REJECTED % (variable.name, value, error)) from None

    def after_set(self, variable, index):
        if variable.causality == "input":
            self.given_at[f"{variable.name}{list(index)}"] = self.time
        elif variable.variability == "tunable" and self.controller is not None:
            self.configure()  # keeps the controller's memory
            self.evaluated = None

    def inputs_complete(self) -> bool:
        """Has every input element been given at the current communication point?"""
        size = self.values["x"].size
        return len(self.given_at) == 2 * size and all(time == self.time for time in self.given_at.values())

    def configure(self):
        v = self.values
        plant = Plant(A=v["A"], B=v["B"], B1=v["B1"], A1=v["A1"], B2=v["B2"], x0=np.zeros(v["A"].shape[0]))
        options = DesignOptions(estimator=ESTIMATOR.value(int(v["estimator"])), method=METHOD.value(int(v["method"])),
                                theorem3=THEOREM3.value(int(v["theorem3"])), discount=float(v["discount"]),
                                margin=float(v["margin"]))
        gains = None
        if bool(v["use_given_gains"]):
            given_P = np.any(v["P2_given"])
            gains = Gains(v["K2_given"].copy(), v["K3_given"].copy(), v["P2_given"].copy() if given_P else None,
                          v["P3_given"].copy() if given_P else None)
        memory = self.controller.memory if self.controller is not None else ControllerMemory()
        adaptation = self.controller.adaptation if self.controller is not None else None
        adapting = self.adaptation_options()
        self.controller = HybridController(plant, v["B3"], v["Q"], v["R"], float(v["rho"]), v["t_obs"].copy(),
                                           float(v["T1"]), options, gains,
                                           worst_case=adapting is None and (gains is None or gains.P2 is not None),
                                           adaptation=adapting)
        self.controller.memory = memory
        if adaptation is not None:
            adaptation.controller = self.controller
        self.controller.adaptation = adaptation

    def adaptation_options(self, values=None):
        """The adaptation options of an adapting controller's FMU (None for one that does not adapt), from its
        parameters (or from ``values``)."""
        v = self.values if values is None else values
        if "false_alarm" not in v:
            return None
        if bool(v["use_given_gains"]):
            raise Rejected(GIVEN_GAINS_ADAPTING)
        times = v["t_obs"]
        options = AdaptationOptions(enabled=True, **{field: np.asarray(v[name]).item()
                                                     for name, field in ADAPTATION_FIELDS.items()})
        return options.resolved(v["A"].shape[0], times.size, float(times[-1] - times[-2]), None)

    def exit_initialization_mode(self):
        self.controller = None  # a fresh memory: configure keeps the memory of an existing controller
        super().exit_initialization_mode()

    def start(self):
        self.evaluated = None

    def before_output(self, name):
        if self.controller is not None and self.inputs_complete():
            self.evaluate(self.time)

    def evaluate(self, t: float):
        """The answer at t to the inputs held (cached per time and inputs)."""
        v = self.values
        key = (t, v["x"].tobytes(), v["xr"].tobytes())
        if self.evaluated == key:
            return
        controller = self.controller
        self.assign("u", controller.control(t, v["x"], v["xr"]))
        self.assign("v_worst", controller.disturbance(v["x"], v["xr"]) if controller.worst_case else 0.0)
        memory = controller.memory
        self.assign("stage", memory.stage)
        self.assign("samples_recorded", len(memory.sample_times))
        adaptation = controller.adaptation
        in_force = {name: getattr(memory, name) for name in ("Ar_hat", "K2", "K3")}
        summary = memory.design_summary
        if adaptation is not None:
            in_force = {name: getattr(adaptation, name)[0] for name in in_force}
            summary = adaptation.summaries[0]
            for name, value in (("alarm_count", adaptation.alarms), ("redesign_count", adaptation.redesigns),
                                ("refused_count", adaptation.refusals), ("design_time", adaptation.design_time),
                                ("window_start", adaptation.window_start),
                                ("window_samples", adaptation.window_samples), ("detector_mode", adaptation.mode),
                                ("detector_statistic", adaptation.statistic)):
                self.assign(name, value[0])
        for name, value in in_force.items():
            if value is not None:
                self.assign(name, value)
        for name in CONTROLLER.summary_outputs:
            if name in summary:
                self.assign(name, summary[name])
        self.evaluated = key

    def step(self, t, h):
        self.evaluate(t)

    def hidden_state(self):
        key = self.evaluated
        adaptation = self.controller.adaptation
        return {"memory": self.controller.memory.to_json(), "given_at": self.given_at,
                "evaluated": None if key is None else [key[0], key[1].hex(), key[2].hex()],
                "adaptation": None if adaptation is None else adaptation.to_json()}

    def restore_hidden(self, hidden):
        controller = self.controller
        controller.memory = ControllerMemory.from_json(hidden["memory"])
        controller.adaptation = None
        if hidden["adaptation"] is not None:
            previous = hidden["adaptation"]["previous"]
            controller.adaptation = Adaptation(controller, controller.adaptation_options,
                                               hidden["adaptation"]["previous_time"], np.array(previous, dtype=float))
            controller.adaptation.restore(hidden["adaptation"])
        self.given_at = dict(hidden["given_at"])
        key = hidden["evaluated"]
        self.evaluated = None if key is None else (key[0], bytes.fromhex(key[1]), bytes.fromhex(key[2]))
