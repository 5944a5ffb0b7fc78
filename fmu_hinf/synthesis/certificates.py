"""Numerical certificates for Theorems 2 and 3: is ``H(P) ≤ 0`` with ``P > 0``, ``M(P) > 0``?

Every gain this package returns comes with a certificate checked here, in
floating point, independently of the solver that produced it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import CertificateError
from ..core.settings import NUMERICS
from ..core.systems import AugmentedSystem, DissipationInequality
from ..core.validation import LARGEST, as_positive, as_square

DEFAULT_RTOL = NUMERICS.certificate_rtol
"""Certificate tolerance relative to the data scale (see :class:`Certificate`)."""


@dataclass(frozen=True)
class Certificate:
    """The outcome of checking one Riccati inequality at one P.

    Attributes
    ----------
    name : str
        ``"H1"`` (Theorem 2) or ``"H2"`` (Theorem 3).
    rho : float
    max_eig_H : float
        Largest eigenvalue of ``H(P)``; must be ≤ ``tolerance``.
    min_eig_P : float
        Smallest eigenvalue of P; must be > ``rtol·‖P‖₂``.
    min_eig_M : float
        Smallest eigenvalue of ``ρ²I − B̃2'PB̃2``; must be > ``rtol·ρ²``.
    scale : float
        Data scale: the largest 2-norm among the summands of ``H(P)``.
    rtol : float
        Relative tolerance; ``tolerance = rtol · scale``.
    failures : tuple of str
        Why the check failed (empty when it passed).
    """

    name: str
    rho: float
    max_eig_H: float
    min_eig_P: float
    min_eig_M: float
    scale: float
    rtol: float
    failures: tuple[str, ...]

    @property
    def tolerance(self) -> float:
        return self.rtol * self.scale

    @property
    def passed(self) -> bool:
        return not self.failures

    def summary(self) -> str:
        verdict = "pass" if self.passed else "FAIL: " + "; ".join(self.failures)
        return (f"{self.name}: λmax(H) = {self.max_eig_H:.4g} (tol {self.tolerance:.2g}), "
                f"λmin(P) = {self.min_eig_P:.4g}, λmin(M) = {self.min_eig_M:.4g}  [{verdict}]")


def certify(inequality: DissipationInequality, P, rho: float, *, name: str = "H",
            rtol: float = DEFAULT_RTOL) -> Certificate:
    """Check ``H(P) ≤ 0``, ``P > 0`` and ``M(P) > 0`` for one inequality.

    Parameters
    ----------
    inequality : DissipationInequality
    P : (m, m) array_like
        Candidate solution; must be symmetric.
    rho : float
        Attenuation level ρ > 0.
    rtol : float
        Tolerance relative to the data scale.

    Returns
    -------
    Certificate
        A failed certificate is a result, not an exception: callers decide.
    """
    rho = as_positive("rho", rho)
    if not (np.all(np.isfinite(P)) and np.abs(P).max() <= LARGEST):
        # a solver's overflow: a failed certificate, not a caller's bad input
        return Certificate(name, rho, float("nan"), float("nan"), float("nan"), float("nan"), rtol,
                           (f"P is not finite or beyond {LARGEST:g}: the solution overflowed",))
    P = as_square("P", P, inequality.size)
    failures = []
    if np.abs(P - P.T).max() > 1e-12 * max(1.0, float(np.abs(P).max())):
        failures.append("P is not symmetric")
    P = (P + P.T) / 2
    min_eig_P = float(np.linalg.eigvalsh(P).min())
    M = inequality.M(P, rho)
    min_eig_M = float(np.linalg.eigvalsh(M).min())
    if min_eig_P <= rtol * np.linalg.norm(P, 2):
        failures.append(f"P is not positive definite (λmin = {min_eig_P:.4g})")
    if min_eig_M <= rtol * rho ** 2:
        failures.append(f"M(P) = ρ²I − B̃2'PB̃2 is not positive definite (λmin = {min_eig_M:.4g})")
    try:
        terms = inequality.terms(P, rho)
    except np.linalg.LinAlgError:
        return Certificate(name, rho, float("inf"), min_eig_P, min_eig_M, float("nan"), rtol,
                           tuple(failures) + ("M(P) is singular",))
    H = sum(terms)
    H = (H + H.T) / 2
    scale = max(float(np.linalg.norm(term, 2)) for term in terms)
    max_eig_H = float(np.linalg.eigvalsh(H).max()) if np.all(np.isfinite(H)) else float("nan")
    if not np.isfinite([min_eig_P, min_eig_M, max_eig_H, scale]).all():
        failures.append(f"{name}(P) is not finite: the terms overflowed")
    elif max_eig_H > rtol * scale:
        failures.append(f"{name}(P) is not negative semidefinite (λmax = {max_eig_H:.4g})")
    return Certificate(name, rho, max_eig_H, min_eig_P, min_eig_M, scale, rtol, tuple(failures))


def certify_theorem2(system: AugmentedSystem, P, rho: float, *, rtol: float = DEFAULT_RTOL) -> Certificate:
    """Certificate of Theorem 2: ``H1(P) ≤ 0`` (SPEC §4)."""
    return certify(system.theorem2(), P, rho, name="H1", rtol=rtol)


def certify_theorem3(system: AugmentedSystem, P, K3, rho: float, *, effort: bool = False,
                     rtol: float = DEFAULT_RTOL) -> Certificate:
    """Certificate of Theorem 3: ``H2(P) ≤ 0`` for ``u = K3 e`` (SPEC §5).

    With ``effort=True`` the effort-weighted inequality (``C'K3'RK3C`` added to
    Q̃) is checked; it implies the plain one.
    """
    return certify(system.theorem3(K3, effort=effort), P, rho, name="H2" + ("+effort" if effort else ""),
                   rtol=rtol)


def require_passed(certificate: Certificate, field: str) -> Certificate:
    """Raise :class:`~fmu_hinf.core.errors.CertificateError` on ``field`` unless the certificate passed."""
    if not certificate.passed:
        raise CertificateError(field, "the returned solution failed its certificate: "
                               + "; ".join(certificate.failures))
    return certificate
