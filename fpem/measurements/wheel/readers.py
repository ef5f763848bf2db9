"""Readers for what crank-signal loggers write: logic-analyzer CSV exports, ECU tooth-logger
files, fpem's own edge files.  Glitches are rejected and counted.

Formats (detected from the header):

- **logic analyzer**: a time column (``Time[s]``, ``time``, s) and one level column (0/1) per
  channel, one row per level change of any channel.  Every channel starts at level 0 (a first
  row with 1 is a rising edge, as engine controllers replay such files).
- **tooth logger** (rusEFI's ``.teeth`` and similar): the same layout with named columns;
  ``Primary`` is the crank, ``Cam 1`` ... cam sensors, the rest ECU state and sensor values.
- **fpem edge file**: ``t`` (s) and ``cam`` (0/1), one row per crank tooth edge.

The crank and cam channels are chosen by name or by index (0 = the first column after the
time); by default the crank is ``Primary``, ``crank``, ``Channel 0`` or the first level column.
Rows are numbered from 1 after the header (the *data row*); messages name the data row.

Glitches: two level changes of the crank channel closer than ``min_pulse`` (a pulse or a
dropout shorter than a tooth can be) cancel each other; each such pair counts as one rejected
pulse.  In an edge file, an edge closer than ``min_pulse`` to the one before it (a doubled
edge) is dropped and counted.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fpem.errors import UsageError
from fpem.measurements.csv_columns import read_rows

__all__ = ["Capture", "read_capture", "DEFAULT_MIN_PULSE"]

#: Shortest tooth pulse accepted, s: a 60-2 wheel at 8000 rpm has 62 us pulses; contact
#: bounce and ignition noise are shorter (the HR12DDR capture has one of 1.5 us).
DEFAULT_MIN_PULSE = 10e-6

_CRANK_NAMES = ("primary", "crank", "channel 0")


@dataclass(frozen=True)
class Capture:
    """Rising edges of the crank channel (and the cam level at each).

    Attributes
    ----------
    time : ndarray, shape (n,)
        s, of each accepted rising edge.
    row : ndarray of int, shape (n,)
        Data row (1 = the first row after the header) of each.
    cam : ndarray of int, shape (n,), or None
        Cam level at each edge, if a cam channel was read.
    rejected_pulses : int
    source : str
    channel, cam_channel : str
    kind : str
        ``"logic-analyzer"``, ``"tooth-logger"`` or ``"edge-file"``.
    cam_rises : ndarray, shape (k,), or None
        s, the cam channel's rising edges (deglitched as the crank's), if a cam channel of a
        logic-analyzer or tooth-logger file was read: what a wheel whose crank pattern
        repeats needs (:mod:`fpem.measurements.wheel.cam_sync`).
    """

    time: np.ndarray
    row: np.ndarray
    cam: np.ndarray | None
    rejected_pulses: int
    source: str
    channel: str
    cam_channel: str | None = None
    kind: str = "logic-analyzer"
    info: dict = field(default_factory=dict)
    cam_rises: np.ndarray | None = None


def _pick(head: list[str], want, defaults, what: str, path) -> int | None:
    """Column index of the channel ``want`` (name or index after the time column)."""
    cols = head[1:]
    lower = [c.lower() for c in cols]
    if want is None:
        for name in defaults:
            if name in lower:
                return lower.index(name) + 1
        return None
    w = str(want).strip()
    if w.isdigit() and int(w) < len(cols):
        return int(w) + 1
    if w.lower() in lower:
        return lower.index(w.lower()) + 1
    near = difflib.get_close_matches(w, cols, n=1, cutoff=0.5)
    hint = f"; did you mean '{near[0]}'?" if near else ""
    raise UsageError(f"{path}: no {what} channel {w!r} (channels: {', '.join(cols)}{hint})")


def _levels(path, body, j: int, label: str) -> np.ndarray:
    out = np.empty(len(body), dtype=np.int8)
    for k, row in enumerate(body):
        cell = row[j].strip() if j < len(row) else ""
        if cell in ("0", "1"):
            out[k] = int(cell)
            continue
        try:
            x = float(cell)
        except ValueError:
            x = math.nan
        if x not in (0.0, 1.0):
            raise UsageError(f"{path}: row {k + 1}, column {label!r}: a level must be 0 or 1, "
                             f"got {cell!r}")
        out[k] = int(x)
    return out


def _times(path, body, label: str) -> np.ndarray:
    t = np.empty(len(body))
    for k, row in enumerate(body):
        cell = row[0].strip() if row else ""
        try:
            t[k] = float(cell)
        except ValueError:
            raise UsageError(f"{path}: row {k + 1}, column {label!r}: not a number: "
                             f"{cell!r}") from None
        if not math.isfinite(t[k]):
            raise UsageError(f"{path}: row {k + 1}, column {label!r}: not a finite number")
    back = np.nonzero(np.diff(t) < 0)[0]
    if back.size:
        k = back[0] + 1
        raise UsageError(f"{path}: row {k + 1}, column {label!r}: time goes back "
                         f"({t[k]:.9g} s after {t[k - 1]:.9g} s)")
    return t


def _deglitch(t_change: np.ndarray, level: np.ndarray, rows: np.ndarray, min_pulse: float):
    """Cancel pairs of level changes closer than ``min_pulse``; return the kept changes."""
    keep: list[int] = []
    rejected = 0
    for k in range(t_change.size):
        if keep and t_change[k] - t_change[keep[-1]] < min_pulse:
            keep.pop()
            rejected += 1
        else:
            keep.append(k)
    idx = np.array(keep, dtype=int)
    return t_change[idx], level[idx], rows[idx], rejected


def _read_levels(path: Path, head, body, channel, cam_channel, min_pulse, kind) -> Capture:
    j = _pick(head, channel, _CRANK_NAMES, "crank", path)
    if j is None:
        if len(head) < 2:
            raise UsageError(f"{path}: no level column after the time column")
        j = 1
    jc = _pick(head, cam_channel, (), "cam", path) if cam_channel is not None else None
    t = _times(path, body, head[0])
    lv = _levels(path, body, j, head[j])
    rows = np.arange(1, len(body) + 1)
    prev = np.concatenate([[0], lv[:-1]])
    change = np.nonzero(lv != prev)[0]
    tc, lc, rc, rejected = _deglitch(t[change], lv[change], rows[change], min_pulse)
    # after cancellation two changes in a row may have the same level: keep the first
    same = np.concatenate([[lc.size > 0 and lc[0] == 0], lc[1:] == lc[:-1]]) if lc.size else \
        np.zeros(0, bool)
    tc, lc, rc = tc[~same], lc[~same], rc[~same]
    rise = lc == 1
    cam = cam_rises = None
    if jc is not None:
        cam_level = _levels(path, body, jc, head[jc])
        cam = cam_level[rc[rise] - 1].astype(int)
        cam_rises = _rises(t, cam_level, rows, min_pulse)
    return Capture(time=tc[rise], row=rc[rise], cam=cam, rejected_pulses=rejected,
                   source=str(path), channel=head[j],
                   cam_channel=head[jc] if jc is not None else None, kind=kind,
                   info={"rows": len(body)}, cam_rises=cam_rises)


def _rises(t: np.ndarray, level: np.ndarray, rows: np.ndarray, min_pulse: float):
    """Times of a channel's rising edges, glitches cancelled as for the crank."""
    prev = np.concatenate([[0], level[:-1]])
    change = np.nonzero(level != prev)[0]
    tc, lc, _, _ = _deglitch(t[change], level[change], rows[change], min_pulse)
    if lc.size:
        same = np.concatenate([[lc[0] == 0], lc[1:] == lc[:-1]])
        tc, lc = tc[~same], lc[~same]
    return tc[lc == 1]


