"""The ``fpem`` console script: :func:`fpem.cli.main` with Ctrl-C handled from the first
instant.

Importing fpem takes about a second (numpy, scipy; several seconds on a first run, while
Python compiles the sources), and an interrupt in that time would end in a traceback, or be
lost inside a library's import and the run go on.  This module imports nothing of fpem at
its top: it records SIGINT first, then imports the command line, and an interrupt seen
during the imports stops the run as one during the command does (``fpem: interrupted`` on
stderr, exit status 130).  It lives outside the ``fpem`` package because importing any
module of the package runs ``fpem/__init__.py`` (the whole public API) first.
"""

import signal
import sys

__all__ = ["main"]

_EXIT_INTERRUPTED = 130          # fpem.interrupts.EXIT_INTERRUPTED, not imported yet


def _interrupted() -> int:
    print("fpem: interrupted", file=sys.stderr)
    return _EXIT_INTERRUPTED


def main() -> int:
    """Run ``fpem`` with ``sys.argv``; returns the exit status."""
    seen = []

    def record(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, record)
    try:
        from fpem.cli import main as cli_main
    except BaseException:       # the interrupt, or what an interrupted import made of it
        if seen:
            return _interrupted()
        raise
    if seen:                    # swallowed by an import: stop all the same
        return _interrupted()
    try:
        return cli_main()
    except KeyboardInterrupt:   # before the command line's own handler took over
        return _interrupted()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
