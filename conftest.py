"""Root of the test session: reaches the package's doctests as well as tests/.

Building FMUs takes seconds and a C compiler, and starting a dask cluster takes seconds too, so whatever does
either is ``slow`` and ``-m "not slow"`` leaves it out: a doctest that calls ``build_fmus`` or starts a cluster,
and a test that uses a fixture of built FMUs (directly or through another fixture).
"""

import pytest

SLOW = ("build_fmus(", "ensure_fmus(", "run_monte_carlo_on_cluster(")
"""What makes a doctest slow."""
BUILT_FIXTURES = {"built", "built_native", "every_variant"}
"""The session fixtures of tests/conftest.py that build FMUs."""


def pytest_collection_modifyitems(items):
    for item in items:
        if isinstance(item, pytest.DoctestItem):
            slow = any(marker in example.source for example in item.dtest.examples for marker in SLOW)
        else:
            slow = bool(BUILT_FIXTURES & set(getattr(item, "fixturenames", ())))
        if slow:
            item.add_marker(pytest.mark.slow)
