"""ExogenousSource: the Brownian increment dW and the disturbances v1, v2, v3 — the engine's own generator."""

import math

import numpy as np

from fmu_hinf.disturbances import SIGNALS, SignalStream, parse_signal
from fmu_hinf.slave import Fmi2Status, GuardedSlave, Rejected, Variable
from fmu_hinf.streams import BROWNIAN, path_generator


class ExogenousSource(GuardedSlave):
    """Noise and disturbances for masters that cannot make them.

    At each communication point t it outputs the increment ΔW over the step
    that starts at t, drawn for min(h, time to the next event) — the step the
    fmu-hinf grid takes (events: the observation times, T1, Tf) — and the
    disturbances held over that step. The numbers equal the engine's and the
    fmpy master's for the same seed and path (``fmu_hinf.streams``).
    """

    MODEL_NAME = "ExogenousSource"
    VARIABLES = (
        Variable("seed", (), "Integer", "parameter", "seed of the run's SeedSequence"),
        Variable("path", (), "Integer", "parameter", "path index: which Brownian stream of the seed"),
        Variable("antithetic", (), "Boolean", "parameter", "odd paths use the negated increments of the even "
                                                           "path before them"),
        Variable("h", (), "Real", "parameter", "nominal communication step; the last step before an event is "
                                               "shortened to land on it"),
        Variable("t_obs", ("samples",), "Real", "parameter", "observation times t0 ... tN (events of the grid)"),
        Variable("T1", (), "Real", "parameter", "switch to stage 3 (an event of the grid)"),
        Variable("Tf", (), "Real", "parameter", "final time (an event of the grid)"),
        Variable("dW", (), "Real", "output", "Brownian increment over the step that starts now, N(0, step)"),
        Variable("v1", ("nv1",), "Real", "output", "drift disturbance v1 (zero for the worst case: the "
                                                    "controller's v_worst)"),
        Variable("v2", ("nv2",), "Real", "output", "diffusion disturbance v2"),
        Variable("v3", ("nv3",), "Real", "output", "reference disturbance v3"),
    )

    def check_value(self, variable, index, value):
        if variable.name in ("seed", "path") and value < 0:
            raise Rejected(f"{variable.name} = {value} rejected: must be >= 0")
        if variable.name == "h" and not value > 0:
            raise Rejected(f"h = {value} rejected: the communication step must be > 0")

    def configure(self):
        v = self.values
        seed, path = int(v["seed"]), int(v["path"])
        self.sign = -1.0 if bool(v["antithetic"]) and path % 2 else 1.0
        source = path - path % 2 if bool(v["antithetic"]) else path
        self.generator = path_generator(seed, BROWNIAN, source)
        dimensions = self.config["dimensions"]
        self.streams = {name: SignalStream(parse_signal(name, self.config["disturbances"][name], dimensions["n" + name]),
                                           seed, path) for name in SIGNALS}
        self.events = np.unique(np.concatenate([v["t_obs"], [float(v["T1"]), float(v["Tf"])]]))

    def exit_initialization_mode(self):
        def initialize():
            self.configure()
            self._draw(self.time)
        self._guard("fmi2ExitInitializationMode", initialize)

    def grid_point(self, t: float) -> tuple[float, float]:
        """The grid point t stands for and the step the grid takes from it.

        The grid is the points a + j·h between events a < b, then b (the same
        floating-point points as ``fmu_hinf.engine.communication_grid``). A master
        that accumulates t += h arrives at 2.99999999999998 where the grid has 3.0;
        signals are evaluated at the grid point, so a square wave switching at 3.0
        switches there for every master.
        """
        h = float(self.values["h"])
        tolerance = 1e-9 * max(1.0, abs(t))
        later, earlier = self.events[self.events > t + tolerance], self.events[self.events <= t + tolerance]
        if later.size == 0:
            return t, h
        start, stop = (earlier[-1] if earlier.size else t), later[0]
        count = max(1, math.ceil((stop - start) / h - 1e-9))
        index = int(round((t - start) / h))
        point = start + h * index if index else start
        if abs(point - t) > tolerance:  # the master is not on this grid: take its time as it is
            point = t
        return point, (stop if index + 1 >= count else start + h * (index + 1)) - point

    def _draw(self, t: float) -> None:
        point, self.drawn_step = self.grid_point(t)
        self.assign("dW", self.sign * self.generator.standard_normal() * math.sqrt(self.drawn_step))
        for name, stream in self.streams.items():
            self.assign(name, stream.value(point))

    def step(self, t, h):
        if abs(h - self.drawn_step) > 1e-9 * self.drawn_step:
            self.report(f"the master stepped h = {h!r} but the increment was drawn for {self.drawn_step!r}; "
                        "its variance does not match the step", Fmi2Status.warning)
        self._draw(t + h)

    def hidden_state(self):
        return {"generator": self.generator.bit_generator.state, "drawn_step": self.drawn_step,
                "streams": {name: stream.to_json() for name, stream in self.streams.items()}}

    def restore_hidden(self, hidden):
        self.generator.bit_generator.state = hidden["generator"]
        self.drawn_step = hidden["drawn_step"]
        for name, data in hidden["streams"].items():
            self.streams[name].restore(data)
