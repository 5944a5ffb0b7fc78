"""Every platform's binaries: which ones a build makes, what their loaders need, and, where they can run here, what
they compute.

The Windows binaries run under wine and the ARM64 Linux ones under qemu, in a small FMI host of our own
(``tests/native/fmi_host.c``) compiled for each platform by the same toolchain. It runs the loop of Examples 1 and
3 — the four FMUs, Gauss–Seidel, the noise from the ExogenousSource — and must give the linux64 numbers: on the
same host compiled for Linux, which gives the fmpy master's numbers bit for bit. The macOS binaries cannot run here:
their Mach-O headers, exports and imports are checked. A missing toolchain or emulator fails the tests that need
it, naming it.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, supported_platforms

from binary_formats import fmi_functions, read_library
from conftest import start_platform_build
from fmu_hinf.core.errors import BuildError, InputError
from fmu_hinf.cosim.master import run_cosimulation
from fmu_hinf.cosim.wiring import element_links
from fmu_hinf.fmu.archive import FILE_MODE, FIXED_DATE
from fmu_hinf.fmu.build import current_fmus, validate
from fmu_hinf.fmu.interface import INTERFACES, base_name
from fmu_hinf.fmu.native import fmi_headers_folder
from fmu_hinf.fmu.platforms import PLATFORMS, binary_name, host_platform, select_platforms, zig_toolchain
from test_native_fmus import relative

LOOPS = ("example1", "example3")
ROLES = tuple(INTERFACES)
CLI = [sys.executable, "-m", "fmu_hinf"]
EMULATED = {"x86_64-windows": {2: "win64", 3: "x86_64-windows"},
            "aarch64-linux": {2: "aarch64-linux", 3: "aarch64-linux"}}
"""The targets run here under an emulator, and their binaries folder per FMI version."""
SAME_BITS = {
    # aarch64 glibc's libm gives x86_64's results for what the FMUs call (exp, log, sin: not hypot, which uses fused
    # multiply-adds there, so the numerics have their own), and -ffp-contract=off keeps the arithmetic the same
    "aarch64-linux": {"x", "xr", "u", "v1", "v2", "v3", "dW", "stage"},
    # the DLLs' sin (zig's MinGW math, compiled in) differs from glibc's in the last bits: the sine disturbances v1
    # and v3 of Examples 1 and 3, and what they drive (the plant, the control, the reference after tN), agree to
    # 1e-12 relative; the noise, the square wave v2 and the stages are the same bits
    "x86_64-windows": {"dW", "v2", "stage"},
}
ROUNDING = 1e-12
MACOS_MINIMUM = {"x86_64": "10.13", "arm64": "11.0"}
LINKER_SYMBOLS = {"_mh_dylib_header", "__dso_handle"}
"""What zig's Mach-O linker exports of its own besides the FMI functions (C's leading underscore removed)."""
WINDOWS_SYSTEM = {"KERNEL32.dll"}
"""With the api-ms-win-crt-* forwarders of the Universal C Runtime: what every Windows 10 has, nothing of MinGW's."""


