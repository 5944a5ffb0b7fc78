"""The native C FMUs (FMI 2.0 and 3.0): what they contain, what they need, and that they compute what the
Python FMUs and the engine compute.

The FMI behaviour they share with the Python-source FMUs (state replay, faults, several instances) is
tested for every variant in ``test_fmus``; here is what only native FMUs have.
"""

import json
import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from conftest import EXAMPLES, NATIVE
from fmu_hinf.analysis.engine import simulate
from fmu_hinf.app.scenario_files import scenario_from_dict, scenario_to_dict
from fmu_hinf.core.errors import CosimulationError, InputError
from fmu_hinf.core.settings import NUMERICS
from fmu_hinf.cosim.master import Master, run_cosimulation
from fmu_hinf.cosim.unit import Unit
from fmu_hinf.fmu.build import build_fmus, validate
from fmu_hinf.fmu.interface import INTERFACES

pytestmark = pytest.mark.slow
ROLES = tuple(INTERFACES)
ERROR = 3
ORDERINGS = ("gauss-seidel", "jacobi")


def relative(a, b) -> float:
    """max |a − b| relative to the larger magnitude of the two."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), np.abs(b).max(), np.finfo(float).tiny))


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("fmi", [fmi for fmi, _ in NATIVE])
@pytest.mark.parametrize("role", ROLES)
def test_validate_fmu_reports_no_problems(built_native, name, fmi, role):
    assert validate(built_native[name, fmi][role]) == []


@pytest.mark.parametrize("role", ROLES)
def test_the_fmi2_variant_has_the_python_fmus_variables(built, built_native, role):
    # the same scalar names, value references, causalities, variabilities and start values: a host sees the
    # same interface
    def table(path):
        return [(v.name, v.valueReference, v.causality, v.variability, v.type, v.start) for v in
                read_model_description(str(path)).modelVariables]
    assert table(built_native["example2", 2][role]) == table(built["example2"][role])


def test_the_fmi3_variant_declares_arrays_with_their_dimensions(built_native):
    description = read_model_description(str(built_native["example3", 3]["controller"]))
    variables = {v.name: v for v in description.modelVariables}
    assert variables["time"].causality == "independent"
    assert [int(d.start) for d in variables["K2"].dimensions] == [3, 12]
    assert [int(d.start) for d in variables["x"].dimensions] == [6] and variables["x"].causality == "input"
    assert variables["stage"].type == "Int32" and variables["use_given_gains"].type == "Boolean"
    outputs = {o.variable.name: [d.name for d in o.dependencies] for o in description.outputs}
    assert outputs["u"] == ["x", "xr"] and outputs["K3"] == ["x", "xr"]


@pytest.mark.parametrize("fmi", [fmi for fmi, _ in NATIVE])
@pytest.mark.parametrize("role", ROLES)
def test_the_sources_inside_are_the_build_the_description_lists(built_native, fmi, role):
    path = built_native["example1", fmi][role]
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        if fmi == 2:
            root = ET.fromstring(archive.read("modelDescription.xml"))
            listed = [f.get("name") for f in root.findall("CoSimulation/SourceFiles/File")]
        else:
            root = ET.fromstring(archive.read("sources/buildDescription.xml"))
            listed = [f.get("name") for f in root.findall("BuildConfiguration/SourceFileSet/SourceFile")]
            assert root.find("BuildConfiguration/SourceFileSet").get("language") == "C99"
    assert "model.c" in listed and f"fmi{fmi}.c" in listed and "variables.c" in listed
    assert all(f"sources/{name}" in names for name in listed)
    assert {"sources/config.h", "sources/options.h", "sources/model.h", "sources/instance.h"} <= names


@pytest.mark.parametrize("fmi", [fmi for fmi, _ in NATIVE])
def test_the_binaries_need_only_libc_and_libm(built_native, tmp_path, fmi):
    for role in ROLES:
        with zipfile.ZipFile(built_native["example3", fmi][role]) as archive:
            binary = next(name for name in archive.namelist() if name.endswith(".so"))
            archive.extract(binary, tmp_path / role)
        output = subprocess.run(["ldd", str(tmp_path / role / binary)], capture_output=True, text=True).stdout
        libraries = {line.split()[0] for line in output.splitlines() if line.strip()}
        assert not any("python" in library for library in libraries), output
        assert {library.split(".so")[0] for library in libraries} <= {"linux-vdso", "libm", "libc",
                                                                      "/lib64/ld-linux-x86-64"}, output


def pinned_gains(design) -> dict:
    """The controller parameters that give it a design instead of letting it compute one at tN."""
    return {"use_given_gains": True, "K2_given": design.K2, "K3_given": design.K3, "P2_given": design.P2,
            "P3_given": design.P3}


def run_master(scenario, fmus, ordering, parameters=None, exogenous="master"):
    with Master(scenario, fmus, exogenous=exogenous) as master:
        master.initialize(parameters=parameters)
        trajectory, _ = master.run(ordering=ordering)
        return trajectory, master.controller_summary()


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("ordering", ORDERINGS)
def test_native_fmus_compute_what_the_engine_and_the_python_design_compute(built_native, designs, scenarios, name,
                                                                           ordering):
    scenario, design = scenarios[name], designs[name]
    engine = simulate(scenario, 1, control_delay=1 if ordering == "jacobi" else 0)
    trajectory, summary = run_master(scenario, built_native[name, 2], ordering)
    # the estimate and the state-feedback gain are unique: they agree to rounding
    assert relative(summary["Ar_hat"], design.estimate.Ar_hat) <= 1e-10
    assert relative(summary["K2"], design.K2) <= 1e-10
    # the effort optimum is flat: compare the ρ the stage-3 gains attain, not the gains
    assert summary["rho_K3"] == pytest.approx(design.stage3.rho_K3, rel=1e-6)
    # until T1 the loop does not depend on K3: the trajectories are the engine's (u from T1 on is K3's)
    k1 = int(np.searchsorted(scenario.grid(), scenario.T1))
    for signal, end in (("x", k1 + 1), ("xr", k1 + 1), ("u", k1)):
        assert relative(getattr(trajectory, signal)[0, :end], getattr(engine, signal)[0, :end]) <= 1e-12
    # with the Python design's gains given, the whole run is the engine's
    pinned, _ = run_master(scenario, built_native[name, 2], ordering, {"controller": pinned_gains(design)})
    for signal in ("x", "xr", "u", "v"):
        assert relative(getattr(pinned, signal)[0], getattr(engine, signal)[0]) <= 1e-12


@pytest.mark.parametrize("name", EXAMPLES)
def test_native_fmus_compute_what_the_python_fmus_compute(built, built_native, designs, scenarios, name):
    scenario = scenarios[name]
    parameters = {"controller": pinned_gains(designs[name])}
    python, _ = run_master(scenario, built[name], "gauss-seidel", parameters, exogenous="fmu")
    native, _ = run_master(scenario, built_native[name, 2], "gauss-seidel", parameters, exogenous="fmu")
    assert np.array_equal(python.dW, native.dW) and np.array_equal(python.v, native.v)
    for signal in ("x", "xr", "u"):
        assert relative(getattr(native, signal), getattr(python, signal)) <= 1e-12


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("ordering", ORDERINGS)
def test_the_fmi3_fmus_compute_exactly_what_the_fmi2_ones_compute(built_native, scenarios, name, ordering):
    two = run_cosimulation(scenarios[name], built_native[name, 2], ordering=ordering, exogenous="fmu")
    three = run_cosimulation(scenarios[name], built_native[name, 3], ordering=ordering, exogenous="fmu")
    for signal in ("x", "xr", "u", "v", "dW", "stage"):
        assert np.array_equal(getattr(two.trajectory, signal), getattr(three.trajectory, signal)), signal
    assert two.controller == three.controller


@pytest.mark.parametrize("role", ["exogenous", "reference", "plant"])
def test_fmpys_own_fmi3_simulation_equals_its_fmi2_simulation(built_native, role):
    # fmpy.simulate_fmu on each FMU alone: its FMI 3.0 co-simulation path against its FMI 2.0 one
    results = [simulate_fmu(str(built_native["example2", fmi][role]), stop_time=2.0, output_interval=0.01)
               for fmi in (2, 3)]
    two, three = results
    outputs = {"exogenous": ["dW", "v1", "v2", "v3"], "reference": ["xr"], "plant": ["x"]}[role]
    for output in outputs:
        fmi2_columns = [name for name in two.dtype.names if name.split("[")[0] == output]
        values2 = np.column_stack([two[name] for name in fmi2_columns])
        values3 = np.asarray(three[output]).reshape(values2.shape)
        assert np.array_equal(values2, values3), output
    assert not np.allclose(values2, values2[0])  # it moved


def test_the_binary_compiled_by_fmpy_from_the_sources_inside_computes_the_same_numbers(built_native, scenarios,
                                                                                       tmp_path):
    from fmpy.build import build_platform_binary
    scenario = scenarios["example2"]
    rebuilt = {}
    for role, path in built_native["example2", 3].paths.items():
        folder = tmp_path / role
        with zipfile.ZipFile(path) as archive:
            archive.extractall(folder)
        for binary in (folder / "binaries").rglob("*.so"):
            binary.unlink()
        (tmp_path / f"build-{role}").mkdir()
        build_platform_binary(folder, build_dir=tmp_path / f"build-{role}")  # CMake, fmpy's own settings
        rebuilt[role] = tmp_path / path.name
        with zipfile.ZipFile(rebuilt[role], "w") as archive:
            for file in sorted(folder.rglob("*")):
                if file.is_file():
                    archive.write(file, str(file.relative_to(folder)))
    fmus = type(built_native["example2", 3])(scenario.name, tmp_path, rebuilt, "native-fmi3")
    shipped = run_cosimulation(scenario, built_native["example2", 3], exogenous="fmu")
    compiled = run_cosimulation(scenario, fmus, exogenous="fmu")
    for signal in ("x", "xr", "u", "v", "dW"):
        assert np.array_equal(getattr(shipped.trajectory, signal), getattr(compiled.trajectory, signal)), signal
    assert shipped.controller == compiled.controller


def test_the_fmus_run_in_a_process_with_an_empty_environment(built_native, scenarios, tmp_path):
    # env -i: no PATH, no HOME, no PYTHONPATH; the interpreter is named by its full path and runs fmpy only
    fmus = built_native["example1", 2]
    script = textwrap.dedent(f"""
        import json, sys
        sys.modules["fmu_hinf"] = None
        from fmpy import simulate_fmu
        result = simulate_fmu({str(fmus["exogenous"])!r}, stop_time=0.5, output_interval=0.01)
        plant = simulate_fmu({str(fmus["plant"])!r}, stop_time=0.5, output_interval=0.01,
                             start_values={{"dW": 0.01}})
        print(json.dumps({{"dW": result["dW"].tolist(), "x": plant["x[1]"].tolist()}}))
    """)
    result = subprocess.run(["env", "-i", sys.executable, "-I", "-c", script], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    data = json.loads(result.stdout.strip().splitlines()[-1])
    expected = simulate(scenarios["example1"], 1).dW[0, :50]
    assert np.array_equal(np.array(data["dW"][:50]), expected)
    assert data["x"][0] == 3.0 and data["x"][-1] < 3.0


def test_an_fmu_state_from_another_fmu_is_refused_with_a_message(built_native):
    plant, reference = built_native["example1", 2]["plant"], built_native["example1", 2]["reference"]
    with Unit(plant, "plant") as one, Unit(reference, "reference") as other:
        one.initialize(0.0)
        other.initialize(0.0)
        with pytest.raises(CosimulationError) as info:
            other.restore_state(one.save_state())
        assert info.value.status == ERROR
        assert "states have" in other.messages[-1].text or "another FMU" in other.messages[-1].text


def test_reset_gives_a_fresh_run(built_native, scenarios):
    scenario = scenarios["example2"]
    with Master(scenario, built_native["example2", 3], exogenous="fmu") as master:
        master.initialize()
        first, _ = master.run()
        master.reset()
        master.initialize()
        second, _ = master.run()
    for signal in ("x", "xr", "u", "v", "dW", "stage"):
        assert np.array_equal(getattr(first, signal), getattr(second, signal)), signal


def test_two_controllers_in_one_process_step_independently_across_tn(built_native, scenarios):
    scenario = scenarios["example1"]
    run = simulate(scenario, 1)
    times = scenario.grid()
    path = built_native["example1", 2]["controller"]
    with Unit(path, "one") as one, Unit(path, "two") as two:
        one.initialize(0.0)
        two.initialize(0.0, parameters={"rho": 1.5})
        for k in range(int(np.searchsorted(times, scenario.tN)) + 2):
            for unit in (one, two):
                unit.set("x", run.x[0, k])
                unit.set("xr", run.xr[0, k])
                unit.do_step(times[k], times[k + 1] - times[k])
        assert one.get("stage") == two.get("stage") == 2
        assert np.array_equal(one.get("Ar_hat"), two.get("Ar_hat"))
        assert not np.array_equal(one.get("K2"), two.get("K2"))  # ρ differs, so does the design
        assert one.get("K2") == pytest.approx(np.asarray(run.design.K2))


def test_the_lmi_route_is_refused_with_the_alternatives(built_native, scenarios):
    scenario = scenarios["example1"]
    with pytest.raises(CosimulationError) as info:
        run_master(scenario, built_native["example1", 2], "gauss-seidel", {"controller": {"method": 2}})
    assert "the LMI route needs an SDP solver" in str(info.value) and "use_given_gains" in str(info.value)


def test_the_logm_estimator_runs_in_the_native_controller(built_native, scenarios):
    from fmu_hinf.synthesis.pipeline import design_scenario
    scenario = scenarios["example2"]
    _, summary = run_master(scenario, built_native["example2", 2], "gauss-seidel", {"controller": {"estimator": 2}})
    design = design_scenario(scenario, estimator="logm")
    assert relative(summary["Ar_hat"], design.estimate.Ar_hat) <= 1e-10
    assert relative(summary["K2"], design.K2) <= 1e-10


def test_a_60_state_plant_builds_natively_and_its_controller_designs_at_tn_as_python_does(tmp_path):
    # the FMUs' storage comes from the scenario: a plant of realistic size (augmented system 120) builds, its loop
    # runs, and the controller's design at tN is the Python design with passing certificates
    from fmu_hinf.fmu.platforms import host_platform
    from fmu_hinf.synthesis.pipeline import design_from_samples
    from large_plants import large_plant_scenario
    scenario, _ = large_plant_scenario(60)
    fmus = build_fmus(scenario, tmp_path, native=True, platforms=[host_platform(2)])
    trajectory, summary = run_master(scenario, fmus, "gauss-seidel")
    design = design_from_samples(scenario.plant, scenario.B3, scenario.Q, scenario.R, scenario.rho, scenario.times,
                                 scenario.Xr, scenario.design, with_rho_min=False)
    assert relative(summary["Ar_hat"], design.estimate.Ar_hat) <= 1e-9
    assert relative(summary["K2"], design.K2) <= 1e-9
    assert summary["rho_K3"] == pytest.approx(design.stage3.rho_K3, rel=1e-6)
    assert summary["cert2_max_eig"] <= 0 and summary["cert3_max_eig"] <= 0
    assert summary["cert2_min_eig_M"] > 0 and summary["cert3_min_eig_M"] > 0
    assert trajectory.x.shape[-1] == 60 and np.all(np.isfinite(trajectory.x))
    assert set(np.unique(trajectory.stage)) == {1, 2, 3}


def test_a_plant_beyond_the_size_limit_is_refused_before_anything_is_compiled(scenarios, tmp_path):
    n = NUMERICS.native_state_limit + 1
    data = scenario_to_dict(scenarios["example1"])
    times = np.linspace(0.0, 1.0, n + 2)  # Theorem 1 needs N ≥ n
    data["observation"]["times"] = times.tolist()
    data["plant"].update(A=(-np.eye(n)).tolist(), B=np.ones((n, 1)).tolist(), B1=np.ones((n, 1)).tolist(),
                         A1=(0.1 * np.eye(n)).tolist(), B2=np.ones((n, 1)).tolist(), x0=np.ones(n).tolist())
    data["reference"].update(B3=np.ones((n, 1)).tolist(), Ar=(-np.eye(n)).tolist())
    data["weights"]["Q"] = np.eye(n).tolist()
    data["observation"]["Xr"] = np.outer(np.linspace(1, 2, n), np.exp(-times)).tolist()
    data["paper"] = {}
    scenario = scenario_from_dict(data)
    with pytest.raises(InputError) as info:
        build_fmus(scenario, tmp_path, native=True)
    assert str(info.value).startswith(f"plant.A: the native FMUs take n <= {NUMERICS.native_state_limit} states")
    assert not any(tmp_path.iterdir())


def test_fmu_hinf_build_native_writes_fmi3_fmus_that_check_passes(scenarios, tmp_path):
    result = subprocess.run([sys.executable, "-m", "fmu_hinf", "build", "example1", "--native", "--fmi", "3",
                             "-o", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "validate_fmu: no problems" in result.stdout
    paths = sorted(tmp_path.glob("*.fmu"))
    assert len(paths) == 4 and all(read_model_description(str(p)).fmiVersion == "3.0" for p in paths)
    check = subprocess.run([sys.executable, "-m", "fmu_hinf", "check", *map(str, paths)], capture_output=True,
                           text=True, timeout=600)
    assert check.returncode == 0, check.stdout
    assert "FMI-3.0" in check.stdout


def _sanitizer_runtime(name: str) -> str | None:
    try:
        path = subprocess.run(["cc", f"-print-file-name={name}"], capture_output=True, text=True).stdout.strip()
    except FileNotFoundError:
        return None
    return path if os.path.isabs(path) and os.path.exists(path) else None


def test_no_memory_error_and_no_undefined_behaviour_under_the_sanitizers(tmp_path):
    # the FMUs (both FMI versions: every ordering, the fork's states, reset, forbidden calls) and the numerics
    # (every design) built with AddressSanitizer and UndefinedBehaviorSanitizer, which abort on any finding
    runtimes = [_sanitizer_runtime(name) for name in ("libasan.so", "libubsan.so")]
    if None in runtimes:
        pytest.skip("the compiler has no sanitizer runtimes")
    script = Path(__file__).parent / "native" / "sanitized_run.py"
    environment = dict(os.environ, LD_PRELOAD=" ".join(runtimes), ASAN_OPTIONS="detect_leaks=0:abort_on_error=1")
    result = subprocess.run([sys.executable, str(script), str(tmp_path)], env=environment, capture_output=True,
                            text=True, timeout=1800)
    findings = [line for line in result.stderr.splitlines() if "Sanitizer" in line or "runtime error" in line]
    assert result.returncode == 0 and not findings, "\n".join(findings or result.stderr.splitlines()[-20:])
    assert "sanitized run complete" in result.stdout