def _read_edge_file(path: Path, head, body, min_pulse) -> Capture:
    from fpem.measurements.csv_columns import edge_columns
    t, levels, rows = edge_columns(path, head, body)
    keep = np.ones(t.size, bool)
    last = -np.inf
    for k in range(t.size):
        if t[k] - last < min_pulse:
            keep[k] = False
        else:
            last = t[k]
    return Capture(time=t[keep], row=rows[keep] - 1, cam=levels[keep].astype(int),
                   rejected_pulses=int(np.count_nonzero(~keep)), source=str(path), channel="t",
                   cam_channel="cam", kind="edge-file", info={"rows": len(body)})


def read_capture(path, channel=None, cam_channel=None,
                 min_pulse: float = DEFAULT_MIN_PULSE) -> Capture:
    """Read a capture in any of the formats of the module docstring.

    Parameters
    ----------
    path : path
    channel, cam_channel : str or int, optional
        Crank and cam channel by name or index (0 = first column after the time).  The cam is
        read only when named (an edge file always has its ``cam`` column).
    min_pulse : float
        s, shortest accepted pulse (module docstring).

    Raises
    ------
    fpem.errors.UsageError
        One line naming the file and the data row or column.
    """
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{path}: no such capture file")
    head, body = read_rows(path, "capture", "a header row")
    if not body:
        raise UsageError(f"{path}: no data rows after the header")
    if "t" in head and "cam" in head:
        if channel not in (None, "t"):
            raise UsageError(f"{path}: an fpem edge file has one crank channel ('t'); "
                             f"--channel {channel} does not apply")
        cap = _read_edge_file(path, head, body, min_pulse)
    else:
        if not head[0].lower().startswith("time"):
            raise UsageError(f"{path}: the first column must be the time (Time[s] or time); "
                             f"header: {','.join(head)}")
        kind = "tooth-logger" if "primary" in [h.lower() for h in head] else "logic-analyzer"
        cap = _read_levels(path, head, body, channel, cam_channel, min_pulse, kind)
    if cap.time.size < 4:
        raise UsageError(f"{path}: {cap.time.size} rising edges on channel {cap.channel!r}; "
                         "need a few revolutions of the wheel")
    return cap
