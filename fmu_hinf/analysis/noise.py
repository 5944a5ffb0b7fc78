"""Exogenous inputs of many paths: the Brownian increments and the disturbances on the grid.

Path k's numbers come from its own streams (:mod:`fmu_hinf.core.streams`): the
same whatever the number of paths, the chunking or the process. From
`COMPILED_MIN_PATHS` paths on, compiled code (:mod:`.compiled_streams`) draws
the identical numbers much faster than a NumPy Generator per path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.signals import SIGNALS
from ..core.streams import BROWNIAN, path_generator

COMPILED_MIN_PATHS = 64
"""From this many paths on, the compiled streams draw the (identical) numbers when numba is installed."""


def brownian_increments(seed: int, steps: np.ndarray, paths=1, *, first_path: int = 0,
                        antithetic: bool = False, out: np.ndarray | None = None,
                        compiled: bool | None = None) -> np.ndarray:
    """Increments ΔW_k ~ N(0, h_k) for paths ``first_path … first_path+paths−1``.

    Parameters
    ----------
    seed : int
    steps : (K,) ndarray
        Step sizes h_k of the time grid.
    paths : int
        Number of paths.
    first_path : int
        Index of the first path (for chunked runs).
    antithetic : bool
        Pair path 2j+1 with path 2j: its increments are the negatives of its
        partner's (variance reduction for odd functionals of W).
    out : (paths, K) ndarray, optional
        Where to write them (a buffer reused across chunks saves the page
        faults of a fresh array, which cost more than drawing here).
    compiled : bool, optional
        Draw with :mod:`fmu_hinf.analysis.compiled_streams` (the same numbers); default:
        from `COMPILED_MIN_PATHS` paths on, when numba is installed.

    Returns
    -------
    (paths, K) ndarray

    Notes
    -----
    The compiled streams draw the same numbers bit for bit, on every core, at
    a fraction of the cost of creating a NumPy Generator per path.
    """
    steps = np.asarray(steps, dtype=float)
    scale = np.sqrt(steps)
    shape = (int(paths), steps.size)
    if out is None:
        out = np.empty(shape)
    elif out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise InputError("out", f"must be a C-contiguous float64 array of shape {shape}, got {out.dtype} {out.shape}")
    if compiled is not False and (compiled or paths >= COMPILED_MIN_PATHS):
        from . import compiled_streams
        if compiled_streams.available():
            return compiled_streams.normals_times_scale(seed, BROWNIAN, scale, paths, first_path, antithetic, out=out)
        if compiled:
            raise InputError("compiled", "the compiled streams need numba (pip install numba)")
    for row, path in enumerate(range(first_path, first_path + int(paths))):
        source = path - (path % 2) if antithetic else path
        normals = path_generator(seed, BROWNIAN, source).standard_normal(steps.size)
        out[row] = (-normals if antithetic and path % 2 else normals) * scale
    return out


@dataclass(frozen=True)
class Inputs:
    """Exogenous inputs on the grid for a block of paths.

    ``dW`` is (paths, K); each ``v`` entry is (K, nv) when the signal is the
    same on every path, (paths, K, nv) when it is random (band-limited noise),
    and zeros for the worst case (the controller supplies it as a feedback).
    """

    dW: np.ndarray
    v: dict

    def at(self, name: str, k: int) -> np.ndarray:
        values = self.v[name]
        return values[:, k] if values.ndim == 3 else values[k]


def exogenous_inputs(scenario: Scenario, times: np.ndarray, paths: int = 1, *, seed: int | None = None,
                     first_path: int = 0, antithetic: bool = False, dW_out: np.ndarray | None = None) -> Inputs:
    """Brownian increments and disturbances for paths ``first_path …`` (the master draws the same).

    ``dW_out``: a (paths, K) buffer for the increments (see `brownian_increments`).
    """
    seed = scenario.seed if seed is None else seed
    dW = brownian_increments(seed, np.diff(times), paths, first_path=first_path, antithetic=antithetic, out=dW_out)
    starts = times[:-1]
    v = {}
    for name in SIGNALS:
        signal = scenario.disturbances[name]
        if signal.is_random:
            v[name] = signal.noise(starts, seed=seed, first_path=first_path, paths=paths)
        else:
            v[name] = signal.values(starts)
    return Inputs(dW, v)
