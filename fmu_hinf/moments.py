"""Exact first and second moments of the closed loop — both sides of (★) without Monte Carlo.

Stages 2 and 3 are linear SDEs in ``z = x̃``. Over one communication step,
with the control (and a worst-case disturbance) held at ``z_k``::

    dz = (A z + F z_k + f) dt + (N z + G z_k + g) dW

and the moments ``m = E z``, ``C = E[z z_k']``, ``S = E[z z']`` obey

    m' = A m + F m_k + f,      C' = A C + F S_k + f m_k',
    S' = A S + S A' + F C' + C F' + f m' + m f' + E[(Nz + Gz_k + g)(…)'],

integrated to 1e-11 per step. ``control="continuous"`` folds F, G into A, N
(the feedback acts on z(t), the setting of Theorems 2 and 3); ``"hold"``
reproduces the sampled-data loop the engine and the FMUs simulate. In stage 1
(u = 0) the reference is deterministic and only the plant's moments evolve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.integrate

from .control import stage_at
from .design import Design, design_scenario
from .disturbances import SIGNALS
from .engine import communication_grid
from .errors import InputError
from .scenario import Scenario, load_scenario
from .sde import ReferenceModel, replay
from .systems import disturbance_blocks


@dataclass(frozen=True)
class Moments:
    """Exact moments on the grid and the (★) quantities.

    Attributes
    ----------
    t : (K+1,)
    mean : (K+1, 2n)
        ``E x̃`` at the grid points.
    second : (K+1, 2n, 2n)
        ``E[x̃ x̃']``.
    integrals : dict
        Per stage (index 0, 1, 2): ``"eQe"``, ``"uRu"``, ``"v2"`` — exact time
        integrals of the expectations; ``"riemann_eQe"`` … the left-point sums
        a simulation accumulates.
    zPz_tN, zPz_T1 : float
        ``E[x̃(tN)'P2 x̃(tN)]`` and ``E[x̃(T1)'P3 x̃(T1)]``.
    zPz_T1_stage2, zPz_Tf_stage3 : float
        ``E[x̃'P x̃]`` at the end of each stage (the terminal terms).
    margin_integrals : tuple
        ``∫E|x̃|²`` over stages 2 and 3 (for the ε-term of the identity).
    effort : bool
        Whether the stage-3 design is effort-weighted.
    """

    t: np.ndarray
    mean: np.ndarray
    second: np.ndarray
    integrals: dict
    zPz_tN: float
    zPz_T1: float
    zPz_T1_stage2: float
    zPz_Tf_stage3: float
    margin_integrals: tuple
    effort: bool

    def star(self, rho: float, stage: int, *, riemann: bool = False) -> tuple[float, float]:
        """(LHS, RHS) of (★) on stage 2 or 3.

        ``riemann=True`` uses the left-point sums over the grid, the quantity a
        simulation estimates; otherwise the exact time integrals. The stage-3
        left side includes u'Ru for an effort-weighted design (the performance
        its P3 certifies, which bounds the plain e'Qe).
        """
        column = stage - 1
        prefix = "riemann_" if riemann else ""
        lhs = self.integrals[prefix + "eQe"][column]
        if stage == 2 or self.effort:
            lhs = lhs + self.integrals[prefix + "uRu"][column]
        start = self.zPz_tN if stage == 2 else self.zPz_T1
        return float(lhs), float(start + rho ** 2 * self.integrals[prefix + "v2"][column])

    def mean_square_error(self, n: int) -> np.ndarray:
        """``E|e(t)|²`` at the grid points."""
        S = self.second
        return (np.trace(S[:, :n, :n], axis1=1, axis2=2) + np.trace(S[:, n:, n:], axis1=1, axis2=2)
                - 2 * np.trace(S[:, :n, n:], axis1=1, axis2=2))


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
    solution = scipy.integrate.solve_ivp(rhs, (0.0, h), y0, method="DOP853", rtol=1e-11, atol=1e-13)
    y = solution.y[:, -1]
    S = y[size + size * size:size + 2 * size * size].reshape(size, size)
    return y[:size], (S + S.T) / 2, y[size + 2 * size * size:]


def exact_moments(scenario, design: Design | None = None, *, model: str = "simulated", control: str = "hold",
                  disturbance: str = "scenario") -> Moments:
    """Mean and second moment of x̃ on the grid, and the (★) integrals, without Monte Carlo.

    Parameters
    ----------
    scenario : Scenario, name or path
    design : Design, optional
        The gains (default: the scenario's design).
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
    """
    scenario: Scenario = load_scenario(scenario)
    design = design or design_scenario(scenario)
    worst = disturbance == "worst-case" or scenario.worst_case
    for name in SIGNALS:
        if scenario.disturbances[name].is_random and not worst:
            raise InputError(f"disturbances.{name}", "exact moments need deterministic disturbances or the worst "
                                                     "case; use Monte Carlo for band-limited noise")
    if model not in ("simulated", "design") or control not in ("hold", "continuous"):
        raise InputError("moments", "model must be 'simulated' or 'design', control 'hold' or 'continuous'")
    plant, n = scenario.plant, scenario.n
    times = communication_grid(scenario)
    steps = np.diff(times)
    starts = times[:-1]
    v_values = np.concatenate([scenario.disturbances[name].values(starts) for name in SIGNALS], axis=1)
    A1t, B1t, B2t = disturbance_blocks(plant, scenario.B3)
    Ar = scenario.Ar_true if model == "simulated" else design.estimate.Ar_hat
    A_z = np.block([[plant.A, np.zeros((n, n))], [np.zeros((n, n)), Ar]])
    B_z = np.vstack([plant.B, np.zeros((n, plant.nu))])
    C = np.hstack([np.eye(n), -np.eye(n)])
    Q_z = C.T @ scenario.Q @ C
    effort = design.stage3.objective == "effort"
    gains = {2: design.K2, 3: design.K3 @ C}
    L = {2: design.worst_case_gain(2), 3: design.worst_case_gain(3)}
    P = {2: design.P2, 3: design.P3}
    tN, T1 = scenario.tN, scenario.T1

    # stage 1: plant moments only, the reference is deterministic
    reference = ReferenceModel(scenario.Ar_true, scenario.B3)
    xr = scenario.xr0.copy()
    m_x, S_x = plant.x0.copy(), np.outer(plant.x0, plant.x0)
    mean = np.zeros((times.size, 2 * n))
    second = np.zeros((times.size, 2 * n, 2 * n))
    integrals = {key: np.zeros(3) for key in ("eQe", "uRu", "v2", "riemann_eQe", "riemann_uRu", "riemann_v2", "z2")}
    zero_n = np.zeros((n, n))
    nv1, nv2, _ = plant.nv1, plant.nv2, scenario.B3.shape[1]
    k = 0
    while k < steps.size and stage_at(starts[k], tN, T1) == 1:
        mean[k] = np.r_[m_x, xr]
        second[k] = np.block([[S_x, np.outer(m_x, xr)], [np.outer(xr, m_x), np.outer(xr, xr)]])
        h, v = steps[k], v_values[k]
        e2 = np.trace(scenario.Q @ S_x) - 2 * xr @ scenario.Q @ m_x + xr @ scenario.Q @ xr
        integrals["riemann_eQe"][0] += e2 * h
        integrals["riemann_v2"][0] += 0.0 if worst else v @ v * h
        m_x, S_x, _ = _step(plant.A, zero_n, plant.A1, zero_n, plant.B1 @ v[:nv1], plant.B2 @ v[nv1:nv1 + nv2],
                            m_x, S_x, h, [])
        if scenario.replay and times[k + 1] <= tN:
            xr = replay(scenario.times, scenario.Xr, times[k + 1])
        else:
            xr = reference.step(xr, v[nv1 + nv2:], h)
        k += 1
    m = np.r_[m_x, xr]
    S = np.block([[S_x, np.outer(m_x, xr)], [np.outer(xr, m_x), np.outer(xr, xr)]])

    # stages 2 and 3: the full linear closed loop in z
    terminal = {}
    for k in range(k, steps.size):
        stage = stage_at(starts[k], tN, T1)
        mean[k], second[k] = m, S
        if stage == 2 and "tN" not in terminal:
            terminal["tN"] = float(np.sum(P[2] * S))
        if stage == 3 and "T1" not in terminal:
            terminal["T1"], terminal["T1_stage2"] = float(np.sum(P[3] * S)), float(np.sum(P[2] * S))
        h, K = steps[k], gains[stage]
        A, F, N, G = A_z.copy(), B_z @ K, A1t.copy(), np.zeros_like(A1t)
        if worst:
            F, G, f, g = F + B1t @ L[stage], B2t @ L[stage], np.zeros(2 * n), np.zeros(2 * n)
            v_weight = L[stage].T @ L[stage]
        else:
            f, g, v_weight = B1t @ v_values[k], B2t @ v_values[k], None
        u_weight = K.T @ scenario.R @ K
        if control == "continuous":
            A, N, F, G = A + F, N + G, np.zeros_like(F), np.zeros_like(G)
            weights = [Q_z, u_weight, np.eye(2 * n)] + ([v_weight] if worst else [])
        else:
            weights = [Q_z, np.eye(2 * n)]
        column = stage - 1
        integrals["riemann_eQe"][column] += np.sum(Q_z * S) * h
        integrals["riemann_uRu"][column] += np.sum(u_weight * S) * h
        integrals["riemann_v2"][column] += (np.sum(v_weight * S) if worst else v_values[k] @ v_values[k]) * h
        m_next, S_next, accumulated = _step(A, F, N, G, f, g, m, S, h, weights)
        integrals["eQe"][column] += accumulated[0]
        if control == "continuous":
            u_integral, integrals["z2"][column] = accumulated[1], integrals["z2"][column] + accumulated[2]
            v_integral = accumulated[3] if worst else v_values[k] @ v_values[k] * h
        else:
            integrals["z2"][column] += accumulated[1]
            u_integral = np.sum(u_weight * S) * h
            v_integral = (np.sum(v_weight * S) if worst else v_values[k] @ v_values[k]) * h
        integrals["uRu"][column] += u_integral
        integrals["v2"][column] += v_integral
        m, S = m_next, S_next
    mean[-1], second[-1] = m, S
    terminal["Tf_stage3"] = float(np.sum(P[3] * S))
    return Moments(times, mean, second, integrals, terminal["tN"], terminal["T1"], terminal["T1_stage2"],
                   terminal["Tf_stage3"], (integrals["z2"][1], integrals["z2"][2]), effort)
