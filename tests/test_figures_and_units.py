"""What a control engineer reads: units on the FMU variables, beside the CSV and on the axes; figures that say
what they show; sweep plots that neither pool nor hide."""

import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.figure  # noqa: E402 (a test patches Figure.savefig)

from fmu_hinf.app import figures  # noqa: E402
from fmu_hinf.app.sweep import write_plots  # noqa: E402
from fmu_hinf.cosim.master import run_cosimulation  # noqa: E402
from fmu_hinf.cosim.results import csv_columns, csv_units  # noqa: E402
from fmu_hinf.fmu.build import build_fmus, validate  # noqa: E402

UNITS = {"x": "m", "u": "N", "v1": "N", "v3": "furlong"}


@pytest.fixture(scope="module")
def with_units(scenarios):
    return scenarios["example1"].replace(units=UNITS)


def declared_units(path):
    with zipfile.ZipFile(path) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
    definitions = {unit.get("name"): {key: value for base in unit.findall("BaseUnit") for key, value in base.items()}
                   for unit in root.findall("UnitDefinitions/Unit")}
    variables = {element.get("name"): (element.find("Real").get("unit") if element.find("Real") is not None
                                       else element.get("unit"))
                 for element in list(root.find("ModelVariables"))}
    return definitions, variables


@pytest.mark.slow
@pytest.mark.parametrize("native, fmi", [(False, 2), (True, 2), (True, 3)])
def test_the_scenarios_units_are_declared_on_the_fmu_variables(with_units, tmp_path, native, fmi):
    built = build_fmus(with_units, tmp_path / "fmus", native=native, fmi=fmi)
    element = "x[1]" if fmi == 2 else "x"
    definitions, variables = declared_units(built["plant"])
    assert variables[element] == "m" and variables["u[1]" if fmi == 2 else "u"] == "N"
    assert definitions["m"] == {"m": "1"} and definitions["N"] == {"kg": "1", "m": "1", "s": "-2"}
    assert variables["v2[1]" if fmi == 2 else "v2"] is None  # a signal the scenario gave no unit has none
    definitions, variables = declared_units(built["reference"])
    assert variables["xr[1]" if fmi == 2 else "xr"] == "m"  # xr is in the unit of x
    definitions, variables = declared_units(built["exogenous"])
    assert variables["v3[1]" if fmi == 2 else "v3"] == "furlong" and definitions["furlong"] == {}
    assert variables["T1"] == "s" and definitions["s"] == {"s": "1"}
    for path in built.paths.values():
        assert validate(path) == []


def test_the_summary_gives_the_unit_of_every_csv_column_that_has_one(with_units):
    units = csv_units(with_units)
    assert units == {"time": "s", "x[1]": "m", "xr[1]": "m", "u[1]": "N", "e[1]": "m", "v1[1]": "N",
                     "v3[1]": "furlong"}
    assert set(units) <= set(csv_columns(with_units))


def test_a_unit_the_scenario_cannot_mean_is_refused_by_name(scenarios):
    from fmu_hinf.core.errors import InputError
    with pytest.raises(InputError, match=r"units\.xr: unknown signal.*share the unit of x"):
        scenarios["example1"].replace(units={"xr": "m"})
    with pytest.raises(InputError, match=r"units\.u: must be a unit name"):
        scenarios["example1"].replace(units={"u": "N m"})


@pytest.fixture(scope="module")
def cosimulation(built, scenarios):
    return run_cosimulation(scenarios["example2"], built["example2"], fork=True)


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    """The figures write_figures makes, kept open to be looked at."""
    kept = {}

    def keep(figure, path):
        kept[path.stem] = figure
        return str(path)
    monkeypatch.setattr(figures, "_save", keep)
    yield kept
    import matplotlib.pyplot as plt
    plt.close("all")


def test_every_time_plot_shades_the_stages_and_marks_tn_and_t1(cosimulation, scenarios, drawn, tmp_path):
    scenario = scenarios["example2"]
    figures.write_figures(tmp_path, cosimulation, scenario)
    assert set(drawn) == {"control", "states", "error", "disturbances", "fork", "certificates"}
    for name in ("control", "states", "error", "disturbances"):
        for axis in drawn[name].axes:
            marked = sorted(line.get_xdata()[0] for line in axis.lines if line.get_linestyle() == ":")
            assert marked == [scenario.tN, scenario.T1], name
            shaded = [patch for patch in axis.patches]
            assert len(shaded) == 3, name
            assert axis.get_xlabel() in ("t [s]", "")
            assert axis.get_legend() is not None and axis.get_legend().get_bbox_to_anchor().x0 > axis.bbox.x1 - 1


