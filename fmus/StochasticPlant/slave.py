"""StochasticPlant: dx = (A x + B u + B1 v1) dt + (A1 x + B2 v2) dW, stepped by Milstein or Euler–Maruyama."""

from fmu_hinf.core.options import SCHEME
from fmu_hinf.core.systems import Plant
from fmu_hinf.dynamics.sde import plant_step
from fmu_hinf.fmu.interface import PLANT
from fmu_hinf.fmu.slave import GuardedSlave


class StochasticPlant(GuardedSlave):
    """The linear Itô plant; the increment dW over the coming step is an input."""

    INTERFACE = PLANT

    def configure(self):
        v = self.values
        self.plant = Plant(A=v["A"], B=v["B"], B1=v["B1"], A1=v["A1"], B2=v["B2"], x0=v["x0"])
        self.scheme = SCHEME.value(int(v["scheme"]))

    def start(self):
        self.assign("x", self.values["x0"])

    def step(self, t, h):
        v = self.values
        self.assign("x", plant_step(self.plant, v["x"], v["u"], v["v1"], v["v2"], float(v["dW"]), h, self.scheme))
