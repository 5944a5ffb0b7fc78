"""Ensembles and sweeps: grids of parameters × seeds on dask.distributed.

A task is one (grid point, seed): a scenario with some fields changed, run
once — by the numpy engine (``backend="engine"``) or by the four FMUs through
the fmpy master (``"cosim"``). Its row depends only on its parameters and seed:
never on the worker, the order or the number of workers. A failed task (an
infeasible ρ, a solver failure) is a row with its reason, not a crashed sweep.
Each grid point is designed once per sweep, as a task of its own (the design
does not depend on the seed), and its seeds' tasks are given that design. Each
worker stores and loads one FMU set per FMU structure once, keeps the connected
master, and resets the FMUs between tasks (``fmi2Reset``); the controller FMU
is handed the grid point's gains instead of repeating the synthesis.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import json
import logging
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.performance import star_sides
from ..analysis.trajectory import Trajectory
from ..core import interrupts
from ..core.errors import FmuHinfError, InputError
from ..core.jsonsafe import json_safe
from ..core.scenario import Scenario
from ..core.threads import single_threaded
from ..core.validation import as_count
from ..fmu.interface import BuiltFmus
from .scenario_files import scenario_from_dict, scenario_to_dict

PARAMETERS = {"rho": float, "T1": float, "tN": float, "samples": int, "stage2_length": float, "noise": float,
              "h": float, "discount": float, "margin": float, "estimator": str, "method": str, "theorem3": str}
"""What a grid may vary, with its type. ``tN`` ends the observation earlier (fewer samples, an earlier tN);
``samples`` keeps that many of the samples up to tN, evenly spaced, first and last included (tN stays);
``stage2_length`` is T1 − tN; ``noise`` multiplies the plant's diffusion, A1 and B2 (1: the scenario's)."""
BACKENDS = ("engine", "cosim")
MEASURES = ("rms_e_1", "rms_e_2", "rms_e_3", "star_lhs_2", "star_rhs_2", "star_lhs_3", "star_rhs_3")
"""Per task: RMS |e| on each stage, and the left and right sides of (★) on stages 2 and 3 along the path."""
FORK_COMPARISONS = (("T1", 3), ("tN", 2), ("learning", 3), ("oracle", 3))
"""With ``fork``: the comparisons (:data:`~fmu_hinf.analysis.forks.COMPARISONS`, by name and window) a row holds."""
FORK_TITLES = {"T1_3": "stage 3 / stay in stage 2", "tN_2": "stage 2 / stay in stage 1",
               "learning_3": "learnt Âr / true Ar", "oracle_3": "hybrid / oracle"}
"""How tables and figures name the ratios of :data:`FORK_COMPARISONS` (the hybrid's RMS |e| over the other's)."""
FORK_MEASURES = tuple(f"{name}_{window}_{stat}" for name, window in FORK_COMPARISONS
                      for stat in ("ratio", "ratio_se", "p")) + ("k3_norm",)
"""With ``fork``, per task: each comparison's RMS ratio (the hybrid over the alternative) and its paired standard
error over the task's paths, the fraction of them on which the hybrid is better, and ‖K3‖₂ of the design."""
TIMING_COLUMNS = ("design_time", "wall_time")
"""Seconds: the grid point's design (shared by its seeds) and the task itself; the only columns that vary run to run."""


def result_columns(fork: int = 0) -> tuple:
    """The columns after a task's parameters and seed: with a fork the :data:`FORK_MEASURES` join them."""
    return ("feasible", "reason", *MEASURES, *(FORK_MEASURES if fork else ()), *TIMING_COLUMNS)


RESULT_COLUMNS = result_columns()
"""The columns after a task's parameters and seed (without a fork)."""


@dataclass(frozen=True)
class Task:
    index: int
    parameters: dict
    seed: int


