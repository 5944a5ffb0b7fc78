"""The fmpy co-simulation master: the four FMUs of a scenario on the scenario's communication grid.

At each communication point t_k of the grid (which lands exactly on every
sample time, tN, T1 and Tf) the master moves values along the wiring table
(:mod:`.wiring`):

``gauss-seidel`` (default)
    read the outputs of the units without direct feedthrough (plant,
    reference, source), give the controller its inputs, read its answer
    (direct feedthrough, no delay), give the other units theirs, then step
    every FMU;
``jacobi``
    read every output first, then set every input and step — what many
    external masters do. The controller then answers the inputs of the
    previous point: a one-step delay of u, the engine's ``control_delay=1``.

The Brownian increments and disturbances come from the master itself — the
engine's generator, so the same seed gives the same numbers as the
ExogenousSource FMU and the numpy engine — or, with ``exogenous="fmu"``, from
the ExogenousSource FMU. The hot loop resolves value references once and
calls the FMUs through functions bound once (:meth:`.Unit.bind`), each
checking its status.
"""

from __future__ import annotations

import ctypes
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..analysis.engine import simulate
from ..analysis.noise import exogenous_inputs
from ..analysis.performance import rms, window_integrals
from ..analysis.trajectory import Trajectory
from ..core.errors import CosimulationError, InputError
from ..core.grid import same_time
from ..core.interrupts import check as check_interrupts
from ..core.interrupts import deferred_interrupts
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..core.threads import single_threaded
from ..dynamics.controller import stage_at
from ..fmu.interface import CONTROLLER, INTERFACES, BuiltFmus, base_name, dimensions
from .unit import Unit
from .wiring import OwnPlant, element_links

ORDERINGS = ("gauss-seidel", "jacobi")
ADAPTATION_COUNTS = ("alarm_count", "redesign_count", "refused_count")
"""The adapting controller's outputs the master watches at every point (and logs when they change)."""
DESIGN_IN_FORCE = ("design_time", "rho_K3", "cert2_max_eig", "cert3_max_eig", "cert2_min_eig_M", "cert3_min_eig_M")
"""What the master logs with a change of the counts: when the gains in force were designed, and their certificates."""
EXOGENOUS = ("master", "fmu")
log = logging.getLogger(__name__)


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
    variant: str = "python"
    """Which FMUs ran (:attr:`fmu_hinf.fmu.interface.BuiltFmus.variant`)."""
    stay: Trajectory | None = None
    """With a fork: the continuation that stays in stage 2 after T1 (the same noise as :attr:`trajectory`)."""
    adaptation: list = field(default_factory=list)
    """An adapting controller's alarms and re-designs as the master saw them change: one entry per change of
    its counts (time, alarm_count, redesign_count, refused_count, and the design in force: design_time, rho_K3 and
    the certificate margins)."""
    plant: dict | None = None
    """With a plant FMU of one's own: its file, FMI version, the names it was connected by (``connect``) and the
    noise inputs it does not have (``own_noise``: its noise is its own, and the recorded dW and disturbances
    it did not get are NaN)."""
    fork_note: str = ""
    """Why there is no fork when one was asked for (a unit that cannot save and restore its state)."""

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else float("inf")

    def stage_rms_e(self) -> list[float]:
        """RMS |e| per stage (left-point rule over the recorded steps)."""
        return self.trajectory.stage_rms_e()[0].tolist()


def _interface(scenario: Scenario) -> dict:
    """What fixes the FMUs' variable lists."""
    return dimensions(scenario)


class _Values:
    """One ctypes array of Real values with typed views into it (a unit's outputs, or its inputs)."""

    def __init__(self, size: int):
        self.buffer = (ctypes.c_double * max(size, 1))()
        self.values = np.ctypeslib.as_array(self.buffer)[:size]


