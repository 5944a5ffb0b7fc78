"""The C numerics of the native FMUs against numpy, scipy and the Python implementation they twin.

Each routine is checked on random inputs and on ill-conditioned ones; where a problem has an exact
answer the check is against it, otherwise against a backward-error bound.
"""

import numpy as np
import pytest
import scipy.linalg
import scipy.linalg.lapack
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import EXAMPLES, random_stable
from large_plants import large_plant_scenario
from native_numerics import DESIGN_OK, LA_DOMAIN, LA_OK, LA_SINGULAR, Numerics
from fmu_hinf.core.adaptation import THRESHOLD_SEED, detection_threshold, window_fit, window_statistics
from fmu_hinf.core.errors import InputError
from fmu_hinf.core.grid import communication_grid
from fmu_hinf.core.streams import BROWNIAN, DISTURBANCE, path_generator, plain_generator
from fmu_hinf.synthesis.lyapunov import mean_square_stable, solve_generalized_lyapunov
from fmu_hinf.synthesis.pipeline import design_from_samples, design_scenario
from fmu_hinf.core.systems import AugmentedSystem, Plant
from fmu_hinf.synthesis.riccati import FOLD_LIMIT, find_fold

EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def numerics(tmp_path_factory):
    return Numerics(tmp_path_factory.mktemp("numerics"))


def conditioned(n: int, condition: float, rng) -> np.ndarray:
    """A random n × n matrix with the given 2-norm condition number."""
    U, _ = np.linalg.qr(rng.standard_normal((n, n)))
    V, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return U @ np.diag(np.logspace(0, -np.log10(condition), n)) @ V.T


SIZES = (1, 2, 5, 12, 40)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("condition", [1.0, 1e6, 1e12])
def test_lu_solve_is_backward_stable_and_matches_numpy(numerics, n, condition):
    rng = np.random.default_rng(n)
    A = rng.standard_normal((n, n)) if condition == 1.0 else conditioned(n, condition, rng)
    B = rng.standard_normal((n, 3))
    status, X = numerics.solve(A, B)
    assert status == LA_OK
    residual = np.abs(A @ X - B).max() / (np.abs(A).max() * np.abs(X).max() + np.abs(B).max())
    assert residual < 100 * n * EPS
    reference = np.linalg.solve(A, B)
    assert np.abs(X - reference).max() <= 100 * n * EPS * np.linalg.cond(A) * np.abs(reference).max()


def test_lu_reports_an_exactly_singular_matrix(numerics):
    A = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]])
    assert numerics.solve(A, np.ones(3))[0] == LA_SINGULAR


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 8), seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-150, 1e-8, 1.0, 1e8, 1e150]))
def test_lu_solve_on_any_scaled_matrix_is_singular_or_backward_stable(numerics, n, seed, scale):
    rng = np.random.default_rng(seed)
    A = scale * rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.7)  # sparse: some are singular
    b = rng.standard_normal(n)
    status, x = numerics.solve(A, b)
    if status == LA_SINGULAR:
        assert np.linalg.matrix_rank(A) < n or np.linalg.cond(A) > 1e15
    else:
        assert status == LA_OK
        assert np.abs(A @ x - b).max() <= 1000 * n * EPS * (np.abs(A).max() * np.abs(x).max() + np.abs(b).max())


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("condition", [1.0, 1e12])
def test_cholesky_matches_numpy(numerics, n, condition):
    rng = np.random.default_rng(10 + n)
    G = rng.standard_normal((n, n)) if condition == 1.0 else conditioned(n, np.sqrt(condition), rng)
    A = G @ G.T + (1e-3 * np.eye(n) if condition == 1.0 else 0)
    status, L = numerics.cholesky(A)
    assert status == LA_OK and np.all(np.triu(L, 1) == 0)
    assert np.abs(L @ L.T - A).max() <= 10 * n * EPS * np.abs(A).max()
    assert np.abs(L - np.linalg.cholesky(A)).max() <= 1e-12 * np.sqrt(np.linalg.cond(A)) * np.abs(L).max()


def test_cholesky_refuses_an_indefinite_matrix(numerics):
    assert numerics.cholesky(np.array([[1.0, 2.0], [2.0, 1.0]]))[0] == LA_DOMAIN
    assert numerics.cholesky(np.zeros((2, 2)))[0] == LA_DOMAIN


