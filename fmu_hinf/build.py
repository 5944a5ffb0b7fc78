"""Build the four FMUs of a scenario: configuration, bundle, unique names, shim, validation.

Layer 3 (DESIGN.md). Each FMU carries

* its slave script from ``fmus/``, under a module and class name unique to
  this build (two FMUs whose scripts share a module name break each other in
  one process);
* a copy of the ``fmu_hinf`` package under a name unique to the FMU, so it
  runs in any process with numpy and scipy, not only beside this source
  tree, never picks up another version of the package, and never depends on
  another FMU's extraction folder;
* ``fmu_hinf_config.json``: dimensions, start values, DefaultExperiment;
* the binary: the shim of ``fmi_shim.c`` (FMI statuses from what the slave
  logs; libpython promoted to global scope in hosts without Python), in front
  of pythonfmu's own binary. ``plain=True`` keeps pythonfmu's binary alone.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .scenario import Scenario, load_scenario
from .slave import CONFIG_FILE

PACKAGE = Path(__file__).resolve().parent
SLAVES = {
    "plant": ("stochastic_plant", "StochasticPlant"),
    "reference": ("reference_trajectory", "ReferenceTrajectory"),
    "exogenous": ("exogenous_source", "ExogenousSource"),
    "controller": ("hybrid_controller", "HybridHinfController"),
}
"""Role → (source module in fmus/, class and model identifier)."""

DEFAULT_FOLDER = Path("fmu-build")
"""Where ``fmu-hinf build`` writes by default (git-ignored)."""

_CODES = {"scheme": {"milstein": 1, "em": 2}, "method": {"riccati": 1, "lmi": 2},
          "estimator": {"difference": 1, "logm": 2}, "theorem3": {"min-norm": 1, "effort": 2}}


@dataclass(frozen=True)
class BuiltFmus:
    """The four FMUs of one scenario, by role (``plant``, ``reference``, ``exogenous``, ``controller``)."""

    scenario: str
    folder: Path
    paths: dict
    digest: str
    shim: bool

    def __getitem__(self, role: str) -> Path:
        return self.paths[role]


def fmus_source_folder() -> Path:
    """``fmus/`` beside the package (a source checkout), or the copy installed with it."""
    for candidate in (PACKAGE.parent / "fmus", PACKAGE / "_fmus"):
        if (candidate / "stochastic_plant.py").exists():
            return candidate
    raise InputError("build", "the FMU sources (fmus/*.py) are not found beside the package")


def _rows(matrix) -> list:
    return np.asarray(matrix, dtype=float).tolist()


def slave_configs(scenario: Scenario) -> dict:
    """The configuration of each slave: dimensions, start values, DefaultExperiment, description."""
    plant, n = scenario.plant, scenario.n
    nv3 = scenario.B3.shape[1]
    dimensions = {"n": n, "nu": plant.nu, "nv1": plant.nv1, "nv2": plant.nv2, "nv3": nv3,
                  "nv": plant.nv1 + plant.nv2 + nv3, "n2": 2 * n, "samples": int(scenario.times.size)}
    experiment = {"start": scenario.t0, "stop": scenario.Tf, "step": scenario.h}
    plant_model = {"A": _rows(plant.A), "B": _rows(plant.B), "B1": _rows(plant.B1), "A1": _rows(plant.A1),
                   "B2": _rows(plant.B2)}
    design = scenario.design
    title = f"{scenario.name}: {scenario.title}" if scenario.title else scenario.name

    def config(description: str, start: dict, **extra) -> dict:
        return {"description": f"{description} — scenario {title}", "dimensions": dimensions,
                "default_experiment": experiment, "start": start, **extra}

    return {
        "plant": config("Linear Ito plant dx = (Ax + Bu + B1 v1)dt + (A1 x + B2 v2)dW",
                        {**plant_model, "x0": _rows(plant.x0), "x": _rows(plant.x0),
                         "scheme": _CODES["scheme"][scenario.scheme]}),
        "reference": config("Reference dxr/dt = Ar xr + B3 v3 with optional replay of the observed samples",
                            {"Ar": _rows(scenario.Ar_true), "B3": _rows(scenario.B3), "xr0": _rows(scenario.xr0),
                             "xr": _rows(scenario.xr0), "replay": bool(scenario.replay),
                             "t_obs": _rows(scenario.times), "Xr_obs": _rows(scenario.Xr)}),
        "exogenous": config("Brownian increments and disturbances from the fmu-hinf generator",
                            {"seed": int(scenario.seed), "path": 0, "antithetic": False, "h": scenario.h,
                             "t_obs": _rows(scenario.times), "T1": scenario.T1, "Tf": scenario.Tf},
                            disturbances={name: _signal_spec(signal) for name, signal in scenario.disturbances.items()}),
        "controller": config("Hybrid partially data-driven H-infinity tracking controller (Theorems 1-3)",
                             {**plant_model, "B3": _rows(scenario.B3), "Q": _rows(scenario.Q), "R": _rows(scenario.R),
                              "rho": scenario.rho, "T1": scenario.T1, "t_obs": _rows(scenario.times),
                              "method": _CODES["method"][design.method],
                              "estimator": _CODES["estimator"][design.estimator],
                              "theorem3": _CODES["theorem3"][design.theorem3], "discount": design.discount,
                              "margin": design.margin, "use_given_gains": False, "x": _rows(plant.x0),
                              "xr": _rows(scenario.xr0), "stage": 1}),
    }


def _signal_spec(signal) -> dict:
    from .disturbances import signal_to_spec
    spec = signal_to_spec(signal)
    if signal.kind == "table":  # the table itself travels, not a path to a file
        spec = {"kind": "table", "times": spec["times"], "values": spec["values"]}
    return spec


def package_digest() -> str:
    """Hash of the package's and the slaves' sources: names the bundled copy."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.glob("*.py")) + sorted(fmus_source_folder().glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def slave_digest(package: str, config: dict, plain: bool) -> str:
    """Names one built slave: its code, its configuration and its binary flavour."""
    return hashlib.sha256((package + json.dumps(config, sort_keys=True) + str(plain)).encode()).hexdigest()[:10]


