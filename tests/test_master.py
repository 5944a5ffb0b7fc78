"""The fmpy master: equivalence with the engine, orderings, stage switching, the fork, the CLI run."""

import json
import logging
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fmpy.util import read_csv

from conftest import EXAMPLES
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.core.errors import CosimulationError, InputError
from fmu_hinf.cosim.master import Master, run_cosimulation

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", EXAMPLES)
def test_gauss_seidel_cosimulation_equals_the_numpy_engine(built, scenarios, name):
    cosim = run_cosimulation(scenarios[name], built[name])
    engine = simulate(scenarios[name], 1)
    assert np.abs(cosim.trajectory.x[0] - engine.x[0]).max() <= 1e-10
    assert np.abs(cosim.trajectory.xr[0] - engine.xr[0]).max() <= 1e-10
    assert np.abs(cosim.trajectory.u[0] - engine.u[0]).max() <= 1e-10


@pytest.mark.parametrize("name", EXAMPLES)
def test_jacobi_equals_the_engine_with_a_one_step_delayed_control(built, scenarios, name):
    cosim = run_cosimulation(scenarios[name], built[name], ordering="jacobi")
    engine = simulate(scenarios[name], 1, control_delay=1)
    assert np.abs(cosim.trajectory.x[0] - engine.x[0]).max() <= 1e-10
    assert np.abs(cosim.trajectory.u[0] - engine.u[0]).max() <= 1e-10
    # and it is not the undelayed run: the difference between the orderings is the delay, nothing else
    assert np.abs(cosim.trajectory.x[0] - simulate(scenarios[name], 1).x[0]).max() > 1e-6


def test_the_exogenous_source_fmu_gives_the_masters_numbers(built, scenarios):
    master = run_cosimulation(scenarios["example2"], built["example2"], exogenous="master")
    source = run_cosimulation(scenarios["example2"], built["example2"], exogenous="fmu")
    assert np.array_equal(master.trajectory.dW, source.trajectory.dW)
    assert np.array_equal(master.trajectory.v, source.trajectory.v)
    assert np.array_equal(master.trajectory.x, source.trajectory.x)


def test_a_seed_changes_the_noise_and_is_reported(built, scenarios):
    one, two = (run_cosimulation(scenarios["example1"], built["example1"], seed=seed) for seed in (3, 4))
    assert one.seed == 3 and not np.array_equal(one.trajectory.dW, two.trajectory.dW)
    assert np.array_equal(one.trajectory.dW, simulate(scenarios["example1"], 1, seed=3).dW)


def test_stage_switches_are_logged_and_checked_against_the_schedule(built, scenarios, caplog):
    scenario = scenarios["example1"]
    with caplog.at_level(logging.INFO, logger="fmu_hinf.cosim.master"):
        result = run_cosimulation(scenario, built["example1"])
    assert [(s["time"], s["stage"]) for s in result.switches] == [(0.0, 1), (scenario.tN, 2), (scenario.T1, 3)]
    assert "controller reports stage 3" in caplog.text
    with Master(scenario, built["example1"]) as master:
        master.initialize()
        master.units["controller"].set("T1", 2.0)  # the controller now disagrees with the schedule
        with pytest.raises(CosimulationError, match="reports stage 3, the schedule says 2"):
            master.run()


@pytest.mark.parametrize("name", EXAMPLES)
def test_the_fork_compares_stage_3_with_staying_in_stage_2_under_the_same_noise(built, scenarios, name):
    result = run_cosimulation(scenarios[name], built[name], fork=True)
    fork = result.fork
    assert fork["T1"] == scenarios[name].T1
    assert fork["stage3"]["rms_e"] > 0 and fork["stay_in_stage2"]["rms_e"] > 0
    # the scheduled branch is the plain run: the fork did not disturb it
    plain = run_cosimulation(scenarios[name], built[name])
    assert np.array_equal(result.trajectory.x, plain.trajectory.x)
    assert fork["stage3"]["rms_e"] == pytest.approx(plain.stage_rms_e()[2], rel=1e-12)


def run_cli(*arguments, cwd):
    return subprocess.run([sys.executable, "-m", "fmu_hinf", *arguments], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_fmu_hinf_run_writes_csv_json_and_six_figures(built, scenarios, tmp_path):
    result = run_cli("run", "example1", "--fmus", str(built["example1"].folder), "--json", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    folder = tmp_path / "results" / "example1"
    assert sorted(p.name for p in folder.glob("*.png")) == ["certificates.png", "control.png", "disturbances.png",
                                                             "error.png", "fork.png", "states.png"]
    assert json.loads((folder / "summary.json").read_text())["fork"] == summary["fork"]
    table = read_csv(folder / "trajectory.csv")
    scenario = scenarios["example1"]
    assert {"time", "x[1]", "xr[1]", "u[1]", "e[1]", "stage", "dW", "v1[1]", "v2[1]", "v3[1]"} <= set(table.dtype.names)
    stage = table["stage"]
    first2, first3 = np.argmax(stage == 2), np.argmax(stage == 3)
    assert table["time"][first2] == scenario.tN and table["time"][first3] == scenario.T1
    assert np.all(stage[:first2] == 1) and np.all(stage[first2:first3] == 2) and np.all(stage[first3:] == 3)
    assert summary["stage_rms_e"][0] > summary["stage_rms_e"][2]
    for key in ("Ar_hat", "K2", "K3", "cert2_max_eig", "cert3_max_eig", "wall_time", "steps_per_second", "seed"):
        assert key in summary


def test_processes_that_ran_the_master_exit_with_status_zero_twenty_times(built, tmp_path):
    arguments = ("run", "example1", "--fmus", str(built["example1"].folder), "--no-plots", "--json")
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda k: run_cli(*arguments, "-o", str(tmp_path / f"run{k}"), cwd=tmp_path),
                                range(20)))
    assert [r.returncode for r in results] == [0] * 20, [r.stderr[-500:] for r in results if r.returncode]
    first = json.loads(results[0].stdout)["stage_rms_e"]
    assert all(json.loads(r.stdout)["stage_rms_e"] == first for r in results)


def test_unknown_ordering_is_named(built, scenarios):
    with pytest.raises(InputError) as info:
        run_cosimulation(scenarios["example1"], built["example1"], ordering="random")
    assert info.value.field == "ordering"


def test_reset_reruns_the_same_fmus_as_a_fresh_run_and_refuses_a_scenario_they_do_not_fit(built, scenarios):
    fresh = run_cosimulation(scenarios["example1"], built["example1"], seed=5)
    with Master(scenarios["example1"], built["example1"]) as master:
        master.initialize(3)
        master.run()
        master.reset()
        master.initialize(5)
        again, _ = master.run()
        assert np.array_equal(again.x, fresh.trajectory.x) and np.array_equal(again.u, fresh.trajectory.u)
        with pytest.raises(InputError, match="does not fit the loaded FMUs") as error:
            master.reset(scenarios["example2"])
        assert error.value.field == "scenario"