def parse_grid(specs: list[str]) -> dict:
    """``["rho=0.8,0.9", "T1=2,3"]`` → ``{"rho": [0.8, 0.9], "T1": [2.0, 3.0]}``, checked."""
    grid = {}
    for spec in specs:
        name, _, values = spec.partition("=")
        name = name.strip()
        if name not in PARAMETERS:
            raise InputError("grid", f"cannot sweep {name!r}; choose from {', '.join(PARAMETERS)}")
        if name in grid:
            raise InputError(f"grid.{name}", "given twice; list all its values in one name=v1,v2,…")
        if not values:
            raise InputError(f"grid.{name}", "needs values: name=v1,v2,…")
        try:
            grid[name] = [PARAMETERS[name](value.strip()) for value in values.split(",")]
        except ValueError:
            raise InputError(f"grid.{name}", f"values must be of type {PARAMETERS[name].__name__}: {values}") from None
        if len(set(grid[name])) < len(grid[name]):
            raise InputError(f"grid.{name}", f"a value appears twice: {values}")
    return grid


def expand(grid: dict, seeds: int, base_seed: int = 0) -> list[Task]:
    """Every grid point × seeds ``base_seed … base_seed+seeds−1``, in a fixed order."""
    names = list(grid)
    points = list(itertools.product(*(grid[name] for name in names))) or [()]
    return [Task(index, dict(zip(names, point)), base_seed + s)
            for index, (point, s) in enumerate(itertools.product(points, range(seeds)))]


DERIVED = ("tN", "samples", "stage2_length", "noise")
"""Swept fields that are not scenario fields of that name: :func:`task_scenario` turns them into some."""


