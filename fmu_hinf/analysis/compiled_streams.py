"""The per-path Brownian streams of :mod:`fmu_hinf.core.streams`, compiled (numba), bit for bit.

NumPy's ``Generator(PCG64(SeedSequence(seed, spawn_key=(purpose, path))))``
costs about 13 µs to create and 10 ns per normal; with one stream per path —
the reproducibility contract — creating and drawing them in Python cost more
than the compiled Monte Carlo kernel itself. This module does the same three
steps in compiled code, on every core:

* ``SeedSequence``: the entropy pool (``mix_entropy``) and ``generate_state(4,
  uint64)`` (O'Neill's ``seed_seq`` alternative, NumPy's constants);
* ``PCG64``: 128-bit LCG ``pcg_setseq_128`` seeding and the XSL-RR output,
  the 128-bit arithmetic done on two 64-bit words;
* ``Generator.standard_normal``: NumPy's 256-layer ziggurat, with NumPy's
  tables (as numba ships them for its own ``Generator`` support).

The tests compare every draw with NumPy's for many seeds, purposes and paths;
`fmu_hinf.analysis.noise.brownian_increments` uses this only when it is available.

References
----------
.. [1] M. E. O'Neill, "Developing a seed_seq alternative", 2015.
.. [2] NumPy ``numpy/random/bit_generator.pyx``, ``src/pcg64``,
   ``src/distributions/distributions.c`` (``random_standard_normal``).
"""

from __future__ import annotations

import numpy as np

from ..core.vector_width import use_widest_vectors

use_widest_vectors()  # before numba is imported: it reads its code-generation features once
try:
    import numba
    from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r
except ImportError:  # pragma: no cover - numba is an optional speed-up
    numba = None


def available() -> bool:
    return numba is not None


def uint32_words(value: int) -> np.ndarray:
    """NumPy's ``_int_to_uint32_array``: little-endian 32-bit words of a non-negative int (0 → [0])."""
    words = [value & 0xFFFFFFFF] if value == 0 else []
    while value > 0:
        words.append(value & 0xFFFFFFFF)
        value >>= 32
    return np.array(words, dtype=np.uint32)


