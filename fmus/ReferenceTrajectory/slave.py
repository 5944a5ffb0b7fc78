"""ReferenceTrajectory: dxr/dt = Ar xr + B3 v3, stepped exactly; optionally replays the observed samples and
switches to new dynamics (and states) at the scenario's change times."""

import numpy as np

from fmu_hinf.dynamics.sde import ReferenceSchedule
from fmu_hinf.fmu.interface import REFERENCE
from fmu_hinf.fmu.slave import GuardedSlave, Rejected


class ReferenceTrajectory(GuardedSlave):
    """The reference the plant must track; its matrix Ar is unknown to the controller."""

    INTERFACE = REFERENCE

    def configure(self):
        v = self.values
        times, Ar, B3, resets = [], [v["Ar"].copy()], [v["B3"].copy()], []
        if "change_times" in v:  # the FMU of a scenario whose reference changes
            times = v["change_times"].copy()
            if np.any(np.diff(times) <= 0) or (times.size and times[0] <= v["t_obs"][-1]):
                raise Rejected(f"change_times = {times.tolist()} rejected: the changes must come after tN = "
                               f"{v['t_obs'][-1]:g}, in increasing order")
            Ar += list(v["Ar_changes"].copy())
            B3 += list(v["B3_changes"].copy())
            resets = [state.copy() if reset else None for reset, state in zip(v["reset_changes"], v["xr_changes"])]
        self.schedule = ReferenceSchedule(times, Ar, B3, resets)
        self.observation = (v["t_obs"].copy(), v["Xr_obs"].copy()) if bool(v["replay"]) else None

    def start(self):
        self.assign("xr", self.values["xr0"])

    def step(self, t, h):
        v = self.values
        self.assign("xr", self.schedule.next(v["xr"], v["v3"], t, h, self.observation))
