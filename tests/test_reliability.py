"""Nothing lost, nothing silently wrong: interrupts, output folders, tables that survive, faithful numbers.

Each test names a defect a user ran into; it failed before the fix.
"""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_hinf.app.scenario_files import BUILTIN_FOLDER

CLI = [sys.executable, "-m", "fmu_hinf"]


def start(arguments, cwd, **environment):
    return subprocess.Popen(CLI + arguments, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **environment})


def wait_for_line(process, text: str, timeout: float = 300.0) -> list[str]:
    """Read stderr until a line contains ``text`` (the progress lines a run without a terminal prints)."""
    lines, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"no line with {text!r} in {lines}")


@pytest.mark.slow
@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGINT, 130), (signal.SIGINT, 130),
                                            (signal.SIGTERM, 143)])
def test_an_interrupted_cosimulation_ends_with_one_line_and_the_shells_status(built, tmp_path, signum, status):
    # Ctrl-C used to land inside a Python-source slave: "Fatal py exception", a traceback, and in 2 of 3 tries a
    # segmentation fault at exit
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    process = start(["run", "example3", "--fmus", str(built["example3"].folder), "--no-plots", "-o", "out"], tmp_path,
                    TMPDIR=str(scratch))
    wait_for_line(process, "of the fork at T1): 10%")
    process.send_signal(signum)
    _, rest = process.communicate(timeout=120)
    assert process.returncode == status, rest
    assert rest.strip().splitlines()[-1] == f"fmu-hinf: interrupted ({signal.Signals(signum).name})"
    assert "Traceback" not in rest and "Fatal" not in rest
    assert list(scratch.iterdir()) == []  # every extracted FMU removed
    assert not (tmp_path / "out" / "trajectory.csv").exists()  # nothing half-written


