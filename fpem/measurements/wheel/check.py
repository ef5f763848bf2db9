"""Does a capture come from the wheel it is decoded with?  Its tooth count, checked.

Both decoders number the teeth of whatever wheel they are given: a capture of a 36-2-1-1
wheel decodes as a 60-2 with one decode error, and every speed after it is wrong.  What a
wheel fixes, whatever the engine does, is the period of its pattern: its gaps come round
every ``n`` teeth (every ``crank_period`` for a pattern that repeats within the turn), and
the engine's own speed swings every turn or every cycle, ``n`` or ``2 n`` teeth.

The check takes the changes of the logarithm of the tooth intervals,
``x_i = ln dt_i+1 - ln dt_i`` (the change removes the run's trend: a start accelerates, a
stop slows down), within each run between stops, and their correlation with themselves
``L`` teeth later, pooled over the runs.  The wheel fits when

* the pattern repeats at the wheel's own period: the largest correlation at ``n`` or
  ``2 n`` teeth (or a multiple of ``crank_period`` up to ``2 n``) is at least
  :data:`MIN_CORRELATION`, and
* it does not repeat sooner: no lag shorter than ``n`` that is not a multiple of the
  wheel's ``crank_period`` reaches :data:`MIN_CORRELATION` (a capture of an 8-1 wheel
  repeats every 7 teeth, so also every 35: it is no 36-1).

Measured on the seven shipped captures (rusEFI's, each decoded with its own wheel and with
every other preset): the own wheel's correlation is 0.86-1.00, and every other lag, and
every wrong tooth count, at most 0.46, except multiples of the true period, which the
second rule turns away (``tests/measurements/wheel/test_check.py``).  A wrong wheel with
the right tooth count (a 36-2-1-1 capture read as a 36-2-2, 32 teeth both) passes: where
the gaps are is confounded with the engine's own speed swings on a cranking engine (on
the 6G75 its compressions come round with the gaps, three a turn), so the check does not
claim it.
"""

from __future__ import annotations

import numpy as np

from fpem.measurements.wheel.controller import STOP_S
from fpem.measurements.wheel.decoded import tooth_phase_breaks
from fpem.measurements.wheel.pattern import PRESETS, Wheel

__all__ = ["check_wheel", "MIN_CORRELATION", "interval_correlation"]

#: The correlation at which a lag counts as the capture's period (module docstring: the
#: shipped captures' own wheels 0.86-1.00, everything else at most 0.46).
MIN_CORRELATION = 0.6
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


def _period_teeth(wheel: Wheel) -> int:
    """Teeth after which the wheel's pattern repeats."""
    return int(wheel.crank_period)


def check_wheel(time: np.ndarray, wheel: Wheel, stop_s: float = STOP_S) -> dict:
    """``{"fits": True | False | None, "why", "teeth", "correlation", "lag",
    "best_lag", "best_correlation", "presets"}`` for the capture's crank edge times (module
    docstring).  ``fits`` None: too few teeth between stops to tell (fewer than
    :data:`MIN_PAIRS` pairs a wheel period apart)."""
    n, p = wheel.n_teeth, _period_teeth(wheel)
    max_lag = max(2 * n, 2 * max(w.n_teeth for w in PRESETS.values()))
    r = interval_correlation(time, max_lag, stop_s)
    own_lags = [lag for lag in range(p, 2 * n + 1, p) if np.isfinite(r[lag])]
    others = [lag for lag in range(2, max_lag + 1) if lag % p and np.isfinite(r[lag])]
    best = max(others, key=lambda lag: r[lag]) if others else None
    out = {"teeth": n, "lag": None, "correlation": None,
           "best_lag": best, "best_correlation": None if best is None else float(r[best]),
           "min_correlation": MIN_CORRELATION, "presets": []}
    if not own_lags:
        out.update(fits=None, why=f"too few teeth between stops to check a {n}-tooth "
                                  "pattern")
        return out
    top = max(r[k] for k in own_lags)
    lag = min(k for k in own_lags if r[k] >= top - 0.05)      # the turn before the cycle
    out.update(lag=int(lag), correlation=float(r[lag]))
    short = [k for k in others if k < n and r[k] >= MIN_CORRELATION]
    why = None
    if r[lag] < MIN_CORRELATION:
        why = (f"its tooth intervals do not repeat every {n} teeth, as the {wheel.name} "
               f"wheel's do (correlation {r[lag]:.2f} at {lag} teeth, below "
               f"{MIN_CORRELATION})")
    elif short:
        k = min(short)                      # the capture's own period
        why = (f"its tooth intervals repeat every {k} teeth (correlation {r[k]:.2f}), "
               f"sooner than the {wheel.name} wheel's {n}")
    if why is not None and best is not None and r[best] >= MIN_CORRELATION:
        period = min(k for k in others if r[k] >= MIN_CORRELATION)
        out["presets"] = [name for name, w in PRESETS.items()
                          if period in (w.crank_period, w.n_teeth, 2 * w.n_teeth)]
        why += f"; they repeat every {period} teeth" + (
            f" (presets of that period: {', '.join(out['presets'])})" if out["presets"]
            else "")
    out.update(fits=why is None, why=why or f"its tooth intervals repeat every {lag} teeth "
                                            f"(correlation {r[lag]:.2f}), as the "
                                            f"{wheel.name} wheel's do")
    return out
