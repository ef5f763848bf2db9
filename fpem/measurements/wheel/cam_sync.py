"""The cycle phase from the cam's edges, for a crank whose pattern repeats within a revolution.

A wheel such as the Miata NB's (teeth 70 and 110 deg apart, twice a revolution) has
``crank_period`` = 2 < n = 4 teeth: after the crank's sync rule has found a tooth, that tooth
is one of ``2 n / period`` teeth of the 720 deg cycle that look alike (four on the Miata).
The cam tells them apart by how many of its rising edges fall in each crank interval
(:meth:`Wheel.cam_counts`: on the Miata one after the tooth pair near cylinder 1's firing TDC,
two a revolution later, none elsewhere).  The cam *level* at the crank's teeth, which places a
non-repeating wheel's revolutions (:func:`fpem.measurements.wheel.decoded.place_in_cycle`),
says nothing here: the Miata's narrow cam teeth never coincide with a crank tooth.

Two ways, one per decoder:

- :func:`track_cycle` (the controller, edge by edge): the candidate cycle positions of a
  crank-synchronised tooth are those alike to it; each new tooth advances them and keeps
  those whose cam count equals the count just seen.  One left: the cycle phase is found (a
  "cam sync").  None left once found: a decode error ("cam mismatch"), and the search starts
  again from the next tooth.
- :func:`fit_cycle` (the robust decoder, whole runs): of the alike positions, the one whose
  cam counts disagree with the seen counts on the fewest teeth of the run.

Both return the cycle position ``c`` (0 .. 2 n - 1, tooth ``c % n`` in revolution ``c // n``
of the cycle) of every edge, -1 where it is not known.
"""

from __future__ import annotations

import numpy as np

from fpem.measurements.wheel.pattern import Wheel

__all__ = ["cam_counts_seen", "track_cycle", "fit_cycle", "cycle_angle"]


def cam_counts_seen(crank_time: np.ndarray, cam_rises: np.ndarray) -> np.ndarray:
    """Cam rising edges in the interval ending at each crank edge, (t[i - 1], t[i]];
    -1 for the first edge (no interval)."""
    n = np.searchsorted(cam_rises, crank_time, side="right")
    out = np.empty(crank_time.size, dtype=int)
    out[0] = -1
    out[1:] = np.diff(n)
    return out


def _alike(wheel: Wheel, tooth: int) -> np.ndarray:
    """The cycle positions that look like tooth ``tooth`` to the crank."""
    p = wheel.crank_period
    return np.arange(tooth % p, 2 * wheel.n_teeth, p)


def track_cycle(wheel: Wheel, tooth: np.ndarray, follows: np.ndarray, seen: np.ndarray,
                row: np.ndarray, time: np.ndarray, adjacent: np.ndarray | None = None
                ) -> tuple[np.ndarray, list, list]:
    """Edge-by-edge cycle phase (module docstring).

    Parameters
    ----------
    tooth : ndarray of int
        The crank decoder's tooth of each edge (any of the alike teeth), -1 where the crank
        is not synchronised.
    follows : ndarray of bool
        True where edge i follows edge i - 1 on the wheel (no stop, no lost sync between).
    seen : ndarray of int
        :func:`cam_counts_seen`.
    adjacent : ndarray of bool, optional
        True where edge i - 1 is the tooth before edge i (no stop between), also where the
        crank was not yet synchronised at i - 1: the count seen at the crank's first sync
        tooth then counts too.

    Returns
    -------
    cycle : ndarray of int
        Cycle position of each edge once the cam has fixed it, else -1.
    cam_syncs : list of int
        Edge indices where the cycle phase was found.
    errors : list of dict
        ``{"row", "time", "kind": "cam mismatch", "message"}``.
    """
    counts = wheel.cam_counts()
    m = 2 * wheel.n_teeth
    cycle = np.full(tooth.size, -1, dtype=int)
    cam_syncs, errors = [], []
    cand, locked = None, False
    for i in range(tooth.size):
        if tooth[i] < 0:
            cand, locked = None, False
            continue
        if cand is None or not follows[i]:
            cand, locked = _alike(wheel, tooth[i]), False
            if adjacent is not None and adjacent[i] and seen[i] >= 0:
                keep = cand[counts[cand] == seen[i]]
                cand = keep if keep.size else cand
        else:
            cand = (cand + 1) % m
            keep = cand[counts[cand] == seen[i]]
            if keep.size == 0:
                if locked:
                    errors.append({"row": int(row[i]), "time": float(time[i]),
                                   "kind": "cam mismatch",
                                   "message": f"row {row[i]}: {seen[i]} cam edge(s) before "
                                              f"this tooth where the {wheel.name} cam has "
                                              f"{counts[cand[0]]}; the cycle phase is lost"})
                locked = False
            # a count that no candidate has: the search starts again from the next tooth
            cand = keep if keep.size else _alike(wheel, tooth[i])
        if cand.size == 1:
            if not locked:
                cam_syncs.append(i)
            locked = True
            cycle[i] = int(cand[0])
    return cycle, cam_syncs, errors


