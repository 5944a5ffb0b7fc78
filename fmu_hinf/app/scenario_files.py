"""Scenario files: the TOML layout, read strictly, and the built-in examples.

Every key of the layout is listed in :data:`LAYOUT`; an unknown key is an
error that names it and suggests the nearest known one, a value of the wrong
type is an error (never converted), and a table disturbance's ``file`` is read
here, relative to the scenario file. The layout is documented key by key in
``docs/scenario-files.md``.

Examples
--------
>>> builtin_scenarios()
['example1', 'example2', 'example3', 'example4', 'example5']
>>> load_scenario("example1").rho
0.9
>>> data = scenario_to_dict(load_scenario("example1"))
>>> data["simulation"]["shceme"] = "em"
>>> scenario_from_dict(data)
Traceback (most recent call last):
...
fmu_hinf.core.errors.InputError: simulation.shceme: unknown key (did you mean 'scheme'?)
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import sys
from pathlib import Path

import numpy as np

from ..core.adaptation import AdaptationOptions
from ..core.errors import InputError
from ..core.estimation import estimate_logm
from ..core.options import DesignOptions
from ..core.scenario import BUILT_IN, UNIT_SIGNALS, Scenario
from ..core.signals import SIGNALS, parse_signal, signal_to_spec
from ..core.systems import Plant
from ..core.validation import as_matrix, as_number, as_positive

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

LAYOUT = {
    "": ("name", "title", "rho", "seed", "plant", "reference", "weights", "observation", "stages", "simulation",
         "disturbances", "design", "adaptation", "units", "paper"),
    "plant": ("A", "B", "B1", "A1", "B2", "x0"),
    "reference": ("B3", "Ar", "replay", "changes"),
    "weights": ("Q", "R"),
    "observation": ("times", "t0", "dt", "Xr"),
    "stages": ("tN", "T1", "Tf", "h"),
    "simulation": ("scheme",),
    "disturbances": SIGNALS,
    "design": tuple(DesignOptions.__dataclass_fields__),
    "adaptation": tuple(AdaptationOptions.__dataclass_fields__),
    "units": UNIT_SIGNALS,
}
"""Every table of the layout and the keys it may hold (``paper`` is free-form)."""

BUILTIN_FOLDER = Path(__file__).resolve().parent / "scenarios"


def _check_keys(table: dict, prefix: str) -> None:
    allowed = LAYOUT[prefix]
    for key in table:
        if key not in allowed:
            where = f"{prefix}.{key}" if prefix else key
            nearest = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean {nearest[0]!r}?)" if nearest else f" (known keys: {', '.join(allowed)})"
            raise InputError(where, "unknown key" + hint)


def _table(data: dict, key: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise InputError(key, f"must be a table, got {type(value).__name__}")
    if key in LAYOUT:
        _check_keys(value, key)
    return value


def _text(data: dict, key: str, default: str) -> str:
    value = data.get(key, default)
    if not isinstance(value, str):
        raise InputError(key, f"must be text, got {value!r}")
    return value


def _observation_times(observation: dict) -> np.ndarray:
    if "times" in observation:
        if "dt" in observation or "t0" in observation:
            raise InputError("observation.times", "give either times or dt (with optional t0), not both")
        return observation["times"]
    if "dt" not in observation or "Xr" not in observation:
        raise InputError("observation", "needs Xr and either times or dt (with optional t0)")
    columns = np.shape(observation["Xr"])[-1] if np.ndim(observation["Xr"]) == 2 else 0
    dt = as_positive("observation.dt", observation["dt"])
    t0 = as_number("observation.t0", observation.get("t0", 0.0))
    # 0.05 · 3 is 0.15000000000000002 in binary; the sampling instant meant is 0.15
    return np.round(t0 + dt * np.arange(columns), 12)


def _read_table(field: str, path: Path) -> dict:
    """A CSV table disturbance (a time column, then one column per component; '#' comments; a header line)."""
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = [row for row in csv.reader(handle) if row and not row[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(field, f"cannot read table {str(path)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        float(rows[0][0])
    except (ValueError, IndexError):
        rows = rows[1:]  # a header line
    try:
        data = np.array([[float(cell) for cell in row] for row in rows])
    except ValueError as exc:
        raise InputError(field, f"{str(path)!r} holds a value that is not a number ({exc})") from None
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] < 2:
        raise InputError(field, "a table needs a time column and at least one value column")
    return {"times": data[:, 0], "values": data[:, 1:]}


def _signal_spec(name: str, spec, base: Path | None):
    """The disturbance's specification with a table ``file`` read into ``times`` and ``values``."""
    if isinstance(spec, dict) and spec.get("kind") == "table" and "file" in spec:
        rest = {key: value for key, value in spec.items() if key != "file"}
        if set(rest) - {"kind"}:
            raise InputError(f"disturbances.{name}.file", "give either file or times and values, not both")
        return {**rest, **_read_table(f"disturbances.{name}.file", Path(base or ".") / str(spec["file"]))}
    return spec


