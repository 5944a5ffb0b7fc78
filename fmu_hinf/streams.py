"""Random streams: one ``SeedSequence`` per run, one independent stream per (purpose, path).

Path k's numbers depend only on (seed, purpose, k): never on how many paths
are run, in what chunks, or in which process — the property the many-path
driver, the FMUs and the master all rely on.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

BROWNIAN = 0
"""Stream purpose of the Brownian increments dW."""
DISTURBANCE = {"v1": 1, "v2": 2, "v3": 3}
"""Stream purposes of the band-limited noise disturbances."""


def path_generator(seed: int, purpose: int, path: int) -> np.random.Generator:
    """The generator of one purpose on one path: ``SeedSequence(seed, spawn_key=(purpose, path))``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(purpose), int(path)))))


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
        Draw with :mod:`fmu_hinf.compiled_streams` (the same numbers); default:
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
