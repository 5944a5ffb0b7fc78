"""The native FMUs' shared C numerics (fmus/numerics), compiled once into a library the tests call via ctypes.

The FMUs compile the same files; here they are built without hidden visibility so that every routine
can be called, together with tests/native/harness.c (loops that would cost one ctypes call per element).
"""

from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

import numpy as np

from fmu_hinf.fmu import native

SOURCES = ("linalg.c", "riccati.c", "synthesis.c", "timegrid.c", "streams.c", "signals.c", "detector.c")
HEADERS = ("linalg.h", "riccati.h", "synthesis.h", "timegrid.h", "streams.h", "signals.h", "detector.h")
HARNESS = Path(__file__).parent / "native" / "harness.c"
LA_OK, LA_SINGULAR, LA_NOT_CONVERGED, LA_NO_MEMORY, LA_DOMAIN = range(5)
DESIGN_OK = 0

_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


class Inequality(ctypes.Structure):
    _fields_ = [("m", ctypes.c_int), ("nu", ctypes.c_int), ("nv", ctypes.c_int)] + [
        (name, _D) for name in ("A", "A1", "B1", "B2", "Q", "B", "R")]


class FoldResult(ctypes.Structure):
    _fields_ = [("rho", ctypes.c_double), ("newton_steps", ctypes.c_int), ("has_phi", ctypes.c_int)]


class DesignProblem(ctypes.Structure):
    _fields_ = ([(name, ctypes.c_int) for name in ("n", "nu", "nv1", "nv2", "nv3")]
                + [(name, _D) for name in ("A", "B", "B1", "A1", "B2", "B3", "Q", "R")]
                + [(name, ctypes.c_double) for name in ("rho", "discount", "margin")]
                + [(name, ctypes.c_int) for name in ("estimator", "theorem3")])


DESIGN_ARRAYS = ("Ar_hat", "K2", "K3", "P2", "P3", "L2", "L3")


class DesignResult(ctypes.Structure):
    _fields_ = ([(name, _D) for name in DESIGN_ARRAYS]
                + [(name, ctypes.c_double) for name in ("cert2_max_eig", "cert3_max_eig", "cert2_min_eig_M",
                                                        "cert3_min_eig_M", "rho_K3")]
                + [("rank_deficient", ctypes.c_int), ("cert3_passed", ctypes.c_int)])


def _pointer(array: np.ndarray):
    return array.ctypes.data_as(_D)