def task_scenario(scenario: Scenario, parameters: dict, seed: int) -> Scenario:
    """The scenario of a task: tN truncates the observation (to the samples at or before it), ``samples`` thins
    it, ``stage2_length`` sets T1 after tN, ``noise`` scales A1 and B2 (see :data:`PARAMETERS`); the rest are
    plain field changes, validated like any scenario.

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> task = task_scenario(load_scenario("example1"), {"samples": 6, "stage2_length": 1.0, "noise": 2.0}, 3)
    >>> task.times.tolist(), task.T1, float(task.plant.A1[0, 0])
    ([0.0, 0.2, 0.4, 0.6, 0.8, 1.0], 2.0, 0.32)
    """
    changes = {key: value for key, value in parameters.items() if key not in DERIVED}
    times, Xr = scenario.times, scenario.Xr
    if "tN" in parameters:
        if parameters["tN"] > scenario.times[-1] + 1e-12:
            raise InputError("grid.tN", f"{parameters['tN']:g} is after the last observation sample "
                                        f"({scenario.times[-1]:g}); tN can only shorten the observation")
        keep = scenario.times <= parameters["tN"] + 1e-12
        times, Xr = times[keep], Xr[:, keep]
    if "samples" in parameters:
        count, intervals = parameters["samples"], times.size - 1
        allowed = [intervals // k + 1 for k in range(1, intervals + 1) if intervals % k == 0]
        if count not in allowed:
            raise InputError("grid.samples", f"{count} samples cannot be spread evenly over the {times.size} "
                                             f"observed (first and last kept); choose from {allowed}")
        keep = np.arange(0, times.size, intervals // (count - 1))
        times, Xr = times[keep], Xr[:, keep]
    if times.size != scenario.times.size:
        changes.update(times=times, Xr=Xr)
    if "stage2_length" in parameters:
        if "T1" in parameters:
            raise InputError("grid.stage2_length", "sets T1 = tN + stage2_length: sweep T1 or stage2_length, not both")
        changes["T1"] = float(times[-1]) + parameters["stage2_length"]
    if "noise" in parameters:
        factor = parameters["noise"]
        if not (np.isfinite(factor) and factor >= 0):
            raise InputError("grid.noise", f"a factor on the plant's diffusion A1 and B2, at least 0; got {factor}")
        changes["plant"] = dataclasses.replace(scenario.plant, A1=scenario.plant.A1 * factor,
                                               B2=scenario.plant.B2 * factor)
    return scenario.replace(seed=seed, **changes)


def scenario_key(scenario: Scenario) -> str:
    """A name for everything a scenario fixes except its seed: designs and FMU sets are cached under it."""
    data = json_safe(scenario_to_dict(scenario.replace(seed=0)))
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


STRUCTURAL = ("tN", "samples", "noise")
"""Swept fields that change what the FMUs are built with (the samples; the plant's diffusion)."""


def fmu_structure(scenario: Scenario, parameters: dict) -> Scenario:
    """The scenario the FMUs of a task are built from: only the :data:`STRUCTURAL` fields change them.

    Every other swept field, and the seed, is set on the FMUs when a task initialises them.
    """
    return task_scenario(scenario, {key: value for key, value in parameters.items() if key in STRUCTURAL},
                         scenario.seed)


def build_fmu_sets(scenario: Scenario, tasks: list[Task], folder, *, native: bool = False, fmi: int = 2) -> dict:
    """Build (or reuse) one FMU set per structure the tasks need, as bytes a worker can store anywhere.

    Workers of a remote cluster need not share this machine's file system, so
    the FMUs travel with the tasks (about 3 MB per set) instead of as paths.

    Returns
    -------
    dict
        ``{structure key: {"name": scenario name, "variant": str, "files": {role: (file name, bytes)}}}``
    """
    from ..fmu.build import ensure_fmus, variant_name
    sets = {}
    for task in tasks:
        structure = fmu_structure(scenario, task.parameters)
        key = scenario_key(structure)
        if key not in sets:
            variant = variant_name(native=native, fmi=fmi)
            built = ensure_fmus(structure, Path(folder) / f"{scenario.name}-{key}-{variant}", native=native, fmi=fmi)
            sets[key] = {"name": structure.name, "variant": built.variant,
                         "files": {role: (path.name, path.read_bytes()) for role, path in built.paths.items()}}
    return sets


def _reason(exc: Exception) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def design_point(scenario_data: dict, parameters: dict) -> tuple:
    """The design of one grid point — a task of its own, run once per sweep (it does not depend on the seed).

    Returns
    -------
    (Design or None, str, float)
        The design, or None and the reason it failed; and the time it took.
    """
    from ..synthesis.pipeline import design_scenario
    started = time.perf_counter()
    try:
        base = scenario_from_dict(scenario_data)
        return design_scenario(task_scenario(base, parameters, base.seed)), "", time.perf_counter() - started
    except Exception as exc:  # noqa: BLE001 - an infeasible point is a result
        return None, _reason(exc), time.perf_counter() - started


def point_key(parameters: dict) -> str:
    return repr(sorted(parameters.items()))


def _engine_row(scenario: Scenario, design) -> dict:
    from ..analysis.engine import simulate
    from ..dynamics.controller import Gains
    run = simulate(scenario, 1, gains=Gains(design.K2, design.K3, design.P2, design.P3))
    return _path_statistics(scenario, run, design)


def _fork_row(scenario: Scenario, design, paths: int) -> dict:
    """The :data:`FORK_MEASURES` of a task: the paired forks over ``paths`` paths of its seed."""
    from ..analysis.forks import COMPARISONS, run_fork
    # one kernel thread: the workers of a sweep already share the cores
    fork = run_fork(scenario, paths, design=design, threads=1)
    row = {"k3_norm": float(np.linalg.norm(design.K3, 2))}
    for name, window in FORK_COMPARISONS:
        comparison = next(c for c in COMPARISONS if (c.name, c.window) == (name, window))
        values = (fork.compare(comparison) if comparison in fork.comparisons
                  else {"ratio": math.nan, "ratio_se": math.nan, "p_first_better": math.nan})
        row.update({f"{name}_{window}_ratio": values["ratio"], f"{name}_{window}_ratio_se": values["ratio_se"],
                    f"{name}_{window}_p": values["p_first_better"]})
    return row


def _path_statistics(scenario: Scenario, trajectory: Trajectory, design) -> dict:
    """Per-stage RMS |e| and both sides of (★) on stages 2 and 3 along one path (left-point rule)."""
    row = {f"rms_e_{s}": float(value) for s, value in zip((1, 2, 3), trajectory.stage_rms_e()[0])}
    integrals = trajectory.stage_integrals(scenario.Q, scenario.R)[:, 0]
    z = np.concatenate([trajectory.x[0], trajectory.xr[0]], axis=1)
    effort = design.stage3.objective == "effort"
    for s, P in ((2, design.P2), (3, design.P3)):
        start = z[int(np.argmax(trajectory.stage == s))]
        lhs, rhs = star_sides(integrals, start @ P @ start, scenario.rho, s, effort)
        row[f"star_lhs_{s}"], row[f"star_rhs_{s}"] = float(lhs), float(rhs)
    return row


def _worker_state() -> dict:
    """Per-process state of this worker, kept across its tasks (and sweeps): its folder and masters."""
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        worker = _SerialWorker
    if not hasattr(worker, "fmu_hinf_state"):
        worker.fmu_hinf_state = {"folder": Path(tempfile.mkdtemp(prefix="fmu_hinf_worker_"))}
    return worker.fmu_hinf_state


class _SerialWorker:
    """Stands in for a dask worker when a sweep runs in this process."""


def _cosim_master(scenario: Scenario, key: str, fmu_set: dict):
    """This worker's master for one FMU set: stored and loaded once, then reset for each task."""
    from ..cosim.master import Master
    state = _worker_state()
    masters = state.setdefault("masters", {})
    if key not in masters:
        folder = state["folder"] / key
        folder.mkdir(parents=True, exist_ok=True)
        paths = {}
        for role, (name, content) in fmu_set["files"].items():
            paths[role] = folder / name
            paths[role].write_bytes(content)
        masters[key] = Master(scenario, BuiltFmus(fmu_set["name"], folder, paths, fmu_set["variant"]))
    master = masters[key]
    master.reset(scenario)
    return master


def _cosim_row(scenario: Scenario, design, key: str, fmu_set: dict) -> dict:
    master = _cosim_master(scenario, key, fmu_set)
    master.initialize(scenario.seed, parameters={
        # the controller FMU gets the grid point's design (made once per worker, by the same code it
        # would run at tN) instead of repeating the synthesis for every seed
        "controller": {"rho": scenario.rho, "T1": scenario.T1, "t_obs": scenario.times, "use_given_gains": True,
                       "K2_given": design.K2, "K3_given": design.K3, "P2_given": design.P2, "P3_given": design.P3},
        "reference": {"t_obs": scenario.times, "Xr_obs": scenario.Xr},
        "exogenous": {"T1": scenario.T1, "h": scenario.h, "t_obs": scenario.times},
    })
    trajectory, _ = master.run()
    return _path_statistics(scenario, trajectory, design)


@single_threaded
def run_task(task: Task, scenario_data: dict, design: tuple, backend: str = "engine",
             fmu_sets: dict | None = None, fork: int = 0) -> dict:
    """One row of the table, given its grid point's `design_point`. Failures are rows with the reason. With
    ``fork`` paths the row also holds the :data:`FORK_MEASURES` of the paired forks over that many paths."""
    started = time.perf_counter()
    design, reason, design_time = design
    row = {"task": task.index, **task.parameters, "seed": task.seed}
    try:
        if design is None:
            raise _DesignFailed(reason)
        base = scenario_from_dict(scenario_data)
        scenario = task_scenario(base, task.parameters, task.seed)
        if backend == "engine":
            values = _engine_row(scenario, design)
        else:
            key = scenario_key(fmu_structure(base, task.parameters))
            values = _cosim_row(scenario, design, key, fmu_sets[key])
        if fork:
            values.update(_fork_row(scenario, design, fork))
        row.update(feasible=True, reason="", **values)
    except Exception as exc:  # noqa: BLE001 - a failed task is a result
        row.update(feasible=False, reason=str(exc) if isinstance(exc, _DesignFailed) else _reason(exc),
                   **dict.fromkeys(MEASURES + (FORK_MEASURES if fork else ()), math.nan))
    row["design_time"] = design_time
    row["wall_time"] = time.perf_counter() - started
    return row


#: dask settings for sweep workers. A co-simulation task is ~150 ms of Python
#: holding the GIL; the worker's own threads (the sampling profiler, the 20 ms
#: admin tick, the 100 ms memory monitor) and dask's aggressive malloc trim
#: (MALLOC_TRIM_THRESHOLD_=65536: mmap/munmap on every array) slowed the tasks of
#: a 2-worker LocalCluster by ~35 % and the designs up to 3x against the same work
#: in one process (example3, 60 seeds: sweep 9.4 s with dask's defaults, 6.6 s
#: with these). Apply the same settings to the workers of a remote cluster.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "5s",
    "distributed.nanny.pre-spawn-environ": {"MALLOC_TRIM_THRESHOLD_": None},
}


def local_cluster(workers: int):
    """A dask ``LocalCluster`` of ``workers`` single-threaded processes with `LOCAL_CLUSTER_CONFIG`; the worker
    processes ignore SIGINT, so Ctrl-C stops the driver alone, which then closes them."""
    import dask
    from distributed import LocalCluster
    with dask.config.set(LOCAL_CLUSTER_CONFIG), interrupts.children_ignore_sigint():
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=logging.ERROR)


