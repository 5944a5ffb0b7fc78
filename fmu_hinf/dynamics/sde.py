"""Step functions for the plant SDE and the reference ODE (SPEC §7).

One implementation of the physics: the FMUs call these with one state vector,
the many-path driver with a batch of shape ``(paths, n)``. All inputs are held
constant over the step (zero-order hold); ``dW`` is the Brownian increment
over the step (a scalar, or one per path).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..core.grid import same_time
from ..core.options import SCHEME
from ..core.systems import Plant


def _per_path(dW):
    """ΔW as a column so it scales each path's row: scalar stays scalar, (P,) becomes (P, 1)."""
    dW = np.asarray(dW, dtype=float)
    return dW[..., None] if dW.ndim else dW


def plant_drift(plant: Plant, x, u, v1) -> np.ndarray:
    """``A x + B u + B1 v1``."""
    return x @ plant.A.T + u @ plant.B.T + v1 @ plant.B1.T


def plant_diffusion(plant: Plant, x, v2) -> np.ndarray:
    """``g(x) = A1 x + B2 v2``."""
    return x @ plant.A1.T + v2 @ plant.B2.T


def euler_maruyama_step(plant: Plant, x, u, v1, v2, dW, h: float) -> np.ndarray:
    """``x + (Ax + Bu + B1v1) h + g(x) ΔW`` — strong order 1/2."""
    return x + plant_drift(plant, x, u, v1) * h + plant_diffusion(plant, x, v2) * _per_path(dW)


def milstein_step(plant: Plant, x, u, v1, v2, dW, h: float) -> np.ndarray:
    """Euler–Maruyama plus ``½ A1 g(x) (ΔW² − h)`` — strong order 1 (scalar noise).

    Notes
    -----
    With one Brownian motion the Milstein correction needs no Lévy areas:
    the derivative of ``g(x) = A1 x + B2 v2`` along g is ``A1 g``.
    """
    g = plant_diffusion(plant, x, v2)
    dW = _per_path(dW)
    return x + plant_drift(plant, x, u, v1) * h + g * dW + 0.5 * (g @ plant.A1.T) * (dW * dW - h)


def plant_step(plant: Plant, x, u, v1, v2, dW, h: float, scheme: str = "milstein") -> np.ndarray:
    """One step of the chosen scheme (``"milstein"`` or ``"em"``).

    Examples
    --------
    >>> import numpy as np
    >>> plant = Plant(A=[[-2.0]], B=[[1.0]], B1=[[1.0]], A1=[[0.16]], B2=[[1.0]], x0=[3.0])
    >>> zero = np.zeros(1)
    >>> float(plant_step(plant, np.array([3.0]), zero, zero, zero, 0.1, 0.01, "em")[0])
    2.988
    """
    step = milstein_step if SCHEME.check(scheme, "scheme") == "milstein" else euler_maruyama_step
    return step(plant, x, u, v1, v2, dW, h)


@dataclass(frozen=True)
class ReferenceModel:
    """``dxr/dt = Ar xr + B3 v3``, stepped exactly for v3 held over the step.

    ``xr⁺ = Φ xr + Γ v3`` with ``Φ = expm(Ar h)``, ``Γ = ∫₀ʰ expm(Ar s) ds B3``,
    both read off one matrix exponential of ``[[Ar, B3], [0, 0]] h``. The
    propagators are cached per step size (the grid has at most a few).
    """

    Ar: np.ndarray
    B3: np.ndarray
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def propagator(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        key = float(h)
        if key not in self._cache:
            n, m = self.B3.shape
            block = np.zeros((n + m, n + m))
            block[:n, :n], block[:n, n:] = self.Ar, self.B3
            exponential = scipy.linalg.expm(block * key)
            self._cache[key] = (exponential[:n, :n].copy(), exponential[:n, n:].copy())
        return self._cache[key]

    def step(self, xr, v3, h: float) -> np.ndarray:
        Phi, Gamma = self.propagator(h)
        return xr @ Phi.T + v3 @ Gamma.T


class ReferenceSchedule:
    """The reference over time: one :class:`ReferenceModel` from t0, another from each change time on, and
    the new states some changes start from.

    Parameters
    ----------
    change_times : (c,) array_like
        Increasing times of the changes (empty: one model throughout).
    Ar, B3 : sequences of c + 1 matrices
        The matrices from t0, then from each change.
    resets : sequence of c vectors or None
        The state each change starts the reference from (None: it goes on from where it is).
    """

    def __init__(self, change_times, Ar, B3, resets=None):
        self.change_times = np.asarray(change_times, dtype=float).reshape(-1)
        self.models = tuple(ReferenceModel(np.asarray(a, float), np.asarray(b, float)) for a, b in zip(Ar, B3))
        self.resets = tuple(resets) if resets is not None else (None,) * self.change_times.size
        if len(self.models) != self.change_times.size + 1 or len(self.resets) != self.change_times.size:
            raise ValueError(f"{self.change_times.size} change times need {self.change_times.size + 1} models "
                             "and as many resets as changes")

    @classmethod
    def for_scenario(cls, scenario) -> "ReferenceSchedule":
        _, Ar, B3 = zip(*scenario.reference_segments)
        return cls([change.time for change in scenario.changes], Ar, B3, [change.xr for change in scenario.changes])

    def at(self, t: float) -> ReferenceModel:
        """The model over the step that starts at t (a change at t already applies)."""
        started = sum(1 for time in self.change_times if t >= time or same_time(t, time))
        return self.models[started]

    def next(self, xr, v3, t: float, h: float, observation=None) -> np.ndarray:
        """xr at t + h (see :func:`reference_next`); a change with a new state in (t, t + h] sets it there."""
        xr = reference_next(self.at(t), xr, v3, h, t + h, observation)
        for time, state in zip(self.change_times, self.resets):
            if state is not None and t < time and not same_time(t, time) and (time <= t + h or same_time(time, t + h)):
                xr = np.broadcast_to(np.asarray(state, dtype=float), np.shape(xr)).copy()
        return xr


def replay(times: np.ndarray, samples: np.ndarray, t: float) -> np.ndarray:
    """The observed reference at time t: the sample itself at (or within tolerance of) a sample
    time, linear between samples."""
    nearest = int(np.argmin(np.abs(times - t)))
    if same_time(times[nearest], t):
        return samples[:, nearest].copy()
    return np.array([np.interp(t, times, row) for row in samples])


def within_observation(t: float, tN: float) -> bool:
    """True when a replaying reference shows the observed samples at t (up to and at tN)."""
    return t <= tN or same_time(t, tN)


def reference_next(model: ReferenceModel, xr, v3, h: float, t_next: float, observation=None) -> np.ndarray:
    """xr at ``t_next = t + h``: the replayed samples up to the last sample time, else one exact step.

    ``observation`` is ``(times, samples)`` when the reference replays its
    observations (stage 1), ``None`` when it follows its model throughout.
    """
    if observation is not None and within_observation(t_next, observation[0][-1]):
        return np.broadcast_to(replay(*observation, t_next), np.shape(xr)).copy()
    return model.step(xr, v3, h)
