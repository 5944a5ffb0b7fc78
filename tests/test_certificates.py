"""Certificates must accept the paper's solution and reject wrong ones."""

import numpy as np
import pytest

from fmu_hinf.synthesis.certificates import certify, certify_theorem2, certify_theorem3
from fmu_hinf.app.scenario_files import load_scenario


@pytest.fixture(scope="module")
def paper():
    return {key: np.array(value) for key, value in load_scenario("example1").paper.items()
            if isinstance(value, list)}


def test_paper_P2_passes_H1_at_rho_0_9(systems, paper):
    certificate = certify_theorem2(systems["example1"], paper["P2"], 0.9)
    assert certificate.passed, certificate.failures
    assert certificate.max_eig_H < 0 and certificate.min_eig_P > 0 and certificate.min_eig_M > 0


def test_paper_K2_is_the_theorem_2_gain_of_P2(systems, paper):
    K2 = systems["example1"].theorem2().control_gain(paper["P2"])
    assert np.allclose(K2, paper["K2"], atol=5e-5)


def test_paper_K3_with_P3_equal_P2_passes_H2(systems, paper):
    certificate = certify_theorem3(systems["example1"], paper["P2"], paper["K3"], 0.9)
    assert certificate.passed, certificate.failures


@pytest.mark.parametrize("wrong", ["scaled", "sign_flipped"])
def test_a_wrong_P_fails_both_checks(systems, paper, wrong):
    P = 0.3 * paper["P2"] if wrong == "scaled" else paper["P2"] * np.array([[1, -1], [-1, 1]])
    assert not certify_theorem2(systems["example1"], P, 0.9).passed
    assert not certify_theorem3(systems["example1"], P, paper["K3"], 0.9).passed


def test_a_P_that_breaks_M_positivity_fails_with_that_reason(systems, paper):
    certificate = certify_theorem2(systems["example1"], paper["P2"], 0.2)  # ρ² < B̃2'PB̃2
    assert not certificate.passed
    assert any("M(P)" in reason for reason in certificate.failures)


def test_a_non_symmetric_or_indefinite_P_fails(systems):
    inequality = systems["example1"].theorem2()
    assert not certify(inequality, [[1.0, 0.5], [0.0, 1.0]], 0.9).passed
    assert not certify(inequality, [[1.0, 0.0], [0.0, -1.0]], 0.9).passed


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
def test_the_verdict_near_the_boundary_does_not_depend_on_the_data_scale(systems, scale):
    # H(cP; cQ, ρ√c) = c H(P; Q, ρ): a certificate's tolerance must scale with the data, so a P whose
    # λmax(H) is half the tolerance passes and one at twice the tolerance fails at every scale
    from fmu_hinf.core.systems import DissipationInequality
    from fmu_hinf.synthesis.riccati import solve_riccati
    base = systems["example1"].theorem2()
    solution = solve_riccati(base, 0.9, margin=0.0)
    tolerance = 1e-9 * max(np.linalg.norm(term, 2) for term in base.terms(solution.P, 0.9))
    for factor, passes in ((0.5, True), (2.0, False)):
        shifted = base.Q + factor * tolerance * np.eye(2)
        inequality = DissipationInequality(base.A, base.A1, base.B1, base.B2, scale * shifted, base.B, scale * base.R)
        certificate = certify(inequality, scale * solution.P, 0.9 * np.sqrt(scale))
        assert certificate.passed is passes, (factor, certificate.summary())
        assert certificate.max_eig_H == pytest.approx(scale * factor * tolerance, rel=0.05)
