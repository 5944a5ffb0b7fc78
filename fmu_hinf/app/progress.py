"""Progress of long work on stderr: a bar on a terminal, and elsewhere (a log, CI, a pipe) a plain line at
every tenth of the work, so that a long run is never silent.

Examples
--------
>>> import io
>>> stream = io.StringIO()
>>> with progress(20, "paths", "path", stream=stream) as advance:
...     for _ in range(20):
...         advance(1)
>>> print(stream.getvalue().splitlines()[0].split(",")[0])
paths: 10% (2/20 paths
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager

STEPS = 10
"""Lines a run without a terminal prints: one at each tenth of the work."""


@contextmanager
def progress(total: int, description: str, unit: str, *, quiet: bool = False, stream=None):
    """A function ``advance(count)`` that reports ``count`` more units of ``total`` done.

    ``advance(0)`` says the work proper starts now: the time before it (a set-up, a compilation) is not
    counted in the estimate of the time left. ``quiet`` (``--json`` output, for instance) reports nothing.
    """
    stream = sys.stderr if stream is None else stream
    if quiet or total <= 0:
        yield lambda count=1: None
        return
    if stream.isatty():
        from tqdm import tqdm
        with tqdm(total=total, desc=description, unit=unit, file=stream) as bar:

            def update(count: int = 1) -> None:
                if count == 0:
                    bar.reset(total=total)  # tqdm's rate then starts from here
                bar.update(count)
            yield update
        return
    started, done, reported = [time.perf_counter()], [0], [0]

    def advance(count: int = 1) -> None:
        if count == 0 and done[0] == 0:
            started[0] = time.perf_counter()
        done[0] += count
        tenth = done[0] * STEPS // total
        if tenth > reported[0]:
            reported[0] = tenth
            elapsed = time.perf_counter() - started[0]
            left = elapsed * (total - done[0]) / done[0]
            print(f"{description}: {100 * done[0] // total}% ({done[0]}/{total} {unit}s, {elapsed:.1f} s, "
                  f"about {left:.0f} s left)", file=stream, flush=True)
    yield advance
