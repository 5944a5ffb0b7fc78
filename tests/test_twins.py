"""Every routine of the C numerics (``fmus/numerics``) beside its Python twin, listed pair by pair, each pair held to
the other on shared inputs.

The native controller designs what the Python one designs only while the two implementations stay equal. So:

* every function the C headers export is listed in :data:`TWINS` with the Python routine it twins (a C routine
  added without its twin, or a twin removed, fails here);
* every public routine of the Python modules that have a C twin is either a twin or says why it is Python's alone
  (:data:`PYTHON_ONLY`);
* every pair is compared on random and ill-conditioned inputs — by the tests named in :data:`COMPARED_IN`
  (``test_native_numerics``), or by :data:`DIRECT` here.
"""

import ctypes
import importlib
import math
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import test_native_numerics
from conftest import EXAMPLES
from native_numerics import LA_OK, DesignProblem, Inequality, Numerics, _pointer
from fmu_hinf.fmu import native

HEADERS = sorted(native.numerics_folder().glob("*.h"))

TWINS = {
    # linalg.h: the Python twin is numpy / scipy, which the package's numerics call
    "la_mul": "numpy.matmul", "la_mul_tn": "numpy.matmul", "la_mul_nt": "numpy.matmul",
    "la_mul_symmetric": "numpy.matmul", "la_mul_tn_symmetric": "numpy.matmul",
    "la_congruence": "numpy.matmul", "la_copy": "numpy.copy", "la_identity": "numpy.eye",
    "la_symmetrize": "numpy.transpose", "la_norm_max": "numpy.max", "la_norm_1": "numpy.linalg.norm",
    "la_norm_fro": "numpy.linalg.norm", "la_all_finite": "numpy.isfinite", "la_hypot": "math.hypot",
    "la_lu_factor": "scipy.linalg.lu_factor", "la_lu_solve": "scipy.linalg.lu_solve",
    "la_lu_solve_transposed": "scipy.linalg.lu_solve", "la_solve": "numpy.linalg.solve",
    "la_inverse": "numpy.linalg.inv", "la_cholesky": "numpy.linalg.cholesky", "la_sym_eig": "numpy.linalg.eigh",
    "la_eigenvalues": "numpy.linalg.eigvals", "la_svd": "numpy.linalg.svd", "la_lstsq": "numpy.linalg.lstsq",
    "la_transpose": "numpy.transpose", "la_schur": "scipy.linalg.schur",
    "la_lyapunov_schur": "scipy.linalg.lapack.dtrsyl",
    "la_expm": "scipy.linalg.expm", "la_logm": "scipy.linalg.logm",
    # riccati.h
    "gl_solve": "fmu_hinf.synthesis.lyapunov.solve_generalized_lyapunov",
    "mean_square_stable": "fmu_hinf.synthesis.lyapunov.mean_square_stable",
    "ric_terms": "fmu_hinf.core.systems.DissipationInequality.terms",
    "ric_M": "fmu_hinf.core.systems.DissipationInequality.M",
    "ric_control_gain": "fmu_hinf.core.systems.DissipationInequality.control_gain",
    "ric_disturbance_gain": "fmu_hinf.core.systems.DissipationInequality.disturbance_gain",
    "ric_closed_loop": "fmu_hinf.core.systems.DissipationInequality.closed_loop",
    "ric_lq_start": "fmu_hinf.synthesis.riccati.stochastic_lq_solution",
    "ric_solve": "fmu_hinf.synthesis.riccati.solve_riccati",
    "ric_min_rho": "fmu_hinf.synthesis.riccati.min_rho_riccati",
    "ric_find_fold": "fmu_hinf.synthesis.riccati.find_fold",
    "ric_boundary_covariance": "fmu_hinf.synthesis.riccati.boundary_covariance",
    # synthesis.h
    "design_from_samples": "fmu_hinf.synthesis.pipeline.design_from_samples",
    "worst_case_gain": "fmu_hinf.core.systems.worst_case_gain",
    # streams.h, signals.h
    "stream_seed": "fmu_hinf.core.streams.path_generator",
    "stream_seed_plain": "fmu_hinf.core.streams.plain_generator",
    "stream_normal": "numpy.random.Generator.standard_normal",
    "signal_start": "fmu_hinf.core.signals.SignalStream",
    "signal_value": "fmu_hinf.core.signals.SignalStream.value",
    # timegrid.h
    "same_time": "fmu_hinf.core.grid.same_time", "time_tolerance": "fmu_hinf.core.grid.time_tolerance",
    "stage_at": "fmu_hinf.dynamics.controller.stage_at",
    # the C grid is walked a point at a time (grid_events, then grid_locate), never held whole
    "grid_events": "fmu_hinf.core.grid.communication_grid", "grid_locate": "fmu_hinf.core.grid.locate",
    "grid_most_steps": "fmu_hinf.core.grid.most_steps",
    "interpolate": "numpy.interp",
    # detector.h: an adapting controller's change detector
    "detector_fit": "fmu_hinf.core.adaptation.window_fit",
    "detector_statistic": "fmu_hinf.core.adaptation.window_statistics",
    "detector_threshold": "fmu_hinf.core.adaptation.detection_threshold",
}
"""C routine → the Python routine it twins (dotted)."""