def scenario_from_dict(data: dict, *, source: Path | None = None) -> Scenario:
    """Build a :class:`~fmu_hinf.core.scenario.Scenario` from the TOML layout (see the built-in files).

    Parameters
    ----------
    data : dict
        The parsed file.
    source : Path, optional
        The file it came from: its stem is the default name, and a table
        disturbance's ``file`` is read relative to its folder.

    Raises
    ------
    InputError
        Naming the field for any missing, unknown or invalid entry.
    """
    if not isinstance(data, dict):
        raise InputError("scenario", "must be a table")
    _check_keys(data, "")
    plant_data = _table(data, "plant")
    missing = [key for key in LAYOUT["plant"] if key not in plant_data]
    if missing:
        raise InputError(f"plant.{missing[0]}", "is required")
    plant = Plant(**{key: plant_data[key] for key in LAYOUT["plant"]})
    reference = _table(data, "reference")
    weights = _table(data, "weights")
    observation = _table(data, "observation")
    stages = _table(data, "stages")
    simulation = _table(data, "simulation")
    for key in ("Q", "R"):
        if key not in weights:
            raise InputError(f"weights.{key}", "is required")
    if "rho" not in data:
        raise InputError("rho", "is required")
    samples = observation.get("Xr")
    if samples is None:
        raise InputError("observation.Xr", "is required")
    times = _observation_times(observation)
    B3 = reference.get("B3", np.eye(plant.n))
    Ar = reference.get("Ar", "logm")
    if isinstance(Ar, str):
        if Ar != "logm":
            raise InputError("reference.Ar", f"must be a matrix or \"logm\", got {Ar!r}")
        Ar = estimate_logm(times, samples).Ar_hat  # the logm estimate stands in for an unknown true Ar
    for key in ("T1", "Tf", "h"):
        if key not in stages:
            raise InputError(f"stages.{key}", "is required")
    if "tN" in stages and not np.isclose(as_number("stages.tN", stages["tN"]), np.asarray(times, float)[-1],
                                         rtol=0, atol=1e-12):
        raise InputError("stages.tN", f"must equal the last observation time {np.asarray(times, float)[-1]:g}, "
                                      f"got {stages['tN']}")
    base = source.parent if source is not None else None
    specs = _table(data, "disturbances")
    sizes = dict(zip(SIGNALS, (plant.nv1, plant.nv2, as_matrix("reference.B3", B3, (plant.n, None)).shape[1])))
    disturbances = {name: parse_signal(name, _signal_spec(name, specs.get(name, "zero"), base), sizes[name])
                    for name in SIGNALS}
    options = DesignOptions(**_table(data, "design"))
    return Scenario(
        name=_text(data, "name", source.stem if source else "scenario"), title=_text(data, "title", ""),
        plant=plant, B3=B3, Ar_true=Ar, replay=reference.get("replay", True),
        Q=weights["Q"], R=weights["R"], rho=data["rho"],
        times=times, Xr=samples, T1=stages["T1"], Tf=stages["Tf"], h=stages["h"],
        disturbances=disturbances, seed=data.get("seed", 0), scheme=simulation.get("scheme", "milstein"),
        design=options, paper=_table(data, "paper"), units=_table(data, "units"),
        changes=_changes(reference), adaptation=AdaptationOptions(**_table(data, "adaptation")),
    )


