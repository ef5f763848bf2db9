"""Errors the command line reports in one line: bad input (exit status 2) and runs that
could not finish (exit status 1)."""

__all__ = ["UsageError", "RunError"]


class UsageError(Exception):
    """Bad command-line input: printed as ``fpem: error: ...`` with exit status 2."""


class RunError(Exception):
    """The input was valid but the run could not finish (an engine that stalls, no steady
    state at the speed asked for): printed as ``fpem: error: ...`` with exit status 1.  The
    message says what happened, when, and what to change."""