@pytest.mark.parametrize("n", SIZES)
def test_symmetric_eigenvalues_and_vectors_match_numpy(numerics, n):
    rng = np.random.default_rng(20 + n)
    G = rng.standard_normal((n, n))
    for A in (G + G.T, np.diag(np.r_[np.ones(n // 2), 2 * np.ones(n - n // 2)])):
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        A = Q @ A @ Q.T  # the second has repeated eigenvalues
        A = (A + A.T) / 2
        status, w, V = numerics.sym_eig(A)
        assert status == LA_OK
        assert np.all(np.diff(w) >= 0)
        assert np.abs(w - np.linalg.eigvalsh(A)).max() <= 100 * n * EPS * np.abs(A).max()
        assert np.abs(V.T @ V - np.eye(n)).max() <= 100 * n * EPS
        assert np.abs(A @ V - V * w).max() <= 100 * n * EPS * np.abs(A).max()


@pytest.mark.parametrize("n", SIZES)
def test_general_eigenvalues_match_numpy(numerics, n):
    rng = np.random.default_rng(30 + n)
    companion = np.diag(np.ones(n - 1), -1)
    companion[0] = -rng.standard_normal(n)  # complex pairs
    for A in (rng.standard_normal((n, n)), companion, conditioned(n, 1e8, rng)):
        status, values = numerics.eigenvalues(A)
        assert status == LA_OK
        reference = np.linalg.eigvals(A)
        # match each eigenvalue to its nearest reference (the orders differ); simple eigenvalues are well conditioned
        gaps = np.abs(values[:, None] - reference[None, :]).min(axis=1)
        assert gaps.max() <= 1e-9 * max(1.0, np.abs(reference).max())


@pytest.mark.parametrize("n", SIZES + (120,))
def test_the_real_schur_form_is_scipys(numerics, n):
    rng = np.random.default_rng(70 + n)
    companion = np.diag(np.ones(n - 1), -1)
    companion[0] = -rng.standard_normal(n)
    skew = rng.standard_normal((n, n))
    nearly_triangular = np.triu(skew) + 1e-13 * np.diag(np.ones(n - 1), -1)
    for A in (rng.standard_normal((n, n)), companion, skew - skew.T, nearly_triangular):
        status, T, U, values = numerics.schur(A)
        assert status == LA_OK
        assert np.abs(U @ T @ U.T - A).max() <= 100 * n * EPS * max(1.0, np.abs(A).max())
        assert np.abs(U.T @ U - np.eye(n)).max() <= 100 * n * EPS
        assert np.all(np.tril(T, -2) == 0)
        for k in np.flatnonzero(np.diag(T, -1)):  # LAPACK's standard 2x2 blocks: a complex pair each
            assert T[k, k] == T[k + 1, k + 1] and T[k, k + 1] * T[k + 1, k] < 0 and (k == 0 or T[k, k - 1] == 0)
        assert np.array_equal(values.real, np.diag(T))
        reference = np.sort(np.diag(scipy.linalg.schur(A, output="real")[0]))
        assert np.abs(np.sort(np.diag(T)) - reference).max() <= 1e-9 * max(1.0, np.abs(reference).max())


@pytest.mark.parametrize("n", (1, 2, 5, 12, 40, 120))
@pytest.mark.parametrize("gap", [1.0, 1e-7])
def test_the_lyapunov_solve_on_a_schur_form_is_dtrsyls(numerics, n, gap):
    # gap: the real part of the eigenvalues nearest the imaginary axis (1e-7: nearly singular, a large solution)
    rng = np.random.default_rng(80 + n)
    A = rng.standard_normal((n, n))
    A -= (np.linalg.eigvals(A).real.max() + gap) * np.eye(n)
    T = scipy.linalg.schur(A, output="real")[0]
    G = rng.standard_normal((n, n))
    C = G + G.T
    X = numerics.lyapunov_schur(T, C)
    reference, scale, info = scipy.linalg.lapack.dtrsyl(T, T, C, trana="T", tranb="N", isgn=1)
    assert info >= 0 and np.array_equal(X, X.T)
    reference /= scale
    assert np.abs(X - reference).max() <= 1e-12 / gap * np.abs(reference).max()
    assert np.abs(T.T @ X + X @ T - C).max() <= 1e3 * n * EPS * np.abs(T).max() * np.abs(X).max()


@pytest.mark.parametrize("shape", [(1, 1), (3, 2), (6, 6), (40, 12)])
@pytest.mark.parametrize("rank_deficient", [False, True])
def test_svd_matches_numpy(numerics, shape, rank_deficient):
    rng = np.random.default_rng(shape[0] * 7 + shape[1])
    A = rng.standard_normal(shape)
    if rank_deficient and shape[1] > 1:
        A[:, -1] = A[:, 0] - 2 * A[:, 1 % shape[1]]
    status, U, s, V = numerics.svd(A)
    assert status == LA_OK and np.all(np.diff(s) <= 0)
    assert np.abs(s - np.linalg.svd(A, compute_uv=False)).max() <= 100 * max(shape) * EPS * s[0]
    assert np.abs(U * s @ V.T - A).max() <= 100 * max(shape) * EPS * s[0]
    assert np.abs(V.T @ V - np.eye(shape[1])).max() <= 100 * max(shape) * EPS


@pytest.mark.parametrize("column", [[0.2, 0.22, 0.7, 0.5, 0.5, 0.1], [1e-200, 3e-201], [1e200, -2e199, 5e199]])
def test_svd_of_an_exactly_rank_one_matrix_converges(numerics, column):
    # the rows of a constant reference's samples: once the other columns are rounding noise their squared norms
    # underflowed in the convergence test (7.98e-157 for the first column), and the sweeps never ended
    A = np.outer(np.ones(30), column)
    status, U, s, V = numerics.svd(A)
    assert status == LA_OK
    assert np.abs(s - np.linalg.svd(A, compute_uv=False)).max() <= 100 * A.shape[0] * EPS * s[0]
    assert np.abs(U * s @ V.T - A).max() <= 100 * A.shape[0] * EPS * s[0]


@pytest.mark.parametrize("rank_deficient", [False, True])
def test_least_squares_is_numpys_minimum_norm_solution(numerics, rank_deficient):
    rng = np.random.default_rng(3)
    A = rng.standard_normal((30, 6))
    if rank_deficient:
        A[:, 4] = A[:, 0] + A[:, 1]
        A[:, 5] = 0.0
    B = rng.standard_normal((30, 2))
    status, X, rank = numerics.lstsq(A, B)
    reference, _, reference_rank, _ = np.linalg.lstsq(A, B, rcond=None)
    assert status == LA_OK and rank == reference_rank == (4 if rank_deficient else 6)
    assert np.abs(X - reference).max() <= 1e-12 * np.abs(reference).max()


@pytest.mark.parametrize("n", (1, 2, 5, 12))
@pytest.mark.parametrize("norm", [1e-6, 1.0, 50.0])
def test_matrix_exponential_matches_scipy(numerics, n, norm):
    rng = np.random.default_rng(40 + n)
    A = rng.standard_normal((n, n))
    A *= norm / np.linalg.norm(A, 1)
    status, E = numerics.expm(A)
    reference = scipy.linalg.expm(A)
    assert status == LA_OK
    assert np.abs(E - reference).max() <= 1e-12 * np.abs(reference).max()


def test_matrix_exponential_of_a_nilpotent_matrix_is_its_finite_series(numerics):
    N = np.diag([1.0, 2.0, 3.0], 1)
    status, E = numerics.expm(N)
    assert status == LA_OK
    assert np.abs(E - (np.eye(4) + N + N @ N / 2 + N @ N @ N / 6)).max() <= 10 * EPS


@pytest.mark.parametrize("n", (1, 2, 5, 12))
def test_matrix_logarithm_inverts_the_exponential_and_matches_scipy(numerics, n):
    rng = np.random.default_rng(50 + n)
    A = 0.3 * random_stable(n, rng)  # Φ = e^{A h} as Theorem 1 sees it
    Phi = scipy.linalg.expm(A)
    status, L = numerics.logm(Phi)
    assert status == LA_OK
    assert np.abs(L - A).max() <= 1e-11 * max(1.0, np.abs(A).max())
    assert np.abs(L - scipy.linalg.logm(Phi).real).max() <= 1e-11 * max(1.0, np.abs(A).max())


def test_matrix_logarithm_refuses_a_negative_real_eigenvalue(numerics):
    assert numerics.logm(np.diag([2.0, -0.5]))[0] == LA_DOMAIN


@pytest.mark.parametrize("m", (1, 4, 12, 20))
def test_generalized_lyapunov_solves_match_the_python_solver(numerics, m):
    rng = np.random.default_rng(60 + m)
    A = random_stable(m, rng)
    N = 0.3 * rng.standard_normal((m, m))
    G = rng.standard_normal((m, m))
    Q = G @ G.T
    for kronecker, method in ((1, "kronecker"), (0, "schur")):
        status, X = numerics.gl_solve(A, N, Q, kronecker)
        assert status == LA_OK
        reference = solve_generalized_lyapunov(A, N, Q, method=method)
        assert np.abs(X - reference).max() <= 1e-10 * np.abs(reference).max()
        assert np.abs(A.T @ X + X @ A + N.T @ X @ N + Q).max() <= 1e-10 * np.abs(Q).max() * max(1, np.abs(X).max())


@pytest.mark.parametrize("a, b", [(-1.0, 1.3), (-1.0, 1.5), (0.1, 0.0), (-1.0, 0.0)])
def test_mean_square_stability_agrees_with_python(numerics, a, b):
    # dx = a x dt + b x dW is mean-square stable iff 2a + b² < 0
    assert numerics.mean_square_stable([[a]], [[b]]) == mean_square_stable([[a]], [[b]]) == (2 * a + b * b < 0)


@pytest.mark.parametrize("name", EXAMPLES)
def test_the_fold_of_theorem_3_equals_the_python_fold(numerics, designs, name):
    design = designs[name]
    for K3 in (np.zeros_like(design.K3), design.K3):
        h = design.system.theorem3(K3, effort=True)
        status, result, P, S = numerics.find_fold(h, 1.0, 1e-6)
        fold = find_fold(h, 1.0, margin=1e-6)
        assert status == 0 and result.newton_steps > 0
        assert result.rho == pytest.approx(fold.rho, rel=1e-12)
        assert np.abs(P - fold.P).max() <= 1e-8 * np.abs(fold.P).max()
        assert np.abs(S - fold.S).max() <= 1e-6


def operator_route_system(n: int, seed: int) -> AugmentedSystem:
    """A random stable plant of n states whose augmented system (2n) is above the dense fold limit."""
    rng = np.random.default_rng(seed)
    plant = Plant(A=random_stable(n, rng) / np.sqrt(n), B=rng.standard_normal((n, 2)), B1=rng.standard_normal((n, 1)),
                  A1=0.02 * rng.standard_normal((n, n)) / np.sqrt(n), B2=rng.standard_normal((n, 1)), x0=np.ones(n))
    return AugmentedSystem(plant, random_stable(n, rng) / np.sqrt(n), np.ones((n, 1)), np.eye(n), np.eye(2))


@pytest.mark.parametrize("effort", [False, True])
def test_above_the_dense_limit_the_native_fold_equals_the_python_fold(numerics, effort):
    system = operator_route_system(15, 0)
    assert 2 * system.n > FOLD_LIMIT
    for K3 in (np.zeros((2, 15)), 0.1 * np.ones((2, 15)), -0.05 * np.ones((2, 15))):
        h = system.theorem3(K3, effort=effort)
        status, result, P, S = numerics.find_fold(h, 1.0, 1e-6)
        fold = find_fold(h, 1.0, margin=1e-6)
        assert status == 0 and result.newton_steps > 0 and fold.newton_steps > 0
        assert result.rho == pytest.approx(fold.rho, rel=1e-12)
        assert np.abs(P - fold.P).max() <= 1e-9 * np.abs(fold.P).max()
        assert np.abs(S - fold.S).max() <= 1e-7


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("estimator", ["difference", "logm"])
@pytest.mark.parametrize("theorem3", ["effort", "min-norm"])
def test_the_native_design_equals_the_python_design(numerics, scenarios, name, estimator, theorem3):
    scenario = scenarios[name]
    status, message, out, result = numerics.design(scenario, estimator=estimator, theorem3=theorem3)
    assert status == DESIGN_OK, message
    design = design_scenario(scenario, estimator=estimator, theorem3=theorem3)
    assert np.abs(out["Ar_hat"] - design.estimate.Ar_hat).max() <= 1e-10 * max(1, np.abs(design.estimate.Ar_hat).max())
    assert np.abs(out["K2"] - design.K2).max() <= 1e-10 * max(1, np.abs(design.K2).max())
    assert np.abs(out["P2"] - design.P2).max() <= 1e-10 * max(1, np.abs(design.P2).max())
    # the effort optimum is flat: the gains may differ where the ρ they attain does not
    assert result.rho_K3 == pytest.approx(design.stage3.rho_K3, rel=1e-6)
    assert result.cert2_max_eig <= 0 and result.cert3_max_eig <= 0
    assert result.cert2_max_eig == pytest.approx(design.stage2.certificate.max_eig_H, rel=1e-6)


@pytest.mark.slow
def test_a_60_state_plant_designs_natively_with_certificates_as_the_python_design_does(numerics):
    # the controller's design at tN (no smallest-ρ bisection) on a plant of realistic size: augmented 120, above
    # every dense limit, Theorem 3's fold found on the closed-loop operator
    scenario, _ = large_plant_scenario(60)
    status, message, out, result = numerics.design(scenario)
    assert status == DESIGN_OK, message
    design = design_from_samples(scenario.plant, scenario.B3, scenario.Q, scenario.R, scenario.rho, scenario.times,
                                 scenario.Xr, scenario.design, with_rho_min=False)
    assert design.stage2.certificate.passed and design.stage3.certificate.passed
    assert result.cert2_max_eig <= 0 and result.cert3_max_eig <= 0
    assert result.cert2_min_eig_M > 0 and result.cert3_min_eig_M > 0
    assert np.abs(out["Ar_hat"] - design.estimate.Ar_hat).max() <= 1e-9 * np.abs(design.estimate.Ar_hat).max()
    assert np.abs(out["K2"] - design.K2).max() <= 1e-9 * np.abs(design.K2).max()
    assert result.rho_K3 == pytest.approx(design.stage3.rho_K3, rel=1e-6)


def test_a_min_norm_gain_below_the_open_loop_level_equals_the_python_one(numerics, scenarios):
    scenario = scenarios["example1"]
    status, message, out, result = numerics.design(scenario, rho=0.8, theorem3="min-norm")
    design = design_scenario(scenario, rho=0.8, theorem3="min-norm")
    assert status == DESIGN_OK, message
    assert abs(out["K3"][0, 0]) > 0.05  # a real gain, not the open loop
    assert np.abs(out["K3"] - design.K3).max() <= 1e-8
    assert result.rho_K3 == pytest.approx(design.stage3.rho_K3, rel=1e-10)


def test_a_min_norm_gain_walked_on_the_operator_route_equals_the_python_one(numerics):
    scenario, _ = large_plant_scenario(15, rho=12.0)  # below the open loop's 12.9: the walk on rays runs
    status, message, out, result = numerics.design(scenario)
    design = design_from_samples(scenario.plant, scenario.B3, scenario.Q, scenario.R, scenario.rho, scenario.times,
                                 scenario.Xr, scenario.design, with_rho_min=False)
    assert status == DESIGN_OK, message
    assert np.abs(design.K3).max() > 1e-3  # a real gain, not the open loop
    assert np.abs(out["K3"] - design.K3).max() <= 1e-8 * np.abs(design.K3).max()
    assert result.rho_K3 == pytest.approx(design.stage3.rho_K3, rel=1e-10)


@pytest.mark.parametrize("name, change", [("example1", {"rho": 0.1}), ("example1", {"samples": "constant"}),
                                          ("example3", {"samples": "constant"})])
def test_a_failed_native_design_says_what_the_python_design_says(numerics, scenarios, name, change):
    # a constant reference in Example 3: its samples span one direction of R^6 exactly, and the SVD of the
    # least squares said "did not converge" where the Python design says Âr = 0 is not Hurwitz
    scenario = scenarios[name]
    if change.get("samples") == "constant":  # Âr = 0: not Hurwitz
        scenario = scenario.replace(Xr=np.repeat(scenario.Xr[:, :1], scenario.Xr.shape[1], axis=1))
    rho = change.get("rho")
    status, message, _, _ = numerics.design(scenario, rho=rho)
    with pytest.raises(InputError) as info:
        design_scenario(scenario, rho=rho)
    assert status != DESIGN_OK
    assert message == f"{info.value.field}: {info.value.reason}"


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**31 - 1])
def test_a_million_draws_equal_numpys_bit_for_bit(numerics, seed):
    # 10⁶ draws reach the ziggurat's rare branches (the wedge test and the tail) many times
    draws = numerics.normals(seed, BROWNIAN, 3, 1_000_000)
    assert np.array_equal(draws, path_generator(seed, BROWNIAN, 3).standard_normal(1_000_000))


@pytest.mark.parametrize("purpose", [BROWNIAN, *DISTURBANCE.values()])
@pytest.mark.parametrize("path", [0, 1, 7, 2**32 - 1, 2**32 + 5])
def test_every_purpose_and_path_draws_numpys_stream(numerics, purpose, path):
    assert np.array_equal(numerics.normals(11, purpose, path, 5000),
                          path_generator(11, purpose, path).standard_normal(5000))


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("h", [None, 0.003, 0.0205])
def test_the_native_grid_is_the_python_grid(numerics, scenarios, name, h):
    s = scenarios[name]
    h = s.h if h is None else h
    assert np.array_equal(numerics.grid(s.times, s.T1, s.Tf, h), communication_grid(s.times, s.T1, s.Tf, h))


@pytest.mark.parametrize("seed", [0, THRESHOLD_SEED, 2**63 + 5])
def test_a_plain_seed_draws_numpys_pcg64_of_it(numerics, seed):
    # PCG64(seed): the SeedSequence of the seed alone, no spawn key (the detector's threshold simulation)
    assert np.array_equal(numerics.plain_normals(seed, 200_000), plain_generator(seed).standard_normal(200_000))


# -- the change detector (detector.h) ----------------------------------------------------------------------
@pytest.mark.parametrize("n, count, rank", [(1, 4, 1), (3, 6, 3), (3, 6, 1), (4, 3, 2), (6, 21, 6)])
def test_the_window_fit_and_its_rank_are_numpys(numerics, n, count, rank):
    # full rank, a window along one direction of R^3, and fewer differences than states (count - 1 < n)
    rng = np.random.default_rng(100 * n + count)
    samples = rng.standard_normal((n, rank)) @ rng.standard_normal((rank, count))
    status, Phi, native_rank = numerics.window_fit(samples)
    reference, python_rank = window_fit(samples)
    assert status == 0 and native_rank == python_rank == rank
    assert np.abs(Phi - reference).max() <= 1e-12 * max(1.0, np.abs(reference).max())


@pytest.mark.parametrize("n, calibration, window", [(1, 20, 4), (3, 12, 2), (6, 20, 4)])
def test_the_window_statistic_is_numpys(numerics, n, calibration, window):
    # NumPy sums pairwise where the C sums in order: they agree to rounding times the condition of S and the
    # residuals' offset over their spread (the mean cancels it), and where S is singular (one direction) both give
    # a statistic beyond any threshold
    rng = np.random.default_rng(n)
    for scale, floor, directions in ((1.0, 0.0, n), (1e-6, 1e-20, n), (3.0, 0.0, 1)):
        mix = rng.standard_normal((directions, n))
        residuals = scale * rng.standard_normal((calibration, directions)) @ mix + 2.0
        tested = scale * rng.standard_normal((window, n)) + 2.0
        status, value = numerics.window_statistic(residuals, tested, floor)
        reference = float(window_statistics(residuals, tested, floor))
        assert status == 0
        if directions < n:
            assert min(value, reference) > 1e12 and value == pytest.approx(reference, rel=1e-2)
        else:
            condition = np.linalg.cond(np.cov(residuals.T).reshape(n, n))
            assert value == pytest.approx(reference, rel=100 * EPS * n * condition * (1 + 2.0 / scale))


def test_a_window_statistic_with_no_spread_and_no_floor_is_singular(numerics):
    assert numerics.window_statistic(np.zeros((20, 2)), np.ones((4, 2)))[0] == 1  # DETECTOR_SINGULAR


@pytest.mark.parametrize("n, calibration, window, false_alarm", [(1, 20, 4, 0.01), (2, 20, 2, 0.001)])
def test_the_threshold_is_numpys_simulation_of_it(numerics, n, calibration, window, false_alarm):
    # the same normals in the same order: the statistics agree to rounding, so do their order statistics
    status, value = numerics.detection_threshold(n, calibration, window, false_alarm)
    assert status == 0 and value == pytest.approx(detection_threshold(n, calibration, window, false_alarm), rel=1e-12)
