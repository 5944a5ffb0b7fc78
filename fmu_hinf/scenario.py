"""Scenarios: a plant, a reference, weights, observations, stage times and disturbances.

A scenario is a small validated object, loaded from a TOML file or by the
name of a built-in (``example1``, ``example2``, ``example3``). Anywhere the
package asks for a scenario, either a name or a path works
(:func:`load_scenario`).
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .checks import as_increasing, as_matrix, as_positive, as_square, as_symmetric, as_vector
from .disturbances import SIGNALS, Signal, parse_signal, signal_to_spec
from .errors import InputError
from .estimation import ESTIMATORS
from .systems import Plant

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCHEMES = ("milstein", "em")
SYNTHESIS_METHODS = ("riccati", "lmi")
THEOREM3_OBJECTIVES = ("min-norm", "effort")


@dataclass(frozen=True)
class DesignOptions:
    """How the controller designs its gains at tN."""

    estimator: str = "difference"
    method: str = "riccati"
    theorem3: str = "min-norm"
    discount: float = 0.0
    margin: float = 1e-6

    def __post_init__(self):
        for name, allowed in (("estimator", ESTIMATORS), ("method", SYNTHESIS_METHODS),
                              ("theorem3", THEOREM3_OBJECTIVES)):
            if getattr(self, name) not in allowed:
                raise InputError(f"design.{name}", f"unknown value {getattr(self, name)!r}; "
                                                   f"choose one of {', '.join(allowed)}")
        object.__setattr__(self, "discount", as_positive("design.discount", self.discount, allow_zero=True))
        object.__setattr__(self, "margin", as_positive("design.margin", self.margin, allow_zero=True))


@dataclass(frozen=True)
class Scenario:
    """Everything a run needs, validated on construction.

    Attributes
    ----------
    name, title : str
    plant : Plant
    B3 : (n, nv3) ndarray
        Reference disturbance input (identity when not given).
    Ar_true : (n, n) ndarray
        The reference matrix used to *simulate* xr (unknown to the
        controller). ``reference.Ar = "logm"`` in the file sets it to the logm
        estimate of the samples, consistent with noise-free observations.
    replay : bool
        Stage 1 reproduces the observed samples (linear interpolation between
        sample times); after tN the reference follows ``Ar_true``.
    Q, R : ndarray
        Weights; Q ≥ 0 (n × n), R > 0 (nu × nu).
    rho : float
        Attenuation level ρ > 0.
    times, Xr : ndarray
        Observation times t0 … tN and samples (n × (N+1)).
    T1, Tf, h : float
        Switch to stage 3, final time, communication step.
    disturbances : dict
        ``{"v1": Signal, "v2": Signal, "v3": Signal}``.
    seed : int
    scheme : {"milstein", "em"}
    design : DesignOptions
    paper : dict
        Values the paper reports (for reproduction checks), if any.
    """

    name: str
    title: str
    plant: Plant
    B3: np.ndarray
    Ar_true: np.ndarray
    replay: bool
    Q: np.ndarray
    R: np.ndarray
    rho: float
    times: np.ndarray
    Xr: np.ndarray
    T1: float
    Tf: float
    h: float
    disturbances: dict
    seed: int = 0
    scheme: str = "milstein"
    design: DesignOptions = field(default_factory=DesignOptions)
    paper: dict = field(default_factory=dict)

    def __post_init__(self):
        n = self.plant.n
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        set_("B3", as_matrix("reference.B3", self.B3, (n, None)))
        set_("Ar_true", as_square("reference.Ar", self.Ar_true, n))
        set_("Q", as_symmetric("weights.Q", self.Q, n, definite="psd"))
        set_("R", as_symmetric("weights.R", self.R, self.plant.nu, definite="pd"))
        set_("rho", as_positive("rho", self.rho))
        times = as_increasing("observation.times", self.times)
        set_("times", times)
        set_("Xr", as_matrix("observation.Xr", self.Xr, (n, times.size)))
        if times.size - 1 < n:
            raise InputError("observation.Xr", f"N = {times.size - 1} difference samples for n = {n} states; "
                                               f"Theorem 1 needs N ≥ n (at least {n + 1} observed states)")
        tN = times[-1]
        set_("T1", as_positive("stages.T1", self.T1))
        set_("Tf", as_positive("stages.Tf", self.Tf))
        set_("h", as_positive("stages.h", self.h))
        if not self.T1 > tN:
            raise InputError("stages.T1", f"must be later than tN = {tN:g} (the last observation time), got {self.T1:g}")
        if not self.Tf > self.T1:
            raise InputError("stages.Tf", f"must be later than T1 = {self.T1:g}, got {self.Tf:g}")
        if self.h > self.Tf - times[0]:
            raise InputError("stages.h", f"the communication step {self.h:g} exceeds the horizon")
        if self.scheme not in SCHEMES:
            raise InputError("simulation.scheme", f"unknown scheme {self.scheme!r}; choose one of {', '.join(SCHEMES)}")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or self.seed < 0:
            raise InputError("seed", f"must be a non-negative integer, got {self.seed!r}")
        expected = dict(zip(SIGNALS, (self.plant.nv1, self.plant.nv2, self.B3.shape[1])))
        if set(self.disturbances) != set(SIGNALS):
            raise InputError("disturbances", f"needs exactly the signals {', '.join(SIGNALS)}")
        for name, signal in self.disturbances.items():
            if not isinstance(signal, Signal) or signal.size != expected[name]:
                raise InputError(f"disturbances.{name}", f"must be a signal with {expected[name]} components")
        feedback = [name for name, signal in self.disturbances.items() if signal.is_feedback]
        if feedback and len(feedback) != len(SIGNALS):
            raise InputError(f"disturbances.{feedback[0]}", "the worst-case disturbance v* = M(P)⁻¹(B̃1'P + B̃2'PÃ1)x̃ "
                                                           "is one feedback for v = [v1; v2; v3]: choose it for all three "
                                                           "signals or for none")

    # -- derived quantities ---------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def t0(self) -> float:
        return float(self.times[0])

    @property
    def tN(self) -> float:
        return float(self.times[-1])

    @property
    def worst_case(self) -> bool:
        """True when the disturbance is the worst-case feedback v*."""
        return self.disturbances["v1"].is_feedback

    @property
    def xr0(self) -> np.ndarray:
        return self.Xr[:, 0].copy()

    def replace(self, **changes) -> "Scenario":
        """A copy with some fields changed, validated again (``rho``, ``T1``, ``seed`` …)."""
        design_changes = {key: changes.pop(key) for key in list(changes) if key in DesignOptions.__dataclass_fields__}
        if design_changes:
            changes["design"] = dataclasses.replace(self.design, **design_changes)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The scenario as plain data (the TOML layout; matrices as lists of rows)."""
        rows = lambda matrix: np.asarray(matrix).tolist()  # noqa: E731
        plant = self.plant
        return {
            "name": self.name, "title": self.title, "seed": int(self.seed), "rho": self.rho,
            "plant": {"A": rows(plant.A), "B": rows(plant.B), "B1": rows(plant.B1), "A1": rows(plant.A1),
                      "B2": rows(plant.B2), "x0": rows(plant.x0)},
            "reference": {"B3": rows(self.B3), "Ar": rows(self.Ar_true), "replay": self.replay},
            "weights": {"Q": rows(self.Q), "R": rows(self.R)},
            "observation": {"times": rows(self.times), "Xr": rows(self.Xr)},
            "stages": {"T1": self.T1, "Tf": self.Tf, "h": self.h},
            "simulation": {"scheme": self.scheme},
            "disturbances": {name: signal_to_spec(signal) for name, signal in self.disturbances.items()},
            "design": dataclasses.asdict(self.design),
            **({"paper": self.paper} if self.paper else {}),
        }


