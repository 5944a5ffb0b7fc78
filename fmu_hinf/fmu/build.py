"""Build the four Python-source FMUs of a scenario: configuration, bundle, unique names, shim, validation.

Each FMU carries

* its slave script from ``fmus/<Model>/slave.py``, under a module and class
  name unique to this build (two FMUs whose scripts share a module name break
  each other in one process);
* the import closure of that script in ``fmu_hinf`` (:mod:`.bundle`), under a
  package name unique to the FMU, so it runs in any process with numpy and
  scipy, never picks up another version of the package, and never depends on
  another FMU's extraction folder;
* ``fmu_hinf_config.json``: dimensions, start values, DefaultExperiment, all
  from the FMU's :class:`~fmu_hinf.fmu.interface.Interface`;
* the binary: the shim of ``fmi_shim.c`` (FMI statuses from what the slave
  logs; libpython promoted to global scope in hosts without Python), in front
  of pythonfmu's own binary. ``plain=True`` keeps pythonfmu's binary alone.

A native FMU carries the binaries of the platforms :mod:`.platforms` selects (by
default every one the installed toolchain can build; the manifest records which
and what compiled each).

A build writes into a temporary folder, validates every FMU there, checks that
each carries its binaries (and, for a Python-source FMU, its runtime) and loads
in a process of its own, and only then moves the files into place and writes
the manifest, which records each file's hash: an interrupted build leaves the
previous FMUs or none, never a mix. FMUs are reused only while the manifest
says they passed these checks, their hashes match and their contents are whole.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import warnings
import zipfile
from functools import partial
from pathlib import Path

from ..core.errors import BuildError, InputError, PlatformWarning
from ..core.folders import removed_if_left_empty
from ..core.scenario import Scenario
from .archive import rewrite_archive
from .bundle import PACKAGE, PACKAGE_ROOT, closure_files, digest, fmus_source_folder
from .interface import CONFIG_FILE, INTERFACES, BuiltFmus, dimensions
from .native import FMI_VERSIONS, build_native_fmu, native_digest
from .platforms import Selection, binary_name, compile_platforms, host_platform, select_platforms

SHIM_SOURCE = Path(__file__).resolve().parent / "fmi_shim.c"
LOAD_CHECK = Path(__file__).resolve().parent / "loadcheck.py"
DEFAULT_FOLDER = Path("fmu-build")
"""Where ``fmu-hinf build`` writes by default (git-ignored)."""
MANIFEST = "build.json"


def slave_source(role: str) -> Path:
    """``fmus/<Model>/slave.py`` of a role."""
    return fmus_source_folder() / INTERFACES[role].model_identifier / "slave.py"


def slave_configs(scenario: Scenario) -> dict:
    """The configuration of each slave: dimensions, start values, DefaultExperiment, description.

    Raises
    ------
    BuildError
        When a variable's start value is missing or does not fit its shape.
    """
    experiment = {"start": scenario.t0, "stop": scenario.Tf, "step": scenario.h}
    title = f"{scenario.name}: {scenario.title}" if scenario.title else scenario.name
    configs = {}
    for role, interface in INTERFACES.items():
        try:
            starts = interface.start_values(scenario)
        except (TypeError, ValueError) as error:
            raise BuildError(f"{interface.model_identifier}: a start value is missing or does not fit its "
                             f"variable: {error}") from None
        configs[role] = {"description": f"{interface.description} — scenario {title}",
                         "dimensions": dimensions(scenario), "default_experiment": experiment,
                         "start": {name: value.tolist() for name, value in starts.items()},
                         "units": interface.element_units(scenario),
                         **(interface.resources(scenario) if interface.resources else {})}
    return configs


def slave_digest(role: str, config: dict, plain: bool) -> str:
    """Names one built slave: its source, the package modules it imports, its configuration, its binary."""
    script = slave_source(role)
    files = closure_files([script])
    binary = "plain" if plain else SHIM_SOURCE.read_text(encoding="utf-8")
    return digest(files, PACKAGE_ROOT, script.read_text(encoding="utf-8"), json.dumps(config, sort_keys=True), binary)


def _bundle(folder: Path, name: str, role: str) -> Path:
    """Copy the import closure of the role's slave into ``folder/name`` (the package renamed)."""
    target = folder / name
    for path in closure_files([slave_source(role)]):
        destination = target / path.relative_to(PACKAGE_ROOT)
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, destination)
    return target