def _bundle(folder: Path, name: str) -> Path:
    target = folder / name
    target.mkdir()
    for path in PACKAGE.glob("*.py"):
        shutil.copy2(path, target / path.name)
    return target


def _slave_script(folder: Path, role: str, bundle: str, digest: str) -> Path:
    module, class_name = SLAVES[role]
    source = (fmus_source_folder() / f"{module}.py").read_text(encoding="utf-8")
    source = re.sub(r"^(\s*(?:from|import)\s+)fmu_hinf\b", lambda match: match.group(1) + bundle, source,
                    flags=re.MULTILINE)
    unique = f"{class_name}_{digest}"
    if f"class {class_name}(" not in source:
        raise InputError("build", f"fmus/{module}.py does not define class {class_name}")
    source = source.replace(f"class {class_name}(", f"class {unique}(", 1)
    path = folder / f"{module}_{digest}.py"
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
    command += [str(PACKAGE / "fmi_shim.c"), "-o", str(target), "-Wl,-z,nodelete", "-ldl"]
    try:
        subprocess.run(command, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise InputError("build", "no C compiler (cc) found; install one or build with plain=True") from None
    except subprocess.CalledProcessError as exc:
        raise InputError("build", f"compiling the FMU shim failed:\n{exc.stderr}") from None


def _install_shim(fmu: Path, identifier: str, work: Path, link_python: bool) -> None:
    inner = f"{identifier}.pythonfmu.so"
    shim = work / f"{identifier}.shim.so"
    compile_shim(shim, inner, link_python=link_python)
    rebuilt = work / f"{identifier}.rebuilt.fmu"
    binary = f"binaries/linux64/{identifier}.so"
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            data = source.read(item.filename)
            target.writestr(f"binaries/linux64/{inner}" if item.filename == binary else item, data)
        target.write(shim, binary)
    shutil.move(rebuilt, fmu)


def validate(fmu: Path) -> list[str]:
    """Problems ``fmpy.validation.validate_fmu`` finds (an empty list when there are none)."""
    from fmpy.validation import validate_fmu
    return list(validate_fmu(str(fmu)))


def build_fmus(scenario, folder=None, *, plain: bool = False, link_python: bool = True,
               check: bool = True) -> BuiltFmus:
    """Build the plant, reference, exogenous-source and controller FMUs of a scenario.

    Parameters
    ----------
    scenario : Scenario, name or path
    folder : path, optional
        Output folder (default ``fmu-build/<scenario>``).
    plain : bool
        Keep pythonfmu's binary alone (no status shim, no libpython promotion).
    link_python : bool
        Let the shim promote libpython in hosts that have no Python.
    check : bool
        Validate each FMU with ``fmpy.validation.validate_fmu``; problems raise.

    Returns
    -------
    BuiltFmus

    Raises
    ------
    InputError
        On ``build`` when an FMU cannot be built or does not validate.
    """
    from pythonfmu.builder import FmuBuilder

    scenario = load_scenario(scenario)
    folder = Path(folder) if folder is not None else DEFAULT_FOLDER / scenario.name
    folder.mkdir(parents=True, exist_ok=True)
    configs = slave_configs(scenario)
    code = package_digest()
    paths = {}
    digests = {}
    with tempfile.TemporaryDirectory(prefix="fmu_hinf_build_") as temporary:
        work = Path(temporary)
        for role, (module, identifier) in SLAVES.items():
            config_text = json.dumps(configs[role], sort_keys=True)
            digest = slave_digest(code, configs[role], plain)
            # one bundle per FMU: a module another FMU imported first would point into that FMU's
            # extraction folder, which its host may delete (fmpy.simulate_fmu does)
            bundle = f"fmuhinf_{digest}"
            stage = work / role
            stage.mkdir()
            _bundle(stage, bundle)
            (stage / CONFIG_FILE).write_text(config_text, encoding="utf-8")
            script = _slave_script(stage, role, bundle, digest)
            built = Path(FmuBuilder.build_FMU(script, dest=stage / "out", project_files=[stage / CONFIG_FILE,
                                                                                        stage / bundle],
                                              canGetAndSetFMUstate=True, canSerializeFMUstate=True))
            if not plain:
                _install_shim(built, identifier, stage, link_python)
            target = folder / f"{identifier}.fmu"
            shutil.copy2(built, target)
            paths[role], digests[role] = target, digest
            sys.modules.pop(script.stem, None)
    if check:
        for role, path in paths.items():
            problems = validate(path)
            if problems:
                raise InputError("build", f"{path.name} does not validate:\n  " + "\n  ".join(problems))
    manifest = {"scenario": scenario.name, "package": code, "plain": plain, "fmus": {
        role: {"file": path.name, "digest": digests[role]} for role, path in paths.items()}}
    (folder / "build.json").write_text(json.dumps(manifest, indent=2), encoding="utf-8")
    return BuiltFmus(scenario.name, folder, paths, code, not plain)


def ensure_fmus(scenario, folder=None, *, plain: bool = False) -> BuiltFmus:
    """The scenario's FMUs in ``folder``: reused when the manifest says they are current, else built."""
    scenario = load_scenario(scenario)
    folder = Path(folder) if folder is not None else DEFAULT_FOLDER / scenario.name
    manifest_path = folder / "build.json"
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        configs = slave_configs(scenario)
        code = package_digest()
        expected = {role: slave_digest(code, configs[role], plain) for role in SLAVES}
        current = all(manifest["fmus"].get(role, {}).get("digest") == expected[role]
                      and (folder / manifest["fmus"][role]["file"]).exists() for role in SLAVES)
        if current:
            return BuiltFmus(scenario.name, folder, {role: folder / manifest["fmus"][role]["file"] for role in SLAVES},
                             code, not plain)
    return build_fmus(scenario, folder, plain=plain)
