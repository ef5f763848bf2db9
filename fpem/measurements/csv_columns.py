"""The CSV side of the measurement files (logs, crank-wheel edge files): reading the rows and
checking number columns, every error a :class:`fpem.errors.UsageError` naming the file, the
row (1 = the header row) and the column.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from fpem.errors import UsageError

__all__ = ["read_rows", "number_column", "check_increasing"]


def read_rows(path: Path, what: str, header: str) -> tuple[list[str], list[list[str]]]:
    """The header (names stripped of white space) and the body rows of a CSV file.

    Parameters
    ----------
    path : Path
    what : str
        What the file is, for the messages (``"log"``, ``"edge file"``).
    header : str
        The header the file needs, for the message of an empty file.

    Raises
    ------
    UsageError
        The file cannot be read, or has no header row.
    """
    try:
        fh = open(path, newline="", encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the {what} ({exc.strerror})") from exc
    with fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise UsageError(f"{path}: empty {what} (need {header})")
    return [h.strip() for h in rows[0]], rows[1:]


def number_column(path, body: list[list[str]], j: int, label: str,
                  skip_empty: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Column ``j`` of the body rows as finite floats, and the file row of each value.

    Parameters
    ----------
    path
        The file, for the messages.
    body : list of list of str
        The rows after the header (:func:`read_rows`).
    j : int
        Column index.
    label : str
        The column as the messages name it.
    skip_empty : bool
        Leave out empty cells (a column that ends early); otherwise an empty or missing
        cell is an error.

    Returns
    -------
    values : ndarray of float
    rows : ndarray of int
        File row of each value (2 is the first row after the header).

    Raises
    ------
    UsageError
        A cell that is not a number, not finite, or (without ``skip_empty``) empty.
    """
    values, lines = [], []
    for k, row in enumerate(body):
        cell = row[j].strip() if j < len(row) else ""
        where = f"{path}: row {k + 2}, column {label}"
        if cell == "":
            if skip_empty:
                continue
            raise UsageError(f"{where}: empty cell")
        try:
            x = float(cell)
        except ValueError:
            raise UsageError(f"{where}: not a number: {cell!r}") from None
        if not math.isfinite(x):
            raise UsageError(f"{where}: not a finite number: {cell!r}")
        values.append(x)
        lines.append(k + 2)
    return np.array(values, dtype=float), np.array(lines, dtype=int)


def check_increasing(path, t: np.ndarray, rows: np.ndarray, label: str) -> None:
    """Raise UsageError naming the first file row whose time stamp ``t`` (s) does not exceed
    the one before; ``label`` names the column or channel (``"channel crank_speed"``)."""
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        k = bad[0] + 1
        raise UsageError(f"{path}: row {rows[k]}, {label}: time stamps must increase "
                         f"({t[k]:.9g} s after {t[k - 1]:.9g} s)")


def edge_columns(path, head, body):
    """``(t, cam levels, rows)`` of an fpem edge file (header ``t,cam``): the file, row and
    column named for a missing column, a value that is not a number, a cam level other
    than 0/1 or time stamps that do not increase (:class:`fpem.errors.UsageError`)."""
    import numpy as np
    from fpem.errors import UsageError
    for col in ("t", "cam"):
        if col not in head:
            raise UsageError(f"{path}: missing column {col!r} (header: {','.join(head)})")
    t, rows = number_column(path, body, head.index("t"), "'t'")
    levels, _ = number_column(path, body, head.index("cam"), "'cam'")
    off = np.nonzero((levels != 0.0) & (levels != 1.0))[0]
    if off.size:
        raise UsageError(f"{path}: row {rows[off[0]]}, column 'cam': must be 0 or 1, got "
                         f"{levels[off[0]]:g}")
    check_increasing(path, t, rows, "column 't'")
    return t, levels, rows
