"""Theorem 2 and 3 synthesis, both routes, with their certificates."""

import numpy as np
import pytest

from conftest import EXAMPLES, random_stable
from fmu_hinf.synthesis.certificates import certify_theorem2, certify_theorem3
from fmu_hinf.core.errors import InputError
from fmu_hinf.synthesis.lmi import theorem2_lmi
from fmu_hinf.synthesis.lyapunov import mean_square_stable, solve_generalized_lyapunov
from fmu_hinf.synthesis import riccati
from fmu_hinf.synthesis.riccati import RiccatiFailure, find_fold, solve_riccati
from fmu_hinf.core.systems import AugmentedSystem, Plant
from fmu_hinf.synthesis.state_feedback import min_rho_theorem2, synthesize_theorem2
from fmu_hinf.synthesis.error_feedback import _FoldOracle, fixed_gain_min_rho, synthesize_theorem3


@pytest.mark.parametrize("name", EXAMPLES)
def test_lmi_and_riccati_agree_on_the_smallest_rho(systems, name):
    system = systems[name]
    riccati = min_rho_theorem2(system, method="riccati")
    lmi = min_rho_theorem2(system, method="lmi")
    assert abs(lmi - riccati) <= 1e-4 * riccati
    # just above the smallest ρ both routes still return a P that passes its certificate
    for method in ("riccati", "lmi"):
        design = synthesize_theorem2(system, riccati * (1 + 1e-3), method=method)
        assert design.certificate.passed


@pytest.mark.parametrize("name", EXAMPLES)
def test_both_routes_give_the_same_certified_P_at_the_scenario_rho(systems, name):
    from fmu_hinf.app.scenario_files import load_scenario
    rho = load_scenario(name).rho
    riccati = synthesize_theorem2(systems[name], rho, method="riccati")
    lmi = synthesize_theorem2(systems[name], rho, method="lmi")
    assert riccati.certificate.passed and lmi.certificate.passed
    # the LMI minimises trace P, which selects the stabilising Riccati solution
    assert np.abs(riccati.P2 - lmi.P2).max() < 1e-6 * np.abs(riccati.P2).max()
    assert np.allclose(riccati.K2, -np.linalg.solve(systems[name].R, systems[name].B.T @ riccati.P2))


def test_infeasible_rho_states_the_smallest_feasible_rho(systems):
    with pytest.raises(InputError, match=r"Theorem 2 meets every ρ above 0\.7402") as info:
        synthesize_theorem2(systems["example1"], 0.5)
    assert info.value.field == "rho"


def test_lmi_route_reports_infeasibility_the_same_way(systems):
    with pytest.raises(InputError, match="Theorem 2 meets every ρ above 0.7402") as info:
        synthesize_theorem2(systems["example1"], 0.5, method="lmi")
    assert info.value.field == "rho"


def test_non_hurwitz_reference_is_refused_and_the_discount_offered(systems):
    plant = systems["example1"].plant
    unstable = AugmentedSystem(plant, [[0.3]], [[1.0]], [[1.0]], [[1.0]])
    with pytest.raises(InputError, match=r"not Hurwitz.*design.discount = α > 0\.6") as info:
        synthesize_theorem2(unstable, 0.9)
    assert info.value.field == "Ar_hat"
    discounted = AugmentedSystem(plant, [[0.3]], [[1.0]], [[1.0]], [[1.0]], discount=3.0)
    design = synthesize_theorem2(discounted, 0.9)
    assert design.certificate.passed
    assert np.allclose(discounted.A, unstable.A - 1.5 * np.eye(2))


def test_riccati_solution_is_stabilising_and_satisfies_the_equation(systems):
    system = systems["example2"]
    solution = solve_riccati(system.theorem2(), 0.9)
    residual = system.theorem2().residual(solution.P, 0.9) + solution.margin * np.eye(6)
    assert np.abs(residual).max() < 1e-10
    assert mean_square_stable(*system.theorem2().closed_loop(solution.P, 0.9))


def test_riccati_reports_failure_below_the_smallest_rho(systems):
    with pytest.raises(RiccatiFailure):
        solve_riccati(systems["example1"].theorem2(), 0.7)


