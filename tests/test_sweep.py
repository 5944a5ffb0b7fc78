"""Sweeps on dask.distributed: deterministic tables, failed tasks as rows, FMUs reused per worker."""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from fmu_hinf.core.errors import InputError
from fmu_hinf.app.sweep import (MEASURES, TIMING_COLUMNS, expand, parse_grid, run_sweep, scenario_key, summarise,
                            task_scenario, write_table)

distributed = pytest.importorskip("distributed")


def without_timings(rows):
    return [{key: value for key, value in row.items() if key not in TIMING_COLUMNS} for row in rows]


def same_rows(first, second) -> bool:
    """Equal to the last bit, NaN equal to NaN (a failed task's numbers are NaN)."""
    return repr(without_timings(first)) == repr(without_timings(second))


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as local:
        yield local


def test_parse_grid_types_and_errors():
    assert parse_grid(["rho=0.8, 0.9", "T1=2,3", "method=lmi,riccati"]) == {
        "rho": [0.8, 0.9], "T1": [2.0, 3.0], "method": ["lmi", "riccati"]}
    for specs, field in ((["gamma=1"], "grid"), (["rho="], "grid.rho"), (["rho=0.8,x"], "grid.rho"),
                         (["rho=0.8,0.80"], "grid.rho"), (["T1=2", "T1=3"], "grid.T1")):
        with pytest.raises(InputError) as error:
            parse_grid(specs)
        assert error.value.field == field


def test_expand_is_grid_times_seeds_in_a_fixed_order():
    tasks = expand({"rho": [0.8, 0.9], "T1": [2.0, 3.0]}, 3, base_seed=10)
    assert len(tasks) == 12 and [task.index for task in tasks] == list(range(12))
    assert tasks[0].parameters == {"rho": 0.8, "T1": 2.0} and tasks[0].seed == 10
    assert tasks[4].parameters == {"rho": 0.8, "T1": 3.0} and tasks[4].seed == 11
    assert [task.seed for task in expand({}, 2, 5)] == [5, 6]


def test_tn_truncates_the_observation_and_refuses_to_extend_it(scenarios):
    scenario = scenarios["example1"]
    short = task_scenario(scenario, {"tN": 0.5}, 3)
    assert short.times[-1] == pytest.approx(0.5) and short.Xr.shape[1] == short.times.size == 11
    assert short.seed == 3 and scenario_key(short) != scenario_key(scenario)
    with pytest.raises(InputError, match="after the last observation sample") as error:
        task_scenario(scenario, {"tN": 2.0}, 3)
    assert error.value.field == "grid.tN"


def test_bad_values_fail_the_sweep_up_front_not_as_rows(scenarios):
    with pytest.raises(InputError) as error:
        run_sweep(scenarios["example1"], {"rho": [-1.0]}, 1, scheduler="serial")
    assert error.value.field == "rho"
    with pytest.raises(InputError) as error:
        run_sweep(scenarios["example1"], {}, 0, scheduler="serial")
    assert error.value.field == "seeds"
    with pytest.raises(InputError) as error:
        run_sweep(scenarios["example1"], {}, 1, backend="modelica", scheduler="serial")
    assert error.value.field == "backend"


def test_a_bad_or_unreachable_scheduler_is_named(scenarios, tmp_path):
    with pytest.raises(InputError, match="address of a dask scheduler") as error:
        run_sweep(scenarios["example1"], {}, 1, scheduler="localhost")
    assert error.value.field == "scheduler"
    import dask
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}), \
            pytest.raises(InputError, match="no dask scheduler answered") as error:
        run_sweep(scenarios["example1"], {}, 1, backend="cosim", scheduler="tcp://127.0.0.1:1", folder=tmp_path)
    assert error.value.field == "scheduler" and not any(tmp_path.iterdir())  # refused before building FMUs