class Master:
    """The four FMUs of a scenario, instantiated and connected, ready to run.

    Parameters
    ----------
    scenario : Scenario
    fmus : BuiltFmus
        The scenario's FMUs (from :func:`fmu_hinf.fmu.build.build_fmus`).
    logging_on : bool
        The instantiation's loggingOn; FMU messages go to the ``fmu_hinf.fmu.*`` loggers.
    exogenous : {"master", "fmu"}
        Where dW and the disturbances come from.
    plant : OwnPlant, optional
        A plant FMU of one's own in place of ``fmus``' StochasticPlant (:func:`~fmu_hinf.cosim.wiring.own_plant`).
    """

    def __init__(self, scenario: Scenario, fmus: BuiltFmus, *, logging_on: bool = False, exogenous: str = "master",
                 plant: OwnPlant | None = None):
        if exogenous not in EXOGENOUS:
            raise InputError("exogenous", f"unknown source {exogenous!r}; choose one of {', '.join(EXOGENOUS)}")
        if not isinstance(scenario, Scenario):
            raise InputError("scenario", f"expected a Scenario, got {type(scenario).__name__}")
        self.scenario, self.fmus, self.exogenous, self.plant = scenario, fmus, exogenous, plant
        self.units = {}
        paths = {**fmus.paths, **({"plant": plant.path} if plant is not None else {})}
        try:
            with deferred_interrupts():
                for role, path in paths.items():
                    if role != "exogenous" or exogenous == "fmu":
                        self.units[role] = Unit(path, role, logging_on=logging_on)
        except BaseException:  # an FMU that fails to load, or Ctrl-C: free the ones that did
            self.close()
            raise
        self.times = scenario.grid()
        self._connect()

    def _connect(self) -> None:
        """Value references, buffers and gather indices for every connection of the wiring table."""
        names = None if self.plant is None else self.plant.names
        # every output the loop has is read, also of the noise a plant of one's own does not take: the master's
        # inputs fill the source's outputs whole
        links = element_links(self.scenario, plant={**dict.fromkeys(self.plant.own_noise, None), **names}
                              if names is not None else None)
        plant_name = (lambda element: element) if names is None else names.__getitem__
        sources: dict[str, list[str]] = {}
        for start_role, start, _, _ in links:
            if start not in sources.setdefault(start_role, []):
                sources[start_role].append(start)
        offsets, total = {}, 0
        for role, elements in sources.items():
            offsets[role] = total
            total += len(elements)
        self._outputs = _Values(total)
        position = {(role, element): offsets[role] + index for role, elements in sources.items()
                    for index, element in enumerate(elements)}
        self._reads, self._writes = {}, {}
        for role, elements in sources.items():
            if role not in self.units:
                continue
            view = (ctypes.c_double * len(elements)).from_buffer(self._outputs.buffer, 8 * offsets[role])
            self._reads[role] = (self.units[role].real_reader(elements), view)
        targets: dict[str, list[tuple[str, int]]] = {}
        for start_role, start, end_role, end in links:
            if end is not None:  # None: a noise input the plant does not have
                targets.setdefault(end_role, []).append((end, position[(start_role, start)]))
        for role, entries in targets.items():
            gather = np.array([index for _, index in entries])
            if np.array_equal(gather, np.arange(gather[0], gather[0] + gather.size)):
                # the inputs sit side by side among the outputs: set them straight from there, no copy
                values = (ctypes.c_double * gather.size).from_buffer(self._outputs.buffer, 8 * int(gather[0]))
                self._writes[role] = (self.units[role].real_writer([end for end, _ in entries]), values, None)
            else:
                self._writes[role] = (self.units[role].real_writer([end for end, _ in entries]),
                                      _Values(len(entries)), gather)
        self._exogenous_slice = slice(offsets.get("exogenous", 0), offsets.get("exogenous", 0)
                                      + len(sources.get("exogenous", [])))
        feedthrough = {role: INTERFACES[role].feedthrough for role in self.units}
        # the units whose outputs answer their inputs at once (the controller) are read after those inputs are set
        self._order = {(kind, late): [role for role in self.units if feedthrough[role] == late and role in table]
                       for kind, table in (("read", self._reads), ("write", self._writes)) for late in (False, True)}
        self._steps = [unit.stepper() for unit in self.units.values()]
        controller = self.units["controller"]
        self._stage = controller.integer_reader("stage")
        adaptive = CONTROLLER.variable("alarm_count").present(dimensions(self.scenario))
        self._counts = [(name, controller.integer_reader(name)) for name in ADAPTATION_COUNTS] if adaptive else []
        n = self.scenario.n
        self._record = {"x": [position[("plant", plant_name(f"x[{i}]"))] for i in range(1, n + 1)],
                        "xr": [position[("reference", f"xr[{i}]")] for i in range(1, n + 1)],
                        "u": [position[("controller", f"u[{k}]")] for k in range(1, self.scenario.plant.nu + 1)]}
        v_source = "controller" if self.scenario.worst_case else "exogenous"
        v_names = ([f"v_worst[{k}]" for k in range(1, self.scenario.nv + 1)] if self.scenario.worst_case else
                   [element for element in sources["exogenous"] if element != "dW"])
        self._record["v"] = [position[(v_source, element)] for element in v_names]
        self._record["dW"] = position[("exogenous", "dW")] if "exogenous" in sources else None
        # the noise a plant of one's own does not take is not what moved it: recorded as unknown (NaN)
        own = set(() if self.plant is None else self.plant.own_noise)
        offsets = {"v1": 0, "v2": self.scenario.plant.nv1}
        self._unapplied = ("dW" in own, [offsets[base_name(element)] + int(element[3:-1]) - 1
                                         for element in sorted(own) if element != "dW"])

    @deferred_interrupts()
    def reset(self, scenario: Scenario | None = None) -> None:
        """Reset every FMU, ready to initialise again — for a new task on the same FMUs.

        ``scenario`` may replace the scenario as long as the FMUs fit it (the same
        dimensions and number of samples): ρ, T1, h, the seed or the design
        options may differ; the grid follows the new scenario.
        """
        if scenario is not None and _interface(scenario) != _interface(self.scenario):
            raise InputError("scenario", f"{scenario.name!r} does not fit the loaded FMUs (dimensions, number "
                                         f"of samples or disturbance sizes differ); build FMUs for it")
        for unit in self.units.values():
            unit.reset()
        if scenario is not None:
            self.scenario = scenario
            self.times = scenario.grid()

    @deferred_interrupts()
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
        self.adaptation_log = []
        if self.exogenous == "master":
            inputs = exogenous_inputs(s, self.times, 1, seed=seed)
            # per step: [dW, v1, v2, v3], in the order the source's outputs sit in the output buffer
            columns = [inputs.v[name][0] if inputs.v[name].ndim == 3 else inputs.v[name] for name in SIGNALS
                       if not s.worst_case]
            self.inputs = np.column_stack([inputs.dW[0]] + columns)

    @deferred_interrupts()
    def close(self) -> None:
        for unit in self.units.values():
            unit.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- one communication point -------------------------------------------------------
    def _read(self, roles) -> None:
        for role in roles:
            read, view = self._reads[role]
            read(view)

    def _write(self, roles) -> None:
        outputs = self._outputs.values
        for role in roles:
            write, values, gather = self._writes[role]
            if gather is None:
                write(values)
            else:
                values.values[:] = outputs[gather]
                write(values.buffer)

    @deferred_interrupts()
    def run(self, *, ordering: str = "gauss-seidel", start: int = 0, stop: int | None = None,
            record: Trajectory | None = None, T1: float | None = None, progress=None) -> tuple[Trajectory, list]:
        """Step grid points ``start … stop`` (default: all) and record each one.

        Each stage switch the controller reports is logged and checked against
        the schedule (tN and ``T1``, by default the scenario's). An adapting controller's alarms and
        re-designs are logged and appended to :attr:`adaptation_log` (``record`` given: the log goes on).
        """
        if ordering not in ORDERINGS:
            raise InputError("ordering", f"unknown ordering {ordering!r}; choose one of {', '.join(ORDERINGS)}")
        s, times = self.scenario, self.times
        stop = times.size - 1 if stop is None else stop
        trajectory = record or Trajectory.empty(times, 1, s.n, s.plant.nu, s.nv)
        switches, previous_stage = [], None
        if record is None:
            self.adaptation_log = []
        counts = self.adaptation_log[-1]["counts"] if self.adaptation_log else [0] * len(self._counts)
        T1 = s.T1 if T1 is None else T1
        outputs, record_at = self._outputs.values, self._record
        jacobi = ordering == "jacobi"
        exogenous = self._exogenous_slice
        # every point's outputs in one row; the trajectory's signals are columns of it, taken after the run
        history = np.empty((max(stop - start, 0), outputs.size))
        for k in range(start, stop):
            check_interrupts()  # between two steps: no FMU is in the middle of a call
            t, h = times[k], times[k + 1] - times[k]
            if self.inputs is not None:
                outputs[exogenous] = self.inputs[k]
            # the controller's stage is read with its outputs: under Jacobi before its new inputs arrive
            order = self._order
            if jacobi:
                self._read(order["read", False] + order["read", True])
                stage = self._stage()
                self._write(order["write", True] + order["write", False])
            else:
                self._read(order["read", False])
                self._write(order["write", True])
                self._read(order["read", True])
                stage = self._stage()
                self._write(order["write", False])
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
            if self._counts:
                # read after the inputs of t were set: the controller has answered t, in either ordering
                now = [read() for _, read in self._counts]
                if now != counts:
                    self._log_adaptation(t, now, counts)
                    counts = now
            history[k - start] = outputs
            trajectory.stage[k] = stage
            for do_step in self._steps:
                do_step(t, h)
            if progress is not None:
                progress(1)
        steps = slice(start, stop)
        trajectory.x[0, steps], trajectory.xr[0, steps] = history[:, record_at["x"]], history[:, record_at["xr"]]
        trajectory.u[0, steps], trajectory.v[0, steps] = history[:, record_at["u"]], history[:, record_at["v"]]
        trajectory.dW[0, steps] = history[:, record_at["dW"]]
        no_dW, no_v = self._unapplied
        if no_dW:
            trajectory.dW[0, steps] = np.nan
        trajectory.v[0, steps, no_v] = np.nan
        if stop == times.size - 1:  # the final point
            self._read(self._order["read", False])
            trajectory.x[0, -1], trajectory.xr[0, -1] = outputs[record_at["x"]], outputs[record_at["xr"]]
        return trajectory, switches

    def _log_adaptation(self, t: float, now: list, before: list) -> None:
        controller = self.units["controller"]
        design = {name: float(controller.get(name)) for name in DESIGN_IN_FORCE}
        design_time = design["design_time"]
        entry = {"time": float(t), "counts": now, **dict(zip(ADAPTATION_COUNTS, now)), **design}
        self.adaptation_log.append(entry)
        what = [f"{name.split('_')[0]} {value}" for name, value, old in zip(ADAPTATION_COUNTS, now, before)
                if value != old]
        log.info("t = %.6g: controller %s (gains in force designed at t = %.6g)", t, ", ".join(what), design_time)

    @deferred_interrupts()
    def save_states(self) -> dict:
        return {role: unit.save_state() for role, unit in self.units.items()}

    @deferred_interrupts()
    def restore_states(self, states: dict) -> None:
        for role, data in states.items():
            self.units[role].restore_state(data)

    @deferred_interrupts()
    def controller_summary(self) -> dict:
        """The controller's design outputs (Âr, gains, certificate margins, ρ of K3), matrices as lists of rows."""
        unit = self.units["controller"]
        summary = {}
        for name in CONTROLLER.summary_outputs:
            value = unit.get(name)
            summary[name] = np.asarray(value, dtype=float).reshape(unit.shape(name) or ()).tolist()
        return summary


