"""The fmpy co-simulation master: the four FMUs of a scenario on the engine's grid.

Layer 4 (DESIGN.md). At each communication point t_k of
:func:`fmu_hinf.engine.communication_grid` (which lands exactly on every sample
time, tN, T1 and Tf):

``gauss-seidel`` (default)
    read the plant's x and the reference's xr, hand them to the controller,
    read its u (direct feedthrough, no delay), then step every FMU;
``jacobi``
    read every output first, then set every input and step — what many
    external masters do. The controller then answers the inputs of the
    previous point: a one-step delay of u, the engine's ``control_delay=1``.

The Brownian increments and disturbances come from the master itself — the
engine's generator, so the same seed gives the same numbers as
``ExogenousSource`` and the numpy engine — or, with ``exogenous="fmu"``, from the
ExogenousSource FMU. The hot loop resolves value references once and calls
the raw ``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep`` with preallocated ctypes
arrays.
"""

from __future__ import annotations

import ctypes
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from .build import BuiltFmus, ensure_fmus
from .control import stage_at
from .disturbances import SIGNALS
from .engine import communication_grid, exogenous_inputs, stage_rms_e
from .errors import InputError
from .fmi import Unit
from .scenario import Scenario, load_scenario

ORDERINGS = ("gauss-seidel", "jacobi")
EXOGENOUS = ("master", "fmu")
log = logging.getLogger("fmu_hinf.master")


class CosimulationError(RuntimeError):
    """An FMU call failed, or the stages did not follow the schedule."""


class _Port:
    """Preallocated ctypes buffers for one group of Real variables of one FMU."""

    def __init__(self, unit: Unit, names: list[str]):
        refs = [ref for name in names for ref in unit.refs(name)]
        self.size = len(refs)
        self.refs = (ctypes.c_uint * self.size)(*refs)
        self.buffer = (ctypes.c_double * self.size)()
        self.values = np.ctypeslib.as_array(self.buffer)
        self.component = unit.fmu.component
        self._get = unit.fmu._functions["fmi2GetReal"]
        self._set = unit.fmu._functions["fmi2SetReal"]
        self.unit = unit

    def read(self) -> np.ndarray:
        status = self._get(self.component, self.refs, self.size, self.buffer)
        if status > 1:
            raise CosimulationError(f"fmi2GetReal of {self.unit.name} returned {status}: {self.unit.messages[-1:]}")
        return self.values

    def write(self, values) -> None:
        if values is not self.values:
            self.values[:] = values
        status = self._set(self.component, self.refs, self.size, self.buffer)
        if status > 1:
            raise CosimulationError(f"fmi2SetReal of {self.unit.name} returned {status}: {self.unit.messages[-1:]}")


@dataclass
class Trajectory:
    """What a co-simulation recorded at its output points (every ``interval``-th grid point)."""

    t: np.ndarray
    x: np.ndarray
    xr: np.ndarray
    u: np.ndarray
    v: np.ndarray
    dW: np.ndarray
    stage: np.ndarray

    @property
    def e(self) -> np.ndarray:
        return self.x - self.xr


@dataclass
class Cosimulation:
    """Result of one co-simulation run."""

    scenario: str
    seed: int
    ordering: str
    exogenous: str
    trajectory: Trajectory
    controller: dict
    switches: list
    wall_time: float
    steps: int
    fork: dict | None = None
    messages: list = field(default_factory=list)

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else float("inf")

    def stage_rms_e(self) -> list[float]:
        """RMS |e| per stage (left-point rule over the recorded steps)."""
        return stage_rms_e(self.trajectory.t, self.trajectory.e, self.trajectory.stage)


def _interface(scenario: Scenario) -> tuple:
    """What fixes the FMUs' variable lists."""
    return (scenario.plant.n, scenario.plant.nu, scenario.B3.shape, scenario.times.size,
            tuple(scenario.disturbances[name].size for name in SIGNALS))


