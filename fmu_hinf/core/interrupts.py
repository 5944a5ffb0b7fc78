"""SIGINT and SIGTERM: stop where the work can stop cleanly, never inside an FMU call.

A Python-source FMU runs its model as Python in this interpreter, so a KeyboardInterrupt raised by the default
handler lands inside the slave's own code, where pythonfmu turns it into ``fmi2Fatal`` and the process may crash
at exit. Inside :func:`deferred_interrupts` a signal is only noted; the work calls :meth:`Deferred.check` at
points where stopping is safe (between two communication steps), which raises :class:`Interrupted`, and so do
the ``with`` block's end and the command line's own handler outside such blocks.

Examples
--------
>>> import os, signal
>>> try:
...     with deferred_interrupts() as interrupts:
...         os.kill(os.getpid(), signal.SIGINT)      # noted, not raised here
...         print("still running, noted", interrupts.pending)
... except Interrupted as stop:
...     print("stopped at the end of the block with exit status", stop.exit_status)
still running, noted 2
stopped at the end of the block with exit status 130
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The work was stopped by a signal; ``exit_status`` is what a shell reports (130 for SIGINT, 143 for SIGTERM).

    ``note`` says what the interrupted work kept, for the one line the command line prints."""

    def __init__(self, signum: int, note: str = ""):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_status = 128 + signum
        self.note = note


class Deferred:
    """The signals noted while deferring; :meth:`check` raises the first one."""

    def __init__(self):
        self.pending: int | None = None

    def check(self) -> None:
        if self.pending is not None:
            raise Interrupted(self.pending)


_active: list[Deferred] = []


def _note(signum, frame) -> None:
    if _active:
        _active[-1].pending = _active[-1].pending or signum
    else:
        raise Interrupted(signum)


def check() -> None:
    """At a point where stopping is safe: raise :class:`Interrupted` if a signal was noted meanwhile."""
    if _active and _active[-1].pending is not None:
        raise Interrupted(_active[-1].pending)


def install() -> None:
    """Make SIGINT and SIGTERM raise :class:`Interrupted` (the command line does this once)."""
    for number in SIGNALS:
        signal.signal(number, _note)


@contextmanager
def deferred_interrupts():
    """Note SIGINT and SIGTERM instead of raising them; raise :class:`Interrupted` at the end if one came.

    Outside the main thread (where Python delivers no signals) this does nothing but yield a :class:`Deferred`
    that never fires.
    """
    deferred = Deferred()
    if threading.current_thread() is not threading.main_thread():
        yield deferred
        return
    previous = {number: signal.getsignal(number) for number in SIGNALS}
    for number in SIGNALS:
        signal.signal(number, _note)
    _active.append(deferred)
    try:
        yield deferred
    finally:
        _active.remove(deferred)
        for number, handler in previous.items():
            signal.signal(number, handler)
    if deferred.pending is not None:
        if _active:  # an enclosing block takes it over
            _active[-1].pending = _active[-1].pending or deferred.pending
        else:
            raise Interrupted(deferred.pending)


@contextmanager
def children_ignore_sigint():
    """Processes started inside the block ignore SIGINT (an ignored signal stays ignored across exec).

    Ctrl-C reaches every process of the terminal's foreground group; worker processes started for this one
    (a dask LocalCluster's) would each print a traceback. Ignoring it there leaves the interrupt to this process,
    which stops the work and closes them. Outside the main thread it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)