COMPARED_IN = {
    "la_solve": ("test_lu_solve_is_backward_stable_and_matches_numpy",
                 "test_lu_solve_on_any_scaled_matrix_is_singular_or_backward_stable"),
    "la_cholesky": ("test_cholesky_matches_numpy", "test_cholesky_refuses_an_indefinite_matrix"),
    "la_sym_eig": ("test_symmetric_eigenvalues_and_vectors_match_numpy",),
    "la_eigenvalues": ("test_general_eigenvalues_match_numpy",),
    "la_schur": ("test_the_real_schur_form_is_scipys",),
    "la_lyapunov_schur": ("test_the_lyapunov_solve_on_a_schur_form_is_dtrsyls",),
    "la_svd": ("test_svd_matches_numpy", "test_svd_of_an_exactly_rank_one_matrix_converges"),
    "la_lstsq": ("test_least_squares_is_numpys_minimum_norm_solution",),
    "la_expm": ("test_matrix_exponential_matches_scipy", "test_matrix_exponential_of_a_nilpotent_matrix_is_its_finite_series"),
    "la_logm": ("test_matrix_logarithm_inverts_the_exponential_and_matches_scipy",
                "test_matrix_logarithm_refuses_a_negative_real_eigenvalue"),
    "gl_solve": ("test_generalized_lyapunov_solves_match_the_python_solver",),
    "mean_square_stable": ("test_mean_square_stability_agrees_with_python",),
    "ric_find_fold": ("test_the_fold_of_theorem_3_equals_the_python_fold",
                      "test_above_the_dense_limit_the_native_fold_equals_the_python_fold"),
    "design_from_samples": ("test_the_native_design_equals_the_python_design",
                            "test_a_60_state_plant_designs_natively_with_certificates_as_the_python_design_does",
                            "test_a_min_norm_gain_walked_on_the_operator_route_equals_the_python_one",
                            "test_a_min_norm_gain_below_the_open_loop_level_equals_the_python_one",
                            "test_a_failed_native_design_says_what_the_python_design_says"),
    "stream_seed": ("test_every_purpose_and_path_draws_numpys_stream",),
    "stream_seed_plain": ("test_a_plain_seed_draws_numpys_pcg64_of_it",),
    "detector_fit": ("test_the_window_fit_and_its_rank_are_numpys",),
    "detector_statistic": ("test_the_window_statistic_is_numpys",
                           "test_a_window_statistic_with_no_spread_and_no_floor_is_singular"),
    "detector_threshold": ("test_the_threshold_is_numpys_simulation_of_it",),
    "stream_normal": ("test_a_million_draws_equal_numpys_bit_for_bit",),
    "grid_events": ("test_the_native_grid_is_the_python_grid",),
    "grid_locate": ("test_the_native_grid_is_the_python_grid",),
}
"""C routine → the tests of ``test_native_numerics`` that hold it to its twin."""

