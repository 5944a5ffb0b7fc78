"""|e| over time across the paths of a Monte Carlo run: its mean and quantiles at every grid point.

Quantiles need, at each time, every path's value; a run of a million paths cannot keep them. So the band is
read off a fixed subset — the run's first :data:`BAND_PATHS` paths, which draw exactly the numbers they draw in
the run (path k's streams are the same in every executor) — simulated again by the numpy engine with the
run's gains and kept as |e| alone: memory is ``BAND_PATHS × (K + 1)`` numbers whatever the number of paths.
Beside it, the RMS of |e| over *all* the paths comes from the run's streamed second moments, when it kept them.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.scenario import Scenario
from ..core.systems import error_map
from ..core.validation import as_count
from ..dynamics.controller import Gains
from .engine import simulate

BAND_PATHS = 1000
"""How many paths (the first of the run) the band's quantiles are read from."""

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
"""The quantiles of |e| across the paths that the band gives at each grid point."""

CHUNK = 100
"""Paths simulated at once for the band (each is kept whole while it is simulated)."""


def error_band(scenario: Scenario, paths: int, *, seed: int | None = None, scheme: str | None = None,
               antithetic: bool = False, design=None, mc=None) -> dict:
    """Mean and :data:`QUANTILES` of |e(t)| over the first ``min(paths, BAND_PATHS)`` paths of a run.

    Parameters
    ----------
    scenario : Scenario
    paths : int
        The run's number of paths.
    seed, scheme, antithetic
        The run's.
    design : Design, optional
        The run's design (an adapting controller designs on every path itself).
    mc : MonteCarlo, optional
        The run, for the RMS of |e| over all its paths (when it kept the second moments).

    Returns
    -------
    dict
        ``t``, ``mean``, ``quantiles`` ({q: values}), ``paths`` (how many the band is read from), and ``rms_all``
        (the RMS over all the run's paths, or None).

    Examples
    --------
    >>> from fmu_hinf import load_scenario
    >>> band = error_band(load_scenario("example1"), 50)
    >>> band["paths"], len(band["quantiles"]), bool((band["quantiles"][0.05] <= band["quantiles"][0.95]).all())
    (50, 5, True)
    """
    if not isinstance(scenario, Scenario):
        raise InputError("scenario", f"expected a Scenario, got {type(scenario).__name__}")
    kept = min(as_count("paths", paths), BAND_PATHS)
    gains = None
    if design is not None and not scenario.adaptation.enabled:
        gains = Gains(design.K2, design.K3, design.P2, design.P3)
    magnitude = []
    for first in range(0, kept, CHUNK):
        block = min(CHUNK, kept - first)
        run = simulate(scenario, block, seed=seed, scheme=scheme, first_path=first, antithetic=antithetic, gains=gains)
        magnitude.append(np.linalg.norm(run.e, axis=-1))
        t = run.t
    magnitude = np.concatenate(magnitude)
    rms_all = None
    if mc is not None and mc.second is not None:
        C = error_map(scenario.n)
        rms_all = np.sqrt(np.maximum(np.einsum("ij,kjl,il->k", C, mc.second, C), 0.0))
    return {"t": t, "paths": kept, "mean": magnitude.mean(axis=0),
            "quantiles": dict(zip(QUANTILES, np.quantile(magnitude, QUANTILES, axis=0))), "rms_all": rms_all}