@single_threaded
def run_cosimulation(scenario: Scenario, fmus: BuiltFmus, *, seed: int | None = None, ordering: str = "gauss-seidel",
                     exogenous: str = "master", fork: bool = False, logging_on: bool = False,
                     progress=None, plant: OwnPlant | None = None, parameters: dict | None = None) -> Cosimulation:
    """Co-simulate a scenario's four FMUs from t0 to Tf; optionally fork at T1.

    The fork saves every FMU's state at T1 and runs both continuations under
    the same noise: switching to stage 3 (the schedule) and staying in
    stage 2 (the controller's T1 moved past Tf). It reports the tracking error
    ∫|e|² and RMS |e| of each on [T1, Tf]. When an FMU cannot save and restore
    its state (a plant of one's own, say), the run goes on without the fork and
    :attr:`Cosimulation.fork_note` says why.

    Parameters
    ----------
    scenario : Scenario
    fmus : BuiltFmus
        The scenario's FMUs (see :func:`fmu_hinf.fmu.build.build_fmus`).
    seed : int, optional
        Overrides the scenario's seed.
    ordering : {"gauss-seidel", "jacobi"}
    exogenous : {"master", "fmu"}
    fork : bool
    logging_on : bool
    progress : callable, optional
        Called with 1 after each step.
    plant : OwnPlant, optional
        A plant FMU of one's own in place of ``fmus``' StochasticPlant (:func:`~fmu_hinf.cosim.wiring.own_plant`).
    parameters : dict, optional
        Role → ``{name: value}`` set during initialization.

    Returns
    -------
    Cosimulation

    Examples
    --------
    >>> import tempfile
    >>> from fmu_hinf import build_fmus, load_scenario
    >>> scenario = load_scenario("example1")
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     result = run_cosimulation(scenario, build_fmus(scenario, folder))
    >>> [(switch["time"], switch["stage"]) for switch in result.switches]
    [(0.0, 1), (1.0, 2), (3.0, 3)]
    """
    with Master(scenario, fmus, logging_on=logging_on, exogenous=exogenous, plant=plant) as master:
        master.initialize(seed, parameters)
        started = time.perf_counter()
        times = master.times
        k1 = int(np.searchsorted(times, scenario.T1))
        stateless = [unit.path.name for unit in master.units.values() if not unit.can_save_state]
        note = ""
        if fork and stateless:
            note = (f"no fork at T1: {', '.join(stateless)} cannot save and restore its FMU state "
                    "(canGetAndSetFMUstate and canSerializeFMUstate)")
            log.info("%s", note)
            fork = False
        if not fork:
            trajectory, switches = master.run(ordering=ordering, progress=progress)
            forked = stay = None
        else:
            trajectory, switches = master.run(ordering=ordering, stop=k1, progress=progress)
            states, log_at_fork = master.save_states(), list(master.adaptation_log)
            _, later = master.run(ordering=ordering, start=k1, record=trajectory, progress=progress)
            switches += [entry for entry in later if entry["stage"] != switches[-1]["stage"]]
        summary, adaptation = master.controller_summary(), [
            {key: value for key, value in entry.items() if key != "counts"} for entry in master.adaptation_log]
        if fork:
            master.adaptation_log = log_at_fork  # the stay-in-stage-2 run goes on from the fork's log
            master.restore_states(states)
            never = scenario.Tf + 10 * scenario.h
            master.units["controller"].set("T1", never)
            stay = Trajectory.empty(times, 1, scenario.n, scenario.plant.nu, scenario.nv)
            master.run(ordering=ordering, start=k1, record=stay, T1=never, progress=progress)
            forked = _fork_report(scenario, trajectory, stay, k1)
        wall = time.perf_counter() - started
        messages = [message for unit in master.units.values() for message in unit.messages]
    own = None if plant is None else {"fmu": plant.path.name, "fmi": plant.fmi, "connect": dict(plant.names),
                                      "own_noise": list(plant.own_noise)}
    return Cosimulation(scenario.name, master.seed, ordering, exogenous, trajectory, summary, switches, wall,
                        times.size - 1, forked, messages, fmus.variant, stay, adaptation, own, note)


