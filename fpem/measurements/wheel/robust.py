"""A robust whole-capture decoder: every tooth gets its angle, also where compression slows
the crank so much that the gap ratio leaves any controller's window.

Method: the capture is cut at stops (no edge for more than 1 s) and each run into blocks of
two revolutions.  In a block, each of the wheel's n teeth is tried as the block's first
tooth; that hypothesis gives every interval its angle and so a speed ``w = angle / dt``.
The phase kept is the one whose speed trace is smoothest, ``sum (ln w_i+1 - ln w_i)^2``
least: a wrong phase puts a gap's long interval on a regular tooth (a false dip) and a
regular interval on the gap (a false peak) every revolution, on top of whatever the engine
does.  Consecutive blocks must agree (the phase advances by the block's tooth count); where
they do not, a tooth was lost or added between them: that is reported as a decode error and
the new block's phase is kept.

A wheel whose crank pattern repeats within a revolution (the Miata NB) leaves alike phases
equally smooth; the cam's edges then choose among them over each run between stops and
phase jumps (:func:`fpem.measurements.wheel.cam_sync.fit_cycle`).
"""

from __future__ import annotations

import numpy as np

from fpem.measurements.wheel.cam_sync import (cam_counts_seen, cycle_syncs, fit_cycle,
                                              placed_angle)
from fpem.measurements.wheel.controller import STOP_S
from fpem.measurements.wheel.decoded import (Decoded, cycle_rpm, instant_rpm,
                                             place_in_cycle, tooth_phase_breaks)
from fpem.measurements.wheel.pattern import Wheel
from fpem.measurements.wheel.readers import Capture

__all__ = ["decode_robust", "roughness"]


def roughness(dt: np.ndarray, angles: np.ndarray) -> float:
    """``sum (ln w_i+1 - ln w_i)^2`` of the speeds ``angles / dt``."""
    lw = np.log(angles / dt)
    return float(np.sum(np.diff(lw) ** 2))


#: A block's phase breaks with the block before it only when the continued phase is this
#: much rougher than the best: on the six captures a wrong phase is rougher by 1.9 at least
#: (the Kawasaki with compression) and a lost tooth makes the continued phase far rougher,
#: while a block where the engine stops and rocks back can favour a wrong phase by less.
JUMP_FACTOR = 1.5


def _best_phase(wheel: Wheel, dt: np.ndarray, expected: int | None) -> tuple[int, float]:
    """First-tooth index of a block whose intervals are ``dt`` (the interval ending at each
    tooth after the first), and how much better it is than the next best (cost ratio).
    The ``expected`` phase (continuing the block before) is kept unless another is smoother
    by :data:`JUMP_FACTOR`."""
    gaps = wheel.intervals_deg()
    n = gaps.size
    costs = np.array([roughness(dt, gaps[(p + 1 + np.arange(dt.size)) % n])
                      for p in range(n)])
    order = np.argsort(costs)
    second = costs[order[1]] if n > 1 else np.inf
    margin = float(second / max(costs[order[0]], 1e-300))
    if expected is not None and costs[expected] <= JUMP_FACTOR * costs[order[0]]:
        return expected, margin
    return int(order[0]), margin


