"""Your plant in our master: a plant FMU of someone else's, or an SSP package, run by fmu-hinf's master with the
recording, the fork and the figures — the same numbers as our own plant when it is ours renamed."""

import json
import re
import zipfile

import numpy as np
import pytest

from conftest import renamed_plant
from fmu_hinf import InputError, load_result
from fmu_hinf.app.cli import main
from fmu_hinf.cosim.master import run_cosimulation
from fmu_hinf.cosim.wiring import own_plant

pytestmark = pytest.mark.slow  # every test here co-simulates FMUs

RENAMES = {f"x[{i}]": f"position{i}" for i in (1, 2, 3)} | {f"u[{i}]": f"force{i}" for i in (1, 2, 3)}
QUIET = {"dW": "my_noise", "v1[1]": "gust", "v2[1]": "wave"}


@pytest.fixture(scope="module")
def ours(built_native, scenarios):
    """Example 2 on the native FMI 2.0 FMUs with our own plant, forked at T1."""
    return run_cosimulation(scenarios["example2"], built_native["example2", 2], fork=True)


def assert_same_run(run, reference):
    for name in ("x", "xr", "u", "v", "dW"):
        value, expected = getattr(run.trajectory, name), getattr(reference.trajectory, name)
        assert np.all(np.abs(value - expected) <= 1e-12 * np.abs(expected).max()), name
    assert np.array_equal(run.trajectory.stage, reference.trajectory.stage)
    assert run.fork["ratio_rms"] == pytest.approx(reference.fork["ratio_rms"], rel=1e-12)
    stayed = np.isfinite(reference.stay.x)  # the continuation in stage 2 from T1 on
    assert np.array_equal(np.isfinite(run.stay.x), stayed)
    assert np.all(np.abs(run.stay.x - reference.stay.x)[stayed] <= 1e-12 * np.abs(reference.stay.x[stayed]).max())


def test_our_plant_renamed_in_our_master_gives_the_run_of_our_own_plant(built_native, scenarios, ours, tmp_path):
    mine = renamed_plant(built_native["example2", 2]["plant"], tmp_path / "MyPlant.fmu", RENAMES)
    run = run_cosimulation(scenarios["example2"], built_native["example2", 2], fork=True,
                           plant=own_plant(scenarios["example2"], mine, RENAMES))
    assert_same_run(run, ours)
    assert run.plant == {"fmu": "MyPlant.fmu", "fmi": 2, "connect": {**RENAMES, "dW": "dW", "v1[1]": "v1[1]",
                                                                      "v2[1]": "v2[1]"}, "own_noise": []}


def test_an_fmi3_plant_runs_with_the_fmi2_units_and_gives_the_same_run(built_native, scenarios, ours, tmp_path):
    scenario = scenarios["example2"]
    run = run_cosimulation(scenario, built_native["example2", 2], fork=True,
                           plant=own_plant(scenario, built_native["example2", 3]["plant"]))
    assert_same_run(run, ours)
    # and renamed: its arrays are variables of their own, whose elements the connectors name
    mine = renamed_plant(built_native["example2", 3]["plant"], tmp_path / "My3.fmu", {"x": "position", "u": "force"})
    names = {f"x[{i}]": f"position[{i}]" for i in (1, 2, 3)} | {f"u[{i}]": f"force[{i}]" for i in (1, 2, 3)}
    run = run_cosimulation(scenario, built_native["example2", 2], fork=True, plant=own_plant(scenario, mine, names))
    assert_same_run(run, ours)
    assert run.plant["fmi"] == 3
    with pytest.raises(InputError, match=r"My3.fmu's force has 3 elements and the plant's inputs set 2 of them; an "
                                         "FMI 3.0 array is set whole"):
        own_plant(scenario, mine, {**names, "u[3]": "force[2]"})


