"""Random streams: one ``SeedSequence`` per run, one independent stream per (purpose, path).

Path k's numbers depend only on (seed, purpose, k): never on how many paths
are run, in what chunks, or in which process — the property the many-path
driver, the FMUs and the master all rely on.
"""

from __future__ import annotations

import numpy as np

BROWNIAN = 0
"""Stream purpose of the Brownian increments dW."""
DISTURBANCE = {"v1": 1, "v2": 2, "v3": 3}
"""Stream purposes of the band-limited noise disturbances."""


def path_generator(seed: int, purpose: int, path: int) -> np.random.Generator:
    """The generator of one purpose on one path: ``SeedSequence(seed, spawn_key=(purpose, path))``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(purpose), int(path)))))


def brownian_increments(seed: int, steps: np.ndarray, paths=1, *, first_path: int = 0,
                        antithetic: bool = False) -> np.ndarray:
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

    Returns
    -------
    (paths, K) ndarray
    """
    steps = np.asarray(steps, dtype=float)
    scale = np.sqrt(steps)
    out = np.empty((int(paths), steps.size))
    for row, path in enumerate(range(first_path, first_path + int(paths))):
        source = path - (path % 2) if antithetic else path
        normals = path_generator(seed, BROWNIAN, source).standard_normal(steps.size)
        out[row] = (-normals if antithetic and path % 2 else normals) * scale
    return out