def _check_scheduler(scheduler: str) -> None:
    if scheduler in ("local", "serial"):
        return
    from distributed.comm.addressing import parse_address, parse_host_port
    try:
        scheme, location = parse_address(scheduler)
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(location)
    except ValueError as error:
        raise InputError("scheduler", f"{scheduler!r} is neither 'local', 'serial' nor the address of a dask "
                         f"scheduler such as tcp://host:8786 ({error})") from None


def _client(cluster_or_address):
    """A dask Client; a scheduler that does not answer is the user's error, named as such."""
    from distributed import Client
    try:
        return Client(cluster_or_address)
    except (OSError, TimeoutError) as error:
        raise InputError("scheduler", f"no dask scheduler answered at {cluster_or_address}: {error}") from None


class _DesignFailed(FmuHinfError):
    """The grid point has no design; its reason is the row's reason."""


def run_sweep(scenario: Scenario, grid: dict, seeds: int, *, backend: str = "engine", scheduler: str = "local",
              workers: int = 2, folder: str = "fmu-build/sweep", native: bool = False, fmi: int = 2,
              table=None, resume: bool = False, progress=None, fork: int = 0) -> list[dict]:
    """Run every task of ``grid`` × ``seeds`` and return the rows in task order.

    Parameters
    ----------
    scenario : Scenario
    grid : dict
        Swept field → values (see `parse_grid`); empty for seeds only.
    seeds : int
        Seeds per grid point: the scenario's seed and the ``seeds − 1`` after it.
    backend : {"engine", "cosim"}
        The numpy engine, or the four FMUs through the fmpy master.
    scheduler : str
        ``"local"`` (a dask ``LocalCluster`` of ``workers`` single-threaded
        processes), ``"serial"`` (this process), or the address of a running
        dask scheduler (``tcp://host:8786``) whose workers have fmu-hinf installed.
    workers : int
        Workers of the ``LocalCluster``; ignored otherwise.
    folder : path
        Where the driver builds the FMU sets (cosim).
    native, fmi : bool, {2, 3}
        The cosim backend's FMUs: native C FMUs of this FMI version instead of the Python-source ones.
    table : path, optional
        A CSV that receives each row as its task finishes (see :class:`TableWriter`).
    resume : bool
        Keep the rows ``table`` already holds for tasks of this sweep and run only the others.
    progress : callable, optional
        Called with 1 after each finished task.
    fork : int
        With a number of paths, each task also runs the paired forks (:func:`~fmu_hinf.analysis.forks.run_fork`)
        over that many paths of its seed, and its row holds their :data:`FORK_MEASURES` (engine backend only).

    Returns
    -------
    list of dict
        One row per task, in task order; see `result_columns`.
    """
    if backend not in BACKENDS:
        raise InputError("backend", f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if seeds < 1:
        raise InputError("seeds", f"must be at least 1, got {seeds}")
    if scheduler == "local" and workers < 1:
        raise InputError("workers", f"must be at least 1, got {workers}")
    _check_scheduler(scheduler)
    if fork:
        from ..analysis.forks import check_fork
        if backend != "engine":
            raise InputError("fork", "the paired forks run on the engine's executors: use --backend engine")
        fork = as_count("fork", fork, minimum=2, why="a standard error needs two paths")
        check_fork(scenario)
    tasks = expand(grid, seeds, scenario.seed)
    for task in tasks:  # a bad value is the user's error, not a row
        task_scenario(scenario, task.parameters, task.seed)
    data = scenario_to_dict(scenario)
    if backend == "cosim":
        from ..fmu.build import variant_name
        variant_name(native=native, fmi=fmi)  # a bad combination fails before any work
    identity = sweep_identity(scenario, backend, native, fmi, fork)
    kept = []
    if resume and table is not None:  # the rows of the earlier run that are tasks of this sweep, renumbered
        index = {(point_key(task.parameters), task.seed): task for task in tasks}
        for row in finished_rows(table, grid, identity):
            task = index.pop((point_key({name: row[name] for name in grid}), row["seed"]), None)
            if task is not None:
                kept.append({**row, "task": task.index})
        tasks = [task for task in tasks if (point_key(task.parameters), task.seed) in index]
    writer = TableWriter(table, grid, identity, kept) if table is not None else None
    rows = list(kept)

    def finished(row: dict) -> None:
        rows.append(row)
        if writer is not None:
            writer.add(row)
        if progress:
            progress(1)

    if progress and kept:
        progress(len(kept))
    build = lambda: (build_fmu_sets(scenario, tasks, folder, native=native, fmi=fmi)  # noqa: E731
                     if backend == "cosim" and tasks else None)
    points = {point_key(task.parameters): task.parameters for task in tasks}
    cluster = None
    try:
        if scheduler == "serial" or not tasks:
            fmu_sets = build()
            designs = {key: design_point(data, parameters) for key, parameters in points.items()}
            for task in tasks:
                finished(run_task(task, data, designs[point_key(task.parameters)], backend, fmu_sets, fork))
        else:
            from distributed import as_completed
            cluster = local_cluster(workers) if scheduler == "local" else None
            with _client(cluster if cluster is not None else scheduler) as client:
                fmu_sets = build()  # after connecting: an unreachable scheduler fails before the build
                shared_data = client.scatter(data, broadcast=True)
                shared_sets = client.scatter(fmu_sets, broadcast=True) if fmu_sets else None
                designs = {key: client.submit(design_point, shared_data, parameters, pure=False)
                           for key, parameters in points.items()}
                futures = [client.submit(run_task, task, shared_data, designs[point_key(task.parameters)],
                                         backend, shared_sets, fork, pure=False) for task in tasks]
                for future in as_completed(futures):
                    finished(future.result())
    finally:
        if cluster is not None:
            cluster.close()
        if writer is not None:
            writer.close()
    return sorted(rows, key=lambda row: row["task"])


def summarise(rows: list[dict], grid: dict) -> list[dict]:
    """Per grid point: tasks, feasible tasks, mean per-stage RMS |e| over feasible seeds, first failure reason."""
    points = {}
    for row in rows:
        key = tuple(row[name] for name in grid)
        points.setdefault(key, []).append(row)
    summary = []
    for key, group in points.items():
        feasible = [row for row in group if row["feasible"]]
        mean = [float(np.mean([row[f"rms_e_{s}"] for row in feasible])) if feasible else math.nan for s in (1, 2, 3)]
        summary.append({"parameters": dict(zip(grid, key)), "tasks": len(group), "feasible": len(feasible),
                        "mean_rms_e": mean, "reason": next((row["reason"] for row in group if row["reason"]), ""),
                        **({"fork": _fork_point(feasible)} if group and FORK_MEASURES[0] in group[0] else {})})
    return summary


def _fork_point(rows: list[dict]) -> dict:
    """The fork measures of one grid point over its feasible seeds: per comparison the mean ratio, its standard
    error (the seeds' runs are independent: √(Σ se²)/k) and the mean fraction of paths the hybrid is better on."""
    point = {"k3_norm": float(np.mean([row["k3_norm"] for row in rows])) if rows else math.nan}
    for name, window in FORK_COMPARISONS:
        prefix = f"{name}_{window}"
        ratios = np.array([row[f"{prefix}_ratio"] for row in rows])
        errors = np.array([row[f"{prefix}_ratio_se"] for row in rows])
        point[prefix] = {"ratio": float(ratios.mean()) if rows else math.nan,
                         "ratio_se": float(np.sqrt((errors ** 2).sum()) / len(rows)) if rows else math.nan,
                         "p": float(np.mean([row[f"{prefix}_p"] for row in rows])) if rows else math.nan}
    return point


def _cell(value):
    return repr(value) if isinstance(value, float) else value


def write_table(rows: list[dict], path) -> Path:
    """The tidy table: one row per task (CSV), written aside and moved into place."""
    path = Path(path)
    columns = list(rows[0]) if rows else []
    staged = path.with_name(path.name + ".part")
    with open(staged, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: _cell(value) for key, value in row.items()})
    staged.replace(path)
    return path


