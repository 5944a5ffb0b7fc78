"""What the benchmarks share: a median timer and random stable systems of any size."""

from __future__ import annotations

import statistics
import time

import numpy as np

from fmu_hinf.core.systems import Plant


def timed(function, repeat: int = 3):
    """(median wall seconds of ``repeat`` calls, the last result)."""
    times, result = [], None
    for _ in range(repeat):
        started = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - started)
    return statistics.median(times), result


def stable_matrix(rng: np.random.Generator, size: int) -> np.ndarray:
    """A random matrix shifted so that its eigenvalues lie left of −0.5."""
    A = rng.standard_normal((size, size)) / np.sqrt(size)
    return A - (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(size)


def random_plant(rng: np.random.Generator, n: int, *, diffusion: float = 0.1, random_x0: bool = False) -> Plant:
    """A random stable plant of n states and n/2 controls, its multiplicative noise of size ``diffusion``."""
    nu = max(1, n // 2)
    return Plant(A=stable_matrix(rng, n), B=rng.standard_normal((n, nu)), B1=rng.standard_normal((n, 1)),
                 A1=diffusion * rng.standard_normal((n, n)), B2=0.1 * rng.standard_normal((n, 1)),
                 x0=rng.standard_normal(n) if random_x0 else np.ones(n))
