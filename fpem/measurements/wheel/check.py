"""Does a capture come from the wheel it is decoded with?  Its tooth count, checked.

Both decoders number the teeth of whatever wheel they are given: a capture of a 36-2-1-1
wheel decodes as a 60-2 with one decode error, and every speed after it is wrong.  What a
wheel fixes, whatever the engine does, is the period of its pattern: its gaps come round
every ``n`` teeth (every ``crank_period`` for a pattern that repeats within the turn), and
the engine's own speed swings every turn or every cycle, ``n`` or ``2 n`` teeth.

The check takes the changes of the logarithm of the tooth intervals,
``x_i = ln dt_i+1 - ln dt_i`` (the change removes the run's trend: a start accelerates, a
stop slows down), within each run between stops, and their correlation ``r(L)`` with
themselves ``L`` teeth later, pooled over the runs.  The capture's period is the
shortest lag whose correlation is within :data:`PERIOD_BAND` of the largest (lags from 2
to twice the longest preset's teeth).  The wheel, whose pattern repeats every ``p``
teeth (``crank_period``: ``n``, or fewer for a pattern that repeats within the turn),
fits when

* the capture's period is a multiple of ``p``, and at most ``2 n`` (the turn, or the
  cycle when the engine's own swings make that the stronger repeat): a capture of an
  8-1 wheel repeats every 7 teeth, so it is no 36-1 although it repeats every 35 too;
* ``r(p)`` is at least half the largest correlation (the wheel's own pattern comes round
  every ``p`` teeth, not only the cycle's: a 29-tooth wheel does not fit a 58-tooth
  capture that repeats every 58).

A capture whose largest correlation is below :data:`MIN_CORRELATION` shows no pattern to
check against (``fits`` None), as does one too short.  Measured on the eight shipped
captures (rusEFI's, each decoded with its own wheel and with every other preset): the
period is the own wheel's (its correlation 0.86-1.00), every other tooth count is turned
away (``tests/measurements/wheel/test_wheel_check.py``); synthetic captures of every
preset with a speed ripple of up to 60 % twice a turn and up to 20 us of jitter fit their
own wheel (the correlation falls to 0.65 for a 60-2 at 300 rad/s with 20 us).  A wrong
wheel with the right tooth count (a 36-2-1-1 capture read as a 36-2-2, 32 teeth both)
passes: where the gaps are is confounded with the engine's own speed swings on a
cranking engine (on the 6G75 its compressions come round with the gaps, three a turn),
so the check does not claim it.
"""

from __future__ import annotations

import numpy as np

from fpem.measurements.wheel.controller import STOP_S
from fpem.measurements.wheel.decoded import tooth_phase_breaks
from fpem.measurements.wheel.pattern import PRESETS, Wheel

__all__ = ["check_wheel", "mismatch", "MIN_CORRELATION", "PERIOD_BAND",
           "interval_correlation"]

#: Below this largest correlation the capture shows no repeating pattern to check (the
#: shipped captures: 0.86-1.00; noise alone: about 2 / sqrt(pairs)).
MIN_CORRELATION = 0.3
#: A lag within this of the largest correlation counts as a repeat of the capture's period
#: (a pattern repeats at every multiple of its period, with nearly the same correlation).
PERIOD_BAND = 0.05
#: Fewer pairs than this at a lag (over all runs) and the lag is not judged.
MIN_PAIRS = 24


