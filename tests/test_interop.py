"""FMUs in hosts nobody here wrote: the ecos CLI (C++, no Python of its own)."""

import stat
from pathlib import Path

import numpy as np
import pytest

from conftest import renamed_plant

pytestmark = pytest.mark.slow


def ecos_cli() -> Path:
    ecospy = pytest.importorskip("ecospy")
    path = Path(ecospy.__file__).parent / "binaries" / "ecos"
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def read_ecos_csv(path: Path) -> dict:
    lines = path.read_text().splitlines()
    # ecos separates columns with ", "; the names themselves may hold commas (A[1,2])
    names = [name.strip() for name in lines[0].split(", ")]
    rows = np.array([[float(cell) for cell in line.split(", ")] for line in lines[1:]])
    return {name: rows[:, index] for index, name in enumerate(names)}


def test_the_ecos_cli_runs_a_built_fmu_without_ld_preload_and_exits_zero(built, tmp_path):
    import subprocess
    environment = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}  # no LD_PRELOAD, no PYTHONPATH
    result = subprocess.run([str(ecos_cli()), "simulate", "--path", str(built["example1"]["plant"]),
                             "--stopTime", "0.2", "--stepSize", "0.01"], cwd=tmp_path, env=environment,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    data = read_ecos_csv(tmp_path / "StochasticPlant.csv")
    # no input connected: u = v = dW = 0, and Milstein is x_{k+1} = (1 + A h − ½ A1² h) x_k
    # (the correction ½ A1 g (ΔW² − h) stays); A = −2, A1 = 0.16, x0 = 3
    expected = 3.0 * (1 - 2 * 0.01 - 0.5 * 0.16 ** 2 * 0.01) ** np.arange(data["time"].size)
    assert np.allclose(data["instance::x[1][REAL]"], expected, atol=1e-6)  # the CSV prints 6 decimals
    assert data["instance::A[1,1][REAL]"][0] == -2.0


# -- SSP: fmpy's reader, ecos (CLI and Python API), libcosim ------------------------------

@pytest.fixture(scope="module")
def ssp(built, scenarios, tmp_path_factory):
    from fmu_hinf.interop.ssp import export_ssp
    return export_ssp(scenarios["example2"], tmp_path_factory.mktemp("ssp") / "example2.ssp", built["example2"])


@pytest.fixture(scope="module")
def reference_runs(built, scenarios):
    """Our master on the same FMUs, noise from the ExogenousSource FMU like the external masters."""
    from fmu_hinf.cosim.master import run_cosimulation
    return {ordering: run_cosimulation(scenarios["example2"], built["example2"], exogenous="fmu", ordering=ordering)
            for ordering in ("gauss-seidel", "jacobi")}


def test_export_ssp_passes_read_ssd_schema_validation(ssp):
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(str(ssp), validate=True)
    assert [element.name for element in ssd.system.elements] == ["plant", "reference", "source", "controller"]
    assert len(ssd.system.connections) == 13


def test_the_ecos_cli_runs_the_ssp_like_the_jacobi_master(ssp, reference_runs, tmp_path):
    import subprocess
    result = subprocess.run([str(ecos_cli()), "simulate", "--path", str(ssp), "--stopTime", "6", "--stepSize", "0.01"],
                            cwd=tmp_path, env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:]
    data = read_ecos_csv(tmp_path / "example2.csv")
    x = np.column_stack([data[f"plant::x[{i}][REAL]"] for i in (1, 2, 3)])
    assert np.abs(x - reference_runs["jacobi"].trajectory.x[0]).max() <= 1e-6  # the CSV prints 6 decimals
    assert np.abs(x - reference_runs["gauss-seidel"].trajectory.x[0]).max() > 1e-4  # ecos is Jacobi


def test_ecospy_reproduces_the_jacobi_master_to_1e_9(ssp, reference_runs):
    from ecospy import EcosSimulation
    rows = []
    with EcosSimulation(step_size=0.01, ssp_path=str(ssp)) as simulation:
        simulation.init()
        for k in range(601):
            if k:
                simulation.step(1)
            rows.append([simulation.get_real(f"plant::x[{i}]") for i in (1, 2, 3)]
                        + [simulation.get_real(f"reference::xr[{i}]") for i in (1, 2, 3)])
        simulation.terminate()
    rows = np.array(rows)
    jacobi = reference_runs["jacobi"].trajectory
    assert np.abs(rows[:, :3] - jacobi.x[0]).max() <= 1e-9 and np.abs(rows[:, 3:] - jacobi.xr[0]).max() <= 1e-9


def test_libcosim_reproduces_the_jacobi_master_to_1e_9(ssp, reference_runs):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=10_000_000)  # libcosim counts nanoseconds
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    plant = execution.slave_index_from_instance_name("plant")
    names = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
             for v in execution.slave_variables(plant)}
    references = [names[f"x[{i}]"] for i in (1, 2, 3)]
    rows = []
    for _ in range(600):
        execution.step(1)
        rows.append(observer.last_real_values(plant, references))
    jacobi = reference_runs["jacobi"].trajectory
    assert np.abs(np.array(rows) - jacobi.x[0, 1:]).max() <= 1e-9


