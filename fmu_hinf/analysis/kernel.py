"""The compiled (numba) executor of the closed loop's step maps, for Monte Carlo statistics.

It executes the maps of :func:`fmu_hinf.analysis.closed_loop.step_maps` for
the plant rows — ``x⁺ = M0 x + b0 + (M1 x + b1) ΔW + (M2 x + b2)(ΔW² − h)``,
with the reference (the same on every path) folded into the per-step biases —
and accumulates what :class:`fmu_hinf.analysis.engine.Accumulator` accumulates.
It covers the case the numpy engine is slow at: many paths, one reference for
all of them and deterministic disturbances. The numpy engine stays the
reference; the tests hold the two to 1e-12.

Layout: paths are the innermost, contiguous axis (``(n, block)`` state
arrays), so the per-path arithmetic vectorises; the paths are split into a
number of contiguous ranges fixed by the work (:func:`partitions`), each with
its own partial sums, which numba's threads share out.

Two kernels: for n ≤ :data:`UNROLLED_LIMIT` one generated for the loop's
dimensions and the :class:`Structure` of its coefficients
(:func:`_unrolled_source`: every sum written out without the products by
coefficients that are always zero, one vectorised loop per step, the
increments drawn inside from each path's stream), written to the user's cache
folder so numba caches its machine code (each new structure compiles once);
above it, the general :func:`_kernel`, which takes the increments drawn
beforehand.
"""

from __future__ import annotations

import os
from collections import namedtuple
from typing import NamedTuple

import numpy as np

from ..core.errors import InputError
from ..core.vector_width import use_widest_vectors

use_widest_vectors()  # before numba is imported: it reads its code-generation features once
try:
    import numba
except ImportError:  # pragma: no cover - numba is an optional speed-up
    numba = None

FASTMATH = {"reassoc", "contract"}
"""The kernels' fast-math flags: reassociation, which lets the sums over paths vectorise, and fused
multiply-adds. Not the others (no-NaN, no-inf, no signed zeros, reciprocals, approximate functions): with all of
them (``fastmath=True``) the machine code numba compiled in a process and the code it wrote to its cache computed
results 1e-15 apart, so the first run on a fresh machine differed from every later one and from dask workers that
loaded the cache; with these two they are the same bits, at the same speed."""

BLOCK = 128
"""Paths advanced together in one thread (fits the state in L1)."""


def available() -> bool:
    return numba is not None


def _store_state(target, x, xr, block_start):  # pragma: no cover - compiled
    """target[path] = [x; xr] for the paths of one block."""
    n, width = x.shape
    for i in range(n):
        for p in range(width):
            target[block_start + p, i] = x[i, p]
            target[block_start + p, n + i] = xr[i]