TWINNED_MODULES = ("fmu_hinf.core.grid", "fmu_hinf.core.streams", "fmu_hinf.core.adaptation",
                   "fmu_hinf.synthesis.lyapunov", "fmu_hinf.synthesis.riccati", "fmu_hinf.synthesis.pipeline")
"""The Python modules the C numerics twin: each public routine in them has a C twin or a reason below."""

PYTHON_ONLY = {
    "fmu_hinf.synthesis.lyapunov.LyapunovFailure": "an exception; the C side returns a status",
    "fmu_hinf.synthesis.lyapunov.LyapunovOperator": "the operator on one Schur form; in C riccati.c's static Lyapunov, "
                                                    "whose exported parts la_schur and la_lyapunov_schur twin "
                                                    "scipy's schur and dtrsyl",
    "fmu_hinf.synthesis.lyapunov.pack": "the packed Kronecker operator of the Python solver; gl_solve's dense "
                                        "solve forms its own",
    "fmu_hinf.synthesis.lyapunov.unpack": "as pack",
    "fmu_hinf.synthesis.lyapunov.packed_operator": "as pack",
    "fmu_hinf.synthesis.lyapunov.symmetric_packing": "as pack",
    "fmu_hinf.synthesis.riccati.RiccatiFailure": "an exception; the C side returns RIC_FAILED with the reason",
    "fmu_hinf.synthesis.riccati.RiccatiSolution": "a result record; C fills RiccatiResult",
    "fmu_hinf.synthesis.riccati.Fold": "a result record; C fills FoldResult",
    "fmu_hinf.synthesis.riccati.default_start": "ric_solve takes a NULL start for it",
    "fmu_hinf.synthesis.pipeline.Design": "a result record; C fills DesignResult",
    "fmu_hinf.synthesis.pipeline.design_from_estimate": "design_from_samples estimates and designs in one call",
    "fmu_hinf.synthesis.pipeline.design_for_reference": "an oracle of the studies, told the true Ar; no FMU has it",
    "fmu_hinf.synthesis.pipeline.design_scenario": "reads a Scenario; the FMU's parameters are its form in C",
    "fmu_hinf.core.adaptation.ReferenceChange": "a scenario's record; the reference FMU's parameters are its form in C",
    "fmu_hinf.core.adaptation.reference_change": "reads a scenario file's table",
    "fmu_hinf.core.adaptation.AdaptationOptions": "its checks are the controller model's (model.c, not the numerics), "
                                                  "held to these by test_native_adaptation's refusal tests",
}
"""A public routine of a twinned module that has no C twin, and why."""


def exported(headers=HEADERS) -> set[str]:
    """The functions the numerics headers declare (comments, macros, typedefs and struct bodies left out)."""
    names = set()
    for header in headers:
        text = re.sub(r"/\*.*?\*/", "", header.read_text(encoding="utf-8"), flags=re.S)
        text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
        while re.search(r"\{[^{}]*\}", text):
            text = re.sub(r"\{[^{}]*\}", "", text)
        for statement in text.split(";"):
            declaration = re.match(r"\s*(?!typedef\b)[A-Za-z_][\w\s*]*?\b(\w+)\s*\(", statement)
            if declaration:
                names.add(declaration.group(1))
    return names


def unlisted(routines: set[str], twins: dict) -> list[str]:
    """The routines that have no listed twin, sorted."""
    return sorted(set(routines) - set(twins))


def resolve(dotted: str):
    """The object a dotted name names (a module's attribute, a class's method)."""
    parts = dotted.split(".")
    for split in range(len(parts), 0, -1):
        try:
            target = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for part in parts[split:]:
            target = getattr(target, part)
        return target
    raise ImportError(dotted)


def test_every_routine_the_c_headers_export_is_listed_with_its_python_twin():
    routines = exported()
    assert len(routines) > 40  # the parser found the headers' declarations
    assert unlisted(routines, TWINS) == []
    assert sorted(set(TWINS) - routines) == []  # and nothing listed that C no longer has


def test_a_routine_left_out_of_the_list_is_found():
    # the list test itself: take any one pair out and it must be named
    routines = exported()
    for name in ("la_svd", "ric_find_fold", "design_from_samples", "grid_locate"):
        assert unlisted(routines, {c: p for c, p in TWINS.items() if c != name}) == [name]


