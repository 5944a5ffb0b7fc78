"""Folders made for a piece of work are not left behind empty when the work fails or is interrupted.

Examples
--------
>>> import tempfile
>>> from pathlib import Path
>>> with tempfile.TemporaryDirectory() as base:
...     target = Path(base) / "results" / "example3"
...     try:
...         with removed_if_left_empty(target):
...             target.mkdir(parents=True)
...             raise KeyboardInterrupt
...     except KeyboardInterrupt:
...         pass
...     (Path(base) / "results").exists()
False
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path


def missing_folders(folder) -> list[Path]:
    """``folder`` and those of its parents that do not exist, deepest first."""
    missing, current = [], Path(folder).absolute()
    while not current.exists() and current != current.parent:
        missing.append(current)
        current = current.parent
    return missing


@contextmanager
def removed_if_left_empty(*folders):
    """Run a block that may create ``folders``; if it raises (an interrupt included), remove those of them, and
    of their parents, that did not exist before and are empty now."""
    created = [path for folder in folders for path in missing_folders(folder)]
    try:
        yield
    except BaseException:
        for path in sorted(set(created), key=lambda path: len(path.parts), reverse=True):
            try:
                path.rmdir()  # only an empty folder goes
            except OSError:
                pass
        raise
