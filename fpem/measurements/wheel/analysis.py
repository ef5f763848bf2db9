"""What a decoded capture says: the speed ripple over each 720 deg cycle, and the wheel's
tooth-to-tooth angle errors learned and removed.

Tooth errors: a real wheel's teeth are not exactly where the drawing puts them (machining,
run-out, the sensor's response at the edge of a gap).  In steady running the speed over one
revolution is nearly constant, so a tooth whose interval always reads fast or slow against
the mean speed of the revolution around it is a tooth error, not the engine: OBD misfire
monitors learn them so (in steady running or fuel cut-off) and correct the segment times.
Here, for tooth k of the wheel, ``c_k`` is the mean over the learning revolutions of
``w_i / W_i`` (``w_i`` the speed over the interval ending at the tooth, ``W_i`` the mean
speed over the revolution centred on it); the interval's true angle is then
``T_k / c_k`` (``T_k`` the drawing's), renormalised so the intervals sum to 360 deg, and
``e_k = T_k / c_k - T_k`` is the learned error.  The learning uses the first half of the
capture; the spread before and after is measured on the second half, which the learning has
not seen.  An engine's own speed ripple at a whole order of the revolution (the firing
frequency of an I4 is order 2) is learned as well: learn in fuel cut-off where one can.
"""

from __future__ import annotations

import numpy as np

from fpem.measurements.wheel.controller import STOP_S
from fpem.measurements.wheel.decoded import Decoded

__all__ = ["speed_table", "ripple", "learn_tooth_errors", "cam_phase"]


def speed_table(decoded: Decoded) -> dict:
    """Speed over each interval between consecutive decoded teeth: ``time`` (end of the
    interval, s), ``angle_deg`` (its end), ``tooth`` (0-based, the tooth ending it),
    ``interval_deg``, ``dt`` (s), ``speed`` (rad/s)."""
    ok = decoded.accepted
    idx = np.nonzero(ok)[0]
    if idx.size < 2:
        z = np.zeros(0)
        return {"time": z, "angle_deg": z, "tooth": z.astype(int), "interval_deg": z,
                "dt": z, "speed": z}
    t = decoded.capture.time
    # consecutive decoded teeth, not across a stop (the engine stood still in between)
    nxt = (np.diff(idx) == 1) & (np.diff(t[idx]) <= STOP_S)
    i1 = idx[1:][nxt]
    i0 = idx[:-1][nxt]
    a = decoded.angle_deg
    dt = t[i1] - t[i0]
    da = a[i1] - a[i0]
    return {"time": t[i1], "angle_deg": a[i1], "tooth": decoded.tooth[i1], "interval_deg": da,
            "dt": dt, "speed": np.radians(da) / dt}


def _dips(speed: np.ndarray) -> int:
    """Dips of a speed trace: the times it falls below ``mean - h`` (after having been above
    ``mean + h``, or at the start), h = 10 % of the trace's range and at least 1 % of its
    mean (a hysteresis against tooth noise)."""
    mean = speed.mean()
    h = max(0.1 * (speed.max() - speed.min()), 0.01 * mean)
    state, count = None, 0
    for w in speed:
        if w < mean - h and state != "low":
            count += 1
            state = "low"
        elif w > mean + h:
            state = "high"
    return count


def ripple(decoded: Decoded, cycle_deg: float = 720.0) -> dict:
    """Speed ripple per complete cycle of ``cycle_deg``: ``max/min`` of the tooth speed and
    the number of dips (:func:`_dips`); the median over the cycles, and each cycle's."""
    s = speed_table(decoded)
    if s["speed"].size == 0:
        return {"cycles": 0, "max_over_min": None, "dips": None, "per_cycle": []}
    a = s["angle_deg"]
    k = np.floor((a - a[0]) / cycle_deg).astype(int)
    per = []
    for c in np.unique(k):
        sel = k == c
        span = a[sel][-1] - a[sel][0]
        contiguous = np.all(np.diff(s["time"][sel]) < 1.0)
        if span < cycle_deg - 2 * np.max(s["interval_deg"]) or not contiguous:
            continue
        w = s["speed"][sel]
        per.append({"start_deg": float(a[sel][0]), "max_over_min": float(w.max() / w.min()),
                    "dips": _dips(w), "mean_speed": float(w.mean())})
    if not per:
        return {"cycles": 0, "max_over_min": None, "dips": None, "per_cycle": []}
    return {"cycles": len(per),
            "max_over_min": float(np.median([p["max_over_min"] for p in per])),
            "dips": float(np.median([p["dips"] for p in per])), "per_cycle": per}