def test_every_python_twin_exists():
    for c, python in TWINS.items():
        assert callable(resolve(python)), (c, python)


def test_every_pair_is_compared_on_shared_inputs():
    assert set(COMPARED_IN) | set(DIRECT) == set(TWINS)
    for c, tests in COMPARED_IN.items():
        for name in tests:
            assert callable(getattr(test_native_numerics, name, None)), (c, name)


def test_every_public_routine_of_a_twinned_python_module_has_a_c_twin_or_a_reason():
    twinned = set(TWINS.values())
    for module_name in TWINNED_MODULES:
        module = importlib.import_module(module_name)
        for name, value in vars(module).items():
            if name.startswith("_") or getattr(value, "__module__", None) != module_name or not callable(value):
                continue
            dotted = f"{module_name}.{name}"
            assert dotted in twinned or dotted in PYTHON_ONLY, f"{dotted} has no C twin and no reason it needs none"
    assert not set(PYTHON_ONLY) & twinned  # a reason only where there is no twin


# -- the pairs compared here: the routines test_native_numerics does not call directly ------------------

_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


@pytest.fixture(scope="module")
def numerics(tmp_path_factory):
    return Numerics(tmp_path_factory.mktemp("twins"))


def _c(array) -> np.ndarray:
    """A C-ordered float64 copy (the C routines write into their arrays)."""
    return np.array(array, dtype=float, order="C")


def _shapes():
    """Random and ill-conditioned operands: (A, B) pairs of compatible shapes."""
    rng = np.random.default_rng(7)
    yield rng.standard_normal((3, 4)), rng.standard_normal((4, 5))
    yield 1e150 * rng.standard_normal((7, 7)), 1e-150 * rng.standard_normal((7, 7))
    yield test_native_numerics.conditioned(12, 1e12, rng), rng.standard_normal((12, 2))


def _products(numerics):
    for A, B in _shapes():
        m, k, n = A.shape[0], A.shape[1], B.shape[1]
        for function, left, right, expected in (("la_mul", A, B, A @ B), ("la_mul_tn", A.T.copy(), B, A @ B),
                                                ("la_mul_nt", A, B.T.copy(), A @ B)):
            out = np.zeros((m, n))
            getattr(numerics.lib, function)(m, k, n, _pointer(_c(left)), _pointer(_c(right)), _pointer(out))
            assert np.abs(out - expected).max() <= 1e-14 * np.abs(A).max() * np.abs(B).max() * k, function
        # the second product of a congruence A X A' (A' X A), whose result is symmetric: computed half and mirrored
        G = np.random.default_rng(k).standard_normal((k, k))
        X = G @ G.T
        for function, left, right, expected in (("la_mul_symmetric", A, X @ A.T, A @ X @ A.T),
                                                ("la_mul_tn_symmetric", A.T.copy(), X @ A.T, A @ X @ A.T)):
            out = np.zeros((m, m))
            getattr(numerics.lib, function)(m, k, _pointer(_c(left)), _pointer(_c(right)), _pointer(out))
            assert np.array_equal(out, out.T), function
            assert np.abs(out - expected).max() <= 1e-14 * np.abs(A).max() ** 2 * np.abs(X).max() * k * k, function


def _congruence(numerics):
    rng = np.random.default_rng(8)
    A, X = rng.standard_normal((5, 3)), rng.standard_normal((5, 5))
    out = np.zeros((3, 3))
    numerics.lib.la_congruence(5, 3, _pointer(_c(A)), _pointer(_c(X)), _pointer(out))
    assert np.allclose(out, A.T @ X @ A, rtol=1e-13, atol=1e-13)