@pytest.fixture(scope="session")
def prepared(request) -> dict:
    """What tests/native/prepare_platforms.py built (started at collection, see conftest.py), once it is done."""
    build = start_platform_build(request.config)
    build["process"].wait(timeout=3600)
    log = (build["folder"] / "log").read_text(encoding="utf-8", errors="replace")
    if build["process"].returncode != 0:
        pytest.fail(f"building every platform failed: {log[-4000:]}")
    return json.loads((build["folder"] / "prepared.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def built_platforms(prepared, scenarios):
    """Example 1's and Example 3's native FMUs, FMI 2.0 and 3.0, with every platform's binary, built by
    ``fmu-hinf build`` (so validated and loaded) and dated by SOURCE_DATE_EPOCH: {(name, fmi): BuiltFmus}."""
    built = {}
    for name in LOOPS:
        for fmi in (2, 3):
            built[name, fmi] = current_fmus(scenarios[name], prepared["fmus"][f"{name}-fmi{fmi}"], native=True, fmi=fmi,
                                            platforms="all")
            assert built[name, fmi] is not None, f"{name} FMI {fmi}: not the FMUs of today's sources"
    return built


@pytest.fixture(scope="session")
def extracted(built_platforms, tmp_path_factory):
    """Every FMU of the loops unzipped: {(name, fmi): {role: folder}}."""
    root = tmp_path_factory.mktemp("unzipped")
    folders = {}
    for (name, fmi), fmus in built_platforms.items():
        folders[name, fmi] = {}
        for role, path in fmus.paths.items():
            with zipfile.ZipFile(path) as archive:
                archive.extractall(root / f"{name}-{fmi}" / role)
            folders[name, fmi][role] = root / f"{name}-{fmi}" / role
    return folders


@pytest.fixture(scope="session")
def binaries(built_platforms, extracted):
    """Each binary of every platform, by file extension: {".so": [(fmi, folder, identifier, path)], …}."""
    found = {}
    for (name, fmi), fmus in built_platforms.items():
        for role in fmus.paths:
            identifier = INTERFACES[role].model_identifier
            for folder in PLATFORMS[fmi]:
                path = extracted[name, fmi][role] / binary_name(folder, identifier, fmi)
                found.setdefault(path.suffix, []).append((fmi, folder, identifier, path))
    return found


@pytest.fixture(scope="session")
def expected_exports():
    return {fmi: fmi_functions(fmi_headers_folder() / f"fmi{fmi}Functions.h", fmi) for fmi in (2, 3)}


# -- which platforms a build makes --------------------------------------------------------------------------------
def test_without_zig_the_default_is_this_machines_platform_and_the_others_are_named(monkeypatch):
    monkeypatch.setenv("FMU_HINF_ZIG", "")
    for fmi in (2, 3):
        selection = select_platforms(fmi)
        assert selection.platforms == (host_platform(fmi),)
        assert selection.toolchains[PLATFORMS[fmi][host_platform(fmi)][0]].name.startswith("cc")
        assert set(selection.missing) == set(PLATFORMS[fmi]) - {host_platform(fmi)}
        assert all("FMU_HINF_ZIG=''" in reason for reason in selection.missing.values())
    # asked for, they are refused by name, with the reason
    for requested in ("all", ["win64"]):
        with pytest.raises(BuildError, match="cannot build win64: needs zig"):
            select_platforms(2, requested)


def test_a_platform_name_of_the_other_fmi_version_or_of_none_is_refused_by_field():
    for fmi, requested in ((2, ["win32"]), (3, ["linux64"]), (2, ["linux64", "x86_64-windows"]), (3, [])):
        with pytest.raises(InputError) as info:
            select_platforms(fmi, requested)
        assert info.value.field == "platforms" and ", ".join(PLATFORMS[fmi]) in info.value.reason


def test_with_zig_the_default_is_every_platform_and_this_machines_is_always_built(monkeypatch):
    monkeypatch.delenv("FMU_HINF_ZIG", raising=False)
    assert zig_toolchain()[0] is not None, zig_toolchain()[1]  # the test extra installs ziglang
    for fmi in (2, 3):
        assert select_platforms(fmi).platforms == tuple(PLATFORMS[fmi]) and not select_platforms(fmi).missing
    assert select_platforms(2, ["win64"]).platforms == ("linux64", "win64")


def test_build_all_without_zig_fails_before_any_work_naming_each_platform(tmp_path):
    environment = dict(os.environ, FMU_HINF_ZIG="")
    result = subprocess.run(CLI + ["build", "example1", "--native", "--platforms", "all", "-o", str(tmp_path / "out")],
                            capture_output=True, text=True, env=environment, timeout=300)
    assert result.returncode == 1, result.stderr
    assert all(f"{name}: needs zig" in result.stderr for name in ("win64", "darwin64", "aarch64-linux")), result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_without_zig_linux64_builds_with_cc_and_the_build_names_what_it_left_out(tmp_path):
    environment = dict(os.environ, FMU_HINF_ZIG="")
    result = subprocess.run(CLI + ["build", "example1", "--native", "-o", str(tmp_path)], capture_output=True,
                            text=True, env=environment, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "linux64: cc, " in result.stdout and "win64: not built, needs zig" in result.stdout, result.stdout
    with zipfile.ZipFile(tmp_path / "HybridHinfController.fmu") as archive:
        assert [name for name in archive.namelist() if name.startswith("binaries/")] == [
            "binaries/linux64/HybridHinfController.so"]


# -- what each platform's loader needs ----------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_every_fmu_carries_every_platform_validates_and_fmpy_sees_the_platforms_it_knows(built_platforms, fmi):
    for name in LOOPS:
        for role, path in built_platforms[name, fmi].paths.items():
            assert validate(path) == []
            with zipfile.ZipFile(path) as archive:
                names = set(archive.namelist())
            identifier = INTERFACES[role].model_identifier
            assert {binary_name(folder, identifier, fmi) for folder in PLATFORMS[fmi]} <= names
            # fmpy knows no ARM64 Linux: aarch64-linux is in the archive (above), not in fmpy's list
            assert sorted(supported_platforms(str(path))) == ["c-code", "darwin64", "linux64", "win64"]


@pytest.mark.slow
def test_the_linux_binaries_need_glibc_2_17_at_most_and_libc_and_libm_only(binaries, expected_exports):
    for fmi, folder, identifier, path in binaries[".so"]:
        (library,) = read_library(path)
        machine = "aarch64" if folder == "aarch64-linux" else "x86_64"
        assert library.machine == machine and library.kind == "shared library", path
        versions = [tuple(int(part) for part in version.split("_")[1].split("."))
                    for version in library.versions if version.startswith("GLIBC_")]
        assert versions and max(versions) <= (2, 17), f"{path}: {sorted(library.versions)}"
        assert set(library.needs) <= {"libc.so.6", "libm.so.6"}, f"{path}: {library.needs}"
        assert library.exports == expected_exports[fmi], path
    assert len(binaries[".so"]) == 2 * 2 * len(LOOPS) * len(ROLES)


@pytest.mark.slow
def test_the_macos_binaries_are_dylibs_of_both_architectures_exporting_fmi_and_needing_libsystem_alone(
        binaries, expected_exports):
    # built and checked, not run: macOS cannot run here
    seen = set()
    for fmi, folder, identifier, path in binaries[".dylib"]:
        libraries = read_library(path)
        expected = {"darwin64": ["x86_64", "arm64"], "x86_64-darwin": ["x86_64"], "aarch64-darwin": ["arm64"]}[folder]
        assert sorted(library.machine for library in libraries) == sorted(expected), path
        for library in libraries:
            assert library.kind == "dylib" and library.install_name == f"@rpath/{identifier}.dylib", path
            assert library.minimum_os == MACOS_MINIMUM[library.machine], path
            assert library.needs == ["/usr/lib/libSystem.B.dylib"], f"{path}: {library.needs}"
            assert library.exports - LINKER_SYMBOLS == expected_exports[fmi], path
            seen.add((fmi, library.machine))
    assert seen == {(fmi, machine) for fmi in (2, 3) for machine in ("x86_64", "arm64")}


@pytest.mark.slow
def test_the_windows_binaries_are_dlls_exporting_fmi_and_needing_the_system_alone(binaries, expected_exports):
    for fmi, folder, identifier, path in binaries[".dll"]:
        (library,) = read_library(path)
        assert library.machine == "x86_64" and library.kind == "dll", path
        assert library.exports == expected_exports[fmi], path
        assert all(name in WINDOWS_SYSTEM or name.startswith("api-ms-win-crt-") for name in library.needs), \
            f"{path}: {library.needs}"
    assert len(binaries[".dll"]) == 2 * len(LOOPS) * len(ROLES)


# -- reproducible --------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_second_build_gives_the_same_binaries_and_with_the_same_source_date_the_same_fmus(built_platforms,
                                                                                          prepared):
    # the second build: a process and a temporary folder of its own, no binary cache, so every target compiled
    # again, at another time (tests/native/prepare_platforms.py)
    for fmi in (2, 3):
        for role, path in built_platforms["example1", fmi].paths.items():
            second = Path(prepared["second"][str(fmi)]) / path.name
            with zipfile.ZipFile(path) as first, zipfile.ZipFile(second) as again:
                names = first.namelist()
                assert again.namelist() == names
                assert sum(name.startswith("binaries/") for name in names) == len(PLATFORMS[fmi])
                assert [name for name in names if first.read(name) != again.read(name)] == [], (role, fmi)
            assert second.read_bytes() == path.read_bytes(), (role, fmi)


@pytest.mark.slow
def test_the_ssp_export_ssp_writes_carries_every_platform_and_its_entries_are_readable_by_all(built_platforms,
                                                                                             tmp_path):
    result = subprocess.run(CLI + ["export-ssp", "example1", "--native", "-o", str(tmp_path / "loop.ssp"),
                                   "--fmus", str(tmp_path / "fmus")], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    with zipfile.ZipFile(tmp_path / "loop.ssp") as package:
        entries = package.infolist()
        assert all(entry.external_attr >> 16 == 0o100000 | FILE_MODE and entry.date_time == FIXED_DATE
                   for entry in entries), [(entry.filename, oct(entry.external_attr >> 16)) for entry in entries]
        fmus = [entry.filename for entry in entries if entry.filename.endswith(".fmu")]
        assert len(fmus) == 4
        for name in fmus:
            identifier = Path(name).stem
            (tmp_path / "inner.fmu").write_bytes(package.read(name))
            with zipfile.ZipFile(tmp_path / "inner.fmu") as inner:
                assert {binary_name(folder, identifier, 2) for folder in PLATFORMS[2]} <= set(inner.namelist())


# -- run where they can be run -------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def hosts(prepared) -> dict:
    """tests/native/fmi_host.c compiled by zig for Linux, Windows and ARM64 Linux: {target: path}."""
    return {target: Path(path) for target, path in prepared["hosts"].items()}


def _wine() -> str | None:
    return shutil.which("wine64") or next((path for path in ("/usr/lib/wine/wine64", "/usr/lib64/wine/wine64")
                                           if os.access(path, os.X_OK)), None)


QEMU_ROOT = Path("/usr/aarch64-linux-gnu")
"""Debian's ARM64 C library (libc6-arm64-cross), where qemu-aarch64 finds the host's loader and libraries."""


@pytest.fixture(scope="session")
def runners(tmp_path_factory):
    """How to run a host of each target here: {target: (command prefix, path for the host, environment)}."""
    wine, qemu = _wine(), shutil.which("qemu-aarch64")
    if wine is None:
        pytest.fail("wine64 is not installed (the Debian package wine64): the Windows binaries cannot run here")
    if qemu is None or not (QEMU_ROOT / "lib" / "ld-linux-aarch64.so.1").exists():
        pytest.fail("qemu-aarch64 or its ARM64 C library is not installed (the Debian packages qemu-user and "
                    "libc6-arm64-cross): the ARM64 Linux binaries cannot run here")
    prefix = tmp_path_factory.mktemp("wine-prefix")
    windows = dict(os.environ, WINEPREFIX=str(prefix), WINEDEBUG="-all")
    return {"x86_64-linux": ([], str, None),
            "x86_64-windows": ([wine], lambda path: "Z:" + str(Path(path).resolve()).replace("\\", "/"), windows),
            "aarch64-linux": ([qemu, "-L", str(QEMU_ROOT)], str, None)}


def _hex(value: float) -> str:
    return f"{np.float64(value).view(np.uint64):016x}"


def _resources(unzipped: Path, fmi: int, path) -> str:
    """Where an FMU's resources are, as its FMI version says it: FMI 2.0 a file URI, FMI 3.0 a path ending in /."""
    native = path(unzipped / "resources")
    return native + "/" if fmi == 3 else "file:///" + native.lstrip("/")


def loop_plan(scenario, fmus, extracted: dict, folder: str, fmi: int, path) -> tuple[str, dict]:
    """The plan of fmi_host for the fmpy master's Gauss–Seidel loop (``Master.run``) with the noise from the
    ExogenousSource, on one platform's binaries: (plan text, {signal: its slots})."""
    assert not scenario.worst_case
    descriptions = {role: read_model_description(str(fmus[role])) for role in ROLES}
    references = {role: {v.name: v.valueReference for v in description.modelVariables}
                  for role, description in descriptions.items()}
    index = {role: position for position, role in enumerate(ROLES)}
    # the slots: every output a connection reads, in the order the wiring table first names it
    sources = list(dict.fromkeys((start_role, start) for start_role, start, _, _ in element_links(scenario)))
    slot = {source: position for position, source in enumerate(sources)}

    def transfer(kind: str, role: str, elements: list, slots: list) -> list[str]:
        """One get or set per variable: FMI 2.0 names each element, FMI 3.0 the array."""
        lines = []
        for name in dict.fromkeys(map(base_name, elements)):
            mine = [(element, s) for element, s in zip(elements, slots) if base_name(element) == name]
            first = mine[0][1]
            assert [s for _, s in mine] == list(range(first, first + len(mine)))
            vrs = [references[role][element] for element, _ in mine] if fmi == 2 else [references[role][name]]
            lines.append(f"{kind} {index[role]} {first} {len(vrs)} {len(mine)} {' '.join(map(str, vrs))}")
        return lines

    def reads(late: bool) -> list[str]:
        return [line for role in ROLES if INTERFACES[role].feedthrough == late
                for line in transfer("get", role, [e for r, e in sources if r == role],
                                     [slot[r, e] for r, e in sources if r == role])]

    def writes(late: bool) -> list[str]:
        links = [(end_role, end, slot[start_role, start])
                 for start_role, start, end_role, end in element_links(scenario)]
        return [line for role in ROLES if INTERFACES[role].feedthrough == late
                for line in transfer("set", role, [e for r, e, _ in links if r == role],
                                     [s for r, _, s in links if r == role])]

    stage = len(sources)
    times = scenario.grid()
    lines = [f"fmi {fmi}"]
    for role in ROLES:
        library = extracted[role] / binary_name(folder, INTERFACES[role].model_identifier, fmi)
        lines.append(f"unit {path(library)} {descriptions[role].guid} {_resources(extracted[role], fmi, path)}")
    lines += [f"slots {stage + 1}", f"time {_hex(scenario.t0)} {_hex(scenario.Tf)}",
              f"grid {times.size} {' '.join(map(_hex, times))}",
              f"integer {index['exogenous']} {references['exogenous']['seed']} {scenario.seed}",
              "loop", *reads(False), *writes(True), *reads(True),
              f"geti {index['controller']} {stage} {references['controller']['stage']}", *writes(False), "print",
              "step", "end", "final", *reads(False), "print", "end"]
    columns = {signal: [slot[role, element] for role, element in sources
                        if role == owner and base_name(element) == signal]
               for owner, signal in (("plant", "x"), ("reference", "xr"), ("controller", "u"), ("exogenous", "dW"),
                                     ("exogenous", "v1"), ("exogenous", "v2"), ("exogenous", "v3"))}
    columns["stage"] = [stage]
    return "\n".join(lines) + "\n", columns


def run_loop(plan: str, columns: dict, host: Path, runner, folder: Path) -> dict:
    """Run a plan in a host; {signal: values}: x and xr at every point, the others at every point but the last."""
    prefix, path, environment = runner
    (folder / "plan.txt").write_text(plan, encoding="utf-8")
    result = subprocess.run([*prefix, path(host), path(folder / "plan.txt")], capture_output=True, text=True,
                            env=environment, timeout=900)
    assert result.returncode == 0, f"{' '.join(prefix + [str(host)])}: {result.stderr[-3000:]}"
    rows = np.array([[int(word, 16) for word in line.split()] for line in result.stdout.splitlines() if line.strip()],
                    dtype=np.uint64).view(np.float64)
    signals = {}
    for signal, slots in columns.items():
        values = rows[:, slots] if signal in ("x", "xr") else rows[:-1, slots]
        signals[signal] = values[:, 0] if signal in ("dW", "stage") else values  # one number per step
    return signals


@pytest.fixture(scope="session")
def linux64_loops(built_platforms, extracted, scenarios, hosts, runners, tmp_path_factory):
    """The loops in the host compiled for Linux on the linux64 (x86_64-linux) binaries: {(name, fmi): signals}."""
    loops = {}
    for (name, fmi), fmus in built_platforms.items():
        folder = tmp_path_factory.mktemp(f"loop-{name}-{fmi}-linux")
        plan, columns = loop_plan(scenarios[name], fmus, extracted[name, fmi], host_platform(fmi), fmi, str)
        loops[name, fmi] = run_loop(plan, columns, hosts["x86_64-linux"], runners["x86_64-linux"], folder)
    return loops


@pytest.mark.slow
@pytest.mark.parametrize("name", LOOPS)
@pytest.mark.parametrize("fmi", [2, 3])
def test_the_host_on_linux64_gives_the_fmpy_masters_numbers_bit_for_bit(built_platforms, linux64_loops, scenarios,
                                                                        name, fmi):
    trajectory = run_cosimulation(scenarios[name], built_platforms[name, fmi], exogenous="fmu").trajectory
    ours = linux64_loops[name, fmi]
    expected = {"x": trajectory.x[0], "xr": trajectory.xr[0], "u": trajectory.u[0], "dW": trajectory.dW[0],
                "v": trajectory.v[0], "stage": trajectory.stage}
    ours = dict(ours, v=np.hstack([ours["v1"], ours["v2"], ours["v3"]]))
    for signal, values in expected.items():
        assert np.array_equal(ours[signal], values), signal
    assert set(np.unique(ours["stage"])) == {1, 2, 3}


@pytest.mark.slow
@pytest.mark.parametrize("target", list(EMULATED))
@pytest.mark.parametrize("name", LOOPS)
@pytest.mark.parametrize("fmi", [2, 3])
def test_the_loop_under_the_emulator_gives_the_linux64_numbers(built_platforms, extracted, linux64_loops, scenarios,
                                                               hosts, runners, tmp_path, target, name, fmi):
    # Windows under wine64, ARM64 Linux under qemu-aarch64: bit for bit where the C library's functions agree
    # (SAME_BITS), within 1e-12 relative elsewhere
    path = runners[target][1]
    plan, columns = loop_plan(scenarios[name], built_platforms[name, fmi], extracted[name, fmi], EMULATED[target][fmi],
                              fmi, path)
    theirs = run_loop(plan, columns, hosts[target], runners[target], tmp_path)
    ours = linux64_loops[name, fmi]
    report = []
    for signal, values in ours.items():
        same = np.array_equal(theirs[signal], values)
        report.append(f"{signal}: {'bit for bit' if same else f'{relative(theirs[signal], values):.1e} relative'}")
        if signal in SAME_BITS[target]:
            assert same, f"{signal} is not the linux64 bits ({'; '.join(report)})"
        else:
            assert relative(theirs[signal], values) <= ROUNDING, "; ".join(report)
    print(f"{target} {name} FMI {fmi}: " + "; ".join(report))