if numba is not None:
    _u64 = np.uint64
    _MASK32, _S32, _S16, _S11, _S58, _S63, _S8, _ONE = (_u64(0xFFFFFFFF), _u64(32), _u64(16), _u64(11), _u64(58),
                                                       _u64(63), _u64(8), _u64(1))
    _INIT_A, _MULT_A, _INIT_B, _MULT_B = _u64(0x43B0D7E5), _u64(0x931E8875), _u64(0x8B51F9DD), _u64(0x58F38DED)
    _MIX_L, _MIX_R = _u64(0xCA01F9DD), _u64(0x4973F715)
    _MULT_HI, _MULT_LO = _u64(0x2360ED051FC65DA4), _u64(0x4385DF649FCCF645)
    _BYTE, _MANTISSA = _u64(0xFF), _u64(0x000FFFFFFFFFFFFF)
    _TO_DOUBLE = 1.0 / 9007199254740992.0
    _WI, _KI, _FI = np.asarray(wi_double), np.asarray(ki_double, dtype=np.uint64), np.asarray(fi_double)
    _R, _INV_R = float(ziggurat_nor_r), float(ziggurat_nor_inv_r)
    _inline = numba.njit(cache=True, inline="always")

    # SeedSequence works on 32-bit words; here they live in uint64 and every product is masked,
    # because numba widens 32-bit integer arithmetic to 64 bits.
    @_inline
    def _hashmix(value, hash_const):
        value ^= hash_const[0]
        hash_const[0] = (hash_const[0] * _MULT_A) & _MASK32
        value = (value * hash_const[0]) & _MASK32
        return value ^ (value >> _S16)

    @_inline
    def _mix(x, y):
        result = (_MIX_L * x - _MIX_R * y) & _MASK32
        return result ^ (result >> _S16)

    @_inline
    def _seed_state(entropy):
        """The SeedSequence pool (size 4) of the entropy words, then generate_state(4, uint64)."""
        hash_const = np.empty(1, dtype=np.uint64)
        hash_const[0] = _INIT_A
        pool = np.empty(4, dtype=np.uint64)
        for i in range(4):
            pool[i] = _hashmix(entropy[i] if i < entropy.size else _u64(0), hash_const)
        for i_src in range(4):
            for i_dst in range(4):
                if i_src != i_dst:
                    pool[i_dst] = _mix(pool[i_dst], _hashmix(pool[i_src], hash_const))
        for i_src in range(4, entropy.size):
            for i_dst in range(4):
                pool[i_dst] = _mix(pool[i_dst], _hashmix(entropy[i_src], hash_const))
        hash_b = _INIT_B
        state = np.zeros(4, dtype=np.uint64)
        for i in range(8):
            value = pool[i % 4] ^ hash_b
            hash_b = (hash_b * _MULT_B) & _MASK32
            value = (value * hash_b) & _MASK32
            value ^= value >> _S16
            state[i // 2] |= value << (_S32 * _u64(i % 2))
        return state

    @_inline
    def _mul_hi(a, b):
        """High 64 bits of the 128-bit product a·b."""
        a_lo, a_hi, b_lo, b_hi = a & _MASK32, a >> _S32, b & _MASK32, b >> _S32
        lo_lo, hi_lo, lo_hi = a_lo * b_lo, a_hi * b_lo, a_lo * b_hi
        cross = (lo_lo >> _S32) + (hi_lo & _MASK32) + lo_hi
        return a_hi * b_hi + (hi_lo >> _S32) + (cross >> _S32)

    # The generator's 128-bit state and increment are scalars (hi, lo words) so that they stay in registers.
    @_inline
    def _step(hi, lo, inc_hi, inc_lo):
        """state·MULT + inc (mod 2¹²⁸)."""
        product_lo = lo * _MULT_LO
        product_hi = _mul_hi(lo, _MULT_LO) + hi * _MULT_LO + lo * _MULT_HI
        new_lo = product_lo + inc_lo
        return product_hi + inc_hi + (_ONE if new_lo < product_lo else _u64(0)), new_lo

    @_inline
    def _output(hi, lo):
        """PCG's XSL-RR output of a state."""
        value = hi ^ lo
        rotation = hi >> _S58
        return (value >> rotation) | (value << ((_u64(64) - rotation) & _S63))

    @_inline
    def _pcg64(seed):
        """PCG64 seeded as NumPy seeds it from generate_state's words (state high, low; increment high, low)."""
        inc_hi = (seed[2] << _ONE) | (seed[3] >> _S63)
        inc_lo = (seed[3] << _ONE) | _ONE
        hi, lo = _step(_u64(0), _u64(0), inc_hi, inc_lo)
        new_lo = lo + seed[1]
        hi, lo = _step(hi + seed[0] + (_ONE if new_lo < lo else _u64(0)), new_lo, inc_hi, inc_lo)
        return hi, lo, inc_hi, inc_lo

    @_inline
    def attempt(hi, lo, inc_hi, inc_lo):
        """The first try of NumPy's ziggurat: the new state, the candidate, whether it is accepted (about 99 %
        are), and the layer and magnitude :func:`finish` needs otherwise. Branch-free, so a loop of attempts
        over many streams vectorises."""
        hi, lo = _step(hi, lo, inc_hi, inc_lo)
        bits = _output(hi, lo)
        index = bits & _BYTE
        bits >>= _S8
        magnitude = (bits >> _ONE) & _MANTISSA
        x = float(magnitude) * _WI[np.intp(index)]
        x = -x if (bits & _ONE) != _u64(0) else x
        return hi, lo, x, magnitude < _KI[np.intp(index)], index, magnitude

    @_inline
    def finish(hi, lo, inc_hi, inc_lo, x, index, magnitude):
        """The rest of NumPy's ziggurat after a rejected :func:`attempt`: the tail, the wedge, and new
        attempts, as NumPy's loop makes them; returns the new state and the draw."""
        while True:
            if index == 0:
                while True:
                    hi, lo = _step(hi, lo, inc_hi, inc_lo)
                    xx = -_INV_R * np.log1p(-float(_output(hi, lo) >> _S11) * _TO_DOUBLE)
                    hi, lo = _step(hi, lo, inc_hi, inc_lo)
                    yy = -np.log1p(-float(_output(hi, lo) >> _S11) * _TO_DOUBLE)
                    if yy + yy > xx * xx:
                        return hi, lo, (-(_R + xx) if ((magnitude >> _S8) & _ONE) != _u64(0) else _R + xx)
            hi, lo = _step(hi, lo, inc_hi, inc_lo)
            uniform = float(_output(hi, lo) >> _S11) * _TO_DOUBLE
            layer = np.intp(index)
            if (_FI[layer - 1] - _FI[layer]) * uniform + _FI[layer] < np.exp(-0.5 * x * x):
                return hi, lo, x
            hi, lo, x, accepted, index, magnitude = attempt(hi, lo, inc_hi, inc_lo)
            if accepted:
                return hi, lo, x

    @_inline
    def _standard_normal(hi, lo, inc_hi, inc_lo):
        """One N(0, 1) draw as NumPy's Generator makes it; returns the new state and the draw."""
        hi, lo, x, accepted, index, magnitude = attempt(hi, lo, inc_hi, inc_lo)
        if accepted:
            return hi, lo, x
        return finish(hi, lo, inc_hi, inc_lo, x, index, magnitude)

    @_inline
    def path_stream(seed_words, purpose_words, path, antithetic):
        """The generator of one path — ``PCG64(SeedSequence(seed, spawn_key=(purpose, source)))`` with
        ``source`` the path or, antithetic, its even partner — as (hi, lo, inc_hi, inc_lo), and the sign of
        its draws (odd antithetic paths are negated). :func:`standard_normal` draws from it."""
        head = max(seed_words.size, 4)  # a spawn key pads the run entropy to the pool size
        source = path - path % 2 if antithetic else path
        path_words = 1
        remaining = source >> 32
        while remaining > 0:
            path_words += 1
            remaining >>= 32
        entropy = np.zeros(head + purpose_words.size + path_words, dtype=np.uint64)
        entropy[:seed_words.size] = seed_words
        entropy[head:head + purpose_words.size] = purpose_words
        remaining = source
        for word in range(path_words):
            entropy[head + purpose_words.size + word] = _u64(remaining & 0xFFFFFFFF)
            remaining >>= 32
        hi, lo, inc_hi, inc_lo = _pcg64(_seed_state(entropy))
        return hi, lo, inc_hi, inc_lo, -1.0 if antithetic and path % 2 else 1.0


    @numba.njit(cache=True, parallel=True)
    def _increments(seed_words, purpose_words, first_path, paths, scale, antithetic, out):
        for row in numba.prange(paths):
            hi, lo, inc_hi, inc_lo, sign = path_stream(seed_words, purpose_words, first_path + row, antithetic)
            for k in range(scale.size):
                hi, lo, normal = _standard_normal(hi, lo, inc_hi, inc_lo)
                out[row, k] = sign * normal * scale[k]


def stream_words(seed: int, purpose: int) -> tuple[np.ndarray, np.ndarray]:
    """The seed's and the purpose's 32-bit words as :func:`path_stream` takes them."""
    return uint32_words(int(seed)).astype(np.uint64), uint32_words(int(purpose)).astype(np.uint64)


def normals_times_scale(seed: int, purpose: int, scale: np.ndarray, paths: int, first_path: int = 0,
                        antithetic: bool = False, out: np.ndarray | None = None) -> np.ndarray:
    """``out[p] = ±Generator(PCG64(SeedSequence(seed, spawn_key=(purpose, source)))).standard_normal(K) * scale``.

    ``source`` is the path, or with ``antithetic`` its even partner (odd paths negated) —
    exactly what `fmu_hinf.analysis.noise.brownian_increments` draws with NumPy. ``out``: a C-contiguous
    (paths, K) float64 array to fill.
    """
    out = np.empty((int(paths), scale.size)) if out is None else out
    _increments(*stream_words(seed, purpose), int(first_path), int(paths), np.ascontiguousarray(scale, dtype=float),
                bool(antithetic), out)
    return out