def _kernel(x0, xr, h, stage, index, M0, M1, M2, b0, b1, b2, Kx, ur, dW, Q, R, v2_sum, second_moments, threads,
            integrals, z_tN, z_T1, final_x2, sum_z, sum_zz):  # pragma: no cover - compiled
    n, nu = M0.shape[1], Kx.shape[1]
    steps = h.size
    paths = dW.shape[0]
    per_thread = (paths + threads - 1) // threads
    for thread in numba.prange(threads):
        start, stop = thread * per_thread, min(paths, (thread + 1) * per_thread)
        for block_start in range(start, stop, BLOCK):
            width = min(BLOCK, stop - block_start)
            x = np.empty((n, width))
            for i in range(n):
                x[i, :] = x0[i]
            u = np.empty((nu, width))
            e = np.empty((n, width))
            new = np.empty((n, width))
            work = np.empty((max(n, nu), width))
            noise = np.empty((3, width))
            scalar = np.empty(width)
            local = np.zeros((5, 3, width))
            seen_tN, seen_T1 = False, False
            for k in range(steps + 1):
                # moments of z = [x; xr] at this grid point
                for i in range(n):
                    total = 0.0
                    for p in range(width):
                        total += x[i, p]
                    sum_z[thread, k, i] += total
                    sum_z[thread, k, n + i] += width * xr[k, i]
                    if second_moments:
                        for j in range(i, n):
                            product = 0.0
                            for p in range(width):
                                product += x[i, p] * x[j, p]
                            sum_zz[thread, k, i, j] += product
                        for j in range(n):
                            sum_zz[thread, k, i, n + j] += total * xr[k, j]
                        for j in range(i, n):
                            sum_zz[thread, k, n + i, n + j] += width * xr[k, i] * xr[k, j]
                if k == steps:
                    break
                s = stage[k]
                if s >= 2 and not seen_tN:
                    seen_tN = True
                    _store_state(z_tN, x, xr[k], block_start)
                if s == 3 and not seen_T1:
                    seen_T1 = True
                    _store_state(z_T1, x, xr[k], block_start)
                step = h[k]
                column = s - 1
                # u = Kx x + ur (the reference part of u is the same on every path)
                for a in range(nu):
                    for p in range(width):
                        u[a, p] = ur[k, a]
                    for j in range(n):
                        gain = Kx[column, a, j]
                        for p in range(width):
                            u[a, p] += gain * x[j, p]
                # stage integrals, left-point rule: |e|, |e|², e'Qe, u'Ru, |v|²
                for i in range(n):
                    for p in range(width):
                        e[i, p] = x[i, p] - xr[k, i]
                for p in range(width):
                    scalar[p] = 0.0
                for i in range(n):
                    for p in range(width):
                        scalar[p] += e[i, p] * e[i, p]
                for p in range(width):
                    local[0, column, p] += np.sqrt(scalar[p]) * step
                    local[1, column, p] += scalar[p] * step
                    local[4, column, p] += v2_sum[k] * step
                for i in range(n):
                    for p in range(width):
                        work[i, p] = 0.0
                    for j in range(n):
                        weight = Q[j, i]
                        for p in range(width):
                            work[i, p] += weight * e[j, p]
                    for p in range(width):
                        local[2, column, p] += work[i, p] * e[i, p] * step
                for a in range(nu):
                    for p in range(width):
                        work[a, p] = 0.0
                    for b in range(nu):
                        weight = R[b, a]
                        for p in range(width):
                            work[a, p] += weight * u[b, p]
                    for p in range(width):
                        local[3, column, p] += work[a, p] * u[a, p] * step
                # x⁺ = M0 x + b0 + (M1 x + b1) ΔW + (M2 x + b2)(ΔW² − h)
                m = index[k]
                for p in range(width):
                    increment = dW[block_start + p, k]
                    noise[1, p] = increment
                    noise[2, p] = increment * increment - step
                for i in range(n):
                    for p in range(width):
                        new[i, p] = b0[k, i]
                        e[i, p] = b1[k, i]
                        work[0, p] = b2[k, i]
                    for j in range(n):
                        m0, m1, m2 = M0[m, i, j], M1[m, i, j], M2[m, i, j]
                        for p in range(width):
                            new[i, p] += m0 * x[j, p]
                            e[i, p] += m1 * x[j, p]
                            work[0, p] += m2 * x[j, p]
                    for p in range(width):
                        new[i, p] += e[i, p] * noise[1, p] + work[0, p] * noise[2, p]
                for i in range(n):
                    for p in range(width):
                        x[i, p] = new[i, p]
            for p in range(width):
                total = 0.0
                for i in range(n):
                    total += x[i, p] * x[i, p]
                final_x2[block_start + p] = total
            for quantity in range(5):
                for column in range(3):
                    for p in range(width):
                        integrals[quantity, block_start + p, column] = local[quantity, column, p]


_compiled = None


def ready() -> bool:
    """True when this process has the compiled kernel at hand (compiled, or loaded from numba's cache)."""
    return any(bool(kernel.signatures) for kernel in [_compiled, *_unrolled.values()] if kernel is not None)


def _get_kernel():
    global _compiled, _store_state
    if _compiled is None:
        _store_state = numba.njit(cache=True)(_store_state)
        _compiled = numba.njit(parallel=True, cache=True, fastmath=FASTMATH)(_kernel)
    return _compiled


UNROLLED_LIMIT = 12
"""The largest n whose kernel is generated with every product written out (above it, :func:`_kernel` runs)."""

_unrolled = {}