class Master:
    """The four FMUs of a scenario, instantiated and connected, ready to run.

    Parameters
    ----------
    scenario : Scenario, name or path
    fmus : BuiltFmus, optional
        Built FMUs (default: built or reused in ``fmu-build/<scenario>``).
    logging_on : bool
        fmi2Instantiate's loggingOn; FMU messages go to the ``fmu_hinf.fmu.*`` loggers.
    exogenous : {"master", "fmu"}
    """

    def __init__(self, scenario, fmus: BuiltFmus | None = None, *, logging_on: bool = False,
                 exogenous: str = "master"):
        if exogenous not in EXOGENOUS:
            raise InputError("exogenous", f"unknown source {exogenous!r}; choose one of {', '.join(EXOGENOUS)}")
        self.scenario: Scenario = load_scenario(scenario)
        self.fmus = fmus or ensure_fmus(self.scenario)
        self.exogenous = exogenous
        self.units = {role: Unit(path, role, logging_on=logging_on) for role, path in self.fmus.paths.items()
                      if role != "exogenous" or exogenous == "fmu"}
        s = self.scenario
        self.times = communication_grid(s)
        plant, reference, controller = self.units["plant"], self.units["reference"], self.units["controller"]
        self.ports = {
            "x": _Port(plant, ["x"]), "xr": _Port(reference, ["xr"]),
            "controller_in": _Port(controller, ["x", "xr"]), "u": _Port(controller, ["u"]),
            "v_worst": _Port(controller, ["v_worst"]),
            "plant_in": _Port(plant, ["u", "v1", "v2", "dW"]), "v3": _Port(reference, ["v3"]),
        }
        if exogenous == "fmu":
            self.ports["source"] = _Port(self.units["exogenous"], ["dW", "v1", "v2", "v3"])
        self._step = {role: (unit.fmu._functions["fmi2DoStep"], unit.fmu.component)
                      for role, unit in self.units.items()}
        self._stage_ref = controller.refs("stage")[0]
        self._stage_get = controller.fmu._functions["fmi2GetInteger"]
        self._stage_refs = (ctypes.c_uint * 1)(self._stage_ref)
        self._stage_value = (ctypes.c_int * 1)()
        self.sizes = [s.disturbances[name].size for name in SIGNALS]

    def reset(self, scenario=None) -> None:
        """fmi2Reset every FMU, ready to initialise again — for a new task on the same FMUs.

        ``scenario`` may replace the scenario as long as the FMUs fit it (the same
        dimensions and number of samples): ρ, T1, h, the seed or the design
        options may differ; the grid follows the new scenario.
        """
        if scenario is not None:
            scenario = load_scenario(scenario)
            if _interface(scenario) != _interface(self.scenario):
                raise InputError("scenario", f"{scenario.name!r} does not fit the loaded FMUs (dimensions, number "
                                 f"of samples or disturbance sizes differ); build FMUs for it")
        for unit in self.units.values():
            unit.fmu.reset()
        if scenario is not None:
            self.scenario = scenario
            self.times = communication_grid(scenario)

    def initialize(self, seed: int | None = None, parameters: dict | None = None) -> None:
        """Initialise every FMU; ``parameters`` maps a role to ``{name: value}`` set during initialization."""
        s = self.scenario
        seed = s.seed if seed is None else seed
        for role, unit in self.units.items():
            values = dict((parameters or {}).get(role, {}))
            if role == "exogenous":
                values["seed"] = seed
            unit.initialize(s.t0, s.Tf, values)
        self.seed = seed
        self.inputs = None
        if self.exogenous == "master":
            inputs = exogenous_inputs(s, self.times, 1, seed=seed)
            # per step: [dW, v1, v2, v3], ready to copy into the FMU buffers
            columns = [inputs.v[name][0] if inputs.v[name].ndim == 3 else inputs.v[name] for name in SIGNALS]
            self.inputs = np.column_stack([inputs.dW[0]] + columns)

    def close(self) -> None:
        for unit in self.units.values():
            unit.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- one communication point -------------------------------------------------------
    def _exogenous(self, k: int) -> np.ndarray:
        """``[dW, v1, v2, v3]`` for the step that starts at grid point k."""
        return self.inputs[k] if self.inputs is not None else self.ports["source"].read()

    def _do_steps(self, t: float, h: float) -> None:
        for role, (do_step, component) in self._step.items():
            status = do_step(component, t, h, 1)
            if status > 1:
                unit = self.units[role]
                raise CosimulationError(f"fmi2DoStep of {role} at t = {t:g} returned {status}: "
                                        + "; ".join(m.text for m in unit.messages[-3:]))

    def _controller_stage(self) -> int:
        status = self._stage_get(self.units["controller"].fmu.component, self._stage_refs, 1, self._stage_value)
        if status > 1:
            raise CosimulationError(f"fmi2GetInteger(stage) of the controller returned {status}")
        return self._stage_value[0]

    def run(self, *, ordering: str = "gauss-seidel", start: int = 0, stop: int | None = None,
            interval: int = 1, record: Trajectory | None = None, T1: float | None = None,
            progress=None) -> tuple[Trajectory, list]:
        """Step grid points ``start … stop`` (default: all) and record every ``interval``-th one.

        Each stage switch the controller reports is logged and checked against
        the schedule (tN and ``T1``, by default the scenario's).
        """
        if ordering not in ORDERINGS:
            raise InputError("ordering", f"unknown ordering {ordering!r}; choose one of {', '.join(ORDERINGS)}")
        s, ports, times = self.scenario, self.ports, self.times
        stop = times.size - 1 if stop is None else stop
        worst = s.worst_case
        n, nu, nv = s.n, s.plant.nu, sum(self.sizes)
        nv1, nv2 = self.sizes[0], self.sizes[1]
        trajectory = record or _empty_trajectory(times, interval, n, nu, nv)
        switches, previous_stage = [], None
        T1 = s.T1 if T1 is None else T1
        x_port, xr_port, u_port = ports["x"], ports["xr"], ports["u"]
        controller_in, plant_in, v3_port = ports["controller_in"].values, ports["plant_in"].values, ports["v3"].values
        jacobi = ordering == "jacobi"
        for k in range(start, stop):
            t, h = times[k], times[k + 1] - times[k]
            x, xr = x_port.read(), xr_port.read()
            controller_in[:n], controller_in[n:] = x, xr
            if not jacobi:
                ports["controller_in"].write(controller_in)
            u = u_port.read()
            stage = self._controller_stage()
            exogenous = self._exogenous(k)
            v = ports["v_worst"].read() if worst else exogenous[1:]
            if jacobi:
                ports["controller_in"].write(controller_in)
            plant_in[:nu], plant_in[nu:nu + nv1], plant_in[nu + nv1:-1], plant_in[-1] = u, v[:nv1], \
                v[nv1:nv1 + nv2], exogenous[0]
            ports["plant_in"].write(plant_in)
            v3_port[:] = v[nv1 + nv2:]
            ports["v3"].write(v3_port)
            if stage != previous_stage:
                # under Jacobi the controller answers the inputs of the previous point
                answered = times[k - 1] if jacobi and k > 0 else t
                expected = stage_at(answered, s.tN, T1)
                switches.append({"time": float(t), "stage": stage, "expected": expected})
                log.info("t = %.6g: controller reports stage %d (schedule: %d)", t, stage, expected)
                if stage != expected:
                    raise CosimulationError(f"at t = {t:g} the controller reports stage {stage}, the schedule says "
                                            f"{expected}")
                previous_stage = stage
            if k % interval == 0:
                row = k // interval
                trajectory.t[row], trajectory.x[row], trajectory.xr[row] = t, x, xr
                trajectory.u[row], trajectory.v[row], trajectory.dW[row], trajectory.stage[row] = \
                    u, v, exogenous[0], stage
            self._do_steps(t, h)
            if progress is not None:
                progress(1)
        if stop == times.size - 1:  # the final point is always recorded, in the last row
            trajectory.t[-1] = times[stop]
            trajectory.x[-1], trajectory.xr[-1] = x_port.read(), xr_port.read()
        return trajectory, switches

    def save_states(self) -> dict:
        return {role: unit.save_state() for role, unit in self.units.items()}

    def restore_states(self, states: dict) -> None:
        for role, data in states.items():
            self.units[role].restore_state(data)

    def controller_summary(self) -> dict:
        unit = self.units["controller"]
        names = ("Ar_hat", "K2", "K3", "cert2_max_eig", "cert3_max_eig", "cert2_min_eig_M", "cert3_min_eig_M",
                 "rho_K3")
        return {name: np.atleast_1d(unit.get(name)).tolist() if np.ndim(unit.get(name)) else float(unit.get(name))
                for name in names}


