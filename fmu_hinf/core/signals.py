"""Exogenous disturbances v1, v2, v3: specification, validation and evaluation.

Every signal is held constant over a communication step (zero-order hold at
the step's left end), so the numpy engine, the ExogenousSource FMU and the
master see the same numbers. One signal per disturbance (v1, v2, v3); a
scalar parameter applies to every component, a list gives one per component.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .messages import UNIT_INTERVAL
from .streams import DISTURBANCE, path_generator
from .validation import as_increasing, as_matrix, as_number, as_positive, as_vector

KINDS = {
    "zero": {},
    "constant": {"value": None},
    "sine": {"amplitude": None, "frequency": None, "phase": 0.0, "offset": 0.0},
    "step": {"amplitude": None, "time": None, "initial": 0.0},
    "square": {"amplitude": None, "period": None, "duty": 0.5, "offset": 0.0},
    "noise": {"intensity": None, "bandwidth": None},
    "table": {"times": None, "values": None},
    "worst-case": {},
}
"""Each kind with its parameters; ``None`` marks a required one."""

SIGNALS = ("v1", "v2", "v3")


@dataclass(frozen=True)
class Signal:
    """One disturbance signal of ``size`` components.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    size : int
    params : dict
        Validated parameters; vector parameters have ``size`` entries.
    name : str
        ``"v1"``, ``"v2"`` or ``"v3"`` (picks the noise stream).
    """

    kind: str
    size: int
    params: dict = field(default_factory=dict)
    name: str = "v1"

    @property
    def is_feedback(self) -> bool:
        """True for the worst-case disturbance, which depends on the state, not on time."""
        return self.kind == "worst-case"

    @property
    def is_random(self) -> bool:
        return self.kind == "noise"

    def values(self, times: np.ndarray, *, seed: int = 0, path: int = 0) -> np.ndarray:
        """Values at the left ends ``times`` of the communication steps, shape (len(times), size).

        The worst-case disturbance has no open-loop values and gives zeros;
        the control law supplies it as a feedback.
        """
        times = np.asarray(times, dtype=float)
        p = self.params
        if self.kind in ("zero", "worst-case"):
            return np.zeros((times.size, self.size))
        if self.kind == "constant":
            return np.broadcast_to(p["value"], (times.size, self.size)).copy()
        t = times[:, None]
        if self.kind == "sine":
            return p["offset"] + p["amplitude"] * np.sin(2 * np.pi * p["frequency"] * t + p["phase"])
        if self.kind == "step":
            return np.where(t >= p["time"], p["amplitude"], p["initial"])
        if self.kind == "square":
            phase = np.mod(t / p["period"], 1.0)
            return p["offset"] + np.where(phase < p["duty"], p["amplitude"], -p["amplitude"])
        if self.kind == "table":
            return np.column_stack([np.interp(times, p["times"], column) for column in p["values"].T])
        return self.noise(times, seed=seed, first_path=path, paths=1)[0]

    def noise(self, times: np.ndarray, *, seed: int = 0, first_path: int = 0, paths: int = 1) -> np.ndarray:
        """The band-limited noise of paths ``first_path …`` at ``times``, shape (paths, len(times), size).

        The numbers :class:`SignalStream` gives one time at a time, all paths stepped together.

        Examples
        --------
        >>> signal = parse_signal("v3", {"kind": "noise", "intensity": 0.1, "bandwidth": 5.0}, 2)
        >>> times = np.array([0.0, 0.01, 0.03])
        >>> stream = SignalStream(signal, seed=4, path=7)
        >>> bool((signal.noise(times, seed=4, first_path=6, paths=2)[1] == [stream.value(t) for t in times]).all())
        True
        """
        if not self.is_random:
            raise InputError(f"disturbances.{self.name}.kind", f"a {self.kind!r} signal is not noise")
        times = np.asarray(times, dtype=float)
        purpose = DISTURBANCE[self.name]
        normals = np.stack([path_generator(seed, purpose, first_path + k).standard_normal((times.size, self.size))
                            for k in range(paths)])
        values = np.empty_like(normals)
        state = None
        for j in range(times.size):
            state = _noise_step(self.params, state, times[j] - times[j - 1] if j else None, normals[:, j])
            values[:, j] = state
        return values


class SignalStream:
    """A signal evaluated one communication point at a time, with state to save and restore.

    Deterministic kinds are functions of time. Band-limited noise is an
    Ornstein–Uhlenbeck process with corner 2π·bandwidth and stationary standard
    deviation ``intensity``, started in its stationary law and advanced exactly
    between the times asked for; its normals come from the stream
    ``(seed, v-signal, path)`` (:mod:`fmu_hinf.core.streams`), one row per time.
    """

    def __init__(self, signal: Signal, seed: int = 0, path: int = 0):
        self.signal = signal
        self.generator = path_generator(seed, DISTURBANCE[signal.name], path) if signal.is_random else None
        self.state = None
        self.last_time = None

    def value(self, t: float) -> np.ndarray:
        if not self.signal.is_random:
            return self.signal.values(np.array([t]))[0]
        normals = self.generator.standard_normal(self.signal.size)
        elapsed = None if self.state is None else t - self.last_time
        self.state = _noise_step(self.signal.params, self.state, elapsed, normals)
        self.last_time = float(t)
        return self.state.copy()

    def to_json(self) -> dict:
        return {"generator": None if self.generator is None else self.generator.bit_generator.state,
                "state": None if self.state is None else self.state.tolist(), "last_time": self.last_time}

    def restore(self, data: dict) -> None:
        if self.generator is not None:
            self.generator.bit_generator.state = data["generator"]
        self.state = None if data["state"] is None else np.array(data["state"], dtype=float)
        self.last_time = data["last_time"]


def _noise_step(params: dict, state, elapsed, normals: np.ndarray) -> np.ndarray:
    """The Ornstein–Uhlenbeck noise ``elapsed`` after ``state`` (None: the first value, drawn from the
    stationary law), from standard ``normals``; exact for any elapsed time."""
    if state is None:
        return params["intensity"] * normals
    decay = np.exp(-2 * np.pi * params["bandwidth"] * elapsed)
    return decay * state + params["intensity"] * np.sqrt(1 - decay ** 2) * normals


def _component_vector(field_name: str, value, size: int) -> np.ndarray:
    vector = as_vector(field_name, value)
    if vector.size == 1:
        return np.full(size, vector[0])
    if vector.size != size:
        raise InputError(field_name, f"expected one value or {size} values (one per component), got {vector.size}")
    return vector


def parse_signal(name: str, spec, size: int) -> Signal:
    """Validate one disturbance specification (a TOML table) for ``size`` components.

    Parameters
    ----------
    name : {"v1", "v2", "v3"}
    spec : dict or str
        ``{"kind": ..., parameters...}``; a bare string is a kind without parameters.
        A table's samples are given inline (``times``, ``values``); the scenario
        file reader turns a table ``file`` into them.
    size : int
        Number of components of the signal.

    Examples
    --------
    >>> signal = parse_signal("v1", {"kind": "sine", "amplitude": 0.2, "frequency": 0.5}, 1)
    >>> signal.values([0.0, 0.25]).round(6).tolist()
    [[0.0], [0.141421]]
    """
    prefix = f"disturbances.{name}"
    if not isinstance(spec, (str, dict)):
        raise InputError(prefix, f"must be a kind name or a table with a kind, got {spec!r}")
    spec = {"kind": spec} if isinstance(spec, str) else dict(spec or {"kind": "zero"})
    kind = spec.pop("kind", None)
    if kind not in KINDS:
        raise InputError(f"{prefix}.kind", f"unknown kind {kind!r}; choose one of {', '.join(KINDS)}")
    allowed = KINDS[kind]
    unknown = set(spec) - set(allowed)
    if unknown:
        raise InputError(f"{prefix}.{sorted(unknown)[0]}", f"is not a parameter of kind {kind!r} "
                                                           f"(parameters: {', '.join(allowed) or 'none'})")
    params = {}
    for key, default in allowed.items():
        if key not in spec and default is None:
            raise InputError(f"{prefix}.{key}", f"is required for kind {kind!r}")
        params[key] = spec.get(key, default)
    where = lambda key: f"{prefix}.{key}"  # noqa: E731
    if kind == "table":
        times = as_increasing(where("times"), params["times"])
        values = as_matrix(where("values"), params["values"])
        if values.shape[0] != times.size and values.shape[1] == times.size:
            values = values.T  # one row per component, as the scenario file writes it
        values = as_matrix(where("values"), values, (times.size, None))
        if values.shape[1] != size:
            raise InputError(where("values"), f"the table has {values.shape[1]} value columns for {size} components")
        return Signal(kind, size, {"times": times, "values": values}, name)
    for key in params:
        if key in ("frequency", "period", "bandwidth"):
            params[key] = _component_vector(where(key), params[key], size)
            for value in params[key]:
                as_positive(where(key), value)
        elif key == "intensity":
            params[key] = _component_vector(where(key), params[key], size)
            for value in params[key]:
                as_positive(where(key), value, allow_zero=True)
        elif key == "duty":
            duty = as_positive(where(key), params[key])
            if duty >= 1:
                raise InputError(where(key), UNIT_INTERVAL % duty)
            params[key] = duty
        elif key == "time":
            params[key] = as_number(where(key), params[key])
        else:
            params[key] = _component_vector(where(key), params[key], size)
    return Signal(kind, size, params, name)


def signal_to_spec(signal: Signal) -> dict:
    """The TOML-ready specification of a signal (inverse of :func:`parse_signal`)."""
    spec = {"kind": signal.kind}
    for key, value in signal.params.items():
        spec[key] = np.asarray(value).tolist() if isinstance(value, np.ndarray) else value
    return spec
