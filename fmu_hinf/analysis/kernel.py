"""The compiled (numba) executor of the closed loop's step maps, for Monte Carlo statistics.

It executes the maps of :func:`fmu_hinf.analysis.closed_loop.step_maps` for
the plant rows — ``x⁺ = M0 x + b0 + (M1 x + b1) ΔW + (M2 x + b2)(ΔW² − h)``,
with the reference (the same on every path) folded into the per-step biases —
and accumulates what :class:`fmu_hinf.analysis.engine.Accumulator` accumulates.
It covers the case the numpy engine is slow at: many paths, one reference for
all of them and deterministic disturbances. The numpy engine stays the
reference; the tests hold the two to 1e-12.

Layout: paths are the innermost, contiguous axis (``(n, block)`` state
arrays), so the per-path arithmetic vectorises; one thread per core takes a
contiguous range of paths and keeps its own partial sums.

Two kernels: for n ≤ :data:`UNROLLED_LIMIT` one generated for the loop's
dimensions (:func:`_unrolled_source`: every sum written out, one vectorised
loop per step, the increments drawn inside from each path's stream), written
to the user's cache folder so numba caches its machine code; above it, the
general :func:`_kernel`, which takes the increments drawn beforehand.
"""

from __future__ import annotations

import numpy as np

from ..core.vector_width import use_widest_vectors

use_widest_vectors()  # before numba is imported: it reads its code-generation features once
try:
    import numba
except ImportError:  # pragma: no cover - numba is an optional speed-up
    numba = None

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
        # fastmath lets the sums over paths vectorise (reassociation only: results agree to ~1e-15)
        _compiled = numba.njit(parallel=True, cache=True, fastmath=True)(_kernel)
    return _compiled


UNROLLED_LIMIT = 12
"""The largest n whose kernel is generated with every product written out (above it, :func:`_kernel` runs)."""

_unrolled = {}


def _unrolled_source(n: int, nu: int) -> str:
    """The source of the kernel for n states and nu controls, every sum over i, j written out.

    With the dimensions fixed, one loop over the paths of a block holds all the arithmetic of a step, so the
    compiler vectorises it across paths with the state in registers, instead of a pass over a block's arrays
    per matrix entry as in :func:`_kernel`. The arithmetic is the same up to its order (e'Qe and u'Ru sum the
    upper triangle). With ``draw`` it also draws each path's increments from the path's own stream.
    """
    X, N = range(n), range(nu)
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
    lines += ["                    eqe = " + " + ".join(f"e{i} * (" + " + ".join(f"Q{i}_{j} * e{j}" for j in X if j >= i)
                                               + ")" for i in X)]
    lines += [f"                    u{a} = w{a} + " + " + ".join(f"k{a}_{j} * y{j}" for j in X) for a in N]
    lines += ["                    uru = " + " + ".join(f"u{a} * (" + " + ".join(f"R{a}_{b} * u{b}" for b in N if b >= a)
                                               + ")" for a in N)]
    lines += ["                    local[0, column, p] += np.sqrt(ee) * step",
              "                    local[1, column, p] += ee * step",
              "                    local[2, column, p] += eqe * step",
              "                    local[3, column, p] += uru * step",
              "                    local[4, column, p] += v2"]
    for i in X:
        drift = " + ".join([f"f{i}"] + [f"a{i}_{j} * y{j}" for j in X])
        diffusion = " + ".join([f"g{i}"] + [f"c{i}_{j} * y{j}" for j in X])
        milstein = " + ".join([f"l{i}"] + [f"d{i}_{j} * y{j}" for j in X])
        lines += [f"                    x[{i}, p] = ({drift}) + ({diffusion}) * increment + ({milstein}) * second"]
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


