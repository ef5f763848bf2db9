"""The engine controllers' decoder: tooth by tooth, synchronising on gap-ratio windows.

What it does at each rising edge of the crank (as rusEFI's trigger decoder does, read in its
``trigger_decoder.cpp`` and ``instant_rpm_calculator.cpp``):

1. After a stop longer than 1 s the shaft counts as not synchronised.
2. The edge is a *sync point* when the last intervals' ratios ``T(k - j) / T(k - j - 1)``
   all lie inside the wheel's windows (:meth:`Wheel.sync_rule`, derived from the pattern).
3. At a sync point the tooth counter restarts.  If the shaft was synchronised and the
   revolution did not have the wheel's number of teeth, that is a decode error ("not enough
   teeth") and synchronisation is lost until the next sync point; otherwise the shaft is
   synchronised.
4. Between sync points every edge is the next tooth; a synchronised shaft that sees more
   teeth than the wheel has loses synchronisation with a decode error ("too many teeth").
5. While synchronised each edge has its tooth and angle.  Its instant rpm is taken over the
   angle back to the last tooth at least 90 deg earlier, counting back along the pattern
   through the edges before it (also those before the first sync point, as the controller
   keeps their time stamps for exactly this); the cycle rpm is 720 deg over the time between
   every second sync point (120 / T).

A controller cannot assign the teeth before its first sync point, nor those after a lost
synchronisation until the next one: those edges stay undecoded.

A wheel whose pattern repeats within a revolution (the Miata NB) has a sync point every
``period`` teeth (:attr:`SyncRule.period`; the tooth counts of steps 3 and 4 are per period),
and the crank alone leaves each tooth one of several alike: the cam's edges then number the
teeth (:func:`fpem.measurements.wheel.cam_sync.track_cycle`).  Until the cam has done so the
teeth stay undecoded, but their instant rpm is known (the intervals repeat with the pattern).
"""

from __future__ import annotations

import numpy as np

from fpem.measurements.wheel.cam_sync import (cam_counts_seen, cycle_syncs, placed_angle,
                                              track_cycle)
from fpem.measurements.wheel.decoded import Decoded, cycle_rpm, place_in_cycle
from fpem.measurements.wheel.decoded import INSTANT_WINDOW_DEG
from fpem.measurements.wheel.pattern import Wheel
from fpem.measurements.wheel.readers import Capture

__all__ = ["decode_controller", "STOP_S"]

#: A gap between edges longer than this is a stopped engine (controllers use 1 s).
STOP_S = 1.0


def _instant(time, wheel: Wheel, tooth, synced, run_start) -> np.ndarray:
    """Instant rpm of every synchronised edge, counting back along the pattern."""
    gaps = wheel.intervals_deg()
    n = wheel.n_teeth
    out = np.full(time.size, np.nan)
    for i in np.nonzero(synced)[0]:
        a, j, k = 0.0, i, tooth[i]
        while a < INSTANT_WINDOW_DEG - 1e-9 and j > run_start[i]:
            a += gaps[k]
            k = (k - 1) % n
            j -= 1
        if a >= INSTANT_WINDOW_DEG - 1e-9 and time[i] > time[j]:
            out[i] = a / 360.0 * 60.0 / (time[i] - time[j])
    return out


def tooth_angle_error(time, angle_deg, rpm_90) -> np.ndarray:
    """Angle of each tooth predicted from the tooth before it at that tooth's instant rpm,
    minus the tooth's own angle, deg (NaN where the tooth before has no instant rpm): how a
    controller checks that the teeth are where its pattern says (rusEFI asserts it stays
    within 3 deg on the 4B11 capture)."""
    out = np.full(time.size, np.nan)
    i = np.nonzero(np.isfinite(rpm_90[:-1]) & np.isfinite(angle_deg[1:]))[0] + 1
    predicted = angle_deg[i - 1] + 6.0 * rpm_90[i - 1] * (time[i] - time[i - 1])
    out[i] = predicted - angle_deg[i]
    return out


def _track(t: np.ndarray, rule, n: int, stop_s: float) -> dict:
    """Steps 1-4 of the module docstring over the edge times ``t`` (``n`` teeth, a sync
    point every ``rule.period`` of them).

    Returns ``tooth`` (pattern index of each synchronised edge, else -1), ``rev`` (sync
    points seen before it), ``run_start`` (first edge of its run since a stop), ``points``
    (edge index of every sync point), ``clean`` (per sync point: the revolution it closed
    was synchronised with the right tooth count), ``syncs`` and ``errors`` (edge indices).
    """
    lo, hi = np.array(rule.low), np.array(rule.high)
    n_ratio = lo.size
    period = rule.period or n
    m = t.size
    tooth = np.full(m, -1, dtype=int)
    rev_of = np.full(m, -1, dtype=int)
    run_start = np.zeros(m, dtype=int)
    d: list[float] = []                    # the latest intervals, newest first
    synced, index, start, rev = False, 0, 0, -1
    points, clean, syncs, errors = [], [], [], []
    for i in range(m):
        if i > 0:
            if t[i] - t[i - 1] > stop_s:
                synced, d, start = False, [], i
            else:
                d.insert(0, t[i] - t[i - 1])
                del d[n_ratio + 1:]
        run_start[i] = start
        if len(d) > n_ratio and all(lo[j] * d[j + 1] < d[j] < hi[j] * d[j + 1]
                                    for j in range(n_ratio)):
            points.append(i)
            rev += 1
            if synced and index + 1 != period:
                errors.append((i, "not enough teeth", index + 1))
                synced = False
                clean.append(False)
            else:
                clean.append(synced)
                synced = True
                syncs.append(i)
            index = 0
        else:
            index += 1
            if synced and index >= period:
                errors.append((i, "too many teeth", index + 1))
                synced = False
        if synced:
            tooth[i] = (rule.tooth + index) % n
            rev_of[i] = rev
    return {"tooth": tooth, "rev": rev_of, "run_start": run_start, "points": points,
            "clean": clean, "syncs": syncs, "errors": errors}


