"""ReferenceTrajectory: dxr/dt = Ar xr + B3 v3, stepped exactly; optionally replays the observed samples."""

from fmu_hinf.sde import ReferenceModel, reference_next
from fmu_hinf.slave import GuardedSlave, Variable


class ReferenceTrajectory(GuardedSlave):
    """The reference the plant must track; its matrix Ar is unknown to the controller."""

    MODEL_NAME = "ReferenceTrajectory"
    VARIABLES = (
        Variable("Ar", ("n", "n"), "Real", "parameter", "true reference matrix Ar (unknown to the controller)"),
        Variable("B3", ("n", "nv3"), "Real", "parameter", "reference disturbance matrix B3"),
        Variable("xr0", ("n",), "Real", "parameter", "initial reference state xr(t0)"),
        Variable("replay", (), "Boolean", "parameter", "replay the observed samples up to tN (linear between "
                                                       "sample times), then follow Ar"),
        Variable("t_obs", ("samples",), "Real", "parameter", "observation times t0 ... tN (replay only)"),
        Variable("Xr_obs", ("n", "samples"), "Real", "parameter", "observed reference samples, one column per "
                                                                   "observation time (replay only)"),
        Variable("v3", ("nv3",), "Real", "input", "reference disturbance v3, held over the coming step"),
        Variable("xr", ("n",), "Real", "output", "reference state xr"),
    )

    def configure(self):
        v = self.values
        self.model = ReferenceModel(v["Ar"].copy(), v["B3"].copy())
        self.observation = (v["t_obs"].copy(), v["Xr_obs"].copy()) if bool(v["replay"]) else None

    def exit_initialization_mode(self):
        def initialize():
            self.configure()
            self.assign("xr", self.values["xr0"])
        self._guard("fmi2ExitInitializationMode", initialize)

    def step(self, t, h):
        v = self.values
        self.assign("xr", reference_next(self.model, v["xr"], v["v3"], h, t + h, self.observation))
