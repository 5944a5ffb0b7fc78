"""The plant, the data-dependent augmented system (SPEC §3) and its Riccati inequalities.

Small objects with checked invariants; no solvers here. Everything the
certificates, the Riccati route and the LMIs need about one inequality
``H(P) ≤ 0`` lives in a :class:`DissipationInequality`, so each piece of
mathematics is written once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .validation import as_matrix, as_positive, as_square, as_symmetric, as_vector
from .errors import InputError


@dataclass(frozen=True)
class Plant:
    """``dx = (A x + B u + B1 v1) dt + (A1 x + B2 v2) dW``, ``x(t0) = x0``.

    All matrices are checked for shape and finiteness on construction.
    """

    A: np.ndarray
    B: np.ndarray
    B1: np.ndarray
    A1: np.ndarray
    B2: np.ndarray
    x0: np.ndarray

    def __post_init__(self):
        A = as_square("plant.A", self.A)
        n = A.shape[0]
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", as_matrix("plant.B", self.B, (n, None)))
        object.__setattr__(self, "B1", as_matrix("plant.B1", self.B1, (n, None)))
        object.__setattr__(self, "A1", as_square("plant.A1", self.A1, n))
        object.__setattr__(self, "B2", as_matrix("plant.B2", self.B2, (n, None)))
        object.__setattr__(self, "x0", as_vector("plant.x0", self.x0, n))

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B.shape[1]

    @property
    def nv1(self) -> int:
        return self.B1.shape[1]

    @property
    def nv2(self) -> int:
        return self.B2.shape[1]


@dataclass(frozen=True)
class DissipationInequality:
    """Data of one stochastic bounded-real / game Riccati inequality ``H(P) ≤ 0``.

    For ``dz = (A z + B u + B1 v) dt + (A1 z + B2 v) dW`` with running cost
    ``z'Qz + u'Ru − ρ²|v|²``::

        H(P) = A'P + PA + A1'PA1 + Q − P B R⁻¹ B' P + S M⁻¹ S',
        S = P B1 + A1' P B2,   M = ρ² I − B2' P B2.

    ``B`` may have zero columns (no control player): then ``H`` is the
    closed-loop form used by Theorem 3 and by the bounded-real lemma.
    """

    A: np.ndarray
    A1: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    Q: np.ndarray
    B: np.ndarray
    R: np.ndarray

    @property
    def size(self) -> int:
        return self.A.shape[0]

    @property
    def has_control(self) -> bool:
        return self.B.shape[1] > 0

    def M(self, P: np.ndarray, rho: float) -> np.ndarray:
        """``ρ²I − B2'PB2``, which must be positive definite."""
        return rho ** 2 * np.eye(self.B2.shape[1]) - self.B2.T @ P @ self.B2

    def S(self, P: np.ndarray) -> np.ndarray:
        """``P B1 + A1' P B2``, the coupling of state and disturbance."""
        return P @ self.B1 + self.A1.T @ P @ self.B2

    def control_gain(self, P: np.ndarray) -> np.ndarray:
        """The minimising control gain ``−R⁻¹B'P`` (empty without a control player)."""
        if not self.has_control:
            return np.zeros((0, self.size))
        return -np.linalg.solve(self.R, self.B.T @ P)

    def disturbance_gain(self, P: np.ndarray, rho: float) -> np.ndarray:
        """The worst-case disturbance gain ``M(P)⁻¹ S(P)'``: ``v* = L z``."""
        return np.linalg.solve(self.M(P, rho), self.S(P).T)

    def terms(self, P: np.ndarray, rho: float) -> tuple[np.ndarray, ...]:
        """The summands of ``H(P)``, for the residual and for its scale."""
        drift = self.A.T @ P + P @ self.A
        diffusion = self.A1.T @ P @ self.A1
        S = self.S(P)
        worst = S @ np.linalg.solve(self.M(P, rho), S.T)
        if self.has_control:
            control = -P @ self.B @ np.linalg.solve(self.R, self.B.T @ P)
        else:
            control = np.zeros_like(P)
        return drift, diffusion, self.Q, control, worst

    def residual(self, P: np.ndarray, rho: float) -> np.ndarray:
        """``H(P)``, symmetrised."""
        total = sum(self.terms(P, rho))
        return (total + total.T) / 2

    def closed_loop(self, P: np.ndarray, rho: float) -> tuple[np.ndarray, np.ndarray]:
        """Drift and diffusion matrices under the saddle-point policies at ``P``."""
        K = self.control_gain(P)
        L = self.disturbance_gain(P, rho)
        return self.A + self.B @ K + self.B1 @ L, self.A1 + self.B2 @ L