def _unrolled_kernel(n: int, nu: int):
    """The generated kernel for (n, nu), written once to a file in the cache folder so numba caches its machine
    code there too (a new process neither generates nor compiles it again)."""
    key = (n, nu)
    if key not in _unrolled:
        import hashlib
        import importlib.util
        import os
        import sys
        import tempfile
        from pathlib import Path
        from . import compiled_streams
        source = ("# generated by fmu_hinf.analysis.kernel._unrolled_source; do not edit\n"
                  "import numba\nimport numpy as np\n\n"
                  "from fmu_hinf.analysis.compiled_streams import attempt, finish, path_stream\n\n"
                  + _unrolled_source(n, nu))
        # numba's cache does not see the streams' source, which the kernel inlines: the name does
        streams = Path(compiled_streams.__file__).read_bytes()
        digest = hashlib.sha256(source.encode() + streams).hexdigest()[:16]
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
        spec = importlib.util.spec_from_file_location(f"fmu_hinf_kernel_n{n}_nu{nu}_{digest}", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # numba's cache finds the module's globals again by its name
        module.BLOCK = BLOCK
        spec.loader.exec_module(module)
        _unrolled[key] = numba.njit(parallel=True, cache=True, fastmath=True)(module.kernel)
    return _unrolled[key]


def generated(n: int) -> bool:
    """Whether the kernel for n states is generated for its dimensions; those kernels draw the increments
    themselves."""
    return n <= UNROLLED_LIMIT


def accumulate(loop, maps, dW: np.ndarray | None = None, *, streams: tuple | None = None,
               second_moments: bool = True, threads: int | None = None, unrolled: bool = True):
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
    unrolled : bool
        Run the kernel generated for the loop's dimensions (n ≤ :data:`UNROLLED_LIMIT`); False runs the
        general one (the benchmark's baseline).

    The results are what :class:`~fmu_hinf.analysis.engine.Accumulator` holds
    after the same paths; ``sum_z``, ``sum_zz`` are summed over paths, not averaged.
    """
    from .compiled_streams import stream_words
    from ..core.streams import BROWNIAN
    if not loop.deterministic:
        raise ValueError("the compiled kernel needs one reference for all paths and known disturbances")
    n, nu = loop.n, loop.scenario.plant.nu
    unrolled = unrolled and generated(n)
    if (dW is None) == (streams is None) or (streams is not None and not unrolled):
        raise ValueError("give the increments or, to a kernel that draws them, their streams")
    kernel = _unrolled_kernel(n, nu) if unrolled else _get_kernel()
    threads = threads or numba.get_num_threads()
    steps = maps.h.size
    if streams is None:
        paths, draw, seed, first_path, antithetic = dW.shape[0], False, 0, 0, False
    else:
        (seed, first_path, paths, antithetic), draw, dW = streams, True, np.zeros((1, 1))
    xr = loop.reference
    reference = lambda M, c: np.einsum("kij,kj->ki", M[maps.index][:, :n, n:], xr[:-1]) + c[:, :n]  # noqa: E731
    gains = np.stack([stage.gain for stage in loop.stages])
    ur = np.einsum("kij,kj->ki", gains[loop.stage - 1][:, :, n:], xr[:-1])
    integrals = np.zeros((5, paths, 3))
    z_tN = np.zeros((paths, 2 * n))
    z_T1 = np.zeros((paths, 2 * n))
    final_x2 = np.zeros(paths)
    sum_z = np.zeros((threads, steps + 1, 2 * n))
    sum_zz = np.zeros((threads, steps + 1, 2 * n, 2 * n) if second_moments else (threads, 1, 1, 1))
    contiguous = lambda a, dtype=float: np.ascontiguousarray(a, dtype=dtype)  # noqa: E731
    arguments = [contiguous(loop.scenario.plant.x0), contiguous(xr), contiguous(maps.h),
                 contiguous(loop.stage, np.int64), contiguous(maps.index, np.int64), contiguous(maps.M0[:, :n, :n]),
                 contiguous(maps.M1[:, :n, :n]), contiguous(maps.M2[:, :n, :n]), contiguous(reference(maps.M0, maps.c0)),
                 contiguous(reference(maps.M1, maps.c1)), contiguous(reference(maps.M2, maps.c2)),
                 contiguous(gains[:, :, :n]), contiguous(ur), contiguous(dW), contiguous(loop.scenario.Q),
                 contiguous(loop.scenario.R), contiguous((loop.v * loop.v).sum(axis=1)), bool(second_moments),
                 threads, integrals, z_tN, z_T1, final_x2, sum_z, sum_zz]
    if unrolled:
        arguments += [draw, *stream_words(seed, BROWNIAN), int(first_path), int(paths), bool(antithetic)]
    kernel(*arguments)
    total_zz = None
    if second_moments:
        total_zz = sum_zz.sum(axis=0)
        # only the upper triangle was summed (the x–xr block lies in it entirely)
        upper = np.triu(total_zz)
        total_zz = upper + np.triu(upper, 1).transpose(0, 2, 1)
    return integrals, z_tN, z_T1, final_x2, sum_z.sum(axis=0), total_zz