def test_a_missing_package_is_named_through_the_fmi_logger(built, tmp_path):
    import subprocess
    # Debian's Python has no numpy: point the FMU at it
    result = subprocess.run([str(ecos_cli()), "simulate", "--path", str(built["example1"]["plant"]), "--stopTime",
                             "0.2", "--stepSize", "0.01", "-l", "debug"], cwd=tmp_path,
                            env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "PYTHONHOME": "/usr"},
                            capture_output=True, text=True, timeout=300)
    assert "this FMU needs numpy and scipy" in result.stdout + result.stderr
    assert "set PYTHONHOME and PYTHONPATH" in result.stdout + result.stderr


# -- fmu-hinf check ----------------------------------------------------------------------

def test_check_passes_on_the_built_fmus_and_the_ssp(built, ssp):
    from fmu_hinf.interop.conformance import check
    for path in list(built["example2"].paths.values()) + [ssp]:
        results = check(path)
        assert results and all(result.passed for result in results), [r.line() for r in results if not r.passed]


def test_check_fails_with_the_reason_on_a_duplicate_variable_name(built, tmp_path):
    import zipfile
    from fmu_hinf.interop.conformance import check
    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(built["example1"]["plant"]) as source, zipfile.ZipFile(broken, "w") as target:
        for item in source.infolist():
            data = source.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'name="x0[1]"', b'name="A[1,1]"', 1)
            target.writestr(item, data)
    results = {result.name: result for result in check(broken)}
    assert not results["validate_fmu"].passed and "not unique" in results["validate_fmu"].detail
    assert not results["fmutool -check"].passed and "used by several variables" in results["fmutool -check"].detail


