"""BLAS on one thread around the library's entry points.

The matrices here are tiny (n ≤ a few dozen): a multithreaded BLAS spends more
time waking its threads than computing (under load, a design took 62 s against
4.8 s single-threaded), and its summation order depends on the thread count,
which moved the flat effort-weighted Theorem 3 optimum in the 8th digit.
Results must not depend on the machine's load or core count, so every entry
point that does linear algebra runs with one BLAS thread.
"""

from __future__ import annotations

import functools
import threading

_state = threading.local()


def single_threaded(function):
    """Decorate ``function`` to run with one BLAS thread (nested calls pay nothing more)."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        if getattr(_state, "depth", 0):
            return function(*args, **kwargs)
        from threadpoolctl import threadpool_limits
        _state.depth = 1
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                return function(*args, **kwargs)
        finally:
            _state.depth = 0
    return wrapper
