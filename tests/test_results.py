"""A run's results folder read back in Python: what the run wrote, to the last bit, or an error that says why not."""

import json

import numpy as np
import pytest

from fmu_hinf import InputError, load_result
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.app.reports import write_results
from fmu_hinf.cosim.master import Cosimulation

UNITS = {"x": ["m", "m/s", "m"], "u": "N"}


def engine_run(scenario) -> Cosimulation:
    """A one-path run of the numpy engine in the form the master returns (no FMUs needed to write its folder)."""
    trajectory = simulate(scenario, 1)
    changes = np.flatnonzero(np.diff(trajectory.stage)) + 1
    switches = [{"time": float(trajectory.t[k]), "stage": int(trajectory.stage[k]),
                 "expected": int(trajectory.stage[k])} for k in [0, *changes]]
    return Cosimulation(scenario.name, scenario.seed, "gauss-seidel", "master", trajectory, {"rho_K3": 0.5},
                        switches, 0.1, trajectory.t.size - 1)


@pytest.fixture
def written(scenarios, tmp_path):
    scenario = scenarios["example2"].replace(units=UNITS)
    run = engine_run(scenario)
    return run, write_results(tmp_path / "run", run, scenario, plots=False), tmp_path / "run"


def test_load_result_gives_back_the_arrays_the_run_wrote_bit_for_bit(written):
    run, data, folder = written
    result = load_result(folder)
    for name in ("t", "x", "xr", "u", "v", "dW", "stage"):
        assert np.array_equal(getattr(result.trajectory, name), getattr(run.trajectory, name)), name
    assert np.array_equal(result["e[2]"], run.trajectory.e[0, :, 1])
    assert result.trajectory.stage_rms_e()[0].tolist() == data["stage_rms_e"]
    assert result.summary == json.loads((folder / "summary.json").read_text())
    assert result.columns[:4] == ("time", "x[1]", "x[2]", "x[3]") and result.columns[-1] == "v3[1]"


def test_load_result_gives_each_column_its_unit_and_the_stage_windows(written, scenarios):
    _, _, folder = written
    result = load_result(folder)
    assert result.unit("time") == "s" and result.unit("x[2]") == "m/s" and result.unit("e[3]") == "m"
    assert result.label("u[1]") == "u[1] [N]" and result.label("dW") == "dW" and result.unit("stage") == ""
    scenario = scenarios["example2"]
    assert result.windows == ((1, scenario.t0, scenario.tN), (2, scenario.tN, scenario.T1),
                              (3, scenario.T1, scenario.Tf))
    assert result.windows[2].stage == 3 and result.figures == {}
    with pytest.raises(InputError, match=r"column: 'x\[4\]' is not a column"):
        result["x[4]"]


def test_a_folder_that_is_not_a_runs_results_is_refused_saying_why(written, tmp_path):
    _, _, folder = written
    with pytest.raises(InputError, match="is not a folder") as info:
        load_result(tmp_path / "nowhere")
    assert info.value.field == "folder"
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="has no trajectory.csv: not a results folder of fmu-hinf run"):
        load_result(tmp_path / "empty")
    csv = folder / "trajectory.csv"
    original = csv.read_text()
    # the CSV another master writes of the same loop
    csv.write_text('"time","plant::x[1][REAL]","controller::stage[INT]"\n0.0,3.0,1\n0.01,2.9,1\n')
    with pytest.raises(InputError, match="is not the trajectory of an fmu-hinf run: its columns are time, "
                                         r"plant::x\[1\]\[REAL\]") as info:
        load_result(folder)
    assert info.value.field == "trajectory.csv"
    lines = original.splitlines()
    csv.write_text("\n".join(lines[:2] + [lines[2].replace(lines[2].split(",")[1], "oops", 1)] + lines[3:]) + "\n")
    with pytest.raises(InputError, match="holds something other than numbers"):
        load_result(folder)
    csv.write_text("\n".join(lines[:1] + lines[2:3] + lines[1:2] + lines[3:]) + "\n")
    with pytest.raises(InputError, match="the times do not increase"):
        load_result(folder)
    csv.write_text(original)
    summary = folder / "summary.json"
    data = json.loads(summary.read_text())
    summary.write_text(json.dumps({key: value for key, value in data.items() if key != "switches"}))
    with pytest.raises(InputError, match="has no 'switches' of the right type") as info:
        load_result(folder)
    assert info.value.field == "summary.json"
    summary.write_text("{not json")
    with pytest.raises(InputError, match="cannot read"):
        load_result(folder)
    summary.write_text(json.dumps({**data, "units": {"x[9]": "m"}}))
    with pytest.raises(InputError, match="not of the same run"):
        load_result(folder)
