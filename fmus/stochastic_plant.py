"""StochasticPlant: dx = (A x + B u + B1 v1) dt + (A1 x + B2 v2) dW, stepped by Milstein or Euler–Maruyama."""

from fmu_hinf.sde import plant_step
from fmu_hinf.slave import GuardedSlave, Rejected, Variable
from fmu_hinf.systems import Plant

SCHEMES = {1: "milstein", 2: "em"}


class StochasticPlant(GuardedSlave):
    """The linear Itô plant; the increment dW over the coming step is an input."""

    MODEL_NAME = "StochasticPlant"
    VARIABLES = (
        Variable("A", ("n", "n"), "Real", "parameter", "drift matrix A of the plant"),
        Variable("B", ("n", "nu"), "Real", "parameter", "control input matrix B"),
        Variable("B1", ("n", "nv1"), "Real", "parameter", "drift disturbance matrix B1"),
        Variable("A1", ("n", "n"), "Real", "parameter", "state diffusion matrix A1 (multiplies x dW)"),
        Variable("B2", ("n", "nv2"), "Real", "parameter", "diffusion disturbance matrix B2 (multiplies v2 dW)"),
        Variable("x0", ("n",), "Real", "parameter", "initial state x(t0)"),
        Variable("scheme", (), "Integer", "parameter", "SDE scheme: 1 = Milstein (strong order 1), "
                                                       "2 = Euler-Maruyama (strong order 1/2)"),
        Variable("u", ("nu",), "Real", "input", "control u, held over the coming step"),
        Variable("v1", ("nv1",), "Real", "input", "drift disturbance v1, held over the coming step"),
        Variable("v2", ("nv2",), "Real", "input", "diffusion disturbance v2, held over the coming step"),
        Variable("dW", (), "Real", "input", "Brownian increment W(t+h) - W(t) over the coming step, N(0, h)"),
        Variable("x", ("n",), "Real", "output", "plant state x"),
    )

    def check_value(self, variable, index, value):
        if variable.name == "scheme" and value not in SCHEMES:
            raise Rejected(f"scheme = {value} rejected: choose 1 (Milstein) or 2 (Euler-Maruyama)")

    def configure(self):
        v = self.values
        self.plant = Plant(A=v["A"], B=v["B"], B1=v["B1"], A1=v["A1"], B2=v["B2"], x0=v["x0"])

    def exit_initialization_mode(self):
        def initialize():
            self.configure()
            self.assign("x", self.values["x0"])
        self._guard("fmi2ExitInitializationMode", initialize)

    def step(self, t, h):
        v = self.values
        self.assign("x", plant_step(self.plant, v["x"], v["u"], v["v1"], v["v2"], float(v["dW"]), h,
                            SCHEMES[int(v["scheme"])]))
