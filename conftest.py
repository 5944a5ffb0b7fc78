"""Root of the test session: reaches the package's doctests as well as tests/.

A doctest that builds FMUs (it calls ``build_fmus``) takes seconds and a C compiler, so it is marked
``slow`` like the tests that do, and ``-m "not slow"`` leaves it out.
"""

import pytest

BUILDS_FMUS = ("build_fmus(", "ensure_fmus(")


def pytest_collection_modifyitems(items):
    for item in items:
        if isinstance(item, pytest.DoctestItem) and any(
                marker in example.source for example in item.dtest.examples for marker in BUILDS_FMUS):
            item.add_marker(pytest.mark.slow)