@pytest.mark.parametrize("size", [3, 16])
def test_generalized_lyapunov_methods_agree(size):
    rng = np.random.default_rng(size)
    A = random_stable(size, rng)
    N = 0.3 * rng.standard_normal((size, size))
    Q = np.eye(size)
    X = solve_generalized_lyapunov(A, N, Q, method="schur")
    assert np.abs(A.T @ X + X @ A + N.T @ X @ N + Q).max() < 1e-11 * np.abs(X).max()
    if size <= 12:
        assert np.allclose(X, solve_generalized_lyapunov(A, N, Q, method="kronecker"), rtol=1e-10, atol=1e-12)


def test_mean_square_stability_of_geometric_brownian_motion():
    # dx = a x dt + b x dW is mean-square stable iff 2a + b² < 0
    assert mean_square_stable([[-1.0]], [[1.3]])
    assert not mean_square_stable([[-1.0]], [[1.5]])
    assert not mean_square_stable([[0.1]], [[0.0]])


def test_min_norm_gain_is_zero_when_the_open_loop_meets_rho(systems):
    design = synthesize_theorem3(systems["example1"], 0.9, objective="min-norm")
    assert np.all(design.K3 == 0) and design.certificate.passed
    assert design.rho_open_loop == pytest.approx(0.82865, abs=1e-5)
    assert "already attains" in design.note


@pytest.mark.parametrize("method", ["riccati", "lmi"])
def test_min_norm_gain_sits_on_the_boundary_below_the_open_loop_level(systems, method):
    system = systems["example1"]
    K2 = synthesize_theorem2(system, 0.8).K2
    design = synthesize_theorem3(system, 0.8, objective="min-norm", method=method, K2=K2)
    assert design.certificate.passed
    assert 0.79 < design.rho_K3 <= 0.8  # on the boundary ρ/(1+10⁻³), not far inside
    assert abs(design.K3[0, 0] + 0.0733) < 2e-3


@pytest.mark.parametrize("method", ["riccati", "lmi"])
def test_effort_design_beats_the_open_loop_and_is_certified(systems, method):
    system = systems["example1"]
    K2 = synthesize_theorem2(system, 0.9).K2
    design = synthesize_theorem3(system, 0.9, objective="effort", method=method, K2=K2)
    assert design.certificate.passed
    assert certify_theorem3(system, design.P3, design.K3, 0.9, effort=True).passed
    assert design.rho_K3 < design.rho_open_loop - 0.05
    # no error feedback beats the state-feedback optimum of Theorem 2
    assert design.rho_K3 >= min_rho_theorem2(system) * (1 - 1e-6)


def test_riccati_effort_design_reaches_the_one_dimensional_optimum(systems):
    # Example 1 has one gain entry; a fine scan of the fixed-gain oracle locates the optimum
    system = systems["example1"]
    grid = np.linspace(-0.6, -0.4, 41)
    scan = [fixed_gain_min_rho(system, [[k]], effort=True) for k in grid]
    design = synthesize_theorem3(system, 0.9, objective="effort", K2=synthesize_theorem2(system, 0.9).K2)
    assert design.rho_K3 <= min(scan) + 1e-7
    assert abs(design.K3[0, 0] - grid[int(np.argmin(scan))]) < 0.01


@pytest.mark.parametrize("margin", [0.0, 1e-3])
def test_fold_gradient_matches_finite_differences(systems, margin):
    # with a margin, ε = margin·‖Q̃ + C'K3'RK3C‖₂ moves with K3, and the gradient must carry that term
    system = systems["example2"]
    # generic, so that the top eigenvalue of Q̃ + C'K'RKC is simple and ε is differentiable
    K = np.array([[-0.5, 0.1, 0.2], [0.0, -0.4, 0.1], [0.3, 0.0, -0.6]])
    value, gradient = _FoldOracle(system, effort=True, rho_hint=0.9, margin=margin)(K)
    step = 1e-6
    for index in [(0, 0), (1, 2), (2, 1)]:
        E = np.zeros_like(K)
        E[index] = step
        difference = (_FoldOracle(system, True, 0.9, margin)(K + E)[0]
                      - _FoldOracle(system, True, 0.9, margin)(K - E)[0]) / (2 * step)
        assert gradient[index] == pytest.approx(difference, rel=1e-6)


