"""Let the compiled kernels use the CPU's widest vectors.

On CPUs with 512-bit vector units (AVX-512) LLVM prefers 256-bit vectors unless told otherwise (its
``prefer-256-bit`` tuning), which halves the paths the Monte Carlo kernel advances per instruction.
numba takes code-generation features only for the whole process, from ``NUMBA_CPU_FEATURES`` when
it is first imported, so :func:`use_widest_vectors` runs before the compiled modules import numba:
it sets the host's own features with that one preference turned off. It leaves everything alone
when numba is already imported, when ``NUMBA_CPU_FEATURES`` is set (the user's choice wins), when
``FMU_HINF_VECTOR_WIDTH=default`` asks for LLVM's default, or on a CPU without AVX-512. The
numbers do not change beyond rounding (the tests hold the kernel to the numpy engine to 1e-12);
``docs/performance.md`` has the speed.
"""

from __future__ import annotations

import os
import sys


def use_widest_vectors() -> bool:
    """Set ``NUMBA_CPU_FEATURES`` to the host's features without ``prefer-256-bit``; True if it did."""
    if "numba" in sys.modules or "NUMBA_CPU_FEATURES" in os.environ or \
            os.environ.get("FMU_HINF_VECTOR_WIDTH") == "default":
        return False
    try:
        import llvmlite.binding as llvm
        features = llvm.get_host_cpu_features()
    except (ImportError, RuntimeError, OSError):  # no llvmlite (so no numba), or a host LLVM cannot read
        return False
    if not features.get("avx512f"):
        return False
    os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + ",-prefer-256-bit"
    return True