def _hypot(numerics):
    # within 3 ulps of the correctly rounded math.hypot (the quotient, the square root and the product each round),
    # with no overflow or underflow on the way, and C99's special values
    hypot = numerics.lib.la_hypot
    hypot.restype, hypot.argtypes = ctypes.c_double, [ctypes.c_double, ctypes.c_double]
    rng = np.random.default_rng(11)
    pairs = rng.standard_normal((20000, 2)) * 10.0 ** rng.integers(-300, 300, (20000, 2))
    pairs = np.vstack([pairs, [[3.0, 4.0], [0.0, -0.0], [-5e-324, 5e-324], [1e308, 1e308], [1.0, 1e-200]]])
    for a, b in pairs:
        want = math.hypot(a, b)
        assert abs(hypot(a, b) - want) <= 3 * math.ulp(want), (a, b)
    assert hypot(3.0, 4.0) == 5.0 and math.isinf(hypot(1.7e308, 1.7e308))
    assert hypot(math.inf, math.nan) == math.inf and hypot(math.nan, -math.inf) == math.inf
    assert math.isnan(hypot(math.nan, 1.0)) and math.isnan(hypot(1.0, math.nan))


def _elementwise(numerics):
    rng = np.random.default_rng(9)
    A = rng.standard_normal((4, 6))
    lib = numerics.lib
    for function in ("la_norm_max", "la_norm_1", "la_norm_fro"):
        getattr(lib, function).restype = ctypes.c_double
    assert lib.la_norm_max(A.size, _pointer(_c(A))) == np.abs(A).max()
    assert lib.la_norm_1(4, 6, _pointer(_c(A))) == pytest.approx(np.linalg.norm(A, 1), rel=1e-15)
    assert lib.la_norm_fro(A.size, _pointer(_c(A))) == pytest.approx(np.linalg.norm(A), rel=1e-15)
    bad = _c(A)
    bad[2, 3] = np.inf
    assert lib.la_all_finite(A.size, _pointer(_c(A))) == 1 and lib.la_all_finite(A.size, _pointer(bad)) == 0
    copy, eye, transposed = np.zeros_like(A), np.zeros((5, 5)), np.zeros((6, 4))
    lib.la_copy(A.size, _pointer(_c(A)), _pointer(copy))
    lib.la_identity(5, _pointer(eye))
    lib.la_transpose(4, 6, _pointer(_c(A)), _pointer(transposed))
    assert np.array_equal(copy, A) and np.array_equal(eye, np.eye(5)) and np.array_equal(transposed, A.T)
    S = _c(rng.standard_normal((5, 5)))
    expected = (S + S.T) / 2
    lib.la_symmetrize(5, _pointer(S))
    assert np.allclose(S, expected, rtol=1e-15, atol=0)


def _lu(numerics):
    rng = np.random.default_rng(10)
    for n, condition in ((6, 1.0), (12, 1e10)):
        A = test_native_numerics.conditioned(n, condition, rng)
        LU, piv = _c(A), np.zeros(n, dtype=np.intc)
        assert numerics.lib.la_lu_factor(n, _pointer(LU), piv.ctypes.data_as(_I)) == LA_OK
        b = rng.standard_normal(n)
        x, y = _c(b), _c(b)
        numerics.lib.la_lu_solve(n, _pointer(LU), piv.ctypes.data_as(_I), _pointer(x), 1)
        numerics.lib.la_lu_solve_transposed(n, _pointer(LU), piv.ctypes.data_as(_I), _pointer(y))
        factors = scipy.linalg.lu_factor(A)
        scale = condition * 1e-14 * n
        assert np.abs(x - scipy.linalg.lu_solve(factors, b)).max() <= scale * np.abs(x).max()
        assert np.abs(y - scipy.linalg.lu_solve(factors, b, trans=1)).max() <= scale * np.abs(y).max()
        inverse = np.zeros((n, n))
        assert numerics.lib.la_inverse(n, _pointer(_c(A)), _pointer(inverse)) == LA_OK
        assert np.abs(inverse - np.linalg.inv(A)).max() <= scale * np.abs(inverse).max()