@pytest.mark.slow
def test_an_interrupted_sweep_keeps_its_finished_rows_and_resume_runs_only_the_others(tmp_path):
    arguments = ["sweep", "example3", "--grid", "rho=0.8,1.0,1.2", "--seeds", "4", "--scheduler", "serial",
                 "--no-plots", "-o", "out"]
    process = start(arguments, tmp_path)
    wait_for_line(process, "(4/12 tasks")
    process.send_signal(signal.SIGINT)
    _, rest = process.communicate(timeout=120)
    assert process.returncode == 130 and "--resume runs the others" in rest
    with open(tmp_path / "out" / "sweep.csv", newline="") as handle:
        kept = list(csv.DictReader(handle))
    assert 4 <= len(kept) < 12
    resumed = subprocess.run(CLI + arguments + ["--resume"], cwd=tmp_path, capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    fresh = subprocess.run(CLI + arguments[:-1] + ["fresh"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
    assert fresh.returncode == 0, fresh.stderr

    def table(folder):
        with open(tmp_path / folder / "sweep.csv", newline="") as handle:
            return [{key: value for key, value in row.items() if key not in ("design_time", "wall_time")}
                    for row in csv.DictReader(handle)]
    assert table("out") == table("fresh")  # the kept rows and the rest: the sweep as if it had not stopped
    assert {row["task"]: row for row in table("out")}[kept[0]["task"]]["rms_e_3"] == kept[0]["rms_e_3"]


@pytest.mark.slow
def test_ctrl_c_on_a_sweep_on_a_local_cluster_is_one_line(tmp_path):
    # Ctrl-C reaches the terminal's whole process group: each dask worker printed its traceback (69 lines)
    process = subprocess.Popen(CLI + ["sweep", "example3", "--seeds", "60", "--workers", "2", "--no-plots", "-o",
                                      "out"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    lines = wait_for_line(process, "(12/60 tasks")
    os.killpg(process.pid, signal.SIGINT)
    _, rest = process.communicate(timeout=120)
    assert process.returncode == 130, rest
    progress = [line for line in lines + rest.splitlines(True) if line.startswith("sweep (engine): ")]
    assert [line for line in rest.splitlines() if line not in {p.rstrip() for p in progress}] == [
        "fmu-hinf: interrupted (SIGINT); the finished tasks are in out/sweep.csv, --resume runs the others"]


def test_resume_refuses_the_table_of_another_sweep(scenarios, tmp_path):
    from fmu_hinf.app.sweep import run_sweep
    from fmu_hinf.core.errors import InputError
    table = tmp_path / "sweep.csv"
    run_sweep(scenarios["example1"], {"rho": [0.9]}, 2, scheduler="serial", table=table)
    done = []
    rows = run_sweep(scenarios["example1"], {"rho": [0.9]}, 3, scheduler="serial", table=table, resume=True,
                     progress=done.append)
    assert [row["seed"] for row in rows] == [1, 2, 3] and done == [2, 1]  # two kept, one run
    with pytest.raises(InputError) as info:
        run_sweep(scenarios["example2"], {"rho": [0.9]}, 2, scheduler="serial", table=table, resume=True)
    assert info.value.field == "resume" and "another sweep" in info.value.reason


@pytest.mark.slow
def test_a_copied_scenario_file_keeps_out_of_the_builtins_folders(tmp_path):
    # a copy of example1.toml keeps name = "example1"; it used to write into results/example1 and fmu-build/example1
    shutil.copyfile(BUILTIN_FOLDER / "example1.toml", tmp_path / "mine.toml")
    for scenario in ("example1", "mine.toml"):
        done = subprocess.run(CLI + ["run", scenario, "--no-plots", "--native"], cwd=tmp_path, capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "results" / "mine" / "summary.json").read_text())["scenario"] == "example1"
    assert (tmp_path / "fmu-build" / "mine-native-fmi2" / "build.json").exists()
    owners = {json.loads((tmp_path / "results" / name / "summary.json").read_text())["source"]
              for name in ("example1", "mine")}
    assert owners == {"built-in example1", str((tmp_path / "mine.toml").resolve())}
    # and a folder that holds another scenario's results is refused before any work
    refused = subprocess.run(CLI + ["run", "mine.toml", "--native", "-o", "results/example1"], cwd=tmp_path,
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2
    assert "output: results/example1 holds the results of another scenario (built-in example1)" in refused.stderr


@pytest.mark.slow
def test_a_run_owns_its_folder_and_a_rerun_without_plots_leaves_no_old_figures(tmp_path):
    for plots in ([], ["--no-plots"]):
        done = subprocess.run(CLI + ["run", "example1", "--native", "-o", "out"] + plots, cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
    assert sorted(path.name for path in (tmp_path / "out").iterdir()) == ["summary.json", "trajectory.csv"]
    (tmp_path / "out" / "notes.txt").write_text("mine")  # what the run did not write, it leaves alone
    subprocess.run(CLI + ["run", "example1", "--native", "-o", "out", "--no-plots"], cwd=tmp_path, check=True,
                   capture_output=True, timeout=600)
    assert (tmp_path / "out" / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("arguments", [["run", "example1", "-o", "a-file"], ["sweep", "example1", "-o", "a-file"],
                                       ["build", "example1", "--native", "-o", "a-file"]])
def test_a_bad_output_path_is_refused_before_the_work_starts(tmp_path, arguments):
    (tmp_path / "a-file").write_text("")
    started = time.perf_counter()
    done = subprocess.run(CLI + arguments, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode in (1, 2) and "a-file is a file, not a folder" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "fmu-build").exists()
    assert time.perf_counter() - started < 60  # refused up front, not after a co-simulation


@pytest.mark.parametrize("arguments, message", [
    (["-o", "a-folder"], "output: a-folder is a folder; give the name of the .ssp file to write in it"),
    (["-o", "a-file/loop.ssp"], "output: a-file is a file, not a folder"),
    (["--native", "--fmi", "3", "-o", "loop.ssp"], "fmi: SSP 1.0 connects FMI 2.0 FMUs")])
def test_export_ssp_refuses_a_path_it_cannot_write_or_fmi3_before_the_work(tmp_path, arguments, message):
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "a-file").write_text("")
    done = subprocess.run(CLI + ["export-ssp", "example1", *arguments], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2 and done.stderr.startswith(f"fmu-hinf: error: {message}"), done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "fmu-build").exists()


def test_export_ssp_help_says_which_fmi_version_an_ssp_carries():
    done = subprocess.run(CLI + ["export-ssp", "--help"], capture_output=True, text=True, check=True)
    assert "--fmi" in done.stdout and "SSP 1.0 connects FMI 2.0" in " ".join(done.stdout.split())


@pytest.mark.slow
def test_export_ssp_into_a_folder_that_does_not_exist_creates_it(tmp_path):
    done = subprocess.run(CLI + ["export-ssp", "example1", "--native", "-o", "new/deeper/loop.ssp"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with zipfile.ZipFile(tmp_path / "new" / "deeper" / "loop.ssp") as archive:
        entries = archive.infolist()
    assert [entry.filename for entry in entries][0] == "SystemStructure.ssd"
    # every entry, the .ssd and .ssv files included, readable by all and dated as the FMUs' entries are
    assert {(entry.external_attr >> 16) & 0o777 for entry in entries} == {0o644}
    assert {entry.date_time for entry in entries} == {(2020, 1, 1, 0, 0, 0)}
    assert not list((tmp_path / "new" / "deeper").glob("*.part"))


def test_the_csv_writes_each_number_in_its_shortest_round_trip_form(scenarios, tmp_path):
    from fmu_hinf.analysis.engine import simulate
    from fmu_hinf.cosim.results import write_csv
    run = simulate(scenarios["example1"], 1)
    path = write_csv(tmp_path / "t.csv", run, scenarios["example1"])
    rows = list(csv.reader(path.read_text().splitlines()))
    assert rows[2][0] == "0.01" and rows[1][0] == "0.0"  # not 0.010000000000000000208
    values = np.array([[float(cell) for cell in row] for row in rows[1:]])
    assert np.array_equal(values[:, 1], run.x[0, :, 0])  # and every one reads back as the same double


@pytest.mark.slow
def test_the_summary_keeps_matrices_two_dimensional_for_one_state(built, scenarios, tmp_path):
    from fmu_hinf.app.reports import write_results
    from fmu_hinf.cosim.master import run_cosimulation
    data = write_results(tmp_path, run_cosimulation(scenarios["example1"], built["example1"]), scenarios["example1"],
                         plots=False)
    saved = json.loads((tmp_path / "summary.json").read_text())
    for name in ("Ar_hat", "K2", "K3"):
        assert np.asarray(saved[name]).ndim == 2 and np.asarray(data[name]).ndim == 2, name


def test_designs_and_trajectories_do_not_depend_on_the_blas_thread_count(tmp_path):
    # multithreaded OpenBLAS moved results in the 7th digit (and took 13x longer under load)
    outputs = []
    for threads in ("1", "2"):
        script = ("import json, fmu_hinf; s = fmu_hinf.load_scenario('example3'); d = fmu_hinf.design_scenario(s); "
                  "r = fmu_hinf.simulate(s, 4); print(json.dumps([d.K2.tolist(), d.K3.tolist(), r.x.tolist()]))")
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600,
                              env={**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads})
        assert done.returncode == 0, done.stderr
        outputs.append(done.stdout)
    assert outputs[0] == outputs[1]


@pytest.mark.slow
def test_an_estimation_warning_inside_the_controller_goes_through_the_fmi_logger(every_variant, scenarios):
    # every sample the same makes Xr Xr' rank 1 < n = 3: Theorem 1 warns (and the design then fails); a host must
    # see the warning as an FMI warning, first, not as text on its stderr
    from fmu_hinf.cosim.unit import Unit
    scenario = scenarios["example2"]
    times = scenario.grid()
    with Unit(every_variant["example2"]["controller"], "rank") as unit:
        unit.initialize(0.0)
        for k in range(int(np.searchsorted(times, scenario.tN)) + 1):
            unit.set("x", np.zeros(3))
            unit.set("xr", [1.0, 1.0, 1.0])
            try:
                unit.do_step(times[k], times[k + 1] - times[k])
            except Exception:  # noqa: BLE001 - the design may fail after the warning; the warning is the point
                break
        warnings = [m for m in unit.messages if m.status == 1]
    assert any("rank" in m.text for m in warnings), [m.text for m in unit.messages]


def run_cli(*arguments, cwd, **environment):
    return subprocess.run(CLI + list(arguments), cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **environment})


def test_a_scenario_file_that_is_not_utf8_is_one_line_naming_it(tmp_path):
    (tmp_path / "latin1.toml").write_bytes('title = "Régler"\n'.encode("latin-1"))
    done = run_cli("design", "latin1.toml", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "latin1.toml' is not UTF-8 text" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("verb", [["run", "example1", "--no-plots"], ["montecarlo", "example1", "--paths", "10"]])
def test_a_seed_is_valid_alike_for_every_verb(tmp_path, verb):
    # run used to fail with a traceback inside the build on a seed montecarlo accepted
    done = run_cli(*verb, "--seed", str(2**64), cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("fmu-hinf: error: seed: must be below 2**31") and "Traceback" not in done.stderr
    assert not (tmp_path / "results").exists() and not (tmp_path / "fmu-build").exists()


def test_version_and_a_help_without_markup(tmp_path):
    from fmu_hinf import __version__
    assert run_cli("--version", cwd=tmp_path).stdout.strip() == f"fmu-hinf {__version__}"
    text = run_cli("--help", cwd=tmp_path).stdout
    assert "COMMAND" in text and not any(markup in text for markup in ("``", ":func:", ":class:", ".. "))


@pytest.mark.slow
def test_check_without_the_optional_fmutool_says_which_package_gives_it(built, tmp_path):
    # fmutool comes with fmu-manipulation-toolbox, a test extra: a plain install has none
    path = os.pathsep.join(folder for folder in os.environ["PATH"].split(os.pathsep)
                           if not (Path(folder) / "fmutool").exists())
    done = run_cli("check", str(built["example1"]["plant"]), cwd=tmp_path, PATH=path)
    assert "Traceback" not in done.stderr
    assert "fmutool not found (pip install fmu-manipulation-toolbox)" in done.stdout
    assert "validate_fmu" in done.stdout


@pytest.mark.slow
def test_the_source_warns_only_when_the_variance_really_differs_in_plain_numbers(every_variant, scenarios):
    # a master's last step landed 1e-13 off the grid and got fmi2Warning, which some masters take as a failure;
    # the message showed numpy's np.float64(0.01)
    from fmu_hinf.cosim.unit import Unit
    times = scenarios["example1"].grid()
    with Unit(every_variant["example1"]["exogenous"], "source") as unit:
        unit.initialize(0.0)
        unit.do_step(times[0], (times[1] - times[0]) + 1e-13)
        assert [m for m in unit.messages if m.status >= 1] == []
        unit.do_step(times[1], (times[2] - times[1]) / 2)
        (warning,) = [m for m in unit.messages if m.status >= 1]
    assert warning.status == 1 and "variance does not match" in warning.text
    assert "np." not in warning.text and "h = 0.005" in warning.text


@pytest.fixture(scope="module")
def diverging(scenarios):
    # u = 0 until tN = 1 and A = 800: x(1) ~ e^800, beyond a double; the design at ρ = 600 is feasible
    import dataclasses
    base = scenarios["example1"]
    return base.replace(plant=dataclasses.replace(base.plant, A=np.array([[800.0]])), rho=600.0)


@pytest.mark.parametrize("engine", ["numba", "numpy"])
def test_a_diverging_loop_has_no_statistics_rather_than_inf_plus_minus_nan(diverging, engine):
    from fmu_hinf import run_monte_carlo
    from fmu_hinf.core.errors import NumericalError
    with pytest.raises(NumericalError, match=r"Monte Carlo mean of x̃ is not finite from t = .* the closed loop "
                                             r"diverges"):
        run_monte_carlo(diverging, 20, engine=engine)


def test_diverging_exact_moments_are_an_error_too(diverging):
    from fmu_hinf import design_scenario, exact_moments, scheme_moments
    from fmu_hinf.core.errors import NumericalError
    design = design_scenario(diverging)
    for moments in (scheme_moments, exact_moments):
        with pytest.raises(NumericalError, match="not finite from t =|moment equations could not be integrated"):
            moments(diverging, design)


def test_a_certificate_of_a_non_finite_solution_fails_never_passes(designs):
    # a sample of 1e300 used to give design "[pass]" with a residual of inf
    from fmu_hinf.synthesis.certificates import certify_theorem2
    design = designs["example1"]
    system = design.system
    for P in (np.full((2, 2), np.inf), np.full((2, 2), np.nan), np.diag([1e200, 1e200])):
        certificate = certify_theorem2(system, P, 0.9)
        assert not certificate.passed and "overflowed" in certificate.summary()


def late_grid(scenario, step: float = 0.012) -> np.ndarray:
    """A host's grid of fixed steps that misses the observation times (the first it misses: 0.05, taken at 0.06)."""
    return np.arange(0.0, scenario.tN + 3 * step, step)


def decaying(scenario, t: float) -> np.ndarray:
    """A reference like Example 1's observed one (âr = −1.5182), at any time."""
    return scenario.Xr[:, 0] * np.exp(-1.5182 * t)


def test_the_controller_says_once_when_it_first_takes_a_sample_late(scenarios):
    from fmu_hinf.core.errors import SamplingWarning
    from fmu_hinf.dynamics.controller import HybridController
    scenario = scenarios["example1"]
    controller = HybridController.for_scenario(scenario)
    with pytest.warns(SamplingWarning) as caught:
        for t in late_grid(scenario):
            controller.control(float(t), np.zeros(1), decaying(scenario, t))
    assert len(caught) == 1, [str(w.message) for w in caught]
    assert str(caught[0].message).startswith("sample of xr taken late: sample 1 is due at t = 0.05 and "
                                             "was taken at t = 0.06, 0.01 s late")
    assert controller.memory.sample_times[1] == 0.06  # the time it was taken, which the estimate uses


@pytest.mark.slow
def test_every_variant_of_the_controller_fmu_warns_once_about_a_late_sample(every_variant, scenarios):
    from fmu_hinf.cosim.unit import Unit
    scenario = scenarios["example1"]
    times = late_grid(scenario)
    with Unit(every_variant["example1"]["controller"], "late") as unit:
        unit.initialize(0.0)
        for t, h in zip(times[:-1], np.diff(times)):
            unit.set("x", [0.0])
            unit.set("xr", decaying(scenario, t))
            unit.do_step(float(t), float(h))
        warnings = [m.text for m in unit.messages if m.status == 1]
    assert len(warnings) == 1, warnings
    assert warnings[0].startswith("sample of xr taken late: sample 1 is due at t = 0.05 and was taken "
                                  "at t = 0.06"), warnings


def test_montecarlo_json_keeps_stderr_quiet(tmp_path):
    # it used to write the kernel's message and the progress to stderr, where running.md says --json is quiet
    done = run_cli("montecarlo", "example1", "--paths", "3000", "--chunk", "500", "--json", cwd=tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert json.loads(done.stdout)["paths"] == 3000


@pytest.mark.slow
def test_montecarlo_says_it_compiles_the_kernel_on_a_fresh_cache_and_loads_it_after(tmp_path):
    cache = tmp_path / "cache"
    said = []
    for _ in range(2):
        done = run_cli("montecarlo", "example1", "--paths", "2000", "--chunk", "200", cwd=tmp_path,
                       XDG_CACHE_HOME=str(cache))
        assert done.returncode == 0, done.stderr
        said.append(done.stderr.splitlines()[0])
    assert said[0].startswith("montecarlo: compiling the Monte Carlo kernel for this loop (once per machine")
    assert "usually 20 s to 3 minutes" in said[0]
    assert said[1] == "montecarlo: loading the compiled Monte Carlo kernel from the cache"


def test_progress_leaves_the_set_up_before_advance_0_out_of_the_time_left(monkeypatch):
    # the kernel's compilation (149 s on a fresh machine) made the first estimate "about 597 s left"
    import io
    from fmu_hinf.app import progress as module
    clock = iter([0.0, 100.0, 101.0])  # opened, the paths start after a compilation, the first tenth is done
    monkeypatch.setattr(module.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    with module.progress(100, "montecarlo", "path", stream=stream) as advance:
        advance(0)
        advance(10)
    assert stream.getvalue() == "montecarlo: 10% (10/100 paths, 1.0 s, about 9 s left)\n"


@pytest.mark.slow
def test_an_interrupted_build_leaves_no_empty_folders_and_the_progress_says_what_it_counts(tmp_path):
    process = start(["run", "example3", "--no-plots"], tmp_path)
    lines = wait_for_line(process, "building the FMUs: 25% (1/4 FMUs")  # a build is no longer silent
    process.send_signal(signal.SIGINT)
    _, rest = process.communicate(timeout=120)
    assert process.returncode == 130, lines + [rest]
    assert rest.strip().splitlines()[-1] == "fmu-hinf: interrupted (SIGINT)"
    assert sorted(path.name for path in tmp_path.iterdir()) == []  # neither fmu-build/example3/ nor results/
    done = subprocess.run(CLI + ["run", "example1", "--native", "--no-plots"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "co-simulation (600 steps, then 300 of the fork at T1): 10% (90/900 steps" in done.stderr
