"""Exact first and second moments of the closed loop — both sides of (★) without Monte Carlo.

Two kinds, both read off the one closed-loop description
(:mod:`fmu_hinf.analysis.closed_loop`):

:func:`exact_moments`
    The continuous-time loop. Stages 2 and 3 are linear SDEs in ``z = x̃``;
    over one communication step, with the control (and a worst-case
    disturbance) held at ``z_k``::

        dz = (A z + F z_k + f) dt + (N z + G z_k + g) dW

    and the moments ``m = E z``, ``C = E[z z_k']``, ``S = E[z z']`` obey::

        m' = A m + F m_k + f,      C' = A C + F S_k + f m_k',
        S' = A S + S A' + F C' + C F' + f m' + m f' + E[(Nz + Gz_k + g)(…)'],

    integrated to 1e-11 per step. ``control="continuous"`` folds F, G into
    A, N (the feedback acts on z(t), the setting of Theorems 2 and 3);
    ``"hold"`` is the sampled-data loop the simulations run. In stage 1
    (u = 0) the reference is deterministic and only the plant's moments evolve.

:func:`scheme_moments`
    The discrete scheme itself (Milstein or Euler–Maruyama, exact reference
    step) — what a Monte Carlo run estimates, bias included. For
    ``z⁺ = M0 z + c0 + (M1 z + c1) ΔW + (M2 z + c2)(ΔW² − h)``, with
    E ΔW = E(ΔW² − h) = E ΔW(ΔW² − h) = 0, E ΔW² = h and E(ΔW² − h)² = 2h²,
    the mean and second moment propagate exactly, step by step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.integrate

from ..core.errors import InputError, NumericalError
from ..core.scenario import Scenario
from ..core.systems import error_map
from ..core.threads import single_threaded
from .closed_loop import ClosedLoop, closed_loop, step_maps
from .performance import QUANTITIES, require_finite, star_sides

CONTROLS = ("hold", "continuous")


@dataclass(frozen=True)
class Moments:
    """Moments on the grid and the (★) quantities.

    Attributes
    ----------
    t : (K+1,) ndarray
    mean : (K+1, 2n) ndarray
        ``E x̃`` at the grid points.
    second : (K+1, 2n, 2n) ndarray
        ``E[x̃ x̃']``.
    integrals : (5, 3) ndarray
        Per stage, the time integrals of the expectations of
        :data:`~fmu_hinf.analysis.performance.QUANTITIES` (``abs_e`` is NaN:
        E|e| is not a moment; stage 1 is NaN for the continuous-time loop,
        whose replayed reference is known only at the grid points).
    riemann : (5, 3) ndarray
        The left-point sums over the grid of the same: what a simulation
        accumulates (for :func:`scheme_moments`, equal to ``integrals``).
    terminal : dict
        ``E[x̃'Px̃]`` at ``"tN"`` (P2), ``"T1"`` (P3), ``"T1_stage2"`` (P2, the
        end of stage 2) and ``"Tf_stage3"`` (P3).
    z2 : (3,) ndarray
        ``∫E|x̃|²`` per stage (the ε-term of Itô's identity).
    effort : bool
        Whether the stage-3 design is effort-weighted.
    """

    t: np.ndarray
    mean: np.ndarray
    second: np.ndarray
    integrals: np.ndarray
    riemann: np.ndarray
    terminal: dict
    z2: np.ndarray
    effort: bool

    def integral(self, name: str, *, riemann: bool = False) -> np.ndarray:
        """(3,): one of :data:`~fmu_hinf.analysis.performance.QUANTITIES` per stage."""
        return (self.riemann if riemann else self.integrals)[QUANTITIES.index(name)]

    def star(self, rho: float, stage: int, *, riemann: bool = False) -> tuple[float, float]:
        """(LHS, RHS) of (★) on stage 2 or 3; ``riemann=True`` uses the left-point sums a simulation estimates."""
        start = self.terminal["tN"] if stage == 2 else self.terminal["T1"]
        lhs, rhs = star_sides(self.riemann if riemann else self.integrals, start, rho, stage, self.effort)
        return float(lhs), float(rhs)


def _step(A, F, N, G, f, g, m0, S0, h, weights):
    """Propagate (m, C, S) and the integrals ∫tr(W S) dt over one step; returns m, S, integrals."""
    size = m0.size

    def rhs(_, y):
        m = y[:size]
        C = y[size:size + size * size].reshape(size, size)
        S = y[size + size * size:size + 2 * size * size].reshape(size, size)
        dm = A @ m + F @ m0 + f
        dC = A @ C + F @ S0 + np.outer(f, m0)
        drift = A @ S + F @ C.T + np.outer(f, m)
        noise = (N @ S @ N.T + N @ C @ G.T + G @ C.T @ N.T + G @ S0 @ G.T + np.outer(N @ m, g) + np.outer(g, N @ m)
                 + np.outer(G @ m0, g) + np.outer(g, G @ m0) + np.outer(g, g))
        dS = drift + drift.T + noise
        return np.concatenate([dm, dC.ravel(), dS.ravel(), [np.sum(W * S) for W in weights]])

    y0 = np.concatenate([m0, S0.ravel(), S0.ravel(), np.zeros(len(weights))])
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow ends the integration, and is reported
        solution = scipy.integrate.solve_ivp(rhs, (0.0, h), y0, method="DOP853", rtol=1e-11, atol=1e-13)
    if not solution.success:  # its last column would be wherever the integrator gave up, not the step's end
        raise NumericalError(f"the moment equations could not be integrated over a step of {h:g} "
                             f"({solution.message}); the moments overflow or the loop is too stiff")
    y = solution.y[:, -1]
    S = y[size + size * size:size + 2 * size * size].reshape(size, size)
    return y[:size], (S + S.T) / 2, y[size + 2 * size * size:]


def _require_known_disturbances(loop: ClosedLoop) -> None:
    if loop.v is None:
        random = next(name for name, signal in loop.scenario.disturbances.items() if signal.is_random)
        raise InputError(f"disturbances.{random}", "exact moments need deterministic disturbances or the worst "
                                                   "case; use Monte Carlo for band-limited noise")


def _error_gram(n: int) -> np.ndarray:
    """C'C with C = [I, −I]: |e|² = x̃'C'Cx̃."""
    C = error_map(n)
    return C.T @ C


def _quantities(loop: ClosedLoop, k: int, S: np.ndarray, error_gram: np.ndarray) -> np.ndarray:
    """E of the five integrands at grid point k (held over step k) from the second moment there (E|e| is NaN)."""
    stage_loop, v = loop.loop(k), loop.v[k]
    disturbance = np.sum(stage_loop.disturbance_weight * S) if loop.worst_case else v @ v
    return np.array([np.nan, np.sum(error_gram * S), np.sum(stage_loop.error_weight * S),
                     np.sum(stage_loop.control_weight * S), disturbance])


def _terminal(loop: ClosedLoop, S_at) -> dict:
    """E[x̃'Px̃] at the stage boundaries, from the second moment at grid index j (``S_at(j)``)."""
    k2, k3 = int(np.argmax(loop.stage >= 2)), int(np.argmax(loop.stage == 3))
    P2, P3 = loop.stages[1].P, loop.stages[2].P
    last = loop.times.size - 1
    return {"tN": float(np.sum(P2 * S_at(k2))), "T1": float(np.sum(P3 * S_at(k3))),
            "T1_stage2": float(np.sum(P2 * S_at(k3))), "Tf_stage3": float(np.sum(P3 * S_at(last)))}


@single_threaded
def exact_moments(scenario: Scenario, design, *, model: str = "simulated", control: str = "hold",
                  disturbance: str = "scenario") -> Moments:
    """Mean and second moment of x̃ on the grid, and the (★) integrals, of the continuous-time loop.

    Parameters
    ----------
    scenario : Scenario
    design : Design
        The gains.
    model : {"simulated", "design"}
        ``"simulated"``: the reference follows the true Ar, as in a simulation;
        ``"design"``: it follows Âr, the model the certificates are about.
    control : {"hold", "continuous"}
        Zero-order hold of u (and of v*) over each step, or feedback on z(t).
    disturbance : {"scenario", "worst-case"}
        The scenario's signals, or the worst case v* (P2 in stage 2, P3 in stage 3).

    Returns
    -------
    Moments

    Raises
    ------
    InputError
        For random (band-limited noise) disturbances, whose moments would need
        the filter state; use Monte Carlo for those.

    Examples
    --------
    >>> from fmu_hinf import design_scenario, load_scenario
    >>> scenario = load_scenario("example1")
    >>> moments = exact_moments(scenario, design_scenario(scenario), model="design", control="continuous")
    >>> lhs, rhs = moments.star(scenario.rho, 2)
    >>> bool(0 < lhs <= rhs)
    True
    """
    if control not in CONTROLS:
        raise InputError("control", f"unknown control {control!r}; choose one of {', '.join(CONTROLS)}")
    loop = closed_loop(scenario, design, model=model, disturbance=disturbance)
    _require_known_disturbances(loop)
    n, times = loop.n, loop.times
    steps = np.diff(times)
    mean = np.zeros((times.size, 2 * n))
    second = np.zeros((times.size, 2 * n, 2 * n))
    integrals, riemann = np.zeros((len(QUANTITIES), 3)), np.zeros((len(QUANTITIES), 3))
    integrals[QUANTITIES.index("abs_e")] = riemann[QUANTITIES.index("abs_e")] = np.nan
    z2 = np.zeros(3)
    e2_weight = _error_gram(n)

    # stage 1: plant moments only, the reference is deterministic (and u = v* = 0)
    first = loop.stages[0]
    A, N = first.open_drift[:n, :n], first.open_diffusion[:n, :n]
    m_x, S_x = scenario.plant.x0.copy(), np.outer(scenario.plant.x0, scenario.plant.x0)
    zero = np.zeros((n, n))
    k = 0
    while k < steps.size and loop.stage[k] == 1:
        xr = loop.reference[k]
        mean[k] = np.r_[m_x, xr]
        second[k] = np.block([[S_x, np.outer(m_x, xr)], [np.outer(xr, m_x), np.outer(xr, xr)]])
        riemann[:, 0] += steps[k] * _quantities(loop, k, second[k], e2_weight)
        f, g = first.input_drift[:n] @ loop.v[k], first.input_diffusion[:n] @ loop.v[k]
        m_x, S_x, _ = _step(A, zero, N, zero, f, g, m_x, S_x, steps[k], [])
        k += 1
    integrals[:, 0] = np.nan
    xr = loop.reference[k]
    m = np.r_[m_x, xr]
    S = np.block([[S_x, np.outer(m_x, xr)], [np.outer(xr, m_x), np.outer(xr, xr)]])

    # stages 2 and 3: the full linear closed loop in z
    for k in range(k, steps.size):
        stage_loop, h, column = loop.loop(k), steps[k], loop.stage[k] - 1
        mean[k], second[k] = m, S
        held = h * _quantities(loop, k, S, e2_weight)
        riemann[:, column] += held
        A, F = stage_loop.open_drift, stage_loop.feedback_drift
        N, G = stage_loop.open_diffusion, stage_loop.feedback_diffusion
        f, g = stage_loop.input_drift @ loop.v[k], stage_loop.input_diffusion @ loop.v[k]
        if control == "continuous":
            A, N, F, G = A + F, N + G, np.zeros_like(F), np.zeros_like(G)
            weights = [stage_loop.error_weight, e2_weight, np.eye(2 * n), stage_loop.control_weight]
            weights += [stage_loop.disturbance_weight] if loop.worst_case else []
        else:
            weights = [stage_loop.error_weight, e2_weight, np.eye(2 * n)]
        m_next, S_next, accumulated = _step(A, F, N, G, f, g, m, S, h, weights)
        integrals[QUANTITIES.index("eQe"), column] += accumulated[0]
        integrals[QUANTITIES.index("e2"), column] += accumulated[1]
        z2[column] += accumulated[2]
        if control == "continuous":
            integrals[QUANTITIES.index("uRu"), column] += accumulated[3]
            integrals[QUANTITIES.index("v2"), column] += (accumulated[4] if loop.worst_case
                                                           else held[QUANTITIES.index("v2")])
        else:  # u and v* are held over the step, so their integrals are the held values times h
            integrals[QUANTITIES.index("uRu"), column] += held[QUANTITIES.index("uRu")]
            integrals[QUANTITIES.index("v2"), column] += held[QUANTITIES.index("v2")]
        m, S = m_next, S_next
    mean[-1], second[-1] = m, S
    require_finite("the exact second moment of x̃", times, second)
    return Moments(times, mean, second, integrals, riemann, _terminal(loop, lambda j: second[j]), z2, loop.effort)


@single_threaded
def scheme_moments(scenario: Scenario, design, *, scheme: str | None = None, disturbance: str = "scenario") -> Moments:
    """Exact mean and second moment of the discrete scheme the simulations run (bias included).

    Monte Carlo estimates exactly these numbers; their difference from
    :func:`exact_moments` (``control="hold"``) is the scheme's weak error.

    Parameters
    ----------
    scenario : Scenario
    design : Design
    scheme : {"milstein", "em"}, optional
        Default: the scenario's.
    disturbance : {"scenario", "worst-case"}

    Returns
    -------
    Moments
        ``integrals`` and ``riemann`` are both the left-point sums.

    Examples
    --------
    >>> from fmu_hinf import design_scenario, load_scenario
    >>> scenario = load_scenario("example1")
    >>> moments = scheme_moments(scenario, design_scenario(scenario))
    >>> float(moments.mean[0, 0]), moments.second.shape
    (3.0, (601, 2, 2))
    """
    loop = closed_loop(scenario, design, disturbance=disturbance)
    _require_known_disturbances(loop)
    maps = step_maps(loop, scheme)
    n, times = loop.n, loop.times
    mean = np.zeros((times.size, 2 * n))
    second = np.zeros((times.size, 2 * n, 2 * n))
    riemann = np.zeros((len(QUANTITIES), 3))
    riemann[QUANTITIES.index("abs_e")] = np.nan
    z2 = np.zeros(3)
    error_gram = _error_gram(n)
    m = np.r_[scenario.plant.x0, scenario.xr0]
    S = np.outer(m, m)
    for k, h in enumerate(maps.h):
        mean[k], second[k] = m, S
        column = loop.stage[k] - 1
        riemann[:, column] += h * _quantities(loop, k, S, error_gram)
        z2[column] += h * np.trace(S)
        M0, M1, M2 = maps.M0[maps.index[k]], maps.M1[maps.index[k]], maps.M2[maps.index[k]]
        c0, c1, c2 = maps.c0[k], maps.c1[k], maps.c2[k]
        second_of = lambda M, c: M @ S @ M.T + np.outer(M @ m, c) + np.outer(c, M @ m) + np.outer(c, c)  # noqa: E731
        S = second_of(M0, c0) + h * second_of(M1, c1) + 2 * h * h * second_of(M2, c2)
        S = (S + S.T) / 2
        m = M0 @ m + c0
    mean[-1], second[-1] = m, S
    require_finite("the scheme's second moment of x̃", times, second)
    return Moments(times, mean, second, riemann.copy(), riemann, _terminal(loop, lambda j: second[j]), z2,
                   loop.effort)
