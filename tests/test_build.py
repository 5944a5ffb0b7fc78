"""The build: an FMU carries exactly the import closure of its slave, and only that decides whether it is current."""

import json
import re
import shutil
import stat
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_hinf import load_scenario
from fmu_hinf.core.errors import BuildError
from fmu_hinf.fmu import build
from fmu_hinf.fmu.bundle import PACKAGE_ROOT, closure_files, digest, import_closure
from fmu_hinf.fmu.interface import INTERFACES, Interface, Variable, dimensions


def bundled_modules(fmu: Path) -> set[str]:
    """The fmu_hinf modules inside a built FMU, with the bundle's package name put back."""
    with zipfile.ZipFile(fmu) as archive:
        names = [name for name in archive.namelist() if name.startswith("resources/fmuhinf_") and name.endswith(".py")]
    modules = set()
    for name in names:
        parts = name.split("/")[2:]  # resources/<bundle>/...
        module = ".".join(["fmu_hinf", *parts])[:-3]
        modules.add(module[:-len(".__init__")] if module.endswith(".__init__") else module)
    return modules


@pytest.mark.slow
@pytest.mark.parametrize("role", tuple(INTERFACES))
def test_the_modules_inside_a_built_fmu_are_the_import_closure_of_its_slave(built, role):
    expected = import_closure([build.slave_source(role)])
    assert bundled_modules(built["example1"][role]) == expected
    assert "fmu_hinf.app.cli" not in expected and "fmu_hinf.cosim.master" not in expected
    assert {"fmu_hinf", "fmu_hinf.fmu", "fmu_hinf.fmu.slave", "fmu_hinf.core"} <= expected  # the base, each __init__


def test_the_controllers_closure_holds_the_synthesis_but_no_host_side_code():
    modules = import_closure([build.slave_source("controller")])
    assert {"fmu_hinf.synthesis.pipeline", "fmu_hinf.synthesis.lmi", "fmu_hinf.dynamics.controller"} <= modules
    assert not any(module.startswith(("fmu_hinf.analysis", "fmu_hinf.cosim", "fmu_hinf.interop", "fmu_hinf.app"))
                   for module in modules)


