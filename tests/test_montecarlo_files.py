"""montecarlo -o: the files a Monte Carlo run writes hold what they say (units, standard errors), and the units
of design, run and montecarlo's text."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmu_hinf.analysis.forks import COMPARISONS
from fmu_hinf.analysis.montecarlo import run_monte_carlo
from fmu_hinf.app.cli import main
from fmu_hinf.app.scenario_files import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "fmu_hinf" / "app" / "scenarios"
TWO_STATE = ROOT / "tests" / "data" / "two-state.toml"
PATHS = 600


@pytest.fixture(scope="module")
def metres(tmp_path_factory):
    """Example 1 with x in metres and u in newtons, as a file of its own."""
    path = tmp_path_factory.mktemp("units") / "metres.toml"
    path.write_text((SCENARIOS / "example1.toml").read_text(encoding="utf-8") + '\n[units]\nx = "m"\nu = "N"\n',
                    encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def written(metres, tmp_path_factory):
    folder = tmp_path_factory.mktemp("montecarlo") / "out"
    assert main(["montecarlo", str(metres), "--paths", str(PATHS), "--fork", "-o", str(folder), "--json"]) == 0
    return folder


def table(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def number(text: str):
    return None if text == "" else float(text)


def test_the_files_exist_parse_and_are_the_ones_the_summary_lists(written):
    summary = json.loads((written / "summary.json").read_text(encoding="utf-8"))
    assert summary["command"] == "montecarlo" and summary["paths"] == PATHS
    names = {"stages", "error_band", "fork_alternatives", "fork_comparisons", "star", "band", "fork", "summary"}
    assert set(summary["files"]) == names
    for name, path in summary["files"].items():
        assert Path(path).is_file() and Path(path).parent == written, name
        if path.endswith(".png"):
            assert Path(path).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert sorted(path.name for path in written.iterdir()) == sorted(Path(p).name for p in summary["files"].values())


def test_the_units_are_the_scenario_s_in_the_summary_and_for_every_column(written):
    summary = json.loads((written / "summary.json").read_text(encoding="utf-8"))
    units = summary["units"]
    assert (units["stage_rms_e"], units["stage_mean_e"], units["E_x_Tf_squared"], units["fork_rms_u"]) == \
        ("m", "m", "m²", "N")
    columns = summary["table_units"]
    assert columns["stages.csv"]["rms_e"] == columns["stages.csv"]["rms_e_se"] == "m"
    assert columns["stages.csv"]["start"] == "s" and columns["stages.csv"]["star_lhs_mc"] == units["star"]
    assert columns["fork_comparisons.csv"]["difference"] == "m" and "ratio" not in columns["fork_comparisons.csv"]
    assert columns["error_band.csv"] == {"time": "s", **{name: "m" for name in
                                                         ("mean", "q05", "q25", "q50", "q75", "q95", "rms_all_paths")}}
    for name, units_of in columns.items():  # every column a unit is given for is in its file
        assert set(units_of) <= set(table(written / name)[0]), name


def test_the_stage_table_holds_the_run_s_figures_and_standard_errors(written, metres):
    summary = json.loads((written / "summary.json").read_text(encoding="utf-8"))
    rows = table(written / "stages.csv")
    assert [int(row["stage"]) for row in rows] == [1, 2, 3]
    # the same paths again: the standard errors are those of the run's own statistics
    mc = run_monte_carlo(load_scenario(metres), PATHS, second_moments=False)
    rms, se = mc.stage_rms_e()
    for row, value, error in zip(rows, rms, se):
        assert number(row["rms_e"]) == pytest.approx(value, rel=1e-12)
        assert number(row["rms_e_se"]) == pytest.approx(error, rel=1e-9) and error > 0
    assert rows[0]["star_lhs_mc"] == "" and number(rows[2]["star_rhs_mc"]) == summary["star_rhs_mc"][1]
    assert [number(row["start"]) for row in rows] == [0.0, 1.0, 3.0] and number(rows[2]["end"]) == 6.0


def test_the_band_is_ordered_quantiles_on_the_grid(written, metres):
    rows = table(written / "error_band.csv")
    scenario = load_scenario(metres)
    assert [number(row["time"]) for row in rows] == pytest.approx(scenario.grid().tolist())
    quantiles = np.array([[number(row[name]) for name in ("q05", "q25", "q50", "q75", "q95")] for row in rows])
    assert np.all(np.diff(quantiles, axis=1) >= 0)
    first = abs(scenario.plant.x0[0] - scenario.xr0[0])  # every path starts at the same e(t0)
    assert quantiles[0] == pytest.approx([first] * 5) and number(rows[0]["rms_all_paths"]) == pytest.approx(first)
    later = np.array([number(row["rms_all_paths"]) for row in rows[1:]])
    assert np.all(later > 0) and np.all(quantiles[1:, 0] < quantiles[1:, -1])


def test_the_fork_tables_hold_the_summary_s_comparisons(written):
    summary = json.loads((written / "summary.json").read_text(encoding="utf-8"))["fork"]
    rows = table(written / "fork_comparisons.csv")
    assert [(row["comparison"], int(row["window"])) for row in rows] == [(c.name, c.window) for c in COMPARISONS]
    for row, entry in zip(rows, summary["comparisons"]):
        assert number(row["ratio"]) == entry["ratio"] and number(row["low"]) < number(row["difference"]) < \
            number(row["high"])
        assert number(row["p_low"]) <= number(row["p_first_better"]) <= number(row["p_high"])
    at_T1 = rows[0]
    assert number(at_T1["difference_se"]) < number(at_T1["difference_se_unpaired"])
    assert abs(number(at_T1["z_scheme"])) < 3
    alternatives = table(written / "fork_alternatives.csv")
    assert len(alternatives) == 3 * len(summary["alternatives"])
    assert {row["alternative"] for row in alternatives} == set(summary["alternatives"])


def test_a_rerun_without_the_fork_removes_its_files_and_a_run_s_folder_is_refused(metres, tmp_path, capsys):
    folder = tmp_path / "again"
    assert main(["montecarlo", str(metres), "--paths", "50", "--fork", "-o", str(folder), "--no-plots"]) == 0
    assert (folder / "fork_comparisons.csv").is_file()
    assert main(["montecarlo", str(metres), "--paths", "50", "-o", str(folder), "--no-plots"]) == 0
    assert sorted(path.name for path in folder.iterdir()) == ["error_band.csv", "stages.csv", "summary.json"]
    out = capsys.readouterr().out
    assert "RMS |e| [m] ± se" in out and "E|x(Tf)|² [m²]" in out
    # a run's folder (its summary names no command) is not taken over
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({"source": str(metres.resolve()), "files": {}}), encoding="utf-8")
    assert main(["montecarlo", str(metres), "--paths", "50", "-o", str(run)]) == 2
    assert "holds the results of `fmu-hinf run`" in capsys.readouterr().err


def test_a_fork_of_an_adapting_controller_is_refused_before_the_work(tmp_path):
    done = subprocess.run([sys.executable, "-m", "fmu_hinf", "montecarlo", "example4", "--adapt", "--fork", "--paths",
                           "10", "-o", str(tmp_path / "never")], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)
    assert done.returncode == 2 and "adaptation.enabled" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "never").exists()


def test_design_prints_the_units_of_the_gains(capsys):
    assert main(["design", str(TWO_STATE)]) == 0
    out = capsys.readouterr().out
    assert "units: x in (m, m/s), u in (N)" in out and "K2[a, j] and K3[a, j] in unit(u[a])/unit(x[j])" in out


def test_design_with_one_unit_per_signal(metres, capsys):
    assert main(["design", str(metres)]) == 0
    assert "units: x in m, u in N; Âr in 1/s, K2 and K3 in N/m" in capsys.readouterr().out


@pytest.mark.slow
def test_run_on_the_two_state_case_prints_the_note_and_writes_the_fork_and_certificate_figures(tmp_path):
    done = subprocess.run([sys.executable, "-m", "fmu_hinf", "run", str(TWO_STATE), "-o", str(tmp_path / "out"),
                           "--fmus", str(tmp_path / "fmus")], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    ratio = float(done.stdout.split("(ratio ")[1].split(")")[0])
    assert ratio > 1.03  # K3 = 0: stage 3 applies no control, and tracks worse than K2 did
    note = next(line for line in done.stdout.splitlines() if line.strip().startswith("note:"))
    assert "stage 3 is no better than staying in stage 2" in note and "K3 = 0" in note and "effort" in note
    summary = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    assert summary["notes"] == [note.strip().removeprefix("note: ")]
    for name in ("fork", "certificates"):
        assert Path(summary["files"][name]).read_bytes()[:4] == b"\x89PNG"
    assert "RMS |e| by stage:" in done.stdout and "it has no one unit" in done.stdout  # x in m and m/s


def test_the_figures_shade_the_stages_carry_units_and_keep_their_legends_off_the_data(metres, monkeypatch, tmp_path):
    import matplotlib.pyplot as plt

    from fmu_hinf.analysis.band import error_band
    from fmu_hinf.analysis.comparison import monte_carlo_summary
    from fmu_hinf.analysis.forks import run_fork
    from fmu_hinf.app import figures
    scenario = load_scenario(metres)
    mc = run_monte_carlo(scenario, 100)
    summary = monte_carlo_summary(scenario, mc, fork=run_fork(scenario, 100, design=mc.design))
    kept = {}
    monkeypatch.setattr(figures, "_save", lambda figure, path: kept.setdefault(path.stem, figure) and str(path))
    figures.write_montecarlo_figures(tmp_path, scenario, summary, error_band(scenario, 100, design=mc.design, mc=mc))
    assert set(kept) == {"star", "error_band", "fork"}
    for axis in kept["error_band"].axes:  # linear above, logarithmic below, both over the schedule's stages
        assert len(axis.patches) == 3 and axis.get_ylabel().startswith("|e| [m]") and axis.get_xlabel() in ("t [s]", "")
    assert [axis.get_yscale() for axis in kept["error_band"].axes] == ["linear", "log"]
    for name in ("star", "error_band", "fork"):
        legends = [axis.get_legend() for axis in kept[name].axes if axis.get_legend() is not None]
        assert legends and all(legend.get_bbox_to_anchor().x0 > axis.bbox.x1 - 1
                               for legend, axis in zip(legends, [a for a in kept[name].axes if a.get_legend()])), name
    window_axes = kept["fork"].axes[:3]
    assert all(axis.get_ylabel() == "RMS |e| [m]" for axis in window_axes)
    # each bar is an alternative's RMS on the window, its whisker the 95 % interval
    hybrid = summary["fork"]["alternatives"]["hybrid"]["rms_e"]
    assert [axis.patches[0].get_height() for axis in window_axes] == pytest.approx(hybrid)
    plt.close("all")