@dataclass(frozen=True)
class AugmentedSystem:
    """The data-dependent augmented system on ``x̃ = [x; xr]`` (SPEC §3).

    ``discount`` α ≥ 0 replaces Ã by Ã − (α/2)I: the design for the cost
    weighted by ``e^{−αt}``, the option when Âr is not Hurwitz.
    """

    plant: Plant
    Ar_hat: np.ndarray
    B3: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    discount: float = 0.0
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    A1: np.ndarray = field(init=False, repr=False)
    B1: np.ndarray = field(init=False, repr=False)
    B2: np.ndarray = field(init=False, repr=False)
    C: np.ndarray = field(init=False, repr=False)
    Q_tilde: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        plant = self.plant
        n = plant.n
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        set_("Ar_hat", as_square("Ar_hat", self.Ar_hat, n))
        set_("B3", as_matrix("reference.B3", self.B3, (n, None)))
        set_("Q", as_symmetric("weights.Q", self.Q, n, definite="psd"))
        if not np.any(self.Q):
            raise InputError("weights.Q", "must not be zero (there would be nothing to track)")
        set_("R", as_symmetric("weights.R", self.R, plant.nu, definite="pd"))
        set_("discount", as_positive("design.discount", self.discount, allow_zero=True))
        zeros = np.zeros
        set_("A", np.block([[plant.A, zeros((n, n))], [zeros((n, n)), self.Ar_hat]])
             - self.discount / 2 * np.eye(2 * n))
        set_("B", np.vstack([plant.B, zeros((n, plant.nu))]))
        A1, B1, B2 = disturbance_blocks(plant, self.B3)
        set_("A1", A1)
        set_("B1", B1)
        set_("B2", B2)
        set_("C", error_map(n))
        set_("Q_tilde", self.C.T @ self.Q @ self.C)

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def nv(self) -> int:
        return self.B1.shape[1]

    def theorem2(self) -> DissipationInequality:
        """The inequality ``H1(P) ≤ 0`` of Theorem 2 (state feedback, cost with u'Ru)."""
        return DissipationInequality(self.A, self.A1, self.B1, self.B2, self.Q_tilde, self.B, self.R)

    def error_feedback_drift(self, K3) -> np.ndarray:
        """``ÃK = Ã + B̃ K3 C``, the stage-3 closed-loop drift."""
        K3 = as_matrix("K3", K3, (self.plant.nu, self.n))
        return self.A + self.B @ K3 @ self.C

    def theorem3(self, K3, effort: bool = False) -> DissipationInequality:
        """The inequality ``H2(P) ≤ 0`` of Theorem 3 for a fixed error-feedback gain.

        With ``effort=True`` the control cost ``u'Ru = e'K3'RK3e`` joins the
        performance (the effort-weighted variant, SPEC §5).
        """
        K3 = as_matrix("K3", K3, (self.plant.nu, self.n))
        Q = self.Q_tilde + (self.C.T @ K3.T @ self.R @ K3 @ self.C if effort else 0)
        no_control = np.zeros((2 * self.n, 0))
        return DissipationInequality(self.error_feedback_drift(K3), self.A1, self.B1, self.B2, Q,
                                     no_control, np.zeros((0, 0)))

    def worst_case_gain(self, P: np.ndarray, rho: float) -> np.ndarray:
        """``M(P)⁻¹ (B̃1'P + B̃2'PÃ1)``: the worst-case disturbance ``v* = L x̃``."""
        return worst_case_gain(self.plant, self.B3, P, rho)


def error_map(n: int) -> np.ndarray:
    """C = [I, −I]: the tracking error e = x − xr = C x̃."""
    return np.hstack([np.eye(n), -np.eye(n)])


def disturbance_blocks(plant: Plant, B3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Ã1``, ``B̃1``, ``B̃2`` of SPEC §3 — the parts of the augmented system that do not involve Âr."""
    n, nv1, nv2, nv3 = plant.n, plant.nv1, plant.nv2, B3.shape[1]
    zeros = np.zeros
    A1 = np.block([[plant.A1, zeros((n, n))], [zeros((n, 2 * n))]])
    B1 = np.block([[plant.B1, zeros((n, nv2)), zeros((n, nv3))], [zeros((n, nv1)), zeros((n, nv2)), B3]])
    B2 = np.block([[zeros((n, nv1)), plant.B2, zeros((n, nv3))], [zeros((n, nv1 + nv2 + nv3))]])
    return A1, B1, B2


def worst_case_gain(plant: Plant, B3, P: np.ndarray, rho: float) -> np.ndarray:
    """``L = M(P)⁻¹ (B̃1'P + B̃2'PÃ1)`` with ``v* = L x̃``; independent of Âr."""
    A1, B1, B2 = disturbance_blocks(plant, np.asarray(B3, dtype=float))
    M = rho ** 2 * np.eye(B1.shape[1]) - B2.T @ P @ B2
    return np.linalg.solve(M, B1.T @ P + B2.T @ P @ A1)