def engine_agreement(scenario: Scenario, result: Cosimulation, engine=None) -> dict:
    """The adapting controller's log of a co-simulation against the numpy engine on the same path and seed.

    Returns ``{"engine": [...], "agrees": bool, "max_x_difference": float}``: the engine's log in the master's
    form (a row per time its counts change), whether both logs have the same times and counts, and the
    largest |x_cosim − x_engine| over the run. ``engine``: that run of the engine, when it is at hand.
    """
    if engine is None:
        engine = simulate(scenario, 1, seed=result.seed, control_delay=int(result.ordering == "jacobi"))
    counts, log_rows = {name: 0 for name in ADAPTATION_COUNTS}, []
    kinds = {"alarm": "alarm_count", "redesign": "redesign_count", "refused": "refused_count"}
    adaptation = engine.adaptation
    for event in [] if adaptation is None else adaptation.events:
        counts[kinds[event.kind]] += 1
        if log_rows and same_time(log_rows[-1]["time"], event.time):
            log_rows[-1].update(counts)
        else:
            log_rows.append({"time": event.time, **counts})
    seen = [(entry["time"], [entry[name] for name in ADAPTATION_COUNTS]) for entry in result.adaptation]
    expected = [(entry["time"], [entry[name] for name in ADAPTATION_COUNTS]) for entry in log_rows]
    agrees = len(seen) == len(expected) and all(same_time(a[0], b[0]) and a[1] == b[1] for a, b in zip(seen, expected))
    return {"engine": log_rows, "agrees": agrees,
            "max_x_difference": float(np.abs(engine.x - result.trajectory.x).max())}


def _fork_report(scenario: Scenario, scheduled: Trajectory, stay: Trajectory, k1: int) -> dict:
    """∫|e|² and RMS |e| on [T1, Tf] of both continuations (the same evaluator as every other statistic)."""
    times = scheduled.t
    window = np.arange(times.size - 1) >= k1
    duration = times[-1] - times[k1]

    def errors(trajectory: Trajectory) -> dict:
        identity, control = np.eye(scenario.n), np.eye(scenario.plant.nu)
        integral = float(window_integrals(times, trajectory.x, trajectory.xr, trajectory.u, trajectory.v, window,
                                          identity, control)[1, 0])
        return {"integral_e2": integral, "rms_e": float(rms(integral, duration))}

    stage3, stage2 = errors(scheduled), errors(stay)
    return {"T1": float(times[k1]), "stage3": stage3, "stay_in_stage2": stage2,
            "ratio_rms": stage3["rms_e"] / stage2["rms_e"] if stage2["rms_e"] > 0 else float("nan")}
