"""What a cranking record says, measured the same way on a capture's teeth and on a model
sampled at the same angles: steady mean speed, speed ripple and dips per 720 deg, spin-up.

Input: the times (s) at which the crank passes a list of increasing angles (deg; teeth of a
wheel, or a virtual wheel).  The speed of an interval is its angle over its time.

- **Cycles** are 720 deg spans from the first tooth; a cycle's mean speed is 720 deg over
  its time.  **Steady** cycles: complete ones with a mean of at least
  :data:`STEADY_FRACTION` of the largest cycle mean (spin-up and run-down excluded).
- ``mean_rpm``: median of the steady cycles' means.  ``ripple``: median over the steady
  cycles of max / min of the interval speeds.  ``dips_per_cycle``: median count of dips
  (the speed falling below ``mean - h`` after having been above ``mean + h``, h = 10 % of the
  cycle's range and at least 1 % of its mean: a hysteresis against tooth noise; the same
  rule as :func:`fpem.measurements.wheel.analysis.ripple`).
- ``spin_up_s``: from the first tooth to the first tooth at which the mean speed over the
  last ``720 / n_cylinders`` deg (one compression stroke of the next cylinder) reaches 90 % of
  ``mean_rpm``.
- ``dip_angles_deg``: the crank angle (mod 720) of each dip in the steady cycles: the middle
  of its excursion below ``mean - h`` (the bottom of a cranking dip is flat; its lowest
  tooth jitters), the dips of all steady cycles within 30 deg grouped into one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STEADY_FRACTION", "interval_speeds", "dips", "cranking_metrics"]

STEADY_FRACTION = 0.95


def interval_speeds(time: np.ndarray, angle_deg: np.ndarray) -> dict:
    """Speed over each interval between consecutive angles: ``time`` (end, s), ``angle_deg``
    (middle), ``speed`` (rad/s)."""
    time, angle_deg = np.asarray(time, float), np.asarray(angle_deg, float)
    ok = np.isfinite(time)
    time, angle_deg = time[ok], angle_deg[ok]
    dt, da = np.diff(time), np.diff(angle_deg)
    return {"time": time[1:], "angle_deg": 0.5 * (angle_deg[1:] + angle_deg[:-1]),
            "end_deg": angle_deg[1:], "speed": np.radians(da) / dt}


def _dip_spans(speed: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) interval of each dip's excursion below ``mean - h``."""
    mean = speed.mean()
    h = max(0.1 * (speed.max() - speed.min()), 0.01 * mean)
    state, out = None, []
    for i, w in enumerate(speed):
        if w < mean - h:
            if state != "low":
                out.append([i, i])
                state = "low"
            elif state == "low":
                out[-1][1] = i
        elif w > mean + h:
            state = "high"
        if state == "low" and w < mean - h:
            out[-1][1] = i
    return [tuple(x) for x in out]


def dips(speed: np.ndarray) -> int:
    """Number of dips of a speed trace (module docstring)."""
    return len(_dip_spans(np.asarray(speed, float)))


def cranking_metrics(time, angle_deg, n_cylinders: int) -> dict:
    """``mean_rpm``, ``ripple``, ``dips_per_cycle``, ``spin_up_s``, ``dip_angles_deg``,
    ``cycles`` (module docstring); None where the record has no complete steady cycle."""
    s = interval_speeds(time, angle_deg)
    end = s["end_deg"]
    if end.size < 3:
        return {"mean_rpm": None, "ripple": None, "dips_per_cycle": None, "spin_up_s": None,
                "dip_angles_deg": [], "cycles": 0}
    t_all = np.asarray(time, float)
    a_all = np.asarray(angle_deg, float)
    ok = np.isfinite(t_all)
    t_all, a_all = t_all[ok], a_all[ok]
    start = a_all[0]
    n_cyc = int((a_all[-1] - start) // 720.0)
    per = []
    for c in range(n_cyc):
        lo, hi = start + 720.0 * c, start + 720.0 * (c + 1)
        t_lo, t_hi = np.interp([lo, hi], a_all, t_all)
        sel = (end > lo) & (end <= hi + 1e-9)
        if np.count_nonzero(sel) < 2:
            continue
        per.append((c, 720.0 / 360.0 * 60.0 / (t_hi - t_lo), sel))
    if not per:
        return {"mean_rpm": None, "ripple": None, "dips_per_cycle": None, "spin_up_s": None,
                "dip_angles_deg": [], "cycles": 0}
    best = max(p[1] for p in per)
    steady = [p for p in per if p[1] >= STEADY_FRACTION * best]
    mean_rpm = float(np.median([p[1] for p in steady]))
    ripples, counts, where = [], [], []
    for _, _, sel in steady:
        w = s["speed"][sel]
        ripples.append(w.max() / w.min())
        spans = _dip_spans(w)
        counts.append(len(spans))
        mid = s["angle_deg"][sel]
        where += [float(0.5 * (mid[i] + mid[j]) % 720.0) for i, j in spans]
    # spin-up: trailing mean over one compression stroke
    window = 720.0 / n_cylinders
    t_back = np.interp(a_all - window, a_all, t_all, left=np.nan)
    trailing = np.where(np.isfinite(t_back), window / 360.0 * 60.0 / (t_all - t_back), np.nan)
    hit = np.nonzero(trailing >= 0.9 * mean_rpm)[0]
    spin = float(t_all[hit[0]] - t_all[0]) if hit.size else None
    return {"mean_rpm": mean_rpm, "ripple": float(np.median(ripples)),
            "dips_per_cycle": float(np.median(counts)), "spin_up_s": spin,
            "dip_angles_deg": _grouped(where), "cycles": len(steady)}


def _grouped(angles: list[float], gap: float = 30.0) -> list[float]:
    """The dips' angles (mod 720) of all steady cycles, those within ``gap`` deg of each
    other taken as one dip of the cycle: their circular mean, sorted."""
    if not angles:
        return []
    a = np.sort(np.asarray(angles) % 720.0)
    groups = [[a[0]]]
    for x in a[1:]:
        (groups[-1].append(x) if x - groups[-1][-1] <= gap else groups.append([x]))
    if len(groups) > 1 and a[0] + 720.0 - groups[-1][-1] <= gap:
        groups[0] = [x - 720.0 for x in groups.pop()] + groups[0]
    return sorted(float(np.mean(g) % 720.0) for g in groups)
