"""A compiled (numba) kernel for the many-path driver's Monte Carlo statistics.

It computes exactly what :class:`fmu_hinf.engine.Accumulator` computes from
:func:`fmu_hinf.engine.integrate`, for the common case the numpy driver is
slow at: many paths, a reference that is the same on every path (replay or a
deterministic v3) and deterministic disturbances. The numpy driver stays the
reference implementation; the tests hold the two to 1e-10.

Layout: paths are the innermost, contiguous axis (``(n, block)`` state
arrays), so the per-path arithmetic vectorises; one thread per core takes a
contiguous range of paths and keeps its own partial sums.
"""

from __future__ import annotations

import numpy as np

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


def _kernel(x0, xr, h, stage, Kx, ur, A, B, A1, drift_bias, diffusion_bias, dW, Q, R, v2_sum, milstein,
            second_moments, threads, integrals, z_tN, z_T1, final_x2, sum_z, sum_zz):  # pragma: no cover - compiled
    n, nu = A.shape[0], B.shape[1]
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
            g = np.empty((n, width))
            drift = np.empty((n, width))
            e = np.empty((n, width))
            work = np.empty((max(n, nu), width))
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
                # u = Kx x + Kr xr (the reference part, ur, is the same on every path)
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
                # g = A1 x + B2 v2 ; drift = A x + B u + B1 v1
                for i in range(n):
                    for p in range(width):
                        g[i, p] = diffusion_bias[k, i]
                        drift[i, p] = drift_bias[k, i]
                    for j in range(n):
                        a1, a0 = A1[i, j], A[i, j]
                        for p in range(width):
                            g[i, p] += a1 * x[j, p]
                            drift[i, p] += a0 * x[j, p]
                    for a in range(nu):
                        b0 = B[i, a]
                        for p in range(width):
                            drift[i, p] += b0 * u[a, p]
                # Euler–Maruyama, plus ½ A1 g (ΔW² − h) for Milstein
                for i in range(n):
                    for p in range(width):
                        e[i, p] = x[i, p] + drift[i, p] * step + g[i, p] * dW[block_start + p, k]
                    if milstein:
                        for p in range(width):
                            work[0, p] = 0.0
                        for j in range(n):
                            weight = A1[i, j]
                            for p in range(width):
                                work[0, p] += weight * g[j, p]
                        for p in range(width):
                            increment = dW[block_start + p, k]
                            e[i, p] += 0.5 * work[0, p] * (increment * increment - step)
                for i in range(n):
                    for p in range(width):
                        x[i, p] = e[i, p]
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


def _get_kernel():
    global _compiled, _store_state
    if _compiled is None:
        _store_state = numba.njit(cache=True)(_store_state)
        # fastmath lets the sums over paths vectorise (reassociation only: results agree to ~1e-15)
        _compiled = numba.njit(parallel=True, cache=True, fastmath=True)(_kernel)
    return _compiled


def accumulate(*, x0, xr, h, stage, Kx, ur, A, B, A1, drift_bias, diffusion_bias, dW, Q, R, v2_sum, milstein,
               second_moments=True, threads=None):
    """Run the kernel; returns (integrals, z_tN, z_T1, final_x2, sum_z, sum_zz) like the Accumulator.

    ``dW`` has shape (paths, steps), as drawn (a block's rows stay in cache); ``xr`` (steps+1, n) is
    the common reference; ``Kx`` (3, nu, n) the plant-state gain per stage and
    ``ur`` (steps, nu) the reference part of u per step.
    """
    kernel = _get_kernel()
    threads = threads or numba.get_num_threads()
    paths, steps = dW.shape
    n = A.shape[0]
    integrals = np.zeros((5, paths, 3))
    z_tN = np.zeros((paths, 2 * n))
    z_T1 = np.zeros((paths, 2 * n))
    final_x2 = np.zeros(paths)
    sum_z = np.zeros((threads, steps + 1, 2 * n))
    sum_zz = np.zeros((threads, steps + 1, 2 * n, 2 * n) if second_moments else (threads, 1, 1, 1))
    args = [np.ascontiguousarray(a, dtype=float) for a in (x0, xr, h)]
    kernel(*args, np.ascontiguousarray(stage, dtype=np.int64),
           *[np.ascontiguousarray(a, dtype=float) for a in (Kx, ur, A, B, A1, drift_bias, diffusion_bias, dW, Q, R,
                                                              v2_sum)],
           bool(milstein), bool(second_moments), threads, integrals, z_tN, z_T1, final_x2, sum_z, sum_zz)
    total_zz = None
    if second_moments:
        total_zz = sum_zz.sum(axis=0)
        # only the upper triangle was summed (the x–xr block lies in it entirely)
        upper = np.triu(total_zz)
        total_zz = upper + np.triu(upper, 1).transpose(0, 2, 1)
    return integrals, z_tN, z_T1, final_x2, sum_z.sum(axis=0), total_zz
