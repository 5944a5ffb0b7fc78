"""One trajectory type for every executor: the numpy engine's paths and the master's co-simulation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .performance import QUANTITIES, rms, stage_durations, stage_integrals


@dataclass
class Trajectory:
    """Paths of the closed loop on the communication grid.

    Attributes
    ----------
    t : (K+1,) ndarray
        The grid points.
    x, xr : (paths, K+1, n) ndarray
        Plant and reference state at each grid point.
    u : (paths, K, nu) ndarray
        Control held over each step.
    v : (paths, K, nv) ndarray
        ``[v1; v2; v3]`` held over each step.
    dW : (paths, K) ndarray
        Brownian increment over each step.
    stage : (K,) ndarray of int
        Stage of each step.
    design : Design or None
        The controller's tN design, when the executor knows it.
    adaptation : Adaptation or None
        An adapting controller's per-path record (gains, counts, events), when the executor ran one.
    """

    t: np.ndarray
    x: np.ndarray
    xr: np.ndarray
    u: np.ndarray
    v: np.ndarray
    dW: np.ndarray
    stage: np.ndarray
    design: object = None
    adaptation: object = None

    @classmethod
    def empty(cls, times: np.ndarray, paths: int, n: int, nu: int, nv: int) -> "Trajectory":
        """NaN-filled arrays for ``paths`` paths on the grid ``times`` (stages 0 until recorded)."""
        steps = times.size - 1
        return cls(times.copy(), np.full((paths, steps + 1, n), np.nan), np.full((paths, steps + 1, n), np.nan),
                   np.full((paths, steps, nu), np.nan), np.full((paths, steps, nv), np.nan),
                   np.full((paths, steps), np.nan), np.zeros(steps, dtype=int))

    @property
    def paths(self) -> int:
        return self.x.shape[0]

    @property
    def e(self) -> np.ndarray:
        """Tracking error x − xr at each grid point."""
        return self.x - self.xr

    def stage_integrals(self, Q, R) -> np.ndarray:
        """(5, paths, 3): the integrals of :data:`~fmu_hinf.analysis.performance.QUANTITIES` per stage."""
        return stage_integrals(self.t, self.x, self.xr, self.u, self.v, self.stage, Q, R)

    def stage_rms_e(self) -> np.ndarray:
        """RMS |e| on each stage of each path, left-point rule: (paths, 3); NaN for a stage with no step."""
        identity = np.eye(self.x.shape[-1])
        e2 = self.stage_integrals(identity, np.eye(self.u.shape[-1]))[QUANTITIES.index("e2")]
        return rms(e2, stage_durations(self.t, self.stage))