def _empty_trajectory(times: np.ndarray, interval: int, n: int, nu: int, nv: int) -> Trajectory:
    """Rows for the grid points 0, interval, 2·interval, … and the final point; one step row each but the last."""
    steps = (times.size - 2) // interval + 1
    rows = steps + 1
    return Trajectory(np.full(rows, np.nan), np.full((rows, n), np.nan), np.full((rows, n), np.nan),
                      np.full((steps, nu), np.nan), np.full((steps, nv), np.nan), np.full(steps, np.nan),
                      np.zeros(steps, dtype=int))


def run_cosimulation(scenario, *, fmus: BuiltFmus | None = None, seed: int | None = None,
                     ordering: str = "gauss-seidel", exogenous: str = "master", fork: bool = False,
                     logging_on: bool = False, progress=None) -> Cosimulation:
    """Co-simulate a scenario's four FMUs from t0 to Tf; optionally fork at T1.

    The fork saves every FMU's state at T1 and runs both continuations under
    the same noise: switching to stage 3 (the schedule) and staying in
    stage 2 (the controller's T1 moved past Tf). It reports the tracking error
    ∫|e|² and RMS |e| of each on [T1, Tf].
    """
    scenario = load_scenario(scenario)
    with Master(scenario, fmus, logging_on=logging_on, exogenous=exogenous) as master:
        master.initialize(seed)
        started = time.perf_counter()
        times = master.times
        k1 = int(np.searchsorted(times, scenario.T1))
        if not fork:
            trajectory, switches = master.run(ordering=ordering, progress=progress)
            forked = None
        else:
            trajectory, switches = master.run(ordering=ordering, stop=k1, progress=progress)
            states = master.save_states()
            _, later = master.run(ordering=ordering, start=k1, record=trajectory, progress=progress)
            switches += [entry for entry in later if entry["stage"] != switches[-1]["stage"]]
        summary = master.controller_summary()
        if fork:
            master.restore_states(states)
            never = scenario.Tf + 10 * scenario.h
            master.units["controller"].set("T1", never)
            stay = _empty_trajectory(times, 1, scenario.n, scenario.plant.nu, sum(master.sizes))
            master.run(ordering=ordering, start=k1, record=stay, T1=never, progress=progress)
            forked = _fork_report(trajectory, stay, k1, times)
        wall = time.perf_counter() - started
        messages = [message for unit in master.units.values() for message in unit.messages]
    return Cosimulation(scenario.name, master.seed, ordering, exogenous, trajectory, summary, switches, wall,
                        times.size - 1, forked, messages)


def _fork_report(scheduled: Trajectory, stay: Trajectory, k1: int, times: np.ndarray) -> dict:
    h = np.diff(times)[k1:]
    duration = times[-1] - times[k1]

    def errors(trajectory_e):
        e2 = (trajectory_e[k1:-1] ** 2).sum(axis=1)
        integral = float((e2 * h).sum())
        return {"integral_e2": integral, "rms_e": float(np.sqrt(integral / duration))}

    stage3, stage2 = errors(scheduled.e), errors(stay.e)
    return {"T1": float(times[k1]), "stage3": stage3, "stay_in_stage2": stage2,
            "ratio_rms": stage3["rms_e"] / stage2["rms_e"] if stage2["rms_e"] > 0 else float("nan")}