def test_the_command_line_runs_your_plant_and_writes_what_it_ran(built_native, ours, tmp_path, capsys):
    mine = renamed_plant(built_native["example2", 2]["plant"], tmp_path / "MyPlant.fmu", RENAMES)
    connect = [option for pair in RENAMES.items() for option in ("--connect", "=".join(pair))]
    status = main(["run", "example2", "--native", "--fmus", str(built_native["example2", 2].folder), "--plant",
                   str(mine), *connect, "-o", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert status == 0 and "  plant: MyPlant.fmu (FMI 2.0)\n" in out and "fork at T1 = 3" in out
    result = load_result(tmp_path / "run")
    assert np.array_equal(result.trajectory.x, ours.trajectory.x) and "fork" in result.figures
    assert result.summary["plant"]["connect"]["x[2]"] == "position2"


def test_a_plant_that_brings_its_own_noise_runs_with_those_inputs_unconnected(built_native, scenarios, tmp_path):
    scenario = scenarios["example1"]
    quiet = renamed_plant(built_native["example1", 2]["plant"], tmp_path / "Quiet.fmu", QUIET)
    run = run_cosimulation(scenario, built_native["example1", 2], fork=True, plant=own_plant(scenario, quiet))
    assert run.plant["own_noise"] == ["dW", "v1[1]", "v2[1]"] and set(run.plant["connect"]) == {"x[1]", "u[1]"}
    # what the plant did not take is not recorded as if it had moved it; the reference's v3 is
    assert np.isnan(run.trajectory.dW).all() and np.isnan(run.trajectory.v[..., :2]).all()
    assert np.isfinite(run.trajectory.v[..., 2]).all() and np.isfinite(run.trajectory.x).all()
    with_noise = run_cosimulation(scenario, built_native["example1", 2])
    assert np.abs(run.trajectory.x - with_noise.trajectory.x).max() > 1e-3  # our noise did not reach it


def test_a_plant_without_fmu_state_runs_without_the_fork_and_says_so(built_native, tmp_path, capsys):
    stateless = renamed_plant(built_native["example1", 2]["plant"], tmp_path / "Stateless.fmu", {},
                              {"canGetAndSetFMUstate": "false"})
    status = main(["run", "example1", "--native", "--fmus", str(built_native["example1", 2].folder), "--plant",
                   str(stateless), "-o", str(tmp_path / "run")])
    out = capsys.readouterr().out
    note = "no fork at T1: Stateless.fmu cannot save and restore its FMU state"
    assert status == 0 and f"  {note}" in out
    result = load_result(tmp_path / "run")
    assert result.summary["fork"] is None and result.summary["fork_note"].startswith(note)
    assert "fork" not in result.figures and "error" in result.figures
    assert main(["run", "example1", "--native", "--fmus", str(built_native["example1", 2].folder), "--plant",
                 str(stateless), "-o", str(tmp_path / "quiet"), "--json", "--no-plots"]) == 0
    assert capsys.readouterr().err == ""  # --json keeps stderr quiet: the note is in the summary


def test_what_your_plant_lacks_is_named_with_the_connect_that_maps_it(built_native, scenarios, tmp_path, capsys):
    mine = renamed_plant(built_native["example2", 2]["plant"], tmp_path / "MyPlant.fmu", RENAMES)
    fmus = ["--native", "--fmus", str(built_native["example2", 2].folder)]
    assert main(["run", "example2", *fmus, "--plant", str(mine), "--connect", "x[1]=position1"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("fmu-hinf: error: connect: MyPlant.fmu has no variable 'x[2]' for the plant's x[2], no "
                            "variable 'x[3]' for the plant's x[3], no variable 'u[1]' for the plant's u[1]")
    assert error.endswith("map them with --connect x[2]=NAME --connect x[3]=NAME --connect u[1]=NAME "
                          "--connect u[2]=NAME --connect u[3]=NAME") and "\n" not in error
    assert main(["run", "example2", *fmus, "--plant", str(tmp_path / "none.fmu")]) == 2
    assert "plant: " in capsys.readouterr().err
    assert main(["run", "example2", *fmus, "--connect", "x[1]=position1"]) == 2
    assert "give it with --plant" in capsys.readouterr().err
    (tmp_path / "plant.txt").write_text("not an FMU")
    with pytest.raises(InputError, match="plant: plant.txt is not an FMU"):
        own_plant(scenarios["example2"], tmp_path / "plant.txt")


def rewritten(source, target, edits=None, drop=()):
    """A copy of a package with some entries edited (name → function of the text) or left out."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as copy:
        for item in original.infolist():
            if item.filename in drop:
                continue
            data = original.read(item.filename)
            if item.filename in (edits or {}):
                data = edits[item.filename](data.decode()).encode()
            copy.writestr(item, data)
    return target


@pytest.fixture
def package(built_native, tmp_path):
    """Example 2's native loop with a renamed plant, as export-ssp writes it."""
    mine = renamed_plant(built_native["example2", 2]["plant"], tmp_path / "MyPlant.fmu", RENAMES)
    connect = [option for pair in RENAMES.items() for option in ("--connect", "=".join(pair))]
    assert main(["export-ssp", "example2", "--native", "--fmus", str(built_native["example2", 2].folder), "-o",
                 str(tmp_path / "loop.ssp"), "--plant", str(mine), *connect]) == 0
    return tmp_path / "loop.ssp"


def test_an_ssp_package_runs_in_our_master_as_the_loop_it_holds(package, ours, tmp_path, capsys):
    capsys.readouterr()
    assert main(["run", str(package), "-o", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "exogenous inputs from the fmu" in out and "plant: MyPlant.fmu (FMI 2.0)" in out
    result = load_result(tmp_path / "run")
    for name in ("x", "xr", "u", "dW"):  # the package's source component draws the master's numbers
        assert np.array_equal(getattr(result.trajectory, name), getattr(ours.trajectory, name)), name
    assert result.summary["fork"]["ratio_rms"] == ours.fork["ratio_rms"] and result.summary["scenario"] == "example2"
    assert main(["run", str(package), "-o", str(tmp_path / "seeded"), "--seed", "7", "--no-plots", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["seed"] == 7


def test_a_package_without_its_scenario_takes_one_and_an_edited_one_is_refused(package, tmp_path, capsys):
    bare = rewritten(package, tmp_path / "bare.ssp", drop=("resources/scenario.json",))
    assert main(["run", str(bare), "--no-plots", "-o", str(tmp_path / "a")]) == 2
    assert "does not carry the scenario it was made for" in capsys.readouterr().err
    assert main(["run", str(bare), "--scenario", "example2", "--no-plots", "-o", str(tmp_path / "b")]) == 0
    assert main(["run", str(bare), "--scenario", "example1", "--no-plots", "-o", str(tmp_path / "c")]) == 2
    assert "the package's FMUs are not of that scenario" in capsys.readouterr().err
    ssv = "resources/example2.controller.ssv"
    edited = rewritten(package, tmp_path / "edited.ssp", {ssv: lambda text: re.sub(
        r'(name="rho">\s*<ssv:Real value=")[^"]+', r"\g<1>1.25", text)})
    assert main(["run", str(edited), "--no-plots", "-o", str(tmp_path / "d")]) == 2
    error = capsys.readouterr().err
    assert "edited.ssp: controller.rho is 1.25 (a parameter set in the package), the scenario it carries" in error
    rewired = rewritten(package, tmp_path / "rewired.ssp", {"SystemStructure.ssd": lambda text: text.replace(
        'endElement="controller" endConnector="xr[2]"', 'endElement="controller" endConnector="xr[3]"')})
    assert main(["run", str(rewired), "--no-plots", "-o", str(tmp_path / "e")]) == 2
    assert "rewired.ssp lacks the connection reference.xr[2] → controller.xr[2]" in capsys.readouterr().err
    assert main(["run", str(package), "--native"]) == 2
    assert "an SSP package brings its FMUs" in capsys.readouterr().err
    assert not any((tmp_path / name).exists() for name in "acde")  # refused before the work: no folder left


def test_the_plants_parameter_set_in_a_package_is_applied(package, tmp_path):
    ssv = "resources/example2.plant.ssv"
    moved = rewritten(package, tmp_path / "moved.ssp", {ssv: lambda text: re.sub(
        r'(name="x0\[2\]">\s*<ssv:Real value=")[^"]+', r"\g<1>-4.5", text)})
    assert main(["run", str(moved), "--no-plots", "-o", str(tmp_path / "run")]) == 0
    assert load_result(tmp_path / "run")["x[2]"][0] == -4.5