def decode_controller(capture: Capture, wheel: Wheel, *, stop_s: float = STOP_S) -> Decoded:
    """Decode a capture the engine controllers' way (module docstring).

    Returns
    -------
    Decoded
        ``info`` holds the sync rule (tooth and windows), every sync point (data rows, also
        those that failed the tooth count), the largest tooth angle error and the edges
        whose cam level disagrees with the phase.
    """
    rule = wheel.sync_rule()
    n = wheel.n_teeth
    t, row = capture.time, capture.row
    tr = _track(t, rule, n, stop_s)
    tooth = tr["tooth"]
    synced_at = tooth >= 0
    teeth = np.asarray(wheel.teeth_deg)
    rel = np.mod(teeth[np.maximum(tooth, 0)] - teeth[rule.tooth], 360.0)
    angle_wheel = np.where(synced_at, teeth[rule.tooth] + 360.0 * tr["rev"] + rel, np.nan)
    rpm = _instant(t, wheel, tooth, synced_at, tr["run_start"])
    errors = [{"row": int(row[i]), "time": float(t[i]), "kind": kind, "teeth": count,
               "message": f"row {row[i]}: {kind} ({count} edges since the sync point, a "
                          f"{wheel.name} wheel has {rule.period or n} between them)"}
              for i, kind, count in tr["errors"]]
    if wheel.needs_cam:
        return _decode_by_cam(capture, wheel, tr, rpm, errors)
    angle, phase, cam_bad = place_in_cycle(wheel, capture, angle_wheel, synced_at)
    err = tooth_angle_error(t, angle_wheel, rpm)
    info = {"sync_tooth": rule.tooth + 1,
            "max_tooth_angle_error_deg": float(np.nanmax(np.abs(err))) if np.any(
                np.isfinite(err)) else None,
            "sync_windows": [[float(a), float(b)] for a, b in zip(rule.low, rule.high)],
            "sync_points": [int(row[i]) for i in tr["points"]],
            "cam_mismatch_rows": [int(row[k]) for k in cam_bad]}
    return Decoded(decoder="controller", wheel=wheel, capture=capture, tooth=tooth,
                   angle_deg=angle, rpm_90=rpm,
                   syncs=[{"row": int(row[i]), "time": float(t[i])} for i in tr["syncs"]],
                   errors=errors, cycle_rpm=cycle_rpm(t, tr["points"], tr["clean"]),
                   phase=phase, info=info)


def _decode_by_cam(capture: Capture, wheel: Wheel, tr: dict, rpm: np.ndarray,
                   errors: list) -> Decoded:
    """The teeth of a repeating crank pattern numbered by the cam's edges (module
    docstring); without a cam channel none are."""
    rule = wheel.sync_rule()
    t, row = capture.time, capture.row
    crank = tr["tooth"]
    follows = np.zeros(t.size, dtype=bool)
    follows[1:] = (crank[1:] >= 0) & (crank[:-1] >= 0) & (tr["run_start"][1:] ==
                                                           tr["run_start"][:-1])
    cam_syncs = []
    if capture.cam_rises is None:
        cycle = np.full(t.size, -1, dtype=int)
    else:
        seen = cam_counts_seen(t, capture.cam_rises)
        adjacent = np.zeros(t.size, dtype=bool)
        adjacent[1:] = tr["run_start"][1:] == tr["run_start"][:-1]
        cycle, cam_syncs, cam_errors = track_cycle(wheel, crank, follows, seen, row, t,
                                                   adjacent)
        errors = sorted(errors + cam_errors, key=lambda e: e["time"])
    tooth = np.where(cycle >= 0, cycle % wheel.n_teeth, -1)
    angle = placed_angle(wheel, cycle, follows)
    broken = [i for i in range(t.size) if any(e["row"] == row[i] for e in errors)]
    sync_idx, clean = cycle_syncs(wheel, cycle, follows, broken)
    info = {"sync_tooth": rule.tooth + 1, "crank_period_teeth": rule.period,
            "sync_windows": [[float(a), float(b)] for a, b in zip(rule.low, rule.high)],
            "sync_points": [int(row[i]) for i in tr["points"]],
            "cam_sync_rows": [int(row[i]) for i in cam_syncs]}
    return Decoded(decoder="controller", wheel=wheel, capture=capture, tooth=tooth,
                   angle_deg=angle, rpm_90=rpm,
                   syncs=[{"row": int(row[i]), "time": float(t[i])} for i in sync_idx],
                   errors=errors, cycle_rpm=cycle_rpm(t, sync_idx, clean),
                   phase="cam" if np.any(cycle >= 0) else "unknown", info=info)