def _table(data: dict, key: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise InputError(key, f"must be a table, got {type(value).__name__}")
    return value


def _observation_times(observation: dict) -> np.ndarray:
    if "times" in observation:
        return as_vector("observation.times", observation["times"])
    if "dt" not in observation or "Xr" not in observation:
        raise InputError("observation", "needs Xr and either times or dt (with optional t0)")
    columns = np.shape(observation["Xr"])[-1] if np.ndim(observation["Xr"]) == 2 else 0
    dt = as_positive("observation.dt", observation["dt"])
    t0 = float(observation.get("t0", 0.0))
    # 0.05 · 3 is 0.15000000000000002 in binary; the sampling instant meant is 0.15
    return np.round(t0 + dt * np.arange(columns), 12)


def scenario_from_dict(data: dict, *, source: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from the TOML layout (see the built-in files).

    Raises
    ------
    InputError
        Naming the field for any missing or invalid entry.
    """
    from .estimation import estimate_logm  # the logm estimate stands in for an unknown true Ar

    if not isinstance(data, dict):
        raise InputError("scenario", "must be a table")
    plant_data = _table(data, "plant")
    missing = [key for key in ("A", "B", "B1", "A1", "B2", "x0") if key not in plant_data]
    if missing:
        raise InputError(f"plant.{missing[0]}", "is required")
    plant = Plant(**{key: plant_data[key] for key in ("A", "B", "B1", "A1", "B2", "x0")})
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
    times = _observation_times(observation)
    samples = observation.get("Xr")
    if samples is None:
        raise InputError("observation.Xr", "is required")
    B3 = reference.get("B3", np.eye(plant.n))
    Ar = reference.get("Ar", "logm")
    if isinstance(Ar, str):
        if Ar != "logm":
            raise InputError("reference.Ar", f"must be a matrix or \"logm\", got {Ar!r}")
        Ar = estimate_logm(times, samples).Ar_hat
    for key in ("T1", "Tf", "h"):
        if key not in stages:
            raise InputError(f"stages.{key}", "is required")
    if "tN" in stages and not np.isclose(float(stages["tN"]), times[-1], rtol=0, atol=1e-12):
        raise InputError("stages.tN", f"must equal the last observation time {times[-1]:g}, got {stages['tN']}")
    base = source.parent if source is not None else None
    specs = _table(data, "disturbances")
    unknown = set(specs) - set(SIGNALS)
    if unknown:
        raise InputError(f"disturbances.{sorted(unknown)[0]}", f"unknown signal; the signals are {', '.join(SIGNALS)}")
    sizes = dict(zip(SIGNALS, (plant.nv1, plant.nv2, as_matrix("reference.B3", B3, (plant.n, None)).shape[1])))
    disturbances = {name: parse_signal(name, specs.get(name, "zero"), sizes[name], base) for name in SIGNALS}
    design = _table(data, "design")
    try:
        options = DesignOptions(**design)
    except TypeError:
        unknown = sorted(set(design) - set(DesignOptions.__dataclass_fields__))
        raise InputError(f"design.{unknown[0]}", "is not a design option "
                                                f"({', '.join(DesignOptions.__dataclass_fields__)})") from None
    return Scenario(
        name=str(data.get("name", source.stem if source else "scenario")),
        title=str(data.get("title", "")),
        plant=plant, B3=B3, Ar_true=Ar, replay=bool(reference.get("replay", True)),
        Q=weights["Q"], R=weights["R"], rho=data["rho"],
        times=times, Xr=samples, T1=stages["T1"], Tf=stages["Tf"], h=stages["h"],
        disturbances=disturbances, seed=data.get("seed", 0), scheme=simulation.get("scheme", "milstein"),
        design=options, paper=_table(data, "paper"),
    )


BUILTIN_FOLDER = Path(__file__).resolve().parent / "scenarios"


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    return sorted(path.stem for path in BUILTIN_FOLDER.glob("*.toml"))


def load_scenario(name_or_path) -> Scenario:
    """Load a scenario by built-in name (``"example1"``) or from a TOML file path.

    Raises
    ------
    InputError
        On ``scenario`` for an unknown name, unreadable file or invalid TOML,
        and on the offending field for invalid content.
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    text = str(name_or_path)
    path = Path(text)
    if text in builtin_scenarios() and not path.exists():
        return _load_file(BUILTIN_FOLDER / f"{text}.toml")
    if not path.exists():
        raise InputError("scenario", f"{text!r} is neither a built-in scenario ({', '.join(builtin_scenarios())}) "
                                     "nor an existing file")
    return _load_file(path)


def _load_file(path: Path) -> Scenario:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError("scenario", f"cannot read {str(path)!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("scenario", f"{str(path)!r} is not valid TOML: {exc}") from None
    return scenario_from_dict(data, source=path)
