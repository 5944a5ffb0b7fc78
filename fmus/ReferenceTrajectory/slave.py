"""ReferenceTrajectory: dxr/dt = Ar xr + B3 v3, stepped exactly; optionally replays the observed samples."""

from fmu_hinf.dynamics.sde import ReferenceModel, reference_next
from fmu_hinf.fmu.interface import REFERENCE
from fmu_hinf.fmu.slave import GuardedSlave


class ReferenceTrajectory(GuardedSlave):
    """The reference the plant must track; its matrix Ar is unknown to the controller."""

    INTERFACE = REFERENCE

    def configure(self):
        v = self.values
        self.model = ReferenceModel(v["Ar"].copy(), v["B3"].copy())
        self.observation = (v["t_obs"].copy(), v["Xr_obs"].copy()) if bool(v["replay"]) else None

    def start(self):
        self.assign("xr", self.values["xr0"])

    def step(self, t, h):
        v = self.values
        self.assign("xr", reference_next(self.model, v["xr"], v["v3"], h, t + h, self.observation))
