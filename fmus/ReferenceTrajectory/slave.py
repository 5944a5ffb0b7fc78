"""ReferenceTrajectory: dxr/dt = Ar xr + B3 v3, stepped exactly; optionally replays the observed samples and
switches to new dynamics (and states) at the scenario's change times."""

from fmu_hinf.core.messages import CHANGE_ORDER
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
            times, tN = v["change_times"].copy(), float(v["t_obs"][-1])
            for index, time in enumerate(times):  # the first out of order, named as the native FMU names it
                if not time > (tN if index == 0 else times[index - 1]):
                    raise Rejected(CHANGE_ORDER % (index + 1, time, tN))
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
