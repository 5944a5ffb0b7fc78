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

    propagated exactly: within a stage the equations are linear with inputs held over the step, so one set
    of matrix exponentials per stage and step length (Van Loan) carries every step, to the rounding of a
    double (:class:`_Propagator`; the tests check it against solve_ivp on the same equations).
    ``control="continuous"`` folds F, G into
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
import scipy.linalg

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


class _Propagator:
    """The exact step of ``dz = (A z + F z_k + Bf v) dt + (N z + G z_k + Bg v) dW`` over one step length h.

    The mean ``μ(s) = M(s) [μ_k; v]`` comes from the matrix exponential of ``[[A, I], [0, 0]]`` (Van Loan).
    The covariance P of the fluctuation lives on the coordinates the noise reaches (``random``: x alone unless a
    worst-case disturbance feeds x back into the reference), where it obeys
    ``P' = 𝓛P + H(s)``, ``𝓛P = AP + PA' + NPN'``, with H linear in P_k and quadratic in the deterministic
    diffusion ``d(s) = Nμ(s) + Gμ_k + Bg v``. Hence ``P(h) = e^{𝓛h}P_k + ∫ e^{𝓛(h−s)}H(s) ds``: the exponentials
    (and their integrals, for the time integrals of the weights) from Van Loan, the smooth integral by
    Gauss–Legendre nodes whose error is far below the rounding of a double (the step is cut into panels of
    ``h·‖𝓛‖₁ ≤ 1/2``). Everything that does not depend on the step's data is computed once per stage and step
    length; a step is then a few matrix-vector products.
    """

    NODES = 12

    def __init__(self, A, F, N, G, Bf, Bg, h: float, weights, random: np.ndarray):
        d, nv = A.shape[0], Bf.shape[1]
        self.d, self.weights, self.random = d, weights, random
        R = random
        r = R.size
        AR, FR, NR, GR = (M[np.ix_(R, R)] for M in (A, F, N, G))
        L = _kron(AR, np.eye(r)) + _kron(np.eye(r), AR) + _kron(NR, NR)  # on row-major vec: _kron(A, B) X = A X B'

        panels = max(1, int(np.ceil(2 * h * max(np.abs(L).sum(axis=0).max(initial=0.0),
                                                np.abs(A).sum(axis=0).max(initial=0.0)))))
        unit_nodes, unit_weights = np.polynomial.legendre.leggauss(self.NODES)
        edges = np.linspace(0.0, h, panels + 1)
        nodes = np.concatenate([(a + b) / 2 + (b - a) / 2 * unit_nodes for a, b in zip(edges[:-1], edges[1:])])
        quadrature = np.concatenate([(b - a) / 2 * unit_weights for a, b in zip(edges[:-1], edges[1:])])

        # the mean: M(s) = [e^{As} + Φ(s) F, Φ(s) Bf], Φ(s) = ∫_0^s e^{Aσ} dσ
        def mean_map(t):
            E, Phi = _exponential_and_integral(A, t)
            return np.hstack([E + Phi @ F, Phi @ Bf])
        self.mean = mean_map(h)
        at_nodes = [mean_map(t) for t in nodes]
        # ∫ μ'Wμ ds = η' (∫ M'WM ds) η, for each weight
        self.mean_forms = np.array([sum(w * Ms.T @ W @ Ms for w, Ms in zip(quadrature, at_nodes))
                                    for W in weights]).reshape(len(weights), d + nv, d + nv)
        self.weights_R = np.array([W[np.ix_(R, R)].ravel() for W in weights]).reshape(len(weights), r * r)
        if r == 0:
            return
        # the covariance: the node-independent parts as matrices acting on vec P_k and on vec(d d') at the nodes
        E_h, Phi_h = _exponential_and_integral(L, h)
        transfer, transfer_integral = E_h.copy(), Phi_h.copy()
        forcing, forcing_integral, diffusion = [], [], []
        eye_d = np.hstack([G[R, :], Bg[R, :]])
        for t, w, Ms in zip(nodes, quadrature, at_nodes):
            E, Phi = _exponential_and_integral(L, h - t)
            Gamma = Ms[np.ix_(R, R)]  # (e^{As} + Φ(s)F) on the random block: Q(s) = Γ(s) P_k
            NGamma = NR @ Gamma
            H = _kron(FR, Gamma) + _kron(Gamma, FR) + _kron(NGamma, GR) + _kron(GR, NGamma) + _kron(GR, GR)
            transfer += w * E @ H
            transfer_integral += w * Phi @ H
            forcing.append(w * E)
            forcing_integral.append(w * Phi)
            diffusion.append(N[R, :] @ Ms + eye_d)  # d_R(s) = N_R· μ(s) + G_R· μ_k + Bg_R v = D(s) η
        self.block = (R[:, None] * d + R[None, :]).ravel()  # the random block's entries in P.ravel()
        self.propagate = np.hstack([transfer, np.hstack(forcing)])  # [vec P_k; vec d d' at the nodes] → vec P(h)
        self.integral_rows = self.weights_R @ np.hstack([transfer_integral, np.hstack(forcing_integral)])
        self.diffusion = np.concatenate(diffusion)  # (nodes · r, d + nv)

    def __call__(self, m, P, v):
        """(μ, P) at the step's end and the time integrals ∫tr(W S) ds of the weights over it."""
        eta = np.concatenate([m, v])
        integrals = self.mean_forms @ eta @ eta
        P_next = np.zeros(P.shape)
        r = self.random.size
        if r:
            d = (self.diffusion @ eta).reshape(-1, r)
            inputs = np.concatenate([P.ravel()[self.block], (d[:, :, None] * d[:, None, :]).ravel()])
            block = (self.propagate @ inputs).reshape(r, r)
            P_next.ravel()[self.block] = ((block + block.T) / 2).ravel()
            integrals = integrals + self.integral_rows @ inputs
        return self.mean @ eta, P_next, integrals