def table_columns(grid: dict, fork: int = 0) -> list[str]:
    return ["task", *grid, "seed", *result_columns(fork)]


_COLUMN_TYPES = {"task": int, "seed": int, "feasible": lambda text: text == "True", "reason": str,
                 **{name: float for name in MEASURES + FORK_MEASURES + TIMING_COLUMNS}, **PARAMETERS}


def read_table(path, grid: dict, fork: int = 0) -> list[dict]:
    """The rows of a table written for this grid, typed as :func:`run_task` returns them."""
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames != table_columns(grid, fork):
            raise InputError("resume", f"{path} has the columns {reader.fieldnames}, not those of this grid "
                                       f"({table_columns(grid, fork)}); run without --resume")
        return [{name: _COLUMN_TYPES[name](text) for name, text in row.items()} for row in reader]


class TableWriter:
    """The table written as tasks finish, each row flushed at once: an interrupted sweep keeps what it finished.

    A sidecar ``.json`` names what the rows were made for (the scenario, the backend, the FMUs), so that
    ``--resume`` never mixes rows of another sweep into this one.
    """

    def __init__(self, path, grid: dict, identity: dict, rows: list[dict] = ()):
        self.path, self.columns = Path(path), table_columns(grid, identity.get("fork", 0))
        self.path.with_suffix(".json").write_text(json.dumps(identity, sort_keys=True), encoding="utf-8")
        self.handle = open(self.path, "w", newline="", encoding="utf-8")
        self.writer = csv.DictWriter(self.handle, fieldnames=self.columns)
        self.writer.writeheader()
        for row in rows:
            self.add(row)

    def add(self, row: dict) -> None:
        self.writer.writerow({key: _cell(value) for key, value in row.items()})
        self.handle.flush()

    def close(self) -> None:
        self.handle.close()