class Coefficients(NamedTuple):
    """The arrays the kernel multiplies by: the plant rows of the step maps (M0, M1, M2 per distinct map), the
    reference (the same on every path) folded into per-step biases (b0, b1, b2), the gains on x per stage
    (Kx), the reference part of u per step (ur), and the weights Q and R."""

    M0: np.ndarray
    M1: np.ndarray
    M2: np.ndarray
    b0: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    Kx: np.ndarray
    ur: np.ndarray
    Q: np.ndarray
    R: np.ndarray


class Structure(namedtuple("Structure", Coefficients._fields)):
    """Which :class:`Coefficients` are nonzero at some step, in some stage (True) — the rest are zero
    everywhere, and the generated kernel leaves their products out.

    Mechanical plants are the usual case: positions integrate velocities (rows of M0 with two entries), the
    noise enters the velocities only (rows of M1 and M2 that are zero), Q and R are often diagonal. On
    example 3 this removes about a third of a step's arithmetic. Leaving out a product with an exact zero
    changes no result (x + 0·y is x).
    """

    __slots__ = ()

    @classmethod
    def dense(cls, n: int, nu: int) -> "Structure":
        """Every coefficient taken as nonzero (the kernel for any loop of these dimensions)."""
        full = lambda *shape: np.ones(shape, dtype=bool)  # noqa: E731
        return cls.of(*(full(n, n),) * 3, *(full(n),) * 3, full(nu, n), full(nu), full(n, n), full(nu, nu))

    @classmethod
    def of(cls, *arrays) -> "Structure":
        """From :class:`Coefficients` (or arrays in its order); leading axes (steps, stages) are merged."""
        masks = []
        for name, array in zip(cls._fields, arrays):
            mask = np.asarray(array) != 0
            trailing = 2 if name in ("M0", "M1", "M2", "Kx", "Q", "R") else 1
            mask = mask.reshape((-1,) + mask.shape[mask.ndim - trailing:]).any(axis=0)
            masks.append(_nested(mask))
        return cls(*masks)

    @classmethod
    def union(cls, structures) -> "Structure":
        """Nonzero where any of ``structures`` is: one kernel for several loops of the same dimensions (the
        alternatives of a fork), which then compile once."""
        structures = list(structures)
        return cls(*(_nested(np.logical_or.reduce([np.asarray(getattr(one, name)) for one in structures]))
                     for name in cls._fields))

    def covers(self, other: "Structure") -> bool:
        """True when every coefficient nonzero in ``other`` is nonzero here (a kernel for this structure runs it)."""
        return all(not np.any(np.asarray(getattr(other, name)) & ~np.asarray(getattr(self, name)))
                   for name in self._fields)

    def flops(self, second_moments: bool = True) -> int:
        """Floating-point operations of one path-step of the kernel generated for this structure (an FMA
        counts two): what it computes, not what the dense arithmetic would."""
        count = lambda mask: int(np.sum(mask))  # noqa: E731
        upper = lambda mask: count(np.triu(np.asarray(mask) | np.asarray(mask).T))  # noqa: E731
        update = 0
        for matrix, bias, scaled in ((self.M0, self.b0, False), (self.M1, self.b1, True), (self.M2, self.b2, True)):
            for row, present in zip(matrix, bias):
                terms = count(row) + present
                update += 2 * count(row) - 1 + present + 2 * scaled if terms else 0  # its sum, × and + of the part
        n, nu = len(self.M0), len(self.R)
        integrands = 3 * n + (2 * upper(self.Q) + n) + (2 * count(self.Kx) + count(self.ur) - nu) \
            + (2 * upper(self.R) + nu) + 12  # e, |e|², e'Qe, u, u'Ru, sqrt and five sums
        moments = n + (n * (n + 1) if second_moments else 0)  # Σ x and Σ x x' (upper triangle)
        return update + integrands + moments


def _nested(mask: np.ndarray) -> tuple:
    """A boolean array as the nested tuples a :class:`Structure` holds (hashable: it names a kernel)."""
    return tuple(map(tuple, mask.tolist())) if mask.ndim == 2 else tuple(mask.tolist())