def _kron(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``np.kron`` of two square matrices, without its generality's overhead (it is called per quadrature node)."""
    return (A[:, None, :, None] * B[None, :, None, :]).reshape(A.shape[0] * B.shape[0], A.shape[1] * B.shape[1])


def _exponential_and_integral(A: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``e^{At}`` and ``∫_0^t e^{Aσ} dσ`` from one exponential of ``[[A, I], [0, 0]] t`` (Van Loan)."""
    d = A.shape[0]
    block = np.zeros((2 * d, 2 * d))
    block[:d, :d], block[:d, d:] = A * t, np.eye(d) * t
    E = scipy.linalg.expm(block)
    return E[:d, :d], E[:d, d:]


def _random_coordinates(n: int, *matrices) -> np.ndarray:
    """The coordinates the noise reaches: x and the rows the diffusion touches, closed under the drifts."""
    drift, diffusion = matrices[:2], matrices[2:]
    size = drift[0].shape[0]
    reached = np.zeros(size, bool)
    reached[:n] = True
    for M in diffusion:
        reached |= np.abs(M).sum(axis=1) > 0
    while True:
        grown = reached | (sum(np.abs(M[:, reached]).sum(axis=1) for M in drift) > 0)
        if (grown == reached).all():
            return np.flatnonzero(reached)
        reached = grown


class _OdeStep:
    """The same step by integrating the moment equations with solve_ivp (DOP853, rtol 1e-11): the reference
    the propagator is tested against, and the baseline of ``tools/bench_moments.py``."""

    def __init__(self, A, F, N, G, Bf, Bg, h: float, weights, random):
        self.A, self.F, self.N, self.G, self.Bf, self.Bg, self.h, self.weights = A, F, N, G, Bf, Bg, h, weights

    def __call__(self, m0, P0, v):
        A, F, N, G, h = self.A, self.F, self.N, self.G, self.h
        f, g, S0, size = self.Bf @ v, self.Bg @ v, P0 + np.outer(m0, m0), m0.size

        def rhs(_, y):
            m = y[:size]
            C = y[size:size + size * size].reshape(size, size)
            S = y[size + size * size:size + 2 * size * size].reshape(size, size)
            dm = A @ m + F @ m0 + f
            dC = A @ C + F @ S0 + np.outer(f, m0)
            drift = A @ S + F @ C.T + np.outer(f, m)
            noise = (N @ S @ N.T + N @ C @ G.T + G @ C.T @ N.T + G @ S0 @ G.T + np.outer(N @ m, g)
                     + np.outer(g, N @ m) + np.outer(G @ m0, g) + np.outer(g, G @ m0) + np.outer(g, g))
            dS = drift + drift.T + noise
            return np.concatenate([dm, dC.ravel(), dS.ravel(), [np.sum(W * S) for W in self.weights]])

        y0 = np.concatenate([m0, S0.ravel(), S0.ravel(), np.zeros(len(self.weights))])
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow ends the integration, and is reported
            solution = scipy.integrate.solve_ivp(rhs, (0.0, h), y0, method="DOP853", rtol=1e-11, atol=1e-13)
        if not solution.success:  # its last column would be wherever the integrator gave up, not the step's end
            raise NumericalError(f"the moment equations could not be integrated over a step of {h:g} "
                                 f"({solution.message}); the moments overflow or the loop is too stiff")
        y = solution.y[:, -1]
        m = y[:size]
        S = y[size + size * size:size + 2 * size * size].reshape(size, size)
        return m, (S + S.T) / 2 - np.outer(m, m), y[size + 2 * size * size:]


def _require_known_disturbances(loop: ClosedLoop) -> None:
    if loop.v is None:
        random = next(name for name, signal in loop.scenario.disturbances.items() if signal.is_random)
        raise InputError(f"disturbances.{random}", "exact moments need deterministic disturbances or the worst "
                                                   "case; use Monte Carlo for band-limited noise")


def _error_gram(n: int) -> np.ndarray:
    """C'C with C = [I, −I]: |e|² = x̃'C'Cx̃."""
    C = error_map(n)
    return C.T @ C


def _riemann_sums(loop: ClosedLoop, second: np.ndarray) -> np.ndarray:
    """(5, 3): per stage, the left-point sums over the grid of the five integrands' expectations, from the second
    moments at the grid points (E|e| is NaN: it is not a moment)."""
    steps, error_gram = np.diff(loop.times), _error_gram(loop.n)
    sums = np.zeros((len(QUANTITIES), 3))
    sums[QUANTITIES.index("abs_e")] = np.nan
    form = lambda W, S: np.einsum("ij,kij->k", W, S)  # noqa: E731 - E x̃'Wx̃ at each point
    for stage_loop in loop.stages:
        mask = loop.stage == stage_loop.stage
        S, h, column = second[:-1][mask], steps[mask], stage_loop.stage - 1
        disturbance = (form(stage_loop.disturbance_weight, S) if loop.worst_case
                       else np.einsum("ki,ki->k", loop.v[mask], loop.v[mask]))
        for name, values in (("e2", form(error_gram, S)), ("eQe", form(stage_loop.error_weight, S)),
                             ("uRu", form(stage_loop.control_weight, S)), ("v2", disturbance)):
            sums[QUANTITIES.index(name), column] = h @ values
    return sums


def _terminal(loop: ClosedLoop, S_at) -> dict:
    """E[x̃'Px̃] at the stage boundaries, from the second moment at grid index j (``S_at(j)``)."""
    k2, k3 = int(np.argmax(loop.stage >= 2)), int(np.argmax(loop.stage == 3))
    P2, P3 = loop.stages[1].P, loop.stages[2].P
    last = loop.times.size - 1
    return {"tN": float(np.sum(P2 * S_at(k2))), "T1": float(np.sum(P3 * S_at(k3))),
            "T1_stage2": float(np.sum(P2 * S_at(k3))), "Tf_stage3": float(np.sum(P3 * S_at(last)))}


@single_threaded
def exact_moments(scenario: Scenario, design, *, model: str = "simulated", control: str = "hold",
                  disturbance: str = "scenario", gains=None) -> Moments:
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
    gains : sequence of three (nu, 2n) array_like, optional
        Another law on the same stage windows (see :func:`~fmu_hinf.analysis.closed_loop.closed_loop`).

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
    return _continuous_moments(scenario, design, model, control, disturbance, _Propagator, gains)


@single_threaded
def _exact_moments_by_ode(scenario: Scenario, design, *, model: str = "simulated", control: str = "hold",
                          disturbance: str = "scenario", gains=None) -> Moments:
    """:func:`exact_moments` by integrating the moment equations (the reference of the tests and benchmarks)."""
    return _continuous_moments(scenario, design, model, control, disturbance, _OdeStep, gains)


def _continuous_moments(scenario: Scenario, design, model: str, control: str, disturbance: str, step,
                        gains=None) -> Moments:
    """The continuous-time moments, step by step with ``step`` (:class:`_Propagator`, or :class:`_OdeStep`)."""
    if control not in CONTROLS:
        raise InputError("control", f"unknown control {control!r}; choose one of {', '.join(CONTROLS)}")
    loop = closed_loop(scenario, design, model=model, disturbance=disturbance, gains=gains)
    _require_known_disturbances(loop)
    n, times = loop.n, loop.times
    steps = np.diff(times)
    mean = np.zeros((times.size, 2 * n))
    second = np.zeros((times.size, 2 * n, 2 * n))
    continuous = control == "continuous"
    # per stage, the time integrals of the step's weights: e'Qe, |e|², |x̃|² (and u'Ru, |v*|² when continuous)
    accumulated = np.zeros((3, 5))
    steppers = {}

    def stage_step(stage_loop):
        A, F = stage_loop.open_drift, stage_loop.feedback_drift
        N, G = stage_loop.open_diffusion, stage_loop.feedback_diffusion
        weights = [stage_loop.error_weight, _error_gram(n), np.eye(2 * n)]
        if continuous:
            A, N, F, G = A + F, N + G, np.zeros_like(F), np.zeros_like(G)
            weights += [stage_loop.control_weight] + ([stage_loop.disturbance_weight] if loop.worst_case else [])
        random = _random_coordinates(n, A, F, N, G, stage_loop.input_diffusion)
        return lambda h: step(A, F, N, G, stage_loop.input_drift, stage_loop.input_diffusion, h, weights, random)

    def first_step(stage_loop):
        # stage 1: the plant alone, the reference being deterministic (v* = 0). A law that acts in stage 1 (an
        # oracle's) feeds back x and the known reference, which joins v as an input held over the step
        plant_rows = stage_loop.control_input[:n]
        A, F = stage_loop.open_drift[:n, :n], plant_rows @ stage_loop.gain[:, :n]
        if continuous:
            A, F = A + F, np.zeros_like(F)
        inputs = np.hstack([stage_loop.input_drift[:n], plant_rows @ stage_loop.gain[:, n:]])
        noise = np.hstack([stage_loop.input_diffusion[:n], np.zeros((n, n))])
        return lambda h: step(A, F, stage_loop.open_diffusion[:n, :n], np.zeros((n, n)), inputs, noise, h, [],
                              np.arange(n))

    lengths = np.round(steps, 14).tolist()

    def advance(k, m, P):
        # one propagator per stage and step length (to the grid's rounding): all that does not depend on the data
        stage_loop = loop.loop(k)
        key = (stage_loop.stage, lengths[k])
        if key not in steppers:
            steppers[key] = (first_step if stage_loop.stage == 1 else stage_step)(stage_loop)(steps[k])
        return steppers[key](m, P, np.r_[loop.v[k], loop.reference[k]] if stage_loop.stage == 1 else loop.v[k])

    m, P, k = scenario.plant.x0.copy(), np.zeros((n, n)), 0
    while k < steps.size and loop.stage[k] == 1:
        xr = loop.reference[k]
        mean[k] = np.r_[m, xr]
        second[k] = np.outer(mean[k], mean[k])
        second[k, :n, :n] += P
        m, P, _ = advance(k, m, P)
        k += 1
    m = np.r_[m, loop.reference[k]]
    P = np.pad(P, ((0, n), (0, n)))
    for k in range(k, steps.size):
        mean[k], second[k] = m, P + np.outer(m, m)
        m, P, integrated = advance(k, m, P)
        accumulated[loop.stage[k] - 1, :integrated.size] += integrated
    mean[-1], second[-1] = m, P + np.outer(m, m)
    require_finite("the exact second moment of x̃", times, second)

    riemann = _riemann_sums(loop, second)
    # u and v* held over each step: their integrals are the left-point sums (so are those of a known v)
    integrals = riemann.copy()
    integrals[:, 0] = np.nan  # the replayed reference is known only at the grid points
    for name, row in (("eQe", 0), ("e2", 1)) + ((("uRu", 3),) if continuous else ()):
        integrals[QUANTITIES.index(name), 1:] = accumulated[1:, row]
    if continuous and loop.worst_case:
        integrals[QUANTITIES.index("v2"), 1:] = accumulated[1:, 4]
    z2 = accumulated[:, 2].copy()
    return Moments(times, mean, second, integrals, riemann, _terminal(loop, lambda j: second[j]), z2, loop.effort)


@single_threaded
def scheme_moments(scenario: Scenario, design, *, scheme: str | None = None, disturbance: str = "scenario",
                   gains=None) -> Moments:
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
    gains : sequence of three (nu, 2n) array_like, optional
        Another law on the same stage windows (see :func:`~fmu_hinf.analysis.closed_loop.closed_loop`).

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
    loop = closed_loop(scenario, design, disturbance=disturbance, gains=gains)
    _require_known_disturbances(loop)
    maps = step_maps(loop, scheme)
    n, times = loop.n, loop.times
    mean = np.zeros((times.size, 2 * n))
    second = np.zeros((times.size, 2 * n, 2 * n))
    m = np.r_[scenario.plant.x0, scenario.xr0]
    S = np.outer(m, m)
    for k, h in enumerate(maps.h):
        mean[k], second[k] = m, S
        M0, M1, M2 = maps.M0[maps.index[k]], maps.M1[maps.index[k]], maps.M2[maps.index[k]]
        c0, c1, c2 = maps.c0[k], maps.c1[k], maps.c2[k]
        second_of = lambda M, c: M @ S @ M.T + np.outer(M @ m, c) + np.outer(c, M @ m) + np.outer(c, c)  # noqa: E731
        S = second_of(M0, c0) + h * second_of(M1, c1) + 2 * h * h * second_of(M2, c2)
        S = (S + S.T) / 2
        m = M0 @ m + c0
    mean[-1], second[-1] = m, S
    require_finite("the scheme's second moment of x̃", times, second)
    riemann = _riemann_sums(loop, second)
    traces = np.trace(second[:-1], axis1=1, axis2=2) * maps.h
    z2 = np.array([traces[loop.stage == stage].sum() for stage in (1, 2, 3)])
    return Moments(times, mean, second, riemann.copy(), riemann, _terminal(loop, lambda j: second[j]), z2,
                   loop.effort)