@pytest.mark.parametrize("name", EXAMPLES)
def test_the_fold_is_the_smallest_rho_to_machine_precision(systems, name):
    system = systems[name]
    inequality = system.theorem3(np.zeros((system.plant.nu, system.n)))
    fold = find_fold(inequality, 1.0)
    assert fold.newton_steps > 0
    solve_riccati(inequality, fold.rho * (1 + 1e-9))           # feasible just above ρ*
    with pytest.raises(RiccatiFailure):
        solve_riccati(inequality, fold.rho * (1 - 1e-9))       # and not just below
    # S is the left null vector of the closed-loop operator, a covariance of trace 1
    A_closed, A1_closed = inequality.closed_loop(fold.P, fold.rho)
    image = A_closed @ fold.S + fold.S @ A_closed.T + A1_closed @ fold.S @ A1_closed.T
    assert np.abs(image).max() < 1e-9 * np.abs(A_closed).max()
    assert np.trace(fold.S) == pytest.approx(1.0) and np.linalg.eigvalsh(fold.S).min() > -1e-9


def test_a_warm_fold_takes_at_most_three_newton_steps(systems):
    system = systems["example2"]
    K = -0.5 * np.eye(3) + 0.1
    first = find_fold(system.theorem3(K, effort=True), 0.9)
    nearby = find_fold(system.theorem3(K * (1 + 1e-4), effort=True), 0.9, warm=first)
    assert 1 <= nearby.newton_steps <= 3  # quadratic convergence: the third step only confirms
    assert nearby.rho == pytest.approx(find_fold(system.theorem3(K * (1 + 1e-4), effort=True), 0.9).rho, rel=1e-13)


@pytest.mark.parametrize("name", EXAMPLES)
def test_above_the_dense_limit_newton_runs_on_the_operator_and_finds_the_same_fold(systems, monkeypatch, name):
    system = systems[name]
    K = np.zeros((system.plant.nu, system.n))
    for inequality in (system.theorem3(K), system.theorem3(K, effort=True)):
        dense = find_fold(inequality, 1.0)
        monkeypatch.setattr(riccati, "FOLD_LIMIT", 0)
        operator = find_fold(inequality, 1.0)
        monkeypatch.undo()
        assert operator.newton_steps > 0 and operator.phi is not None
        assert operator.rho == pytest.approx(dense.rho, rel=1e-13)
        assert np.abs(operator.P - dense.P).max() <= 1e-9 * np.abs(dense.P).max()
        assert np.abs(operator.S - dense.S).max() <= 1e-7


def test_where_newton_fails_the_fold_is_bisected(systems, monkeypatch):
    inequality = systems["example2"].theorem3(np.zeros((3, 3)))
    newton = find_fold(inequality, 1.0)
    for limit in (24, 0):  # the dense and the operator route
        monkeypatch.setattr(riccati, "FOLD_LIMIT", limit)
        monkeypatch.setattr(riccati, "FOLD_STEPS", 0)
        bisected = find_fold(inequality, 1.0)
        assert bisected.newton_steps == 0 and bisected.phi is None
        assert bisected.rho >= newton.rho and bisected.rho == pytest.approx(newton.rho, rel=2e-9)
        assert np.abs(bisected.S - newton.S).max() < 1e-3


def test_lmi_gain_from_theorem2_works_too(systems):
    system = systems["example2"]
    solution = theorem2_lmi(system, 0.9)
    # the LMI's own gain Y X⁻¹ gives a closed loop that also satisfies Theorem 2's inequality
    assert certify_theorem2(system, solution.P, 0.9).passed
    assert np.allclose(solution.gain, system.theorem2().control_gain(solution.P), atol=1e-5)


def test_unknown_method_and_objective_are_named(systems):
    with pytest.raises(InputError) as info:
        synthesize_theorem2(systems["example1"], 0.9, method="newton")
    assert info.value.field == "design.method"
    with pytest.raises(InputError) as info:
        synthesize_theorem3(systems["example1"], 0.9, objective="smallest")
    assert info.value.field == "design.theorem3"


def test_plant_not_stabilisable_is_reported():
    plant = Plant(A=[[0.5]], B=[[0.0]], B1=[[1.0]], A1=[[0.0]], B2=[[0.0]], x0=[1.0])
    system = AugmentedSystem(plant, [[-1.0]], [[1.0]], [[1.0]], [[1.0]])
    with pytest.raises(InputError) as info:
        synthesize_theorem2(system, 0.9)
    assert info.value.field == "plant"
