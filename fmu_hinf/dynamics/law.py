"""What each stage of the hybrid law multiplies by its gain, written once for one gain and for one gain
per path (SPEC §6): ``[x; xr]`` in stage 2 (u = K2 [x; xr]), ``x − xr`` in stage 3 (u = K3 (x − xr))."""

from __future__ import annotations

import numpy as np


def stage_input(stage: int, x, xr) -> np.ndarray:
    """The vector the stage's gain multiplies (stage 2 or 3); ``xr`` is broadcast to ``x``'s shape.

    Examples
    --------
    >>> stage_input(2, np.array([1.0]), np.array([3.0])).tolist(), stage_input(3, np.array([1.0]), 3.0).tolist()
    ([1.0, 3.0], [-2.0])
    """
    if stage == 2:
        return np.concatenate([x, np.broadcast_to(xr, np.shape(x))], axis=-1)
    return x - xr


def batch_control(stage: int, K2: np.ndarray, K3: np.ndarray, x: np.ndarray, xr: np.ndarray) -> np.ndarray:
    """The stage's law with one pair of gains per path: K2 (P, nu, 2n), K3 (P, nu, n), x and xr (P, n)."""
    return np.einsum("pij,pj->pi", K2 if stage == 2 else K3, stage_input(stage, x, xr))
