"""Ctrl-C on the command line: an interrupt at any moment stops the run and leaves the
previous outputs as they were.

Python's own handler raises :class:`KeyboardInterrupt` wherever the main thread happens to
be, and what the code there makes of it varies: an interrupted import of a compiled module
comes out as ``ImportError: initialization failed``, a library that catches every exception
swallows it and the run goes on to replace its report.  So the command line runs inside
:func:`guard`, whose handler also *records* the interrupt: whatever the exception became,
``guard().interrupted`` says that it came.  Every move of finished outputs into their place
runs inside :func:`committing`, which refuses to begin after an interrupt and holds one that
arrives during the move until the move is complete (either the old outputs stay or the new
ones are whole).

Outside :func:`guard` (fpem used as a library) nothing changes: no handler is installed
and :func:`committing` only counts.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["EXIT_INTERRUPTED", "guard", "committing", "interrupted"]

#: Exit status of an interrupted command (128 + SIGINT, as the shells report it).
EXIT_INTERRUPTED = 130


class _State:
    """What the handler saw: ``interrupted``; ``holding``: commits in progress."""

    def __init__(self) -> None:
        self.interrupted = False
        self.holding = 0
        self.lock = threading.Lock()


_STATE = _State()


def _handler(signum, frame) -> None:
    _STATE.interrupted = True
    if _STATE.holding == 0:
        raise KeyboardInterrupt


def interrupted() -> bool:
    """Whether an interrupt came while :func:`guard` was active."""
    return _STATE.interrupted


@contextmanager
def guard(already: bool = False):
    """Record SIGINT for the duration (main thread only; elsewhere nothing is installed).

    Parameters
    ----------
    already : bool
        An interrupt that came before (the console script's own handler saw it during the
        imports).

    Yields
    ------
    object
        The state: ``.interrupted`` is true once an interrupt came.
    """
    if threading.current_thread() is not threading.main_thread():
        yield _STATE
        return
    _STATE.interrupted, _STATE.holding = bool(already), 0
    previous = signal.signal(signal.SIGINT, _handler)
    try:
        yield _STATE
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def committing():
    """Around a move of finished outputs into their place.

    Raises
    ------
    KeyboardInterrupt
        On entry when an interrupt already came (nothing is moved); on exit when one came
        during the move (which was completed first).
    """
    if _STATE.interrupted:
        raise KeyboardInterrupt
    with _STATE.lock:
        _STATE.holding += 1
    try:
        yield
    finally:
        with _STATE.lock:
            _STATE.holding -= 1
    if _STATE.interrupted and _STATE.holding == 0:
        raise KeyboardInterrupt