def sweep_identity(scenario: Scenario, backend: str, native: bool, fmi: int, fork: int = 0) -> dict:
    """What a sweep's rows depend on besides their own parameters and seed."""
    return {"scenario": scenario_key(scenario), "backend": backend,
            "fmus": None if backend == "engine" else ("native", fmi) if native else "python",
            **({"fork": fork} if fork else {})}


def finished_rows(path, grid: dict, identity: dict) -> list[dict]:
    """The rows of an earlier run of the same sweep in ``path`` (none if there is no table)."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        previous = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        previous = None
    if previous != identity:
        raise InputError("resume", f"{path} holds the rows of another sweep (another scenario, backend or FMUs); "
                                   f"run without --resume, or give another folder")
    return read_table(path, grid, identity.get("fork", 0))


def _interval(sample: np.ndarray) -> tuple[float, float]:
    """Mean and Student-t 95 % half-width over the seeds of one grid point (0 for a single seed)."""
    from scipy.stats import t as student_t
    if sample.size == 0:
        return float("nan"), 0.0
    if sample.size == 1:
        return float(sample[0]), 0.0
    return float(sample.mean()), float(student_t.ppf(0.975, sample.size - 1) * sample.std(ddof=1)
                                       / np.sqrt(sample.size))


def sweep_figure(rows: list[dict], grid: dict, name: str):
    """The figure of one swept parameter: each stage's RMS |e| at every grid point, mean and 95 % interval over
    the seeds, on a linear axis from 0 (a log axis cut off the lower whiskers of intervals that reach below 0,
    as they do with few seeds).

    Points are never pooled over the other swept parameters: each combination of them is a line of its own.
    A grid point where the design was infeasible is marked with a red ✕ on the axis (and named in the legend).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    values, numeric, position, others, groups = _layout(rows, grid, name)
    figure, axes = plt.subplots(1, 3, figsize=(13, 4), sharex=True, squeeze=False)
    for stage, axis in zip((1, 2, 3), axes[0]):
        marked = False
        lowest = 0.0
        for g, group in enumerate(groups):
            members = [row for row in rows if tuple(row[other] for other in others) == group]
            tag = ", ".join(f"{other} = {value}" for other, value in zip(others, group)) or "all seeds"
            means, errors, infeasible = [], [], []
            for value in values:
                at = [row for row in members if row[name] == value]
                sample = np.array([row[f"rms_e_{stage}"] for row in at if row["feasible"]])
                mean, half = _interval(sample[np.isfinite(sample)])
                means.append(mean), errors.append(half)
                if np.isfinite(mean):
                    lowest = min(lowest, mean - half)
                if any(not row["feasible"] for row in at):
                    infeasible.append(position[value])
            xs = [position[value] for value in values]
            colour = plt.get_cmap("tab10")(g % 10)
            axis.errorbar(xs, means, yerr=errors, marker="o", capsize=3, color=colour, label=tag)
            if infeasible:
                axis.plot(infeasible, [0.0] * len(infeasible), "x", color="red", markersize=9, clip_on=False,
                          transform=axis.get_xaxis_transform(),
                          label=None if marked else "infeasible design (some seed)")
                marked = True
        axis.set(xlabel=name, title=f"stage {stage}")
        axis.set_ylim(bottom=lowest * 1.05)  # from 0, or lower where an interval reaches below it
        if not numeric:
            axis.set_xticks([position[value] for value in values], [str(value) for value in values])
    axes[0, 0].set_ylabel("RMS |e| (mean, 95 % interval over seeds)")
    # feasibility is a property of the task, not of the stage: the first axes hold every label
    return _finished(figure, axes, f"RMS |e| by stage against {name}")