def _unrolled_source(n: int, nu: int, structure: Structure | None = None) -> str:
    """The source of the kernel for n states and nu controls, every sum over i, j written out.

    With the dimensions fixed, one loop over the paths of a block holds all the arithmetic of a step, so the
    compiler vectorises it across paths with the state in registers, instead of a pass over a block's arrays
    per matrix entry as in :func:`_kernel`. The arithmetic is the same up to its order (e'Qe and u'Ru sum the
    upper triangle), and products with coefficients that ``structure`` says are zero are left out. With
    ``draw`` it also draws each path's increments from the path's own stream.
    """
    X, N = range(n), range(nu)
    nz = structure or Structure.dense(n, nu)

    def total(*terms):
        """``a + b + …`` of the terms that are there, ``0.0`` when none is."""
        kept = [term for term, present in terms if present]
        return " + ".join(kept) if kept else "0.0"
    lines = [
        "def kernel(x0, xr, h, stage, index, M0, M1, M2, b0, b1, b2, Kx, ur, dW, Q, R, v2_sum, second_moments,",
        "           threads, integrals, z_tN, z_T1, final_x2, sum_z, sum_zz, draw, seed_words, purpose_words,",
        "           first_path, paths, antithetic):",
        "    steps = h.size",
        "    scale = np.sqrt(h)",
        "    per_thread = (paths + threads - 1) // threads",
        "    for thread in numba.prange(threads):",
        "        start, stop = thread * per_thread, min(paths, (thread + 1) * per_thread)",
        "        for block_start in range(start, stop, BLOCK):",
        "            width = min(BLOCK, stop - block_start)",
        # arrays of constant shape: the compiler then sees that their rows do not overlap, and the path
        # loops vectorise (a last, narrower block computes unused lanes and stores only its own)
        f"            x = np.zeros(({n}, BLOCK))",
        f"            for i in range({n}):",
        "                x[i, :] = x0[i]",
        "            local = np.zeros((5, 3, BLOCK))",
        "            increments = np.zeros(BLOCK)",
        # with draw, each path's increments come from its own stream here, the numbers brownian_increments draws
        "            state_hi, state_lo = np.zeros(BLOCK, np.uint64), np.zeros(BLOCK, np.uint64)",
        "            add_hi, add_lo, sign = np.zeros(BLOCK, np.uint64), np.zeros(BLOCK, np.uint64), np.ones(BLOCK)",
        "            candidate, accepted = np.zeros(BLOCK), np.zeros(BLOCK, np.bool_)",
        "            layer, magnitude = np.zeros(BLOCK, np.uint64), np.zeros(BLOCK, np.uint64)",
        "            if draw:",
        "                for p in range(width):",
        "                    state_hi[p], state_lo[p], add_hi[p], add_lo[p], sign[p] = path_stream(",
        "                        seed_words, purpose_words, first_path + block_start + p, antithetic)",
        "            seen_tN, seen_T1 = False, False",
        "            for k in range(steps + 1):",
    ]
    # the moments of z = [x; xr] at this grid point: one pass over the paths summing x and x x'
    sums = [f"s{i}" for i in X] + ([f"q{i}_{j}" for i in X for j in X if j >= i])
    lines += [f"                {name} = 0.0" for name in sums]
    for branch, products in (("if second_moments:", True), ("else:", False)):  # no test inside the path loop
        lines += [f"                {branch}", "                    for p in range(width):"]
        lines += [f"                        y{i} = x[{i}, p]" for i in X]
        lines += [f"                        s{i} += y{i}" for i in X]
        lines += [f"                        q{i}_{j} += y{i} * y{j}" for i in X for j in X if j >= i and products]
    for i in X:
        lines += [f"                sum_z[thread, k, {i}] += s{i}",
                  f"                sum_z[thread, k, {n + i}] += width * xr[k, {i}]"]
    lines += ["                if second_moments:"]
    for i in X:
        lines += [f"                    sum_zz[thread, k, {i}, {j}] += q{i}_{j}" for j in X if j >= i]
        lines += [f"                    sum_zz[thread, k, {i}, {n + j}] += s{i} * xr[k, {j}]" for j in X]
        lines += [f"                    sum_zz[thread, k, {n + i}, {n + j}] += width * xr[k, {i}] * xr[k, {j}]"
                  for j in X if j >= i]
    lines += ["                if k == steps:",
              "                    break",
              "                s = stage[k]"]
    for flag, condition, target in (("seen_tN", "s >= 2", "z_tN"), ("seen_T1", "s == 3", "z_T1")):
        lines += [f"                if {condition} and not {flag}:",
                  f"                    {flag} = True",
                  f"                    for i in range({n}):",
                  "                        for p in range(width):",
                  f"                            {target}[block_start + p, i] = x[i, p]",
                  f"                            {target}[block_start + p, {n} + i] = xr[k, i]"]
    lines += [
        "                step, column, m = h[k], s - 1, index[k]",
        "                v2 = v2_sum[k] * step",
    ]
    # the step's coefficients, read once per step (the compiler broadcasts them across the paths)
    for name, array in (("a", "M0"), ("c", "M1"), ("d", "M2")):
        lines += [f"                {name}{i}_{j} = {array}[m, {i}, {j}]" for i in X for j in X]
    for name, array in (("f", "b0"), ("g", "b1"), ("l", "b2")):
        lines += [f"                {name}{i} = {array}[k, {i}]" for i in X]
    lines += [f"                r{i} = xr[k, {i}]" for i in X]
    lines += [f"                k{a}_{j} = Kx[column, {a}, {j}]" for a in N for j in X]
    lines += [f"                w{a} = ur[k, {a}]" for a in N]
    lines += [f"                Q{i}_{j} = {'' if i == j else '2.0 * '}Q[{i}, {j}]" for i in X for j in X if j >= i]
    lines += [f"                R{a}_{b} = {'' if a == b else '2.0 * '}R[{a}, {b}]" for a in N for b in N if b >= a]
    # the ziggurat's first try for every path at once (it vectorises), then the rare rejected ones one by one
    lines += ["                if draw:",
              "                    for p in range(width):",
              "                        state_hi[p], state_lo[p], candidate[p], accepted[p], layer[p], magnitude[p] = \\",
              "                            attempt(state_hi[p], state_lo[p], add_hi[p], add_lo[p])",
              "                    for p in range(width):",
              "                        if not accepted[p]:",
              "                            state_hi[p], state_lo[p], candidate[p] = finish(",
              "                                state_hi[p], state_lo[p], add_hi[p], add_lo[p], candidate[p], layer[p],",
              "                                magnitude[p])",
              "                        increments[p] = sign[p] * candidate[p] * scale[k]",
              "                else:",
              "                    for p in range(width):",
              "                        increments[p] = dW[block_start + p, k]",
              "                for p in range(BLOCK):",
              "                    increment = increments[p]",
              "                    second = increment * increment - step"]
    lines += [f"                    y{i} = x[{i}, p]" for i in X]
    lines += [f"                    e{i} = y{i} - r{i}" for i in X]
    lines += ["                    ee = " + " + ".join(f"e{i} * e{i}" for i in X)]
    # e'Qe and u'Ru over the upper triangle (Q and R are symmetric: the scenario checks it), the off-diagonal
    # weights doubled once per step
    def quadratic(v, W, size, mask):
        rows = [(f"{v}{i} * ({total(*((f'{W}{i}_{j} * {v}{j}', mask[i][j] or mask[j][i]) for j in range(i, size)))})",
                 any(mask[i][j] or mask[j][i] for j in range(i, size))) for i in range(size)]
        return total(*rows)

    lines += [f"                    eqe = {quadratic('e', 'Q', n, nz.Q)}"]
    for a in N:
        lines += [f"                    u{a} = " + total((f"w{a}", nz.ur[a]),
                                                     *((f"k{a}_{j} * y{j}", nz.Kx[a][j]) for j in X))]
    lines += [f"                    uru = {quadratic('u', 'R', nu, nz.R)}"]
    lines += ["                    local[0, column, p] += np.sqrt(ee) * step",
              "                    local[1, column, p] += ee * step",
              "                    local[2, column, p] += eqe * step",
              "                    local[3, column, p] += uru * step",
              "                    local[4, column, p] += v2"]
    for i in X:
        parts = []
        for bias, coefficient, matrix, vector, factor in (("f", "a", nz.M0, nz.b0, ""), ("g", "c", nz.M1, nz.b1,
                                                           " * increment"), ("l", "d", nz.M2, nz.b2, " * second")):
            terms = [(f"{bias}{i}", vector[i])] + [(f"{coefficient}{i}_{j} * y{j}", matrix[i][j]) for j in X]
            if any(present for _, present in terms):
                parts.append(f"({total(*terms)}){factor}")
        lines += [f"                    x[{i}, p] = {' + '.join(parts) or '0.0'}"]
    lines += [
        "            for p in range(width):",
        "                total = 0.0",
        f"                for i in range({n}):",
        "                    total += x[i, p] * x[i, p]",
        "                final_x2[block_start + p] = total",
        "            for quantity in range(5):",
        "                for column in range(3):",
        "                    for p in range(width):",
        "                        integrals[quantity, block_start + p, column] = local[quantity, column, p]",
    ]
    return "\n".join(lines) + "\n"