def _slave_script(folder: Path, role: str, bundle: str, unique: str) -> Path:
    class_name = INTERFACES[role].model_identifier
    source = slave_source(role).read_text(encoding="utf-8")
    source = re.sub(rf"^(\s*(?:from|import)\s+){PACKAGE}\b", lambda match: match.group(1) + bundle, source,
                    flags=re.MULTILINE)
    if f"class {class_name}(" not in source:
        raise BuildError(f"{slave_source(role)} does not define class {class_name}")
    source = source.replace(f"class {class_name}(", f"class {class_name}_{unique}(", 1)
    path = folder / f"{class_name}_{unique}.py"
    path.write_text(_REQUIREMENTS_CHECK + source, encoding="utf-8")
    return path


_REQUIREMENTS_CHECK = '''# added by fmu-hinf build: say clearly what is missing when the host's Python lacks a package
try:
    import numpy, scipy  # noqa: E401,F401
except ImportError as _missing:
    import sys as _sys
    _lines = [line.strip() for line in str(_missing).splitlines() if line.strip()]
    raise ImportError(f"this FMU needs numpy and scipy (and cvxpy for the LMI route), but the Python that runs "
                      f"it ({_sys.version.split()[0]}, prefix {_sys.prefix}) cannot import them; set PYTHONHOME and "
                      f"PYTHONPATH to an environment that has them (sys.path = {_sys.path}). "
                      f"The import error: {_lines[-1] if _lines else type(_missing).__name__}") from None

'''