def test_a_component_keeps_its_colour_across_the_stages(cosimulation, scenarios, drawn, tmp_path):
    figures.write_figures(tmp_path, cosimulation, scenarios["example2"])
    (axis,) = drawn["control"].axes
    controls = [line for line in axis.lines if line.get_label().startswith("u[")]
    assert [line.get_label() for line in controls] == ["u[1]", "u[2]", "u[3]"]  # one line per component
    assert len({tuple(np.round(matplotlib.colors.to_rgba(line.get_color()), 6)) for line in controls}) == 3
    for i, axis in enumerate(drawn["states"].axes):
        x, xr, samples = (next(line for line in axis.lines if line.get_label() == label)
                          for label in (f"x[{i + 1}]", f"xr[{i + 1}]", "observed samples"))
        assert x.get_color() == xr.get_color()
        np.testing.assert_array_equal(samples.get_xdata(), scenarios["example2"].times)


def test_the_error_figure_is_linear_with_each_stages_rms_or_log_on_request(cosimulation, scenarios, drawn, tmp_path):
    figures.write_figures(tmp_path, cosimulation, scenarios["example2"])
    (axis,) = drawn["error"].axes
    assert axis.get_yscale() == "linear"
    levels = sorted(segment[0][1] for collection in axis.collections for segment in collection.get_segments())
    assert np.allclose(levels, sorted(cosimulation.stage_rms_e()))
    figures.write_figures(tmp_path, cosimulation, scenarios["example2"], error_scale="log")
    assert drawn["error"].axes[0].get_yscale() == "log"


def test_the_fork_figure_sets_stage_3_against_staying_in_stage_2(cosimulation, scenarios, drawn, tmp_path):
    figures.write_figures(tmp_path, cosimulation, scenarios["example2"])
    top = drawn["fork"].axes[0]
    stage3, stay = top.lines[-2:]
    assert "stage 3" in stage3.get_label() and "stays in stage 2" in stay.get_label()
    fork = cosimulation.fork
    assert f"{fork['stage3']['rms_e']:.4g}" in stage3.get_label()
    assert stage3.get_xdata()[0] == pytest.approx(fork["T1"]) and stay.get_xdata()[0] == pytest.approx(fork["T1"])
    assert not np.array_equal(stage3.get_ydata(), stay.get_ydata())


def test_units_reach_the_axes(cosimulation, scenarios, drawn, tmp_path):
    figures.write_figures(tmp_path, cosimulation, scenarios["example2"].replace(units=UNITS))
    assert drawn["control"].axes[0].get_ylabel() == "u [N]"
    assert [axis.get_ylabel() for axis in drawn["states"].axes] == [f"component {i} [m]" for i in (1, 2, 3)]
    assert drawn["error"].axes[0].get_ylabel() == "|e| = |x − xr| [m]"
    assert drawn["fork"].axes[1].get_ylabel() == "u [N]"


def test_sweep_plots_keep_each_combination_apart_and_mark_infeasible_points(tmp_path, monkeypatch):
    grid = {"rho": [0.05, 0.9], "T1": [2.0, 3.0]}
    rows = []
    for rho in grid["rho"]:
        for T1 in grid["T1"]:
            for seed in range(3):
                value = 0.1 * T1 + 0.01 * seed
                rows.append({"rho": rho, "T1": T1, "seed": seed, "feasible": rho > 0.1,
                             **{f"rms_e_{stage}": value * stage for stage in (1, 2, 3)}})
    saved = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda figure, *a, **k: saved.append(figure))
    write_plots(rows, grid, tmp_path)
    rho_figure = saved[0]
    stage2 = rho_figure.axes[1]
    means = {container.get_label(): container.lines[0].get_ydata() for container in stage2.containers}
    assert set(means) == {"T1 = 2.0", "T1 = 3.0"}  # not pooled over T1
    assert np.isnan(means["T1 = 2.0"][0])  # nothing feasible at rho = 0.05
    assert means["T1 = 2.0"][1] == pytest.approx(2 * np.mean([0.2, 0.21, 0.22]))
    crosses = [line for line in stage2.lines if line.get_marker() == "x"]
    assert crosses and crosses[0].get_xdata()[0] == 0.05


