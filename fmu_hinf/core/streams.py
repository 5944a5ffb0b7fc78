"""Random streams: one ``SeedSequence`` per run, one independent stream per (purpose, path).

Path k's numbers depend only on (seed, purpose, k): never on how many paths
are run, in what chunks, or in which process — the property the many-path
driver, the FMUs and the master all rely on.

Examples
--------
>>> a = path_generator(7, BROWNIAN, 3).standard_normal(2)
>>> bool((a == path_generator(7, BROWNIAN, 3).standard_normal(2)).all())
True
"""

from __future__ import annotations

import numpy as np

BROWNIAN = 0
"""Stream purpose of the Brownian increments dW."""
DISTURBANCE = {"v1": 1, "v2": 2, "v3": 3}
"""Stream purposes of the band-limited noise disturbances."""


def plain_generator(seed: int) -> np.random.Generator:
    """The generator of a bare seed, ``PCG64(seed)``: ``SeedSequence(seed)`` with no spawn key (what simulates
    the change detector's threshold, :func:`fmu_hinf.core.adaptation.detection_threshold`)."""
    return np.random.Generator(np.random.PCG64(int(seed)))


def path_generator(seed: int, purpose: int, path: int) -> np.random.Generator:
    """The generator of one purpose on one path: ``SeedSequence(seed, spawn_key=(purpose, path))``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(purpose), int(path)))))
