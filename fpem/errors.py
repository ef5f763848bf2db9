"""Errors the command line reports as bad input (exit status 2)."""

__all__ = ["UsageError"]


class UsageError(Exception):
    """Bad command-line input: printed as ``fpem: error: ...`` with exit status 2."""