class Numerics:
    """Python calls into the compiled library; arrays in and out are float64, row-major."""

    def __init__(self, folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        for name in SOURCES + HEADERS:
            shutil.copyfile(native.numerics_folder() / name, folder / name)
        (folder / "ziggurat.h").write_text(native.ziggurat_header(), encoding="utf-8")
        for name, text in native.generated_headers().items():
            (folder / name).write_text(text, encoding="utf-8")
        shutil.copyfile(HARNESS, folder / HARNESS.name)
        library = folder / "libfmuhinf_numerics.so"
        flags = tuple(flag for flag in native.COMPILER_FLAGS if flag != "-fvisibility=hidden")
        native.compile_binary(folder, [*SOURCES, HARNESS.name], library, flags=flags)
        self.lib = ctypes.CDLL(str(library))
        self.lib.harness_normals.argtypes = [ctypes.c_uint64, ctypes.c_uint64, ctypes.c_uint64, _D, ctypes.c_size_t]
        self.lib.harness_plain_normals.argtypes = [ctypes.c_uint64, _D, ctypes.c_size_t]
        self._keep: list[np.ndarray] = []

    def _in(self, array) -> np.ndarray:
        array = np.ascontiguousarray(array, dtype=float)
        self._keep.append(array)
        return array

    # -- linalg.h -------------------------------------------------------------------
    def solve(self, A, B):
        A, X = self._in(A), self._in(B).copy()
        nrhs = 1 if X.ndim == 1 else X.shape[1]
        return self.lib.la_solve(A.shape[0], _pointer(A), _pointer(X), nrhs), X

    def cholesky(self, A):
        L = self._in(A).copy()
        return self.lib.la_cholesky(L.shape[0], _pointer(L)), L

    def sym_eig(self, A):
        A = self._in(A)
        w, V = np.zeros(A.shape[0]), np.zeros_like(A)
        return self.lib.la_sym_eig(A.shape[0], _pointer(A), _pointer(w), _pointer(V)), w, V

    def eigenvalues(self, A):
        A = self._in(A)
        real, imaginary = np.zeros(A.shape[0]), np.zeros(A.shape[0])
        status = self.lib.la_eigenvalues(A.shape[0], _pointer(A), _pointer(real), _pointer(imaginary))
        return status, real + 1j * imaginary

    def schur(self, A):
        A = self._in(A)
        n = A.shape[0]
        T, U, real, imaginary = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n), np.zeros(n)
        status = self.lib.la_schur(n, _pointer(A), _pointer(T), _pointer(U), _pointer(real), _pointer(imaginary))
        return status, T, U, real + 1j * imaginary

    def lyapunov_schur(self, T, C):
        T, C = self._in(T), self._in(C)
        X = np.zeros_like(C)
        self.lib.la_lyapunov_schur(T.shape[0], _pointer(T), _pointer(C), _pointer(X))
        return X

    def svd(self, A):
        A = self._in(A)
        m, n = A.shape
        U, s, V = np.zeros((m, n)), np.zeros(n), np.zeros((n, n))
        return self.lib.la_svd(m, n, _pointer(A), _pointer(U), _pointer(s), _pointer(V)), U, s, V

    def lstsq(self, A, B):
        A, B = self._in(A), self._in(B)
        m, n = A.shape
        r = 1 if B.ndim == 1 else B.shape[1]
        X, rank = np.zeros((n, r)), ctypes.c_int()
        status = self.lib.la_lstsq(m, n, r, _pointer(A), _pointer(B), _pointer(X), ctypes.byref(rank))
        return status, X.reshape((n,) if B.ndim == 1 else (n, r)), rank.value

    def expm(self, A):
        A = self._in(A)
        E = np.zeros_like(A)
        return self.lib.la_expm(A.shape[0], _pointer(A), _pointer(E)), E

    def logm(self, A):
        A = self._in(A)
        L = np.zeros_like(A)
        return self.lib.la_logm(A.shape[0], _pointer(A), _pointer(L)), L

    # -- riccati.h ------------------------------------------------------------------
    def gl_solve(self, A, N, Q, kronecker: int = -1):
        A, N, Q = self._in(A), self._in(N), self._in(Q)
        X = np.zeros_like(A)
        return self.lib.gl_solve(A.shape[0], _pointer(A), _pointer(N), _pointer(Q), _pointer(X), kronecker), X

    def mean_square_stable(self, A, N) -> bool:
        A, N = self._in(A), self._in(N)
        return bool(self.lib.mean_square_stable(A.shape[0], _pointer(A), _pointer(N)))

    def inequality(self, h) -> Inequality:
        """The C twin of a bounded-real :class:`~fmu_hinf.core.systems.DissipationInequality` (no control player)."""
        arrays = [self._in(getattr(h, name)) for name in ("A", "A1", "B1", "B2", "Q")]
        return Inequality(h.size, 0, h.B1.shape[1], *[_pointer(a) for a in arrays], None, None)

    def find_fold(self, h, rho_start: float, margin: float):
        inequality = self.inequality(h)
        m, nv = h.size, h.B1.shape[1]
        P, phi, S, L = np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)), np.zeros((nv, m))
        result = FoldResult()
        status = self.lib.ric_find_fold(ctypes.byref(inequality), ctypes.c_double(rho_start), ctypes.c_double(margin),
                                        0, _pointer(P), _pointer(phi), _pointer(S), _pointer(L), ctypes.byref(result))
        return status, result, P, S

    # -- synthesis.h ----------------------------------------------------------------
    def design(self, scenario, *, rho=None, estimator=None, theorem3=None):
        """design_from_samples on a scenario's samples: (status, message, {name: array}, DesignResult)."""
        from fmu_hinf.core.options import ESTIMATOR, THEOREM3
        plant, n, nu, nv = scenario.plant, scenario.n, scenario.plant.nu, scenario.nv
        options = scenario.design
        problem = DesignProblem(
            n, nu, plant.nv1, plant.nv2, scenario.B3.shape[1],
            *[_pointer(self._in(matrix)) for matrix in (plant.A, plant.B, plant.B1, plant.A1, plant.B2, scenario.B3,
                                                       scenario.Q, scenario.R)],
            scenario.rho if rho is None else rho, options.discount, options.margin,
            ESTIMATOR.code(estimator or options.estimator), THEOREM3.code(theorem3 or options.theorem3))
        shapes = {"Ar_hat": (n, n), "K2": (nu, 2 * n), "K3": (nu, n), "P2": (2 * n, 2 * n), "P3": (2 * n, 2 * n),
                  "L2": (nv, 2 * n), "L3": (nv, 2 * n)}
        out = {name: np.zeros(shape) for name, shape in shapes.items()}
        result = DesignResult(*[_pointer(out[name]) for name in DESIGN_ARRAYS])
        message = ctypes.create_string_buffer(4096)
        times, samples = self._in(scenario.times), self._in(scenario.Xr.T)
        status = self.lib.design_from_samples(ctypes.byref(problem), times.size, _pointer(times), _pointer(samples),
                                              ctypes.byref(result), message, len(message))
        return status, message.value.decode("utf-8"), out, result

    # -- streams.h, timegrid.h (through the harness) ----------------------------------
    def normals(self, seed: int, purpose: int, path: int, count: int) -> np.ndarray:
        out = np.empty(count)
        self.lib.harness_normals(seed, purpose, path, _pointer(out), count)
        return out

    def plain_normals(self, seed: int, count: int) -> np.ndarray:
        out = np.empty(count)
        self.lib.harness_plain_normals(seed, _pointer(out), count)
        return out

    # -- detector.h -------------------------------------------------------------------
    def window_fit(self, samples):
        """detector_fit on samples as window_fit takes them (n × S, one column each): (status, Φ̂, rank)."""
        rows = self._in(np.asarray(samples, dtype=float).T)
        n = rows.shape[1]
        Phi, rank = np.zeros((n, n)), ctypes.c_int()
        status = self.lib.detector_fit(n, rows.shape[0], _pointer(rows), _pointer(Phi), ctypes.byref(rank))
        return status, Phi, rank.value

    def window_statistic(self, calibration, window, floor: float = 0.0):
        """detector_statistic on one window: calibration (M, n), window (w, n); (status, T)."""
        calibration, window = self._in(calibration), self._in(window)
        value = ctypes.c_double()
        status = self.lib.detector_statistic(calibration.shape[1], calibration.shape[0], _pointer(calibration),
                                             window.shape[0], _pointer(window), ctypes.c_double(floor),
                                             ctypes.byref(value))
        return status, value.value

    def detection_threshold(self, n: int, calibration: int, window: int, false_alarm: float):
        value = ctypes.c_double()
        status = self.lib.detector_threshold(n, calibration, window, ctypes.c_double(false_alarm), ctypes.byref(value))
        return status, value.value

    def grid(self, times, T1: float, Tf: float, h: float) -> np.ndarray:
        times = self._in(times)
        events = np.zeros(times.size + 2)
        count = self.lib.grid_events(_pointer(times), times.size, ctypes.c_double(T1), ctypes.c_double(Tf),
                                     _pointer(events))
        capacity = int((Tf - times[0]) / h) + times.size + 4
        points = np.zeros(capacity)
        size = self.lib.harness_grid(_pointer(events), count, ctypes.c_double(h), _pointer(points), capacity)
        return points[:size]