def decode_robust(capture: Capture, wheel: Wheel, *, stop_s: float = STOP_S) -> Decoded:
    """Decode every tooth of the capture (module docstring)."""
    n = wheel.n_teeth
    t = capture.time
    m = t.size
    tooth = np.full(m, -1, dtype=int)
    errors, margins = [], []
    starts = [0] + tooth_phase_breaks(t, stop_s) + [m]
    block = 2 * n
    for a, b in zip(starts[:-1], starts[1:]):
        if b - a < n + 2:                 # less than a revolution: nothing to go by
            continue
        edges = list(range(a, b, block))
        if len(edges) > 1 and b - edges[-1] < n + 2:
            edges.pop()                   # a short last block joins the one before
        bounds = edges + [b]
        expected = None
        for s, e in zip(bounds[:-1], bounds[1:]):
            p, margin = _best_phase(wheel, np.diff(t[s:e]), expected)
            margins.append(margin)
            if expected is not None and p != expected:
                errors.append({"row": int(capture.row[s]), "time": float(t[s]),
                               "kind": "phase jump",
                               "message": f"row {capture.row[s]}: the tooth phase jumps by "
                                          f"{(p - expected) % n} tooth (teeth) before this row "
                                          "(a lost or extra tooth)"})
            tooth[s:e] = (p + np.arange(e - s)) % n
            expected = int((p + e - s) % n)
    if wheel.needs_cam:
        return _by_cam(capture, wheel, tooth, starts, errors, margins, block)
    ok = tooth >= 0
    gaps = wheel.intervals_deg()
    angle_wheel = np.full(m, np.nan)
    idx = np.nonzero(ok)[0]
    teeth = np.asarray(wheel.teeth_deg)
    if idx.size:
        steps = np.where(np.diff(idx) == 1, gaps[tooth[idx[1:]]],
                         np.mod(teeth[tooth[idx[1:]]] - teeth[tooth[idx[:-1]]], 360.0))
        steps = np.where(steps <= 0, 360.0, steps)
        # across a stop the turns in between are unknown: the angle goes on to the next
        # such tooth of the wheel (only the 720 deg phase of later cycles depends on it)
        angle_wheel[idx] = teeth[tooth[idx[0]]] + np.concatenate([[0.0], np.cumsum(steps)])
    angle, phase, cam_bad = place_in_cycle(wheel, capture, angle_wheel, ok)
    rpm = np.full(m, np.nan)
    for a, b in zip(starts[:-1], starts[1:]):
        sel = np.arange(a, b)[ok[a:b]]
        if sel.size:
            rpm[sel] = instant_rpm(t[sel], angle_wheel[sel])
    rule = wheel.sync_rule()
    sync_idx = [int(i) for i in idx if tooth[i] == rule.tooth]
    syncs = [{"row": int(capture.row[i]), "time": float(t[i])} for i in sync_idx]
    err_rows = {e["row"] for e in errors}
    clean = [True] + [not any(capture.row[i0] < r <= capture.row[i1] for r in err_rows)
                      and not any(i0 < k <= i1 for k in starts[1:-1])
                      for i0, i1 in zip(sync_idx[:-1], sync_idx[1:])]
    info = {"block_teeth": block,
            "least_phase_margin": float(min(margins)) if margins else None,
            "cam_mismatch_rows": [int(capture.row[k]) for k in cam_bad]}
    return Decoded(decoder="robust", wheel=wheel, capture=capture, tooth=tooth,
                   angle_deg=angle, rpm_90=rpm, syncs=syncs, errors=errors,
                   cycle_rpm=cycle_rpm(t, sync_idx, clean), phase=phase, info=info)


def _by_cam(capture: Capture, wheel: Wheel, crank: np.ndarray, starts: list, errors: list,
            margins: list, block: int) -> Decoded:
    """A repeating crank's teeth numbered by the cam over each run (module docstring)."""
    t, row = capture.time, capture.row
    m = t.size
    jumps = {int(np.searchsorted(row, e["row"])) for e in errors}
    breaks = sorted(set(starts[1:-1]) | jumps)
    follows = np.zeros(m, dtype=bool)
    follows[1:] = (crank[1:] >= 0) & (crank[:-1] >= 0)
    follows[breaks] = False
    runs, a = [], None
    for i in range(m + 1):
        if i < m and crank[i] >= 0 and (a is not None and follows[i]):
            continue
        if a is not None and i - a > 1:
            runs.append((a, i))
        a = i if i < m and crank[i] >= 0 else None
    if capture.cam_rises is None:
        cycle, fit = np.full(m, -1, dtype=int), {"runs_without_cam_phase": len(runs)}
    else:
        cycle, fit = fit_cycle(wheel, crank, runs, cam_counts_seen(t, capture.cam_rises))
    tooth = np.where(cycle >= 0, cycle % wheel.n_teeth, -1)
    angle = placed_angle(wheel, cycle, follows)
    rpm = np.full(m, np.nan)
    for a, b in runs:
        if np.all(cycle[a:b] >= 0):
            rpm[a:b] = instant_rpm(t[a:b], angle[a:b])
    sync_idx, clean = cycle_syncs(wheel, cycle, follows, sorted(jumps))
    info = {"block_teeth": block,
            "least_phase_margin": float(min(margins)) if margins else None, **fit}
    return Decoded(decoder="robust", wheel=wheel, capture=capture, tooth=tooth,
                   angle_deg=angle, rpm_90=rpm,
                   syncs=[{"row": int(row[i]), "time": float(t[i])} for i in sync_idx],
                   errors=errors, cycle_rpm=cycle_rpm(t, sync_idx, clean),
                   phase="cam" if np.any(cycle >= 0) else "unknown", info=info)
