"""The documentation says what the code does: its examples run, its tables are current, its links resolve."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_hinf.app.scenario_files import LAYOUT, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def code_blocks(path: Path, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", path.read_text(encoding="utf-8"), flags=re.S)


def test_the_documents_exist_and_the_readme_links_to_every_one():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for name in ("theory", "scenario-files", "running", "fmu-reference", "native-fmus", "interoperability",
                 "performance", "stages"):
        assert (ROOT / "docs" / f"{name}.md").is_file(), name
    for path in DOCUMENTS[1:]:
        assert f"docs/{path.name}" in readme, path.name


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda path: path.name)
def test_no_document_points_outside_the_repository_or_at_this_machine(path):
    text = path.read_text(encoding="utf-8")
    for pattern in (r"\.\./shared", r"SPEC\.md", r"/root/", r"/work/", r"/tmp/", r"/home/", r"pyenv"):
        assert not re.search(pattern, text), pattern


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda path: path.name)
def test_every_relative_link_resolves(path):
    for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", path.read_text(encoding="utf-8")):
        assert (path.parent / target).exists(), target


def test_the_fmu_reference_tables_are_what_the_interfaces_say():
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "fmu_reference.py"), "--check"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_the_scenario_file_reference_names_every_key_of_the_layout():
    text = (ROOT / "docs" / "scenario-files.md").read_text(encoding="utf-8")
    for table, keys in LAYOUT.items():
        for key in keys:
            assert f"`{key}`" in text or (not table and f"`[{key}]`" in text), f"{table}.{key}"


def test_the_minimal_scenario_file_of_the_reference_loads_and_designs(tmp_path):
    import tomllib

    from fmu_hinf import design_scenario
    (block,) = code_blocks(ROOT / "docs" / "scenario-files.md", "toml")
    scenario = scenario_from_dict(tomllib.loads(block), source=tmp_path / "first-order.toml")
    assert scenario.name == "first-order" and scenario.tN == 0.2
    assert design_scenario(scenario).stage2.certificate.passed


@pytest.mark.slow
def test_the_fmpy_recipe_of_the_fmu_reference_runs_and_ends_in_stage_3(built, designs):
    (recipe,) = code_blocks(ROOT / "docs" / "fmu-reference.md", "python")
    folder = built["example1"].folder
    recipe = recipe.replace("fmu-build/example1", str(folder))
    namespace = {}
    exec(compile(recipe, "fmu-reference.md", "exec"), namespace)  # noqa: S102 - the documentation's own code
    assert namespace["stage"] == 3
    assert namespace["K3"] == pytest.approx(float(designs["example1"].K3[0, 0]), rel=1e-9)


@pytest.mark.slow
def test_the_python_session_of_the_readme_runs(tmp_path, monkeypatch):
    blocks = [block for block in code_blocks(ROOT / "README.md", "python") if "import fmu_hinf" in block]
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)  # it builds FMUs into the working directory
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102 - the README's own code
    assert namespace["paths"].x.shape[0] == 1000 and namespace["mc"].paths == 100_000
    assert [switch["stage"] for switch in namespace["result"].switches] == [1, 2, 3]
    assert (tmp_path / "my-fmus" / "HybridHinfController.fmu").is_file()


@pytest.mark.slow
def test_the_native_fmu_recipes_compile_an_fmu_and_run_your_plant_in_ecos(built_native, tmp_path):
    import ctypes
    import shutil
    import stat
    import tomllib

    from conftest import renamed_plant
    from fmu_hinf.fmu.build import build_fmus
    compile_recipe, ssp_recipe = code_blocks(ROOT / "docs" / "native-fmus.md", "sh")
    # 1. an FMU compiled from its own sources with the documented command
    shutil.copyfile(built_native["example1", 2]["controller"], tmp_path / "HybridHinfController.fmu")
    subprocess.run(["bash", "-e", "-c", compile_recipe], cwd=tmp_path, check=True, capture_output=True, timeout=300)
    library = ctypes.CDLL(str(tmp_path / "MyController" / "binaries" / "linux64" / "HybridHinfController.so"))
    library.fmi2GetVersion.restype = ctypes.c_char_p
    assert library.fmi2GetVersion() == b"2.0"
    # 2. the scenario file's plant as someone else's FMU, with the controller in ecos
    ecospy = pytest.importorskip("ecospy")
    (scenario_file,) = code_blocks(ROOT / "docs" / "scenario-files.md", "toml")
    (tmp_path / "my_plant.toml").write_text(scenario_file, encoding="utf-8")
    scenario = scenario_from_dict(tomllib.loads(scenario_file), source=tmp_path / "my_plant.toml")
    theirs = build_fmus(scenario, tmp_path / "theirs", native=True)["plant"]
    renamed_plant(theirs, tmp_path / "MyPlant.fmu", {"x[1]": "position", "u[1]": "force"})
    ecos = Path(ecospy.__file__).parent / "binaries" / "ecos"
    ecos.chmod(ecos.stat().st_mode | stat.S_IXUSR)
    recipe = ssp_recipe.replace("fmu-hinf ", f"{sys.executable} -m fmu_hinf ").replace("ecos simulate", f"{ecos} simulate")
    result = subprocess.run(["bash", "-e", "-c", recipe], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    header = (tmp_path / "loop.csv").read_text().splitlines()[0]
    assert "plant::position[REAL]" in header and "controller::stage[INT]" in header


SUPERSCRIPTS = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")


def test_the_stage_error_table_of_the_performance_page_is_what_its_script_prints():
    # the page said 0.08043 for Example 2's stage 3 where the script gives 0.08015
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "stage_errors.py")], capture_output=True, text=True,
                          timeout=600, check=True)
    printed = {line.split()[0]: re.findall(r"(\S+) ± (\S+)", line) for line in done.stdout.splitlines()
               if line.startswith("example") and line.rstrip().endswith(("yes", "NO"))}
    page = (ROOT / "docs" / "performance.md").read_text(encoding="utf-8")
    table = page[page.index("`python tools/stage_errors.py`"):].split("\n\n")[1]
    documented = {}
    for row in table.splitlines()[2:]:
        cells = [cell.strip() for cell in row.strip("|").split("|")]
        documented[cells[0]] = [tuple(re.sub(r"(\d)·10(-?\d+)", r"\1e\2", part.translate(SUPERSCRIPTS)).split(" ± "))
                                for part in cells[1:]]
    normalise = lambda pairs: [(float(a), float(b)) for a, b in pairs]  # noqa: E731
    assert {name: normalise(cells) for name, cells in documented.items()} == \
        {name: normalise(cells) for name, cells in printed.items()}


@pytest.mark.slow
def test_the_fork_tables_of_the_stage_study_are_what_their_command_prints():
    # examples 1 and 3, where stage 3 helps and where it does nothing (about 10 s); the other rows come from the
    # same command
    import os
    names = ("example1", "example3")
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "stage_study.py"), "forks", "--only", *names],
                          capture_output=True, text=True, timeout=900, check=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    rows = lambda text: [line for line in text.splitlines() if line.startswith(tuple(f"| {n}" for n in names))]  # noqa: E731
    page = (ROOT / "docs" / "stages.md").read_text(encoding="utf-8")
    section = page[page.index("## 1. The five built-in scenarios"):page.index("## 2. ")]
    assert "python tools/stage_study.py forks`" in section
    printed = rows(done.stdout)
    assert len(printed) == 2 * (3 + 3 + 1) and rows(section) == printed