def test_infeasible_grid_point_is_a_row_with_its_reason(scenarios):
    rows = run_sweep(scenarios["example1"], {"rho": [0.05, 1.0]}, 2, scheduler="serial")
    failed, feasible = rows[:2], rows[2:]
    for row in failed:
        assert row["feasible"] is False and row["rho"] == 0.05
        assert "infeasible" in row["reason"] and "the smallest ρ both stages meet is 0.740291" in row["reason"]
        assert all(math.isnan(row[name]) for name in MEASURES)
    for row in feasible:
        assert row["feasible"] is True and row["reason"] == ""
        assert all(np.isfinite(row[name]) and row[name] >= 0 for name in MEASURES)
    summary = summarise(rows, {"rho": [0.05, 1.0]})
    assert [point["feasible"] for point in summary] == [0, 2] and "infeasible" in summary[0]["reason"]


@pytest.mark.slow
def test_engine_sweep_on_two_workers_equals_the_serial_sweep(scenarios):
    grid = {"rho": [0.05, 1.0], "tN": [0.5, 1.0]}
    serial = run_sweep(scenarios["example1"], grid, 3, scheduler="serial")
    parallel = run_sweep(scenarios["example1"], grid, 3, scheduler="local", workers=2)
    assert len(serial) == 12 and same_rows(serial, parallel)
    # seeds differ, grid points differ: the table is not trivially constant
    assert len({row["rms_e_3"] for row in serial if row["feasible"]}) == 6


@pytest.mark.slow
def test_flat_effort_optimum_is_identical_on_workers_and_in_a_threaded_process(scenarios):
    # the effort-weighted K3 of Example 3 moves in the 8th digit with the BLAS thread count
    grid = {"theorem3": ["effort"], "rho": [1.0, 2.0]}
    serial = run_sweep(scenarios["example3"], grid, 1, scheduler="serial")
    parallel = run_sweep(scenarios["example3"], grid, 1, scheduler="local", workers=2)
    assert all(row["feasible"] for row in serial) and same_rows(serial, parallel)


@pytest.mark.slow
def test_cosim_sweep_on_an_existing_cluster_equals_serial_and_reuses_one_master_per_worker(scenarios, cluster, tmp_path):
    grid = {"rho": [1.0, 1.5]}
    with distributed.Client(cluster) as client:
        client.run(lambda dask_worker: vars(dask_worker).pop("fmu_hinf_state", None))
        parallel = run_sweep(scenarios["example1"], grid, 3, backend="cosim", scheduler=cluster.scheduler_address,
                             folder=tmp_path)
        masters = client.run(lambda dask_worker: len(dask_worker.fmu_hinf_state.get("masters", {})))
    serial = run_sweep(scenarios["example1"], grid, 3, backend="cosim", scheduler="serial", folder=tmp_path)
    assert same_rows(serial, parallel) and all(row["feasible"] for row in serial)
    # each worker that ran tasks loaded the FMUs once and reset them for every further task
    assert sorted(masters.values())[-1] == 1 and sum(masters.values()) >= 1
    # the co-simulation (Gauss–Seidel master) and the engine agree on the same design and seed
    engine = run_sweep(scenarios["example1"], grid, 3, scheduler="serial")
    for mine, theirs in zip(serial, engine):
        for name in MEASURES:
            assert mine[name] == pytest.approx(theirs[name], rel=1e-10, abs=1e-14)


@pytest.mark.slow
def test_cosim_tasks_take_t1_h_and_tn_from_the_grid(scenarios, tmp_path):
    # a field the FMUs ignored would leave the cosim row at the scenario's value, unlike the engine's
    changed = {"T1": [2.5], "h": [0.02], "tN": [0.5]}
    cosim = run_sweep(scenarios["example1"], changed, 1, backend="cosim", scheduler="serial", folder=tmp_path)
    engine = run_sweep(scenarios["example1"], changed, 1, scheduler="serial")
    unchanged = run_sweep(scenarios["example1"], {}, 1, scheduler="serial")
    for name in MEASURES:
        assert cosim[0][name] == pytest.approx(engine[0][name], rel=1e-10, abs=1e-14)
        assert engine[0][name] != pytest.approx(unchanged[0][name], rel=1e-3)


