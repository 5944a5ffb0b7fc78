"""Root of the test session: reaches the package's doctests as well as tests/.

Building FMUs takes seconds and a C compiler, so whatever builds them is ``slow`` and ``-m "not slow"``
leaves it out: a doctest that calls ``build_fmus``, and a test that uses a fixture of built FMUs
(directly or through another fixture).
"""

import pytest

BUILDS_FMUS = ("build_fmus(", "ensure_fmus(")
BUILT_FIXTURES = {"built", "built_native", "every_variant"}
"""The session fixtures of tests/conftest.py that build FMUs."""


def pytest_collection_modifyitems(items):
    for item in items:
        if isinstance(item, pytest.DoctestItem):
            builds = any(marker in example.source for example in item.dtest.examples for marker in BUILDS_FMUS)
        else:
            builds = bool(BUILT_FIXTURES & set(getattr(item, "fixturenames", ())))
        if builds:
            item.add_marker(pytest.mark.slow)