def _layout(rows: list[dict], grid: dict, name: str) -> tuple:
    """What a figure against one swept parameter is laid out by: its values, whether they are numbers, their
    positions on the axis, the other swept parameters and the combinations of theirs (a line each)."""
    values = grid[name]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    position = {value: (float(value) if numeric else float(i)) for i, value in enumerate(values)}
    others = [other for other in grid if other != name]
    return values, numeric, position, others, sorted({tuple(row[other] for other in others) for row in rows}, key=str)


def _finished(figure, axes, title: str):
    """The legend of the first axes beside the figure (it holds every label), the title, the layout."""
    figure.legend(*axes[0, 0].get_legend_handles_labels(), fontsize="small", loc="upper left",
                  bbox_to_anchor=(1.0, 0.95))
    figure.suptitle(title)
    figure.tight_layout()
    return figure


def sweep_fork_figure(rows: list[dict], grid: dict, name: str):
    """The paired forks against one swept parameter: each :data:`FORK_COMPARISONS` entry's RMS ratio at every grid
    point with its 95 % interval (over the tasks' paths and seeds), a line per combination of the other swept
    parameters, and the ratio 1 (no difference) marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..analysis.performance import Z95
    values, numeric, position, others, groups = _layout(rows, grid, name)
    figure, axes = plt.subplots(1, len(FORK_COMPARISONS), figsize=(4.2 * len(FORK_COMPARISONS), 4), squeeze=False)
    for (comparison, window), axis in zip(FORK_COMPARISONS, axes[0]):
        prefix = f"{comparison}_{window}"
        for g, group in enumerate(groups):
            xs, means, halves = [], [], []
            for value in values:
                at = [row for row in rows if row["feasible"] and row[name] == value
                      and tuple(row[other] for other in others) == group]
                point = _fork_point(at)[prefix] if at else None
                if point is not None and np.isfinite(point["ratio"]):
                    xs.append(position[value]), means.append(point["ratio"]), halves.append(Z95 * point["ratio_se"])
            tag = ", ".join(f"{other} = {value}" for other, value in zip(others, group)) or "all seeds"
            axis.errorbar(xs, means, yerr=halves, marker="o", capsize=3, color=plt.get_cmap("tab10")(g % 10),
                          label=tag)
        axis.axhline(1.0, color="tab:red", linewidth=1)
        axis.set(xlabel=name, title=f"{FORK_TITLES[prefix]} (window {window})")
        axis.title.set_fontsize("medium")
        if not numeric:
            axis.set_xticks([position[value] for value in values], [str(value) for value in values])
    axes[0, 0].set_ylabel("ratio of RMS |e| (below 1: the hybrid is better)")
    return _finished(figure, axes, f"paired forks against {name}")


def write_plots(rows: list[dict], grid: dict, folder) -> list[str]:
    """`sweep_figure` of every swept parameter, as ``sweep_NAME.png`` in ``folder`` (and, when the rows hold the
    paired forks, `sweep_fork_figure` as ``sweep_fork_NAME.png``)."""
    import matplotlib.pyplot as plt
    files = []
    forks = bool(rows) and FORK_MEASURES[0] in rows[0]
    for name in grid:
        for kind, draw in (("sweep", sweep_figure), ("sweep_fork", sweep_fork_figure if forks else None)):
            if draw is None:
                continue
            figure = draw(rows, grid, name)
            path = Path(folder) / f"{kind}_{name}.png"
            figure.savefig(path, dpi=110, bbox_inches="tight")
            plt.close(figure)
            files.append(str(path))
    return files