def test_write_table_round_trips_the_numbers(scenarios, tmp_path):
    rows = run_sweep(scenarios["example1"], {"rho": [0.05, 1.0]}, 1, scheduler="serial")
    path = write_table(rows, tmp_path / "sweep.csv")
    with open(path, newline="") as handle:
        read = list(csv.DictReader(handle))
    assert [row["task"] for row in read] == ["0", "1"] and read[0]["feasible"] == "False"
    assert float(read[1]["rms_e_3"]) == rows[1]["rms_e_3"] and math.isnan(float(read[0]["rms_e_2"]))


@pytest.mark.slow
def test_cli_sweep_writes_table_and_plots(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "fmu_hinf", "sweep", "example1", "--grid", "rho=0.05,1.0",
                           "--grid", "T1=3,4", "--seeds", "2", "--scheduler", "serial", "-o", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "8 tasks (4 grid points × 2 seeds)" in done.stdout and "0/2" in done.stdout
    assert (out / "sweep.csv").exists() and (out / "sweep_rho.png").exists() and (out / "sweep_T1.png").exists()
    with open(out / "sweep.csv", newline="") as handle:
        assert len(list(csv.DictReader(handle))) == 8
    bad = subprocess.run([sys.executable, "-m", "fmu_hinf", "sweep", "example1", "--grid", "gamma=1"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "grid" in bad.stderr and "Traceback" not in bad.stderr


def test_samples_stage2_length_and_noise_become_scenario_fields(scenarios):
    scenario = scenarios["example1"]
    task = task_scenario(scenario, {"samples": 5, "stage2_length": 0.5, "noise": 0.0}, 2)
    assert task.times.tolist() == pytest.approx([0.0, 0.25, 0.5, 0.75, 1.0]) and task.tN == scenario.tN
    assert task.Xr[:, -1] == pytest.approx(scenario.Xr[:, -1]) and task.T1 == pytest.approx(1.5)
    assert not task.plant.A1.any() and not task.plant.B2.any() and (task.plant.A == scenario.plant.A).all()
    # tN first, then the samples of what is left: T1 − tN follows the new tN
    shorter = task_scenario(scenario, {"tN": 0.5, "samples": 6, "stage2_length": 1.0}, 2)
    assert shorter.times.tolist() == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5]) and shorter.T1 == pytest.approx(1.5)
    for parameters, reason in (({"samples": 4}, r"choose from \[21, 11, 6, 5, 3, 2\]"),
                               ({"stage2_length": 1.0, "T1": 4.0}, "not both"), ({"noise": -1.0}, "at least 0")):
        with pytest.raises(InputError, match=reason):
            task_scenario(scenario, parameters, 2)


def test_a_fork_sweep_adds_the_paired_ratios_and_resumes_only_its_own_table(scenarios, tmp_path):
    from fmu_hinf.app.sweep import FORK_MEASURES, read_table, table_columns
    grid = {"theorem3": ["min-norm", "effort"]}
    table = tmp_path / "sweep.csv"
    rows = run_sweep(scenarios["example1"], grid, 1, scheduler="serial", fork=300, table=table)
    minimum, effort = rows
    # on Example 1 the open loop attains ρ in stage 3: min-norm's K3 = 0 loses to staying in stage 2, effort's wins
    assert minimum["k3_norm"] == 0 and minimum["T1_3_ratio"] - 3 * minimum["T1_3_ratio_se"] > 1
    assert effort["k3_norm"] > 0.4 and effort["T1_3_ratio"] + 3 * effort["T1_3_ratio_se"] < 1
    assert effort["T1_3_p"] == 1.0 and minimum["T1_3_p"] == 0.0
    assert all(name in rows[0] for name in FORK_MEASURES)
    read = read_table(table, grid, 300)  # every number back to the last bit, typed
    assert list(read[0]) == table_columns(grid, 300) and without_timings(read) == without_timings(rows)
    with pytest.raises(InputError) as error:  # a table without the fork columns is another sweep's
        run_sweep(scenarios["example1"], grid, 1, scheduler="serial", table=table, resume=True)
    assert error.value.field == "resume"
    with pytest.raises(InputError) as error:
        run_sweep(scenarios["example1"], grid, 1, scheduler="serial", backend="cosim", fork=300)
    assert error.value.field == "fork"