def fit_cycle(wheel: Wheel, tooth: np.ndarray, runs: list, seen: np.ndarray
              ) -> tuple[np.ndarray, dict]:
    """Whole-run cycle phase (module docstring).

    ``runs`` are ``(start, stop)`` edge index ranges in which every edge follows the one
    before on the wheel.  A run whose best and second-best positions disagree with the cam
    on as many teeth stays undecided (-1).  Returns the cycle positions and, per run, the
    teeth where the cam disagrees with the chosen phase (``"mismatches"``) and the runs left
    undecided.
    """
    counts = wheel.cam_counts()
    m = 2 * wheel.n_teeth
    cycle = np.full(tooth.size, -1, dtype=int)
    mismatches, undecided = 0, 0
    for a, b in runs:
        steps = np.arange(b - a)
        best = []
        for c0 in _alike(wheel, tooth[a]):
            c = (c0 + steps) % m
            bad = int(np.count_nonzero(counts[c[1:]] != seen[a + 1:b]))
            best.append((bad, c))
        best.sort(key=lambda x: x[0])
        if len(best) > 1 and best[1][0] == best[0][0]:
            undecided += 1
            continue
        cycle[a:b] = best[0][1]
        mismatches += best[0][0]
    return cycle, {"cam_mismatched_teeth": mismatches, "runs_without_cam_phase": undecided}


def cycle_angle(wheel: Wheel, cycle: np.ndarray, follows: np.ndarray) -> np.ndarray:
    """Unwrapped wheel-cycle angle (deg) of every edge with a cycle position: the tooth's
    angle in the cycle, continued by the wheel's intervals from edge to edge, and across a
    gap in the record to the next angle of that cycle position (the turns in between are
    unknown; only the count of whole cycles depends on it)."""
    teeth = np.asarray(wheel.teeth_deg)
    n = teeth.size
    gaps = wheel.intervals_deg()
    out = np.full(cycle.size, np.nan)
    last = None
    for i in np.nonzero(cycle >= 0)[0]:
        c = cycle[i]
        here = teeth[c % n] + 360.0 * (c // n)
        if last is None:
            out[i] = here
        elif follows[i] and last == i - 1:
            out[i] = out[last] + gaps[c % n]
        else:
            step = (here - out[last]) % 720.0
            out[i] = out[last] + (step if step > 0 else 720.0)
        last = i
    return out


def placed_angle(wheel: Wheel, cycle: np.ndarray, follows: np.ndarray) -> np.ndarray:
    """:func:`cycle_angle` less ``tdc_deg`` (theta: 0 at cylinder 1's firing TDC), the first
    placed edge in [0, 720)."""
    a = cycle_angle(wheel, cycle, follows)
    ok = cycle >= 0
    if np.any(ok):
        a = a - (wheel.tdc_deg or 0.0)
        a -= 720.0 * np.floor(a[ok][0] / 720.0)
    return a


def cycle_syncs(wheel: Wheel, cycle: np.ndarray, follows: np.ndarray,
                broken: list) -> tuple[list, list]:
    """The synchronising tooth's edges once a revolution (the sync tooth at its two cycle
    positions) and, per sync, whether the revolution it closes was decoded without a break
    or an error (``broken``: edge indices of decode errors)."""
    rule = wheel.sync_rule()
    idx = np.nonzero((cycle >= 0) & (cycle % wheel.n_teeth == rule.tooth))[0]
    clean = [False] + [bool(np.all(follows[i0 + 1:i1 + 1]) and np.all(cycle[i0:i1 + 1] >= 0)
                            and not any(i0 < k <= i1 for k in broken))
                       for i0, i1 in zip(idx[:-1], idx[1:])]
    return [int(i) for i in idx], clean
