"""Random stable plants of realistic size, as scenarios: what the native design at tN is tested and measured on.

The plant has n states and 2 inputs, a little multiplicative noise (A1 ~ 0.02/√n), one disturbance of each
kind; the reference is a random stable Ar observed at 2n + 1 equally spaced times with noise 1e-3 on each
step. Example 1 gives everything else (weights I, estimator, margin). ``tools/bench_native_design.py`` times
the design on these; ``test_native_numerics`` checks the native design against the Python one on them.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from conftest import random_stable
from fmu_hinf.app.scenario_files import load_scenario, scenario_from_dict, scenario_to_dict
from fmu_hinf.core.estimation import estimate

STEP = 0.05
"""Sampling step of the observed reference (s)."""


def large_plant_scenario(n: int, seed: int = 0, *, rho: float = 300.0, theorem3: str = "min-norm"):
    """The scenario of the first seed ≥ ``seed`` whose estimate Âr is Hurwitz (with 2n + 1 noisy samples the
    difference estimator's Âr sometimes is not, and the design rightly refuses it), and that seed."""
    while True:
        scenario = _scenario(n, seed, rho, theorem3)
        Ar_hat = estimate(scenario.times, scenario.Xr, scenario.design.estimator).Ar_hat
        if np.linalg.eigvals(Ar_hat).real.max() < 0:
            return scenario, seed
        seed += 1


def _scenario(n: int, seed: int, rho: float, theorem3: str):
    rng = np.random.default_rng(seed)
    data = scenario_to_dict(load_scenario("example1"))
    times = np.arange(2 * n + 1) * STEP
    A, Ar = random_stable(n, rng) / np.sqrt(n), random_stable(n, rng) / np.sqrt(n)
    transition = scipy.linalg.expm(Ar * STEP)
    columns = [rng.standard_normal(n)]
    for _ in times[1:]:
        columns.append(transition @ columns[-1] + 1e-3 * rng.standard_normal(n))
    data["observation"].update(times=times.tolist(), Xr=np.column_stack(columns).tolist())
    data["plant"].update(A=A.tolist(), B=rng.standard_normal((n, 2)).tolist(), B1=rng.standard_normal((n, 1)).tolist(),
                         A1=(0.02 * rng.standard_normal((n, n)) / np.sqrt(n)).tolist(),
                         B2=rng.standard_normal((n, 1)).tolist(), x0=np.ones(n).tolist())
    data["reference"].update(B3=np.ones((n, 1)).tolist(), Ar=Ar.tolist())
    data["weights"].update(Q=np.eye(n).tolist(), R=np.eye(2).tolist())
    data["stages"].update(T1=times[-1] + 1.0, Tf=times[-1] + 2.0)
    data["paper"] = {}
    data["design"]["theorem3"] = theorem3
    data["rho"] = rho
    return scenario_from_dict(data)