def test_check_of_a_file_that_is_no_fmu_fails_every_check_with_its_reason(tmp_path, capsys):
    # fmutool's line used to read "FAIL fmutool -check … no errors reported", a contradiction
    from fmu_hinf.app.cli import main
    (tmp_path / "bogus.fmu").write_text("not a zip")
    assert main(["check", str(tmp_path / "bogus.fmu")]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and all(line.startswith("FAIL") for line in lines)
    assert lines[1].endswith(f"{tmp_path / 'bogus.fmu'}: '{tmp_path / 'bogus.fmu'}' is not valid: not a ZIP archive")
    assert "no errors reported" not in "".join(lines)


def test_check_names_each_file_by_its_path_so_files_of_one_name_are_told_apart(built, ssp):
    from fmu_hinf.interop.conformance import check
    controllers = [built[name]["controller"] for name in ("example1", "example2")]
    targets = {result.target for path in [*controllers, ssp] for result in check(path)}
    assert {str(path) for path in controllers} <= targets
    assert f"{ssp}:resources/HybridHinfController.fmu" in targets
    assert all(f" {result.target}: " in result.line() for result in check(controllers[0]))


def test_check_cli_exit_status(built, capsys):
    from fmu_hinf.app.cli import main
    assert main(["check", str(built["example1"]["plant"])]) == 0
    assert "PASS  validate_fmu" in capsys.readouterr().out


# -- fmu-hinf regress ----------------------------------------------------------------------

def test_regress_passes_on_a_clean_checkout_and_writes_nothing_into_it(scenarios, tmp_path):
    from fmu_hinf.interop.regress import format_reports, regress
    reports = regress(list(scenarios.values()), build_folder=tmp_path)
    assert format_reports(reports).count("passes") == 3, format_reports(reports)
    assert sorted(path.name for path in tmp_path.iterdir()) == sorted(scenarios)


def test_regress_takes_the_native_variants(monkeypatch):
    # fmu-hinf regress --native --fmi 3 runs the native FMI 3.0 FMUs against the same references
    from fmu_hinf.app import cli
    from fmu_hinf.interop import regress as module
    seen = {}
    monkeypatch.setattr(module, "regress", lambda scenarios, **options: seen.update(options) or [])
    assert cli.main(["regress", "--native", "--fmi", "3", "--scenario", "example1"]) == 0
    assert seen == {"update": False, "native": True, "fmi": 3}


def test_regress_fails_with_a_readable_report_when_a_reference_is_perturbed(scenarios, built, tmp_path):
    import shutil
    from fmu_hinf.interop.regress import REFERENCE_FOLDER, format_reports, regress
    for path in REFERENCE_FOLDER.glob("example1.*"):
        shutil.copy(path, tmp_path / path.name)
    lines = (tmp_path / "example1.csv").read_text().splitlines()
    header = [name.strip('"') for name in lines[0].split(",")]
    column = header.index("x[1]")
    row = lines[200].split(",")
    row[column] = repr(float(row[column]) + 1e-6)
    lines[200] = ",".join(row)
    (tmp_path / "example1.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "fmus").mkdir()
    shutil.copytree(built["example1"].folder, tmp_path / "fmus" / "example1")  # reused: they are current
    reports = regress([scenarios["example1"]], folder=tmp_path, build_folder=tmp_path / "fmus")
    text = format_reports(reports)
    assert reports[0].failures >= 1
    assert "example1: REGRESSED" in text and "FAIL  pinned x[1]     max |Δ| = 1e-06" in text


# -- the native FMUs in the same hosts, with an empty environment ------------------------

@pytest.fixture(scope="module")
def native_ssp(built_native, scenarios, tmp_path_factory):
    from fmu_hinf.interop.ssp import export_ssp
    return export_ssp(scenarios["example2"], tmp_path_factory.mktemp("native-ssp") / "example2.ssp",
                      built_native["example2", 2])


@pytest.fixture(scope="module")
def native_jacobi(built_native, scenarios):
    from fmu_hinf.cosim.master import run_cosimulation
    return run_cosimulation(scenarios["example2"], built_native["example2", 2], exogenous="fmu",
                            ordering="jacobi").trajectory


def test_the_ecos_cli_runs_the_native_ssp_with_an_empty_environment(native_ssp, native_jacobi, tmp_path):
    import subprocess
    result = subprocess.run(["env", "-i", str(ecos_cli()), "simulate", "--path", str(native_ssp), "--stopTime", "6",
                             "--stepSize", "0.01"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    data = read_ecos_csv(tmp_path / "example2.csv")
    x = np.column_stack([data[f"plant::x[{i}][REAL]"] for i in (1, 2, 3)])
    # the CLI's CSV writer prints 6 decimals (std::to_string); full precision is the next test's
    assert np.abs(x - native_jacobi.x[0]).max() <= 5e-7
    assert list(np.unique(data["controller::stage[INT]"])) == [1, 2, 3]


def test_ecos_and_libcosim_reproduce_the_jacobi_master_to_1e_12_with_an_empty_environment(native_ssp, native_jacobi,
                                                                                         tmp_path):
    import json
    import subprocess
    import sys
    pytest.importorskip("ecospy")
    pytest.importorskip("libcosimpy")
    script = Path(__file__).parent / "native" / "external_hosts.py"
    # no Python variable, nothing but a PATH: ecospy's library unzips through a program it finds on it
    result = subprocess.run(["env", "-i", "PATH=/usr/bin:/bin", sys.executable, "-I", str(script), str(native_ssp),
                             "600", "0.01", "3"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    runs = json.loads(result.stdout.strip().splitlines()[-1])
    scale = np.abs(native_jacobi.x).max()
    ecos, libcosim = runs["ecos"], runs["libcosim"]
    assert np.abs(np.array(ecos["x"]) - native_jacobi.x[0]).max() <= 1e-12 * scale
    assert np.abs(np.array(ecos["xr"]) - native_jacobi.xr[0]).max() <= 1e-12 * scale
    assert np.abs(np.array(libcosim["x"]) - native_jacobi.x[0, 1:]).max() <= 1e-12 * scale
    assert np.abs(np.array(libcosim["xr"]) - native_jacobi.xr[0, 1:]).max() <= 1e-12 * scale


def test_your_own_plant_fmu_runs_with_the_native_controller_in_ecos(built_native, scenarios, native_jacobi, tmp_path):
    import subprocess
    from fmu_hinf.interop.ssp import export_ssp
    renames = {f"x[{i}]": f"position{i}" for i in (1, 2, 3)} | {f"u[{i}]": f"force{i}" for i in (1, 2, 3)}
    mine = renamed_plant(built_native["example2", 2]["plant"], tmp_path / "MyPlant.fmu", renames)
    ssp = export_ssp(scenarios["example2"], tmp_path / "mine.ssp", built_native["example2", 2], plant=mine,
                     connect=renames)
    result = subprocess.run(["env", "-i", str(ecos_cli()), "simulate", "--path", str(ssp), "--stopTime", "6",
                             "--stepSize", "0.01"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    data = read_ecos_csv(tmp_path / "mine.csv")  # ecos names its CSV after the SSP
    x = np.column_stack([data[f"plant::position{i}[REAL]"] for i in (1, 2, 3)])
    assert np.abs(x - native_jacobi.x[0]).max() <= 5e-7  # the same loop, to the CSV's 6 decimals


def test_your_plant_fmu_must_carry_the_state_and_the_control(built_native, scenarios, tmp_path):
    from fmu_hinf.core.errors import InputError
    from fmu_hinf.interop.ssp import export_ssp
    mine = renamed_plant(built_native["example1", 2]["plant"], tmp_path / "MyPlant.fmu", {"x[1]": "y"})
    with pytest.raises(InputError) as info:
        export_ssp(scenarios["example1"], tmp_path / "mine.ssp", built_native["example1", 2], plant=mine)
    assert info.value.field == "connect" and "no variable 'x[1]'" in info.value.reason
    assert "--connect x[1]=NAME" in info.value.reason
    with pytest.raises(InputError) as info:
        export_ssp(scenarios["example1"], tmp_path / "mine.ssp", built_native["example1", 2], plant=mine,
                   connect={"x[1]": "y", "u[1]": "y"})
    assert "'y' is an output, the plant's u[1] needs an input" in info.value.reason
    with pytest.raises(InputError) as info:
        export_ssp(scenarios["example1"], tmp_path / "mine.ssp", built_native["example1", 2], plant=mine,
                   connect={"z[9]": "y"})
    assert "z[9] is not a connector of the plant" in info.value.reason
    without_noise = renamed_plant(built_native["example1", 2]["plant"], tmp_path / "Quiet.fmu",
                                  {"dW": "my_noise", "v1[1]": "gust", "v2[1]": "wave"})
    ssp = export_ssp(scenarios["example1"], tmp_path / "quiet.ssp", built_native["example1", 2], plant=without_noise)
    import zipfile
    ssd = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    assert 'endElement="plant" endConnector="dW"' not in ssd and 'endConnector="u[1]"' in ssd
