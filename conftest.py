"""Root of the test session: reaches the package's doctests as well as tests/.

A doctest that builds FMUs (it calls ``build_fmus``) takes seconds and a C compiler, and one that starts a dask
cluster takes seconds too, so they are marked ``slow`` like the tests that do, and ``-m "not slow"`` leaves them
out.
"""

import pytest

SLOW = ("build_fmus(", "ensure_fmus(", "run_monte_carlo_on_cluster(")


def pytest_collection_modifyitems(items):
    for item in items:
        if isinstance(item, pytest.DoctestItem) and any(
                marker in example.source for example in item.dtest.examples for marker in SLOW):
            item.add_marker(pytest.mark.slow)