def _unrolled_kernel(n: int, nu: int, structure: Structure | None = None):
    """The generated kernel for (n, nu) and the coefficients' structure, written once to a file in the cache
    folder so numba caches its machine code there too (a new process neither generates nor compiles it again)."""
    structure = structure or Structure.dense(n, nu)
    key = (n, nu, structure)
    if key not in _unrolled:
        import hashlib
        import importlib.util
        import sys
        import tempfile
        from pathlib import Path
        from . import compiled_streams
        source = ("# generated by fmu_hinf.analysis.kernel._unrolled_source; do not edit\n"
                  "import numba\nimport numpy as np\n\n"
                  "from fmu_hinf.analysis.compiled_streams import attempt, finish, path_stream\n\n"
                  + _unrolled_source(n, nu, structure))
        # numba's cache does not see the streams' source, which the kernel inlines: the name does
        streams = Path(compiled_streams.__file__).read_bytes()
        digest = hashlib.sha256(source.encode() + streams + repr(sorted(FASTMATH)).encode()).hexdigest()[:16]
        folder = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fmu-hinf" / "kernels"
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            folder = Path(tempfile.gettempdir()) / "fmu-hinf-kernels"
            folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"kernel_n{n}_nu{nu}_{digest}.py"
        if not path.exists():
            staged = path.with_suffix(f".{os.getpid()}.part")
            staged.write_text(source, encoding="utf-8")
            os.replace(staged, path)  # another process may be writing the same file: both are whole
        spec = importlib.util.spec_from_file_location(path.stem.replace("kernel_", "fmu_hinf_kernel_"), path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # numba's cache finds the module's globals again by its name
        module.BLOCK = BLOCK
        spec.loader.exec_module(module)
        _unrolled[key] = numba.njit(parallel=True, cache=True, fastmath=FASTMATH)(module.kernel)
    return _unrolled[key]


def _dispatcher(n: int, nu: int, coefficients: Coefficients, unrolled: bool, structural_zeros: bool,
                structure: Structure | None = None):
    """The compiled function :func:`accumulate` runs for these coefficients (generated or general), generated for
    ``structure`` when given (it must cover the coefficients' own)."""
    if not unrolled:
        return _get_kernel()
    if structure is None and structural_zeros:
        structure = Structure.of(*coefficients)
    return _unrolled_kernel(n, nu, structure)


def machine_code(loop, maps, structure: Structure | None = None) -> str:
    """Where :func:`accumulate`'s machine code for this loop comes from: ``"ready"`` (this process has it),
    ``"cached"`` (numba's cache on disk holds it: loading takes a fraction of a second) or ``"compile"``
    (once per machine and loop structure; see :data:`COMPILE_TIME`)."""
    n = loop.n
    dispatcher = _dispatcher(n, loop.scenario.plant.nu, _coefficients(loop, maps), generated(n), True, structure)
    if dispatcher.signatures:
        return "ready"
    cache = getattr(getattr(getattr(dispatcher, "_cache", None), "_cache_file", None), "_index_path", None)
    return "cached" if cache is not None and os.path.exists(cache) else "compile"


COMPILE_TIME = "20 s to 3 minutes"
"""How long compiling a kernel takes on two cores: 23 s (Example 1) and 39 s (Example 3) on this project's
machine with the random streams already compiled, 149 s reported for a first run on a fresh machine."""


def warm_up(loop, maps, *, second_moments: bool = True, structure: Structure | None = None) -> None:
    """Compile (or load) the kernel for this loop by running it on one path whose results are dropped, so that
    the timing of the paths that count does not include it."""
    if generated(loop.n):
        accumulate(loop, maps, streams=(0, 0, 1, False), second_moments=second_moments, structure=structure)
    else:
        accumulate(loop, maps, np.zeros((1, maps.h.size)), second_moments=second_moments)


def prepare(loop, maps, *, second_moments: bool = True, structure: Structure | None = None, notify=None) -> None:
    """Have the kernel for this loop (or ``structure``) ready before the paths that count: compile or load it,
    saying which in one line to ``notify`` (a compile takes :data:`COMPILE_TIME`, a load a fraction of a second)."""
    source = machine_code(loop, maps, structure)
    if source == "ready":
        return
    if notify is not None:
        notify(f"compiling the Monte Carlo kernel for this loop (once per machine and loop structure, usually "
               f"{COMPILE_TIME}; later runs load it)" if source == "compile" else
               "loading the compiled Monte Carlo kernel from the cache")
    warm_up(loop, maps, second_moments=second_moments, structure=structure)


def generated(n: int) -> bool:
    """Whether the kernel for n states is generated for its dimensions; those kernels draw the increments
    themselves."""
    return n <= UNROLLED_LIMIT


def _coefficients(loop, maps) -> Coefficients:
    """The kernel's coefficient arrays for a closed loop and its step maps."""
    n, xr = loop.n, loop.reference
    reference = lambda M, c: np.einsum("kij,kj->ki", M[maps.index][:, :n, n:], xr[:-1]) + c[:, :n]  # noqa: E731
    gains = np.stack([stage.gain for stage in loop.stages])
    ur = np.einsum("kij,kj->ki", gains[loop.stage - 1][:, :, n:], xr[:-1])
    arrays = (maps.M0[:, :n, :n], maps.M1[:, :n, :n], maps.M2[:, :n, :n], reference(maps.M0, maps.c0),
              reference(maps.M1, maps.c1), reference(maps.M2, maps.c2), gains[:, :, :n], ur, loop.scenario.Q,
              loop.scenario.R)
    return Coefficients(*(np.ascontiguousarray(array, dtype=float) for array in arrays))


def structure(loop, maps) -> Structure:
    """Which of the loop's kernel coefficients are nonzero (the structure its generated kernel is for)."""
    return Structure.of(*_coefficients(loop, maps))


PARTITIONS = 16
"""The most ranges a call's paths are split into, each with its own partial sums (up to this many cores work on
one call)."""
PARTIAL_SUMS_BYTES = 64 * 2 ** 20
"""The most memory the partial sums of one call may take (they are summed at the end)."""


def partitions(paths: int, steps: int, n: int, second_moments: bool) -> int:
    """How many ranges of paths :func:`accumulate` sums separately, from the work alone — never from the machine.

    Each range keeps its own running sums of x̃ (and x̃x̃'), added up in range order at the end, so the sums of
    a call are the same bits whatever thread count runs it (numba's threads take the ranges in any order, and a
    range's own sums do not depend on which thread runs it). The ranges are whole blocks of :data:`BLOCK` paths
    as far as they can be, at most :data:`PARTITIONS` and at most :data:`PARTIAL_SUMS_BYTES` of partial sums.

    Examples
    --------
    >>> partitions(2000, 600, 1, False), partitions(200, 600, 1, False), partitions(10 ** 5, 600, 1, False)
    (16, 2, 16)
    """
    blocks = -(-paths // BLOCK)
    per_part = (steps + 1) * (2 * n + (2 * n) ** 2 * bool(second_moments)) * 8
    most = max(1, min(PARTITIONS, PARTIAL_SUMS_BYTES // per_part))
    return max(1, -(-blocks // -(-blocks // most)))


def accumulate(loop, maps, dW: np.ndarray | None = None, *, streams: tuple | None = None,
               second_moments: bool = True, threads: int | None = None, unrolled: bool = True,
               structural_zeros: bool = True, structure: Structure | None = None):
    """Run the kernel on a deterministic closed loop; returns (integrals, z_tN, z_T1, final_x2, sum_z, sum_zz).

    Parameters
    ----------
    loop : ClosedLoop
        Deterministic (one reference for all paths, known disturbances).
    maps : StepMaps
        Its step maps (the scheme is theirs).
    dW : (paths, K) ndarray, optional
        The increments, as drawn (a block's rows stay in cache).
    streams : (seed, first_path, paths, antithetic), optional
        Instead of ``dW``: the kernel draws each path's increments from its own stream, the numbers
        :func:`~fmu_hinf.analysis.noise.brownian_increments` draws (only where :func:`generated`).
    threads : int, optional
        The ranges of paths summed separately; by default :func:`partitions`, which depends on the work alone,
        so the result does not depend on the machine's thread count.
    unrolled : bool
        Run the kernel generated for the loop's dimensions (n ≤ :data:`UNROLLED_LIMIT`); False runs the
        general one (the benchmark's baseline).
    structural_zeros : bool
        Generate the kernel for the coefficients that are nonzero (:class:`Structure`); False generates it
        for any loop of these dimensions (a benchmark's baseline).
    structure : Structure, optional
        Generate it for this structure instead, one that covers the loop's (:meth:`Structure.union` of several
        loops' structures: they share one kernel).

    The results are what :class:`~fmu_hinf.analysis.engine.Accumulator` holds
    after the same paths; ``sum_z``, ``sum_zz`` are summed over paths, not averaged.
    """
    from .compiled_streams import stream_words
    from ..core.streams import BROWNIAN
    if not loop.deterministic:
        raise InputError("loop", "the compiled kernel needs one reference for all paths and known disturbances")
    n, nu = loop.n, loop.scenario.plant.nu
    unrolled = unrolled and generated(n)
    if (dW is None) == (streams is None) or (streams is not None and not unrolled):
        raise InputError("dW", "give the increments or, to a kernel that draws them, their streams")
    steps = maps.h.size
    if streams is None:
        paths, draw, seed, first_path, antithetic = dW.shape[0], False, 0, 0, False
    else:
        (seed, first_path, paths, antithetic), draw, dW = streams, True, np.zeros((1, 1))
    threads = threads or partitions(paths, steps, n, second_moments)
    integrals = np.zeros((5, paths, 3))
    z_tN = np.zeros((paths, 2 * n))
    z_T1 = np.zeros((paths, 2 * n))
    final_x2 = np.zeros(paths)
    sum_z = np.zeros((threads, steps + 1, 2 * n))
    sum_zz = np.zeros((threads, steps + 1, 2 * n, 2 * n) if second_moments else (threads, 1, 1, 1))
    c = _coefficients(loop, maps)
    if structure is not None and not structure.covers(Structure.of(*c)):
        raise InputError("structure", "leaves out coefficients that are nonzero in this loop")
    contiguous = lambda a, dtype=float: np.ascontiguousarray(a, dtype=dtype)  # noqa: E731
    arguments = [contiguous(loop.scenario.plant.x0), contiguous(loop.reference), contiguous(maps.h),
                 contiguous(loop.stage, np.int64), contiguous(maps.index, np.int64), c.M0, c.M1, c.M2, c.b0, c.b1,
                 c.b2, c.Kx, c.ur, contiguous(dW), c.Q, c.R, contiguous((loop.v * loop.v).sum(axis=1)),
                 bool(second_moments), threads, integrals, z_tN, z_T1, final_x2, sum_z, sum_zz]
    if unrolled:
        arguments += [draw, *stream_words(seed, BROWNIAN), int(first_path), int(paths), bool(antithetic)]
    _dispatcher(n, nu, c, unrolled, structural_zeros, structure)(*arguments)
    total_zz = None
    if second_moments:
        total_zz = sum_zz.sum(axis=0)
        # only the upper triangle was summed (the x–xr block lies in it entirely)
        upper = np.triu(total_zz)
        total_zz = upper + np.triu(upper, 1).transpose(0, 2, 1)
    return integrals, z_tN, z_T1, final_x2, sum_z.sum(axis=0), total_zz
