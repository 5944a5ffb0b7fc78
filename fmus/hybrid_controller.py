"""HybridHinfController: records xr in stage 1, estimates Âr and designs K2, K3 at tN, switches at T1."""

import numpy as np

# imported here, not when first needed: a second instance of this FMU shares this module, and the
# first instance's extraction folder (where it was found) may be gone by then
import fmu_hinf.lmi  # noqa: F401  (the LMI route; cvxpy itself is imported only when it runs)
from fmu_hinf.control import Gains, HybridController, ControllerMemory
from fmu_hinf.scenario import DesignOptions
from fmu_hinf.slave import GuardedSlave, Rejected, Variable
from fmu_hinf.systems import Plant

METHODS = {1: "riccati", 2: "lmi"}
ESTIMATORS = {1: "difference", 2: "logm"}
OBJECTIVES = {1: "min-norm", 2: "effort"}
FEEDTHROUGH = ("x", "xr")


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

    MODEL_NAME = "HybridHinfController"
    VARIABLES = (
        Variable("A", ("n", "n"), "Real", "parameter", "plant model: drift matrix A"),
        Variable("B", ("n", "nu"), "Real", "parameter", "plant model: control input matrix B"),
        Variable("B1", ("n", "nv1"), "Real", "parameter", "plant model: drift disturbance matrix B1"),
        Variable("A1", ("n", "n"), "Real", "parameter", "plant model: state diffusion matrix A1"),
        Variable("B2", ("n", "nv2"), "Real", "parameter", "plant model: diffusion disturbance matrix B2"),
        Variable("B3", ("n", "nv3"), "Real", "parameter", "reference disturbance matrix B3"),
        Variable("Q", ("n", "n"), "Real", "parameter", "tracking-error weight Q >= 0"),
        Variable("R", ("nu", "nu"), "Real", "parameter", "control weight R > 0"),
        Variable("rho", (), "Real", "parameter", "attenuation level rho > 0"),
        Variable("T1", (), "Real", "parameter", "switch from state feedback (stage 2) to error feedback (stage 3); "
                                                "tunable, so a master can fork a run at T1", variability="tunable"),
        Variable("t_obs", ("samples",), "Real", "parameter", "observation times t0 ... tN; the last is tN"),
        Variable("method", (), "Integer", "parameter", "synthesis route: 1 = Riccati (no SDP solver), 2 = LMI "
                                                        "(needs cvxpy)"),
        Variable("estimator", (), "Integer", "parameter", "Theorem 1 estimator: 1 = forward difference, 2 = logm"),
        Variable("theorem3", (), "Integer", "parameter", "Theorem 3 design: 1 = smallest-norm K3 at rho, "
                                                          "2 = effort-weighted, rho minimised"),
        Variable("discount", (), "Real", "parameter", "discount alpha >= 0 (for a non-Hurwitz Ar_hat)"),
        Variable("margin", (), "Real", "parameter", "design margin: H(P) = -margin * norm(Q) * I"),
        Variable("use_given_gains", (), "Boolean", "parameter", "skip the synthesis at tN and use K2_given, "
                                                                 "K3_given (hosts without a solver)"),
        Variable("K2_given", ("nu", "n2"), "Real", "parameter", "precomputed stage-2 gain (use_given_gains)"),
        Variable("K3_given", ("nu", "n"), "Real", "parameter", "precomputed stage-3 gain (use_given_gains)"),
        Variable("P2_given", ("n2", "n2"), "Real", "parameter", "precomputed P2 for v_worst (use_given_gains; "
                                                                 "zero: no v_worst)"),
        Variable("P3_given", ("n2", "n2"), "Real", "parameter", "precomputed P3 for v_worst (use_given_gains)"),
        Variable("x", ("n",), "Real", "input", "measured plant state x"),
        Variable("xr", ("n",), "Real", "input", "measured reference state xr"),
        Variable("u", ("nu",), "Real", "output", "control u for the coming step", depends_on=FEEDTHROUGH),
        Variable("v_worst", ("nv",), "Real", "output", "worst-case disturbance v* = [v1; v2; v3] for the coming "
                                                        "step (zero in stage 1)", depends_on=FEEDTHROUGH),
        Variable("stage", (), "Integer", "output", "stage: 1 = observe (u = 0), 2 = state feedback, "
                                                   "3 = error feedback"),
        Variable("samples_recorded", (), "Integer", "output", "reference samples recorded so far"),
        Variable("Ar_hat", ("n", "n"), "Real", "output", "Theorem 1 estimate of Ar (zero before tN)"),
        Variable("K2", ("nu", "n2"), "Real", "output", "stage-2 gain: u = K2 [x; xr] (zero before tN)"),
        Variable("K3", ("nu", "n"), "Real", "output", "stage-3 gain: u = K3 (x - xr) (zero before tN)"),
        Variable("cert2_max_eig", (), "Real", "output", "largest eigenvalue of H1(P2) (must be <= 0)"),
        Variable("cert3_max_eig", (), "Real", "output", "largest eigenvalue of H2(P3) (must be <= 0)"),
        Variable("cert2_min_eig_M", (), "Real", "output", "smallest eigenvalue of rho^2 I - B2'P2B2 (must be > 0)"),
        Variable("cert3_min_eig_M", (), "Real", "output", "smallest eigenvalue of rho^2 I - B2'P3B2 (must be > 0)"),
        Variable("rho_K3", (), "Real", "output", "smallest rho the stage-3 gain attains"),
    )

    def __init__(self, **kwargs):
        self.controller = None
        super().__init__(**kwargs)
        self.given_at = {}
        self.evaluated = None

    def check_value(self, variable, index, value):
        choices = {"method": METHODS, "estimator": ESTIMATORS, "theorem3": OBJECTIVES}.get(variable.name)
        if choices is not None and value not in choices:
            raise Rejected(f"{variable.name} = {value} rejected: choose one of "
                           + ", ".join(f"{key} ({name})" for key, name in choices.items()))
        if variable.name == "rho" and not value > 0:
            raise Rejected(f"rho = {value} rejected: must be > 0")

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
        options = DesignOptions(estimator=ESTIMATORS[int(v["estimator"])], method=METHODS[int(v["method"])],
                                theorem3=OBJECTIVES[int(v["theorem3"])], discount=float(v["discount"]),
                                margin=float(v["margin"]))
        gains = None
        if bool(v["use_given_gains"]):
            given_P = np.any(v["P2_given"])
            gains = Gains(v["K2_given"].copy(), v["K3_given"].copy(), v["P2_given"].copy() if given_P else None,
                          v["P3_given"].copy() if given_P else None)
        memory = self.controller.memory if self.controller is not None else ControllerMemory()
        self.controller = HybridController(plant, v["B3"], v["Q"], v["R"], float(v["rho"]), v["t_obs"].copy(),
                                           float(v["T1"]), options, gains,
                                           worst_case=gains is None or gains.P2 is not None)
        self.controller.memory = memory

    def exit_initialization_mode(self):
        def initialize():
            self.controller = None
            self.configure()
            self.evaluated = None
        self._guard("fmi2ExitInitializationMode", initialize)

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
        for name in ("Ar_hat", "K2", "K3"):
            if getattr(memory, name) is not None:
                self.assign(name, getattr(memory, name))
        for name in ("cert2_max_eig", "cert3_max_eig", "cert2_min_eig_M", "cert3_min_eig_M", "rho_K3"):
            if name in memory.design_summary:
                self.assign(name, memory.design_summary[name])
        self.evaluated = key

    def step(self, t, h):
        self.evaluate(t)

    def hidden_state(self):
        key = self.evaluated
        return {"memory": self.controller.memory.to_json(), "given_at": self.given_at,
                "evaluated": None if key is None else [key[0], key[1].hex(), key[2].hex()]}

    def restore_hidden(self, hidden):
        self.controller.memory = ControllerMemory.from_json(hidden["memory"])
        self.given_at = dict(hidden["given_at"])
        key = hidden["evaluated"]
        self.evaluated = None if key is None else (key[0], bytes.fromhex(key[1]), bytes.fromhex(key[2]))