def _inequality_parts(numerics, designs):
    lib = numerics.lib
    for name in EXAMPLES:
        design = designs[name]
        h = design.system.theorem2()
        m, nu, nv = h.size, h.B.shape[1], h.B1.shape[1]
        arrays = [numerics._in(getattr(h, key)) for key in ("A", "A1", "B1", "B2", "Q", "B", "R")]
        ineq = Inequality(m, nu, nv, *[_pointer(array) for array in arrays])
        P, rho = numerics._in(design.P2), design.rho
        terms, M, K, L = np.zeros((5, m, m)), np.zeros((nv, nv)), np.zeros((nu, m)), np.zeros((nv, m))
        closed, closed1 = np.zeros((m, m)), np.zeros((m, m))
        lib.ric_M.argtypes = [ctypes.c_void_p, _D, ctypes.c_double, _D]
        assert lib.ric_terms(ctypes.byref(ineq), _pointer(P), ctypes.c_double(rho), _pointer(terms)) == 0
        lib.ric_M(ctypes.byref(ineq), _pointer(P), rho, _pointer(M))
        assert lib.ric_control_gain(ctypes.byref(ineq), _pointer(P), _pointer(K)) == 0
        assert lib.ric_disturbance_gain(ctypes.byref(ineq), _pointer(P), ctypes.c_double(rho), _pointer(L)) == 0
        assert lib.ric_closed_loop(ctypes.byref(ineq), _pointer(P), ctypes.c_double(rho), _pointer(closed),
                                   _pointer(closed1)) == 0
        scale = lambda X: 1e-12 * max(1.0, np.abs(X).max())  # noqa: E731
        for got, want in zip(terms, h.terms(P, rho)):
            assert np.abs(got - want).max() <= scale(want), name
        for got, want in ((M, h.M(P, rho)), (K, h.control_gain(P)), (L, h.disturbance_gain(P, rho)),
                          (closed, h.closed_loop(P, rho)[0]), (closed1, h.closed_loop(P, rho)[1])):
            assert np.abs(got - want).max() <= scale(want), name


def _riccati_route(numerics, designs):
    from fmu_hinf.synthesis.riccati import (boundary_covariance, min_rho_riccati, solve_riccati,
                                            stochastic_lq_solution)
    lib = numerics.lib

    class RiccatiResult(ctypes.Structure):
        _fields_ = [("rho", ctypes.c_double), ("margin", ctypes.c_double), ("residual", ctypes.c_double),
                    ("iterations", ctypes.c_int), ("reason", ctypes.c_char * 200)]

    for name in EXAMPLES:
        design = designs[name]
        h = design.system.theorem2()
        m, nu, nv = h.size, h.B.shape[1], h.B1.shape[1]
        arrays = [numerics._in(getattr(h, key)) for key in ("A", "A1", "B1", "B2", "Q", "B", "R")]
        ineq = Inequality(m, nu, nv, *[_pointer(array) for array in arrays])
        start, P, result = np.zeros((m, m)), np.zeros((m, m)), RiccatiResult()
        assert lib.ric_lq_start(ctypes.byref(ineq), ctypes.c_double(1e-6), _pointer(start)) == 0
        want = stochastic_lq_solution(h, margin=1e-6)
        assert np.abs(start - want).max() <= 1e-9 * np.abs(want).max(), name
        assert lib.ric_solve(ctypes.byref(ineq), ctypes.c_double(design.rho), None, ctypes.c_double(1e-6),
                             ctypes.c_double(1e-11), 60, _pointer(P), ctypes.byref(result)) == 0
        want = solve_riccati(h, design.rho, margin=1e-6).P
        assert np.abs(P - want).max() <= 1e-9 * np.abs(want).max(), name
        smallest = ctypes.c_double()
        assert lib.ric_min_rho(ctypes.byref(ineq), ctypes.c_double(design.rho), ctypes.c_double(1e-7),
                               ctypes.c_double(1e-6), ctypes.c_double(-1.0), ctypes.byref(smallest), _pointer(P),
                               ctypes.byref(result)) == 0
        assert smallest.value == pytest.approx(min_rho_riccati(h, design.rho, margin=1e-6)[0], rel=1e-6), name
        bounded = design.system.theorem3(np.zeros_like(design.K3), effort=True)
        status, fold, P3, _ = numerics.find_fold(bounded, 1.0, 1e-6)
        assert status == 0
        arrays3 = [numerics._in(getattr(bounded, key)) for key in ("A", "A1", "B1", "B2", "Q")]
        ineq3 = Inequality(bounded.size, 0, bounded.B1.shape[1],
                                                *[_pointer(array) for array in arrays3], None, None)
        S = np.zeros_like(P3)
        trial = fold.rho * (1 + 1e-7)
        near = solve_riccati(bounded, trial, margin=1e-6)
        assert lib.ric_boundary_covariance(ctypes.byref(ineq3), _pointer(numerics._in(near.P)), ctypes.c_double(trial),
                                           _pointer(S)) == 0
        want = boundary_covariance(bounded, near)
        assert np.abs(S - want).max() <= 1e-6 * np.abs(want).max(), name