def python_library() -> str | None:
    """The interpreter's shared libpython, for the shim to promote in hosts without Python."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    path = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME")
    return str(path) if path.exists() else None


def python_environment() -> list[str]:
    """The site-packages folders of the building interpreter (a venv's included): what a host
    without Python of its own needs on PYTHONPATH to find numpy and scipy."""
    folders = site.getsitepackages() + ([site.getusersitepackages()] if site.ENABLE_USER_SITE else [])
    return [folder for folder in folders if Path(folder).is_dir()]


def compile_shim(target: Path, inner_name: str, *, link_python: bool = True) -> None:
    """Compile ``fmi_shim.c`` into ``target`` (needs a C compiler: cc)."""
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    command = ["cc", "-shared", "-fPIC", "-O2", f"-I{headers}", f'-DINNER_LIBRARY="{inner_name}"']
    library = python_library() if link_python else None
    if library:
        command += [f'-DPYTHON_LIBRARY="{library}"', f'-DPYTHON_HOME="{sys.base_prefix}"',
                    f'-DPYTHON_PATH="{os.pathsep.join(python_environment())}"']
    # -z nodelete: the exit handler the shim registers must outlive fmpy's dlclose
    command += [str(SHIM_SOURCE), "-o", str(target), "-Wl,-z,nodelete", "-ldl"]
    try:
        subprocess.run(command, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise BuildError("no C compiler (cc) found; install one or build with plain=True") from None
    except subprocess.CalledProcessError as exc:
        raise BuildError(f"compiling the FMU shim failed:\n{exc.stderr}") from None


def _install_shim(fmu: Path, identifier: str, work: Path, link_python: bool) -> None:
    inner = f"{identifier}.pythonfmu.so"
    shim = work / f"{identifier}.shim.so"
    compile_shim(shim, inner, link_python=link_python)
    binary = f"binaries/linux64/{identifier}.so"
    rewrite_archive(fmu, renames={binary: f"binaries/linux64/{inner}"}, additions={binary: shim.read_bytes()})


def validate(fmu: Path) -> list[str]:
    """Problems ``fmpy.validation.validate_fmu`` finds (an empty list when there are none).

    The same checks as ``validate_fmu`` — the archive's paths, the XML schema, the model structure, the start
    values, causality and variability, the units, and every variable name against FMI's structured-name
    grammar — except that the names are parsed one per shape: fmpy parses each with an Earley parser, about 2 ms
    a name, which is minutes for the controller of a 60-state plant (its P2 and P3 alone are 28 800 scalars). The
    grammar treats every run of digits alike, so names that differ only in their numbers (``P2[3,14]``,
    ``P2[40,2]``) are valid or invalid together, and one of each shape is parsed.
    """
    from types import SimpleNamespace

    from fmpy import read_model_description
    from fmpy.model_description import ValidationError
    from fmpy.validation import _validate_variable_names
    try:
        with zipfile.ZipFile(fmu) as archive:
            problems = [f'The file path "{entry.orig_filename}" contains a backslash.' for entry in archive.filelist
                        if "\\" in entry.orig_filename]
        description = read_model_description(str(fmu), validate=True, validate_variable_names=False,
                                             validate_model_structure=True)
    except ValidationError as error:
        return list(error.problems)
    except Exception as error:  # noqa: BLE001 - what validate_fmu reports, as validate_fmu reports it
        return [str(error)]
    shapes = {}
    for variable in description.modelVariables:
        shapes.setdefault(re.sub(r"[0-9]+", "0", variable.name), variable)
    one_of_each = SimpleNamespace(variableNamingConvention=description.variableNamingConvention,
                                  modelVariables=list(shapes.values()))
    return problems + list(_validate_variable_names(one_of_each))


def content_problems(fmu: Path, identifier: str, variant: str, platforms: tuple = ()) -> list[str]:
    """What an FMU lacks of what it needs to run here: its binary (a native FMU's: one per binaries folder of
    ``platforms``, by default this machine's) and, for a Python-source FMU, its runtime (pythonfmu's binary and
    package, the slave module it names, the configuration)."""
    try:
        with zipfile.ZipFile(fmu) as archive:
            names = set(archive.namelist())
            module = (archive.read("resources/slavemodule.txt").decode().strip()
                      if "resources/slavemodule.txt" in names else None)
    except (OSError, zipfile.BadZipFile) as error:
        return [f"{fmu.name} is not a readable FMU archive: {error}"]
    needed = ["modelDescription.xml"]
    if variant.startswith("python"):
        needed += [f"binaries/linux64/{identifier}.so", "resources/slavemodule.txt", "resources/pythonfmu/__init__.py",
                   "resources/pythonfmu/fmi2slave.py",
                   f"resources/{CONFIG_FILE}"] + ([f"resources/{module}.py"] if module else [])
        if variant == "python":
            needed.append(f"binaries/linux64/{identifier}.pythonfmu.so")
    else:
        fmi = int(variant[-1])
        needed += [binary_name(folder, identifier, fmi) for folder in platforms or (host_platform(fmi),)]
        needed.append("sources/model.c")
    return [f"{fmu.name} lacks {name}" for name in needed if name not in names]


def load_problems(paths: list[Path]) -> list[str]:
    """The FMUs that do not load and instantiate in a process of their own (``loadcheck.py``), with why."""
    result = subprocess.run([sys.executable, str(LOAD_CHECK), *map(str, paths)], capture_output=True, text=True)
    problems = [line.replace("\t", ": ", 1) for line in result.stdout.splitlines() if line.strip()]
    if result.returncode != 0 and not problems:
        problems.append(f"the load check ended with status {result.returncode}: {result.stderr.strip()[-500:]}")
    return problems


def file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def variant_name(*, native: bool = False, fmi: int = 2, plain: bool = False) -> str:
    """``python``, ``python-plain``, ``native-fmi2`` or ``native-fmi3``: which kind of FMUs a build makes."""
    if native:
        if plain:
            raise InputError("plain", "--plain keeps pythonfmu's binary alone; it does not apply to native FMUs")
        if fmi not in FMI_VERSIONS:
            raise InputError("fmi", f"FMI version {fmi!r} is not one of {', '.join(map(str, FMI_VERSIONS))}")
        return f"native-fmi{fmi}"
    if fmi != 2:
        raise InputError("fmi", "the Python-source FMUs are FMI 2.0; build native FMUs for FMI 3.0")
    return "python-plain" if plain else "python"


def default_folder(scenario: Scenario, variant: str, root=DEFAULT_FOLDER) -> Path:
    """``fmu-build/NAME`` for the Python-source FMUs, ``fmu-build/NAME-native-fmi2`` and so on for the others
    (NAME: :attr:`~fmu_hinf.core.scenario.Scenario.folder_name`; ``root``: another folder than ``fmu-build``)."""
    name = scenario.folder_name
    return Path(root) / (name if variant.startswith("python") else f"{name}-{variant}")


def _check_owner(folder: Path, scenario: Scenario) -> None:
    """Refuse to build into a folder that holds another scenario's FMUs (by the manifest's source)."""
    try:
        owner = json.loads((folder / MANIFEST).read_text(encoding="utf-8")).get("source", "")
    except (OSError, ValueError, AttributeError):
        return
    if owner and scenario.source and owner != scenario.source:
        raise InputError("fmus", f"{folder} holds the FMUs of another scenario ({owner}); choose another folder, "
                                 f"or remove that one")


def platform_selection(native: bool, fmi: int, platforms=None) -> Selection | None:
    """The platforms of a native build (:func:`~fmu_hinf.fmu.platforms.select_platforms`); the Python-source FMUs
    take none (None)."""
    if native:
        return select_platforms(fmi, platforms)
    if platforms is not None:
        raise InputError("platforms", "the Python-source FMUs carry this machine's binary (linux64) only; build "
                                      "native FMUs for other platforms")
    return None


def _digest(role: str, config: dict, variant: str) -> str:
    if variant.startswith("native"):
        return native_digest(role, config, int(variant[-1]))
    return slave_digest(role, config, variant == "python-plain")


def installed_pythonfmu():
    """The installed pythonfmu's builder, whatever ``pythonfmu`` this process imported before.

    A Python-source FMU co-simulated in this process imports the pythonfmu embedded in its resources, from an
    extraction folder that its host deletes afterwards; pythonfmu's builder copies its runtime and binary from
    beside its own module, so building from that copy writes FMUs with neither. The modules of any other copy
    are dropped (slaves already running keep the classes they hold) and the installed package is imported.
    """
    try:
        installed = Path(importlib.metadata.distribution("pythonfmu").locate_file("pythonfmu")).resolve()
    except importlib.metadata.PackageNotFoundError:
        raise BuildError("pythonfmu is not installed; the Python-source FMUs need pythonfmu 0.7.0") from None
    if not (installed / "resources" / "binaries").is_dir():
        raise BuildError(f"pythonfmu: the installed package at {installed} has no binaries (resources/binaries)")
    loaded = sys.modules.get("pythonfmu")
    if loaded is None or Path(getattr(loaded, "__file__", "") or "").resolve().parent != installed:
        for name in [name for name in sys.modules if name == "pythonfmu" or name.startswith("pythonfmu.")]:
            del sys.modules[name]
        spec = importlib.util.spec_from_file_location("pythonfmu", installed / "__init__.py",
                                                      submodule_search_locations=[str(installed)])
        module = importlib.util.module_from_spec(spec)
        sys.modules["pythonfmu"] = module
        spec.loader.exec_module(module)
    from pythonfmu.builder import FmuBuilder
    return FmuBuilder


def _python_fmu(role: str, config: dict, digest: str, work: Path, plain: bool, link_python: bool) -> Path:
    FmuBuilder = installed_pythonfmu()  # noqa: N806 - pythonfmu's class

    identifier = INTERFACES[role].model_identifier
    # one bundle per FMU: a module another FMU imported first would point into that FMU's extraction folder,
    # which its host may delete (fmpy.simulate_fmu does)
    bundle = f"fmuhinf_{digest}"
    stage = work / role
    stage.mkdir()
    _bundle(stage, bundle, role)
    (stage / CONFIG_FILE).write_text(json.dumps(config, sort_keys=True), encoding="utf-8")
    script = _slave_script(stage, role, bundle, digest)
    try:
        path = Path(FmuBuilder.build_FMU(script, dest=stage / "out", project_files=[stage / CONFIG_FILE, stage / bundle],
                                         canGetAndSetFMUstate=True, canSerializeFMUstate=True))
    except Exception as error:  # noqa: BLE001 - pythonfmu raises plain exceptions
        raise BuildError(f"pythonfmu could not build {identifier}: {error}") from None
    finally:
        sys.modules.pop(script.stem, None)
    if plain:
        rewrite_archive(path)
    else:
        _install_shim(path, identifier, stage, link_python)
    return path


def build_fmus(scenario: Scenario, folder=None, *, native: bool = False, fmi: int = 2, plain: bool = False,
               link_python: bool = True, check: bool = True, progress=None, platforms=None) -> BuiltFmus:
    """Build the plant, reference, exogenous-source and controller FMUs of a scenario.

    Parameters
    ----------
    scenario : Scenario
    folder : path, optional
        Output folder (default ``fmu-build/NAME``, or ``fmu-build/NAME-native-fmiK`` for native FMUs).
    native : bool
        Native FMUs in C (no Python where they run) instead of Python-source ones.
    fmi : {2, 3}
        The FMI version of native FMUs (the Python-source ones are FMI 2.0).
    plain : bool
        Python-source FMUs only: keep pythonfmu's binary alone (no status shim, no libpython promotion).
    link_python : bool
        Python-source FMUs only: let the shim promote libpython in hosts that have no Python.
    check : bool
        Validate each FMU with ``fmpy.validation.validate_fmu`` and load it in a process of its own; problems
        raise.
    progress : callable, optional
        Called with 1 after each of the four FMUs is built.
    platforms : None, "all" or list of str
        Native FMUs: the binaries folders to build (``linux64``, ``win64``, ``darwin64``, ``aarch64-linux``; for
        FMI 3.0 ``x86_64-linux``, ``aarch64-linux``, ``x86_64-windows``, ``x86_64-darwin``, ``aarch64-darwin``).
        None: every one the installed toolchain can build, with a :class:`~fmu_hinf.core.errors.PlatformWarning`
        naming the others and why; ``"all"`` or a list: those, or a BuildError naming the ones that cannot be
        built. This machine's platform is always built (the build loads each FMU here).

    Returns
    -------
    BuiltFmus

    Raises
    ------
    BuildError
        When an FMU cannot be built, does not validate or does not load; the
        folder then holds what it held before (a folder the build created is
        removed again).
    PlatformWarning
        When the default platforms leave some out (``missing_platforms`` of the result says why).

    Examples
    --------
    >>> import tempfile
    >>> from fmu_hinf import load_scenario
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     built = build_fmus(load_scenario("example1"), folder)
    ...     sorted(path.name for path in built.paths.values())
    ['ExogenousSource.fmu', 'HybridHinfController.fmu', 'ReferenceTrajectory.fmu', 'StochasticPlant.fmu']
    """
    variant = variant_name(native=native, fmi=fmi, plain=plain)
    folder = Path(folder) if folder is not None else default_folder(scenario, variant)
    if folder.exists() and not folder.is_dir():
        raise InputError("fmus", f"{folder} is a file, not a folder")
    _check_owner(folder, scenario)
    selection = platform_selection(native, fmi, platforms)
    carried = selection.platforms if selection else ("linux64",)
    if selection and selection.missing:
        warnings.warn(PlatformWarning("the native FMUs carry no binary for " + "; ".join(
            f"{name} ({reason})" for name, reason in selection.missing.items())), stacklevel=2)
    with removed_if_left_empty(folder):
        folder.mkdir(parents=True, exist_ok=True)
        configs = slave_configs(scenario)
        digests = {role: _digest(role, configs[role], variant) for role in INTERFACES}
        with tempfile.TemporaryDirectory(prefix="fmu_hinf_build_") as temporary:
            work = Path(temporary)
            built = {}
            for role, interface in INTERFACES.items():
                if native:
                    path = build_native_fmu(role, scenario, fmi, work, digests[role], configs[role]["description"],
                                            binaries=partial(compile_platforms, selection=selection))
                else:
                    path = _python_fmu(role, configs[role], digests[role], work, plain, link_python)
                problems = content_problems(path, interface.model_identifier, variant, carried)
                if check:
                    problems += validate(path)
                if problems:
                    raise BuildError(f"{interface.model_identifier}.fmu is not usable:\n  " + "\n  ".join(problems))
                built[role] = path
                if progress is not None:
                    progress(1)
            problems = load_problems(list(built.values())) if check else []
            if problems:
                raise BuildError("the built FMUs do not load:\n  " + "\n  ".join(problems))
            paths = {}
            for role, path in built.items():
                target = folder / f"{INTERFACES[role].model_identifier}.fmu"
                staged = target.with_suffix(".fmu.part")
                shutil.copyfile(path, staged)
                os.replace(staged, target)
                paths[role] = target
        manifest = {"scenario": scenario.name, "source": scenario.source, "variant": variant, "checked": check,
                    "platforms": selection.built_with() if selection else {name: "pythonfmu" for name in carried},
                    "fmus": {role: {"file": path.name, "digest": digests[role], "sha256": file_hash(path)}
                             for role, path in paths.items()}}
        staged = folder / f"{MANIFEST}.part"
        staged.write_text(json.dumps(manifest, indent=2), encoding="utf-8")
        os.replace(staged, folder / MANIFEST)
    return BuiltFmus(scenario.name, folder, paths, variant, carried, dict(selection.missing) if selection else {})


def current_fmus(scenario: Scenario, folder, *, native: bool = False, fmi: int = 2,
                 plain: bool = False, platforms=None) -> BuiltFmus | None:
    """The FMUs in ``folder`` when the manifest says they are this scenario's, of this variant, built from today's
    sources and checked (they validated and loaded), carry the ``platforms`` (as for `build_fmus`) compiled the way
    this machine's toolchain compiles them, and every file still has the hash the manifest recorded and its
    binaries and runtime; None otherwise."""
    variant = variant_name(native=native, fmi=fmi, plain=plain)
    selection = platform_selection(native, fmi, platforms)
    folder = Path(folder)
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        entries = {role: manifest["fmus"][role] for role in INTERFACES}
        carried = tuple(manifest.get("platforms") or ("linux64",))
        if manifest.get("variant") != variant or manifest.get("checked") is not True:
            return None
        if selection and any(manifest["platforms"].get(name) != how for name, how in selection.built_with().items()):
            return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    configs = slave_configs(scenario)
    for role, entry in entries.items():
        path = folder / entry.get("file", "")
        if (entry.get("digest") != _digest(role, configs[role], variant) or not path.is_file()
                or entry.get("sha256") != file_hash(path)
                or content_problems(path, INTERFACES[role].model_identifier, variant, carried)):
            return None
    missing = {name: reason for name, reason in selection.missing.items() if name not in carried} if selection else {}
    return BuiltFmus(scenario.name, folder, {role: folder / entry["file"] for role, entry in entries.items()}, variant,
                     carried, missing)


def ensure_fmus(scenario: Scenario, folder=None, *, native: bool = False, fmi: int = 2,
                plain: bool = False, progress=None, platforms=None) -> BuiltFmus:
    """The scenario's FMUs in ``folder``: reused when they are current (`current_fmus`), else built (``progress``
    and ``platforms`` as for `build_fmus`)."""
    variant = variant_name(native=native, fmi=fmi, plain=plain)
    folder = Path(folder) if folder is not None else default_folder(scenario, variant)
    current = current_fmus(scenario, folder, native=native, fmi=fmi, plain=plain, platforms=platforms)
    if current is not None:
        return current
    return build_fmus(scenario, folder, native=native, fmi=fmi, plain=plain, progress=progress, platforms=platforms)