@pytest.mark.slow
def test_a_jacobi_run_says_why_its_stage_rms_and_the_forks_differ(built, tmp_path):
    result = subprocess.run([sys.executable, "-m", "fmu_hinf", "run", "example1", "--ordering", "jacobi",
                             "--fmus", str(built["example1"].folder), "--no-plots", "-o", str(tmp_path / "out")],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "(jacobi: the controller answers the previous point's inputs" in result.stdout


MIXED = {"x": ["m", "m", "m", "m/s", "m/s", "m/s"], "u": "N"}


def test_a_list_of_units_gives_each_component_its_own_and_a_string_still_means_all(scenarios, tmp_path):
    # `x = "m"` labelled Example 3's velocities in metres, and a list was refused
    from fmu_hinf.app.scenario_files import scenario_from_dict, scenario_to_dict
    scenario = scenarios["example3"].replace(units=MIXED)
    units = csv_units(scenario)
    assert [units[f"x[{i}]"] for i in range(1, 7)] == MIXED["x"]
    assert units["xr[4]"] == units["e[6]"] == "m/s" and units["u[1]"] == units["u[2]"] == "N"
    assert scenario_from_dict(scenario_to_dict(scenario)).units == {"x": tuple(MIXED["x"]), "u": "N"}
    from fmu_hinf.core.errors import InputError
    with pytest.raises(InputError, match="units.x: a list gives one unit per component: x has 6, the list 2"):
        scenarios["example3"].replace(units={"x": ["m", "m/s"]})
    with pytest.raises(InputError, match="units.u: must be a unit name"):
        scenarios["example3"].replace(units={"u": ["N", 3]})


@pytest.mark.slow
@pytest.mark.parametrize("native, fmi", [(False, 2), (True, 2), (True, 3)])
def test_per_component_units_reach_the_fmu_variables(scenarios, tmp_path, native, fmi):
    built = build_fmus(scenarios["example3"].replace(units=MIXED), tmp_path / "fmus", native=native, fmi=fmi)
    definitions, variables = declared_units(built["plant"])
    if fmi == 2:
        assert [variables[f"x[{i}]"] for i in range(1, 7)] == MIXED["x"] and variables["u[2]"] == "N"
        assert definitions["m/s"] == {"m": "1", "s": "-1"}
    else:  # an FMI 3.0 array has one unit: given where the elements share it
        assert variables["x"] is None and variables["u"] == "N"
    assert validate(built["plant"]) == []


def test_the_figures_label_each_component_with_its_own_unit(scenarios):
    scenario = scenarios["example3"].replace(units=MIXED)
    assert [figures.label(f"component {i + 1}", scenario, "x", i) for i in (0, 3)] == ["component 1 [m]",
                                                                                      "component 4 [m/s]"]
    assert figures.label("|e|", scenario, "e") == "|e|"  # no one unit for the norm of mixed components
    assert figures.label("u", scenario) == "u [N]"


def test_a_built_in_name_wins_over_a_folder_of_that_name_in_the_working_folder(tmp_path, monkeypatch):
    from fmu_hinf.app.scenario_files import load_scenario
    monkeypatch.chdir(tmp_path)
    (tmp_path / "example4").mkdir()  # a results folder of a user's, say
    assert load_scenario("example4").source == "built-in example4"
    from fmu_hinf.core.errors import InputError
    with pytest.raises(InputError, match="'./example4' is a folder; give a scenario file"):
        load_scenario("./example4")


def test_sweep_plots_show_every_whisker_of_a_few_seeds_interval(tmp_path):
    # on a log axis the lower whiskers of intervals that reach below 0 (two seeds far apart) were cut off
    from fmu_hinf.app.sweep import sweep_figure
    grid = {"rho": [0.9, 1.2]}
    rows = [{"rho": rho, "seed": seed, "feasible": True, **{f"rms_e_{stage}": value for stage in (1, 2, 3)}}
            for rho in grid["rho"] for seed, value in enumerate((0.01, 0.2))]
    figure = sweep_figure(rows, grid, "rho")
    for axis in figure.axes[:3]:
        assert axis.get_yscale() == "linear"
        bottom, top = axis.get_ylim()
        for container in axis.containers:
            for segment in container.lines[2][0].get_segments():
                assert bottom <= segment[:, 1].min() and segment[:, 1].max() <= top
    import matplotlib.pyplot as plt
    plt.close(figure)


def test_the_certificate_figure_shows_the_design_s_margins_against_zero(cosimulation, scenarios, drawn, tmp_path):
    figures.write_figures(tmp_path, cosimulation, scenarios["example2"])
    largest, smallest = drawn["certificates"].axes
    heights = [[patch.get_height() for patch in axis.patches] for axis in (largest, smallest)]
    controller = cosimulation.controller
    assert heights == [pytest.approx([controller["cert2_max_eig"], controller["cert3_max_eig"]]),
                       pytest.approx([controller["cert2_min_eig_M"], controller["cert3_min_eig_M"]])]
    assert all(value < 0 for value in heights[0]) and all(value > 0 for value in heights[1])
    for axis in (largest, smallest):  # 0 is drawn, inside the axes whatever the signs of the bars
        low, high = axis.get_ylim()
        assert low < 0 < high and any(list(line.get_ydata()) == [0, 0] for line in axis.lines)