def _worst_case(numerics, designs, scenarios):
    from fmu_hinf.core.systems import worst_case_gain
    lib = numerics.lib
    for name in EXAMPLES:
        scenario, design = scenarios[name], designs[name]
        plant = scenario.plant
        problem = DesignProblem(
            scenario.n, plant.nu, plant.nv1, plant.nv2, scenario.B3.shape[1],
            *[_pointer(numerics._in(matrix)) for matrix in (plant.A, plant.B, plant.B1, plant.A1, plant.B2,
                                                           scenario.B3, scenario.Q, scenario.R)],
            design.rho, 0.0, 1e-6, 1, 1)
        L = np.zeros((scenario.nv, 2 * scenario.n))
        assert lib.worst_case_gain(ctypes.byref(problem), _pointer(numerics._in(design.P2)), _pointer(L)) == 0
        want = worst_case_gain(plant, scenario.B3, design.P2, design.rho)
        assert np.abs(L - want).max() <= 1e-12 * max(1.0, np.abs(want).max()), name


def _time(numerics):
    from fmu_hinf.core.grid import same_time, time_tolerance
    from fmu_hinf.dynamics.controller import stage_at
    lib = numerics.lib
    lib.time_tolerance.restype = ctypes.c_double
    lib.same_time.argtypes = [ctypes.c_double, ctypes.c_double]
    lib.time_tolerance.argtypes = [ctypes.c_double]
    lib.stage_at.argtypes = [ctypes.c_double] * 3
    for a, b in ((3.0, 2.99999999999998), (0.1, 0.1 + 2e-10), (1e6, 1e6 + 1e-3), (0.0, 1e-8), (-2.0, -2.0)):
        assert bool(lib.same_time(a, b)) == same_time(a, b) and lib.time_tolerance(a) == time_tolerance(a)
    for t in (0.5, 1.0 - 1e-12, 1.0, 2.9, 3.0, 3.0 - 1e-10, 7.0):
        assert lib.stage_at(t, 1.0, 3.0) == stage_at(t, 1.0, 3.0), t


def _most_steps(numerics):
    from fmu_hinf.core.grid import most_steps
    lib = numerics.lib
    lib.grid_most_steps.restype = ctypes.c_double
    lib.grid_most_steps.argtypes = [_D, ctypes.c_int, ctypes.c_double, _I]
    for events, h in (([0.0, 1.0, 3.0], 0.5), ([0.0, 0.05, 0.1, 3.0, 6.0], 0.0205), ([0.0, 3.0, 6.0], 1e-9),
                      ([0.0, 1e44], 0.01), ([0.0, 1.0], float("nan")), ([0.0, 1.0, 2.0], 1e-300)):
        segment = ctypes.c_int()
        got = lib.grid_most_steps(_pointer(_c(events)), len(events), h, ctypes.byref(segment))
        want, index = most_steps(np.array(events), h)
        assert (got == want or (np.isnan(got) and np.isnan(want))) and segment.value == index, (events, h)


def _interpolation(numerics):
    lib = numerics.lib
    lib.interpolate.restype = ctypes.c_double
    lib.interpolate.argtypes = [ctypes.c_double, _D, _D, ctypes.c_int, ctypes.c_int]
    xs, ys = _c([0.0, 0.5, 2.0, 2.0, 3.0]), _c([[1.0, 10.0], [2.0, 20.0], [0.0, 0.0], [5.0, 50.0], [4.0, 40.0]])
    for x in (-1.0, 0.0, 0.25, 1.9, 2.0, 2.5, 3.0, 9.0):
        for column in (0, 1):
            got = lib.interpolate(x, _pointer(xs), ys[:, column:].ctypes.data_as(_D), 5, 2)
            assert got == np.interp(x, xs, ys[:, column]), (x, column)