def _changes(reference: dict) -> tuple:
    changes = reference.get("changes", [])
    if not isinstance(changes, list):
        raise InputError("reference.changes", f"must be a list of tables {{time, Ar, B3, xr}}, got {changes!r}")
    return tuple(changes)


def scenario_to_dict(scenario: Scenario) -> dict:
    """The scenario as plain data in the TOML layout (matrices as lists of rows); inverse of `scenario_from_dict`."""
    rows = lambda matrix: np.asarray(matrix).tolist()  # noqa: E731
    plant = scenario.plant
    return {
        "name": scenario.name, "title": scenario.title, "seed": int(scenario.seed), "rho": scenario.rho,
        "plant": {key: rows(getattr(plant, key)) for key in LAYOUT["plant"]},
        "reference": {"B3": rows(scenario.B3), "Ar": rows(scenario.Ar_true), "replay": bool(scenario.replay),
                      **({"changes": [change.to_spec() for change in scenario.changes]} if scenario.changes else {})},
        "weights": {"Q": rows(scenario.Q), "R": rows(scenario.R)},
        "observation": {"times": rows(scenario.times), "Xr": rows(scenario.Xr)},
        "stages": {"T1": scenario.T1, "Tf": scenario.Tf, "h": scenario.h},
        "simulation": {"scheme": scenario.scheme},
        "disturbances": {name: signal_to_spec(signal) for name, signal in scenario.disturbances.items()},
        "design": dataclasses.asdict(scenario.design),
        **({"adaptation": {key: value for key, value in dataclasses.asdict(scenario.adaptation).items()
                           if value is not None}} if scenario.adaptation != AdaptationOptions() else {}),
        **({"units": {signal: unit if isinstance(unit, str) else list(unit) for signal, unit in scenario.units.items()}}
           if scenario.units else {}),
        **({"paper": scenario.paper} if scenario.paper else {}),
    }


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package.

    Examples
    --------
    >>> builtin_scenarios()[0]
    'example1'
    """
    return sorted(path.stem for path in BUILTIN_FOLDER.glob("*.toml"))


def load_scenario(name_or_path) -> Scenario:
    """Load a scenario by built-in name (``"example1"``) or from a TOML file path.

    Parameters
    ----------
    name_or_path : str, Path or Scenario
        A built-in name, a file, or a scenario (returned as it is). A built-in name is the built-in scenario
        even where a file or folder of that name is in the working folder (``./example1`` names that one).

    Returns
    -------
    Scenario

    Raises
    ------
    InputError
        On ``scenario`` for an unknown name, an unreadable file or invalid
        TOML, and on the offending field for invalid content.

    Examples
    --------
    >>> scenario = load_scenario("example2")
    >>> scenario.n, scenario.tN, scenario.T1, scenario.Tf
    (3, 1.0, 3.0, 6.0)
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    text = str(name_or_path)
    path = Path(text)
    if text in builtin_scenarios():
        return _load_file(BUILTIN_FOLDER / f"{text}.toml", f"{BUILT_IN}{text}")
    if path.is_dir():
        raise InputError("scenario", f"{text!r} is a folder; give a scenario file (.toml) or a built-in scenario "
                                     f"({', '.join(builtin_scenarios())})")
    if not path.is_file():
        raise InputError("scenario", f"{text!r} is neither a built-in scenario ({', '.join(builtin_scenarios())}) "
                                     "nor an existing file")
    return _load_file(path)


def _load_file(path: Path, source: str | None = None) -> Scenario:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError("scenario", f"cannot read {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise InputError("scenario", f"{str(path)!r} is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("scenario", f"{str(path)!r} is not valid TOML: {exc}") from None
    scenario = scenario_from_dict(data, source=path)
    return dataclasses.replace(scenario, source=source or str(path.resolve()))