def _relative_speed(s: dict) -> np.ndarray:
    """``w_i / W_i``: each interval's speed over the mean speed of the revolution centred
    on it (NaN where the record does not cover that revolution)."""
    a, t = s["angle_deg"], s["time"]
    out = np.full(a.size, np.nan)
    # runs of intervals that follow each other (a stop or a lost sync starts a new one)
    start = t - s["dt"]
    new = np.concatenate([[True], np.abs(start[1:] - t[:-1]) > 1e-12])
    run = np.cumsum(new)
    for r in np.unique(run):
        sel = np.nonzero(run == r)[0]
        ar = np.concatenate([[a[sel[0]] - s["interval_deg"][sel[0]]], a[sel]])
        tr = np.concatenate([[start[sel[0]]], t[sel]])
        inside = (a[sel] - 180.0 >= ar[0]) & (a[sel] + 180.0 <= ar[-1])
        k = sel[inside]
        t_lo = np.interp(a[k] - 180.0, ar, tr)
        t_hi = np.interp(a[k] + 180.0, ar, tr)
        out[k] = s["speed"][k] / (np.radians(360.0) / (t_hi - t_lo))
    return out


def learn_tooth_errors(decoded: Decoded) -> dict:
    """Learn the tooth errors on the first half of the capture, apply them to the second
    (module docstring).

    Returns
    -------
    dict
        ``error_deg`` (per tooth, 0-based order of ``wheel.teeth_deg``), ``spread_before``
        and ``spread_after`` (standard deviation of ``w_i / W_i - 1`` on the second half, in
        per cent), ``error_range_deg`` (max - min of the learned errors), ``revolutions``
        learned from and checked on.
    """
    s = speed_table(decoded)
    n = decoded.wheel.n_teeth
    if s["speed"].size < 4 * n:
        raise ValueError(f"{decoded.capture.source}: {s['speed'].size} tooth intervals; "
                         f"learning needs at least four revolutions ({4 * n})")
    rel = _relative_speed(s)
    ok = np.isfinite(rel)
    half = np.nonzero(ok)[0]
    split = half[half.size // 2]
    learn = ok & (np.arange(rel.size) < split)
    check = ok & (np.arange(rel.size) >= split)
    c = np.ones(n)
    for k in range(n):
        sel = learn & (s["tooth"] == k)
        if np.any(sel):
            c[k] = np.mean(rel[sel])
    nominal = decoded.wheel.intervals_deg()
    true = nominal / c
    true *= 360.0 / true.sum()
    error = true - nominal
    corrected = rel * (true / nominal)[s["tooth"]]
    # the correction changes the revolution's mean as well: renormalise per revolution
    before = rel[check] - 1.0
    after = corrected[check] / np.mean(corrected[check]) - 1.0
    return {"error_deg": [float(e) for e in error],
            "error_range_deg": float(error.max() - error.min()),
            "spread_before_percent": float(100 * np.std(before)),
            "spread_after_percent": float(100 * np.std(after)),
            "revolutions_learned": float(np.count_nonzero(learn) / n),
            "revolutions_checked": float(np.count_nonzero(check) / n)}


def cam_phase(decoded: Decoded) -> list[dict]:
    """The cam's phase at each of its rising edges: ``[{"time", "edge_deg", "deg"}]``,
    ``edge_deg`` the wheel-cycle angle where the wheel's ``cam_deg`` puts that edge and ``deg``
    = ``edge_deg`` - the angle where it came, as engine controllers report a VVT position
    (positive: the cam early).  The edge's angle is the controller's: the last decoded tooth
    before it plus the time since, at the instant rpm of that tooth (``rpm_90``; rusEFI's
    ``getCurrentEnginePhase`` with ``alwaysInstantRpm``).  Left out: edges before the first
    numbered tooth, more than a stop (:data:`STOP_S`) after the tooth before them, or
    farther from every nominal edge than a quarter of its gap to the next.  Empty without a
    cam channel or ``cam_deg``."""
    cap, wheel = decoded.capture, decoded.wheel
    if cap.cam_rises is None or wheel.cam_deg is None or wheel.tdc_deg is None:
        return []
    ok = decoded.accepted & np.isfinite(decoded.rpm_90) & np.isfinite(decoded.angle_deg)
    t, angle, rpm = cap.time[ok], decoded.angle_deg[ok], decoded.rpm_90[ok]
    nominal = np.sort(np.mod(np.asarray(wheel.cam_deg[0::2], dtype=float), 720.0))
    spacing = np.diff(np.concatenate([nominal, nominal[:1] + 720.0]))
    reach = 0.25 * np.minimum(spacing, np.roll(spacing, 1))    # each edge's own quarter gap
    out = []
    for tc in cap.cam_rises:
        k = int(np.searchsorted(t, tc, side="right")) - 1
        if k < 0 or tc - t[k] > STOP_S:
            continue                          # before the teeth, or after a stop
        seen = np.mod(angle[k] + rpm[k] * 6.0 * (tc - t[k]) + wheel.tdc_deg, 720.0)
        off = np.mod(nominal - seen + 360.0, 720.0) - 360.0
        j = int(np.argmin(np.abs(off)))
        if abs(off[j]) <= reach[j]:
            out.append({"time": float(tc), "edge_deg": float(nominal[j]), "deg": float(off[j])})
    return out