def _signals(numerics, scenarios):
    # the ExogenousSource draws its disturbances through signal_start / signal_value: the native FMUs' v1, v2, v3
    # equal SignalStream's at every point (every kind of signal in the examples, noise included)
    from fmu_hinf.core.signals import SignalStream
    import json
    from fmu_hinf.cosim.unit import Unit
    from fmu_hinf.fmu.build import build_fmus
    from fmu_hinf.fmu.platforms import host_platform
    import tempfile
    scenario = scenarios["example2"]
    with tempfile.TemporaryDirectory() as folder:
        fmus = build_fmus(scenario, folder, native=True, check=False, platforms=[host_platform(2)])  # what runs here
        times = scenario.grid()[:60]
        with Unit(fmus["exogenous"], "signals") as unit:
            unit.initialize(float(times[0]))
            values = []
            for t, h in zip(times[:-1], np.diff(times)):
                values.append([unit.get(name).copy() for name in ("v1", "v2", "v3")])
                unit.do_step(float(t), float(h))
    for index, name in enumerate(("v1", "v2", "v3")):
        stream = SignalStream(scenario.disturbances[name], scenario.seed, 0)
        want = np.array([stream.value(float(t)) for t in times[:-1]])
        got = np.array([row[index] for row in values])
        assert np.abs(got - want).max() <= 1e-15 * max(1.0, np.abs(want).max()), (name, json.dumps(got.tolist()[:3]))


DIRECT = {
    "la_mul": _products, "la_mul_tn": _products, "la_mul_nt": _products, "la_mul_symmetric": _products,
    "la_mul_tn_symmetric": _products, "la_congruence": _congruence,
    "la_copy": _elementwise, "la_identity": _elementwise, "la_transpose": _elementwise, "la_symmetrize": _elementwise,
    "la_norm_max": _elementwise, "la_hypot": _hypot,
    "la_norm_1": _elementwise, "la_norm_fro": _elementwise, "la_all_finite": _elementwise,
    "la_lu_factor": _lu, "la_lu_solve": _lu, "la_lu_solve_transposed": _lu, "la_inverse": _lu,
    "ric_terms": _inequality_parts, "ric_M": _inequality_parts, "ric_control_gain": _inequality_parts,
    "ric_disturbance_gain": _inequality_parts, "ric_closed_loop": _inequality_parts,
    "ric_lq_start": _riccati_route, "ric_solve": _riccati_route, "ric_min_rho": _riccati_route,
    "ric_boundary_covariance": _riccati_route, "worst_case_gain": _worst_case,
    "same_time": _time, "time_tolerance": _time, "stage_at": _time, "interpolate": _interpolation,
    "grid_most_steps": _most_steps,
    "signal_start": _signals, "signal_value": _signals,
}
"""C routine → the comparison with its twin made here."""


@pytest.mark.parametrize("check", sorted(set(DIRECT.values()), key=lambda check: check.__name__),
                         ids=lambda check: check.__name__.strip("_"))
def test_the_pair_agrees(numerics, designs, scenarios, check):
    available = {"numerics": numerics, "designs": designs, "scenarios": scenarios}
    check(*[available[name] for name in check.__code__.co_varnames[:check.__code__.co_argcount]])


def test_the_c_headers_are_where_the_list_looks(tmp_path):
    # the parser on a header of known content: a declaration over two lines, a pointer result, a macro, a comment
    header = tmp_path / "probe.h"
    header.write_text("/* int commented(void); */\n#define MACRO(x) (x)\nint first(int a,\n          double *b);\n"
                      "const double *second(void);\ntypedef struct { int m; } Thing;\nvoid third(const Thing *t);\n")
    assert exported([header]) == {"first", "second", "third"}
    assert Path(native.numerics_folder()).is_dir() and HEADERS