def interval_correlation(time: np.ndarray, max_lag: int, stop_s: float = STOP_S
                         ) -> np.ndarray:
    """Correlation of ``x_i = ln dt_i+1 - ln dt_i`` with ``x_i+L`` for ``L = 0..max_lag``
    (index ``L``), pooled over the runs between stops; NaN where fewer than
    :data:`MIN_PAIRS` pairs exist or a side does not vary."""
    t = np.asarray(time, dtype=float)
    starts = [0] + tooth_phase_breaks(t, stop_s) + [t.size]
    runs = []
    for a, b in zip(starts[:-1], starts[1:]):
        dt = np.diff(t[a:b])
        if dt.size >= 3 and np.all(dt > 0.0):
            runs.append(np.diff(np.log(dt)))
    out = np.full(max_lag + 1, np.nan)
    for lag in range(1, max_lag + 1):
        pairs = [(x[:-lag], x[lag:]) for x in runs if x.size > lag]
        if sum(p[0].size for p in pairs) < MIN_PAIRS:
            continue
        u = np.concatenate([p[0] for p in pairs])
        v = np.concatenate([p[1] for p in pairs])
        su, sv = u.std(), v.std()
        if su > 0.0 and sv > 0.0:
            out[lag] = float(np.mean((u - u.mean()) * (v - v.mean())) / (su * sv))
    out[0] = 1.0
    return out


def check_wheel(time: np.ndarray, wheel: Wheel, stop_s: float = STOP_S) -> dict:
    """``{"fits": True | False | None, "why", "teeth", "wheel_period", "period",
    "correlation", "own_correlation", "presets"}`` for the capture's crank edge times
    (module docstring): ``period`` the capture's, ``correlation`` there, ``own_correlation``
    at the wheel's ``crank_period``, ``presets`` those whose period the capture's is.
    ``fits`` None: too few teeth between stops, or no repeating pattern."""
    n, p = wheel.n_teeth, int(wheel.crank_period)
    max_lag = max(2 * n, 2 * max(w.n_teeth for w in PRESETS.values()))
    r = interval_correlation(time, max_lag, stop_s)
    lags = [lag for lag in range(2, max_lag + 1) if np.isfinite(r[lag])]
    out = {"teeth": n, "wheel_period": p, "period": None, "correlation": None,
           "own_correlation": float(r[p]) if np.isfinite(r[p]) else None,
           "min_correlation": MIN_CORRELATION, "presets": []}
    if not lags or out["own_correlation"] is None and p >= 2:
        out.update(fits=None, why=f"too few teeth between stops to check a {n}-tooth "
                                  "pattern")
        return out
    top = max(r[k] for k in lags)
    if top < MIN_CORRELATION:
        out.update(fits=None, why=f"its tooth intervals show no repeating pattern to check "
                                  f"(largest correlation {top:.2f}, below "
                                  f"{MIN_CORRELATION})")
        return out
    period = min(k for k in lags if r[k] >= top - PERIOD_BAND)
    own = r[p] if p >= 2 else 1.0
    out.update(period=int(period), correlation=float(r[period]))
    out["presets"] = [name for name, w in PRESETS.items()
                      if period % w.crank_period == 0 and period <= 2 * w.n_teeth
                      and (w.crank_period < 2 or r[w.crank_period] >= 0.5 * top)]
    seen = f"its tooth intervals repeat every {period} teeth (correlation {r[period]:.2f})"
    if period % p or period > 2 * n:
        why = f"{seen}, not every {p} as the {wheel.name} wheel's do"
    elif own < 0.5 * top:
        why = (f"{seen} but not every {p} as the {wheel.name} wheel's do (correlation "
               f"{own:.2f})")
    else:
        out.update(fits=True, why=f"{seen}, as the {wheel.name} wheel's do")
        return out
    others = [name for name in out["presets"] if name != wheel.name]
    out.update(fits=False, why=why + (f"; presets of that period: {', '.join(others)}"
                                      if others else ""))
    return out


def mismatch(check: dict | None, source, wheel_name: str) -> str | None:
    """``SOURCE does not look like a NAME wheel: WHY`` when ``check`` (of
    :func:`check_wheel`) says the capture is not the wheel's, else None: the sentence
    every command that decodes a capture prints."""
    if not check or check.get("fits") is not False:
        return None
    return f"{source} does not look like a {wheel_name} wheel: {check['why']}"