def copy_of_the_package(tmp_path) -> Path:
    root = tmp_path / "fmu_hinf"
    shutil.copytree(PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    return root


def closure_digest(role: str, root: Path) -> str:
    return digest(closure_files([build.slave_source(role)], root), root)


def test_editing_the_cli_leaves_the_digest_of_every_slave_unchanged_and_editing_the_sde_step_changes_it(tmp_path):
    root = copy_of_the_package(tmp_path)
    before = {role: closure_digest(role, root) for role in INTERFACES}
    with open(root / "app" / "cli.py", "a") as handle:
        handle.write("\n# an edit that no FMU carries\n")
    assert {role: closure_digest(role, root) for role in INTERFACES} == before
    with open(root / "dynamics" / "sde.py", "a") as handle:
        handle.write("\n# an edit the plant and reference FMUs carry\n")
    after = {role: closure_digest(role, root) for role in INTERFACES}
    assert after["plant"] != before["plant"] and after["reference"] != before["reference"]
    assert after["exogenous"] == before["exogenous"] and after["controller"] == before["controller"]


def test_a_variable_whose_start_value_is_missing_is_a_build_error(scenarios, monkeypatch):
    broken = Interface("plant", "StochasticPlant", "a plant", INTERFACES["plant"].variables + (
        Variable("gain", ("nu",), "Real", "parameter", "an extra gain", lambda s: None),))
    monkeypatch.setitem(build.INTERFACES, "plant", broken)
    with pytest.raises(BuildError, match="StochasticPlant: a start value is missing"):
        build.slave_configs(scenarios["example1"])


def test_every_start_value_of_the_configuration_comes_from_the_interface(scenarios):
    configs = build.slave_configs(scenarios["example2"])
    sizes = dimensions(scenarios["example2"])
    for role, interface in INTERFACES.items():
        assert set(configs[role]["start"]) == {variable.name for variable in interface.variables_for(sizes)}
    assert np.array_equal(configs["plant"]["start"]["A"], scenarios["example2"].plant.A)
    assert configs["controller"]["start"]["theorem3"] == 2  # "effort" is the second value of the option


@pytest.mark.slow
def test_files_inside_the_fmus_are_readable_by_every_user(built):
    with zipfile.ZipFile(built["example1"]["controller"]) as archive:
        modes = {info.filename: stat.S_IMODE(info.external_attr >> 16) for info in archive.infolist()
                 if not info.filename.endswith("/")}
    assert modes and all(mode & 0o444 == 0o444 for mode in modes.values()), modes


@pytest.mark.slow
def test_a_current_build_is_reused_and_a_damaged_file_is_rebuilt(scenarios, tmp_path):
    scenario = scenarios["example1"]
    first = build.build_fmus(scenario, tmp_path)
    assert build.current_fmus(scenario, tmp_path) is not None
    mtime = first["plant"].stat().st_mtime_ns
    assert build.ensure_fmus(scenario, tmp_path)["plant"].stat().st_mtime_ns == mtime
    first["plant"].write_bytes(first["plant"].read_bytes()[:1000])  # truncated, as by an interrupted copy
    assert build.current_fmus(scenario, tmp_path) is None
    again = build.ensure_fmus(scenario, tmp_path)
    assert zipfile.ZipFile(again["plant"]).testzip() is None
    other = scenario.replace(plant=type(scenario.plant)(**{**scenario.plant.__dict__, "x0": np.array([2.0])}))
    assert build.current_fmus(other, tmp_path) is None  # another start value: not current


@pytest.mark.slow
def test_building_after_a_cosimulation_of_reused_fmus_writes_fmus_that_load(tmp_path):
    # a fresh process, as `fmu-hinf regress` after `fmu-hinf run example1`: the reused example1 FMUs import the
    # pythonfmu embedded in their resources (from an extraction folder deleted afterwards) before any build does
    build.build_fmus(load_scenario("example1"), tmp_path / "example1")
    program = textwrap.dedent(f"""
        import json, sys, zipfile
        from fmu_hinf import load_scenario
        from fmu_hinf.cosim.master import run_cosimulation
        from fmu_hinf.fmu import build
        first = build.ensure_fmus(load_scenario("example1"), {str(tmp_path / "example1")!r})
        run_cosimulation(load_scenario("example1"), first)
        second = build.build_fmus(load_scenario("example2"), {str(tmp_path / "example2")!r})
        print(json.dumps({{"problems": build.load_problems(list(second.paths.values())),
                          "names": zipfile.ZipFile(second["plant"]).namelist()}}))
    """)
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    outcome = json.loads(result.stdout.splitlines()[-1])
    assert outcome["problems"] == []
    assert "binaries/linux64/StochasticPlant.pythonfmu.so" in outcome["names"]
    assert "resources/pythonfmu/fmi2slave.py" in outcome["names"]


@pytest.mark.slow
def test_a_cached_fmu_without_its_binary_or_runtime_or_never_checked_is_stale(scenarios, tmp_path):
    scenario = scenarios["example1"]
    fmus = build.build_fmus(scenario, tmp_path)
    manifest_path = tmp_path / build.MANIFEST
    manifest = json.loads(manifest_path.read_text())
    # what the builder wrote from a deleted pythonfmu: no runtime, no inner binary, and a manifest that matches
    plant = fmus["plant"]
    with zipfile.ZipFile(plant) as archive:
        kept = {name: archive.read(name) for name in archive.namelist()
                if not name.startswith("resources/pythonfmu/") and not name.endswith(".pythonfmu.so")}
    with zipfile.ZipFile(plant, "w") as archive:
        for name, data in kept.items():
            archive.writestr(name, data)
    manifest["fmus"]["plant"]["sha256"] = build.file_hash(plant)
    manifest_path.write_text(json.dumps(manifest))
    assert build.content_problems(plant, "StochasticPlant", "python") == [
        "StochasticPlant.fmu lacks resources/pythonfmu/__init__.py",
        "StochasticPlant.fmu lacks resources/pythonfmu/fmi2slave.py",
        "StochasticPlant.fmu lacks binaries/linux64/StochasticPlant.pythonfmu.so"]
    assert build.load_problems([plant])[0].startswith(f"{plant}: cannot load")
    assert build.current_fmus(scenario, tmp_path) is None
    rebuilt = build.ensure_fmus(scenario, tmp_path)
    assert build.content_problems(rebuilt["plant"], "StochasticPlant", "python") == []
    # a manifest from before the checks (no "checked") or from a build that skipped them is not reused either
    manifest = json.loads(manifest_path.read_text())
    for checked in (None, False):
        manifest.pop("checked") if checked is None else manifest.update(checked=checked)
        manifest_path.write_text(json.dumps(manifest))
        assert build.current_fmus(scenario, tmp_path) is None


@pytest.mark.parametrize("fmi", [2, 3])
def test_validate_finds_what_fmpys_validate_fmu_finds(built_native, tmp_path, fmi):
    # the build's validation parses one name of each shape; on the FMUs as built and on ones with bad names, a
    # backslash path and a broken model structure it reports exactly what validate_fmu reports
    from fmpy.validation import validate_fmu
    source = built_native["example3", fmi]["controller"]
    with zipfile.ZipFile(source) as archive:
        entries = {entry.filename: archive.read(entry) for entry in archive.infolist()}
    text = entries["modelDescription.xml"].decode()
    names = re.findall(r'name="((?:K2|Ar_hat)[^"]*)"', text)
    damaged = {
        "as built": text,
        "bad names": text.replace(f'name="{names[0]}"', 'name="1K2[1,1]"').replace(f'name="{names[-1]}"',
                                                                                 'name="Ar_hat[2,]"'),
        "broken structure": re.sub(r'(<(?:Unknown index|Output valueReference)=")\d+"', r'\g<1>99999"', text, count=1),
        "backslash path": text,  # alone: validate_fmu drops the archive's problems when the XML has some too
    }
    for label, description in damaged.items():
        path = tmp_path / f"{label}.fmu"
        with zipfile.ZipFile(path, "w") as archive:
            for name, data in entries.items():
                archive.writestr(name, description if name == "modelDescription.xml" else data)
            if label == "backslash path":
                archive.writestr("resources\\stray.txt", "")
        assert build.validate(path) == validate_fmu(str(path)), label
        assert bool(build.validate(path)) == (label != "as built"), label
