"""ExogenousSource: the Brownian increment dW and the disturbances v1, v2, v3 — the engine's own generator."""

import math

from fmu_hinf.core.grid import communication_grid, locate, time_tolerance
from fmu_hinf.core.messages import STEP_VARIANCE
from fmu_hinf.core.signals import SIGNALS, SignalStream, parse_signal
from fmu_hinf.core.streams import BROWNIAN, path_generator
from fmu_hinf.fmu.interface import SOURCE
from fmu_hinf.core.errors import InputError
from fmu_hinf.fmu.slave import Fmi2Status, GuardedSlave, Rejected


class ExogenousSource(GuardedSlave):
    """Noise and disturbances for masters that cannot make them.

    At each communication point t it outputs the increment ΔW over the step
    that starts at t, drawn for the step the fmu-hinf grid takes from there,
    and the disturbances held over that step. The numbers equal the engine's
    and the fmpy master's for the same seed and path (``fmu_hinf.core.streams``).
    A master that accumulates t += h arrives at 2.99999999999998 where the grid
    has 3.0; such a time is that grid point, so a square wave switching at 3.0
    switches there for every master.
    """

    INTERFACE = SOURCE

    def configure(self):
        v = self.values
        seed, path = int(v["seed"]), int(v["path"])
        self.sign = -1.0 if bool(v["antithetic"]) and path % 2 else 1.0
        source = path - path % 2 if bool(v["antithetic"]) else path
        self.generator = path_generator(seed, BROWNIAN, source)
        dimensions = self.config["dimensions"]
        self.streams = {name: SignalStream(parse_signal(name, self.config["disturbances"][name], dimensions["n" + name]),
                                           seed, path) for name in SIGNALS}
        try:
            self.grid = communication_grid(v["t_obs"], float(v["T1"]), float(v["Tf"]), float(v["h"]))
        except InputError as error:  # a grid too fine: refused as the native source refuses it
            raise Rejected(str(error)) from None

    def start(self):
        self._draw(self.time)

    def _draw(self, t: float) -> None:
        point, self.drawn_step = locate(self.grid, t, float(self.values["h"]))
        self.assign("dW", self.sign * self.generator.standard_normal() * math.sqrt(self.drawn_step))
        for name, stream in self.streams.items():
            self.assign(name, stream.value(point))

    def step(self, t, h):
        if abs(h - self.drawn_step) > time_tolerance(t + h):
            self.report(STEP_VARIANCE % (h, t, self.drawn_step), Fmi2Status.warning)
        self._draw(t + h)

    def hidden_state(self):
        return {"generator": self.generator.bit_generator.state, "drawn_step": self.drawn_step,
                "streams": {name: stream.to_json() for name, stream in self.streams.items()}}

    def restore_hidden(self, hidden):
        self.generator.bit_generator.state = hidden["generator"]
        self.drawn_step = hidden["drawn_step"]
        for name, data in hidden["streams"].items():
            self.streams[name].restore(data)
