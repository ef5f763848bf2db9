"""Four-stroke phasing: the crank angles at which each cylinder reaches TDC and fires.

Cylinder i reaches top dead centre when piston pin, crank pin and crank axis line up with
the pin outward: crank-pin angle ``a_TDC = asin(e / (l + r))`` (0 without pin offset), i.e.
at ``theta = a_TDC - (throw_i - bank_i)`` (mod 2 pi).  In the 720 deg cycle it has two TDCs;
it fires at whichever of the two comes next in the firing order (docs/conventions.md), which
also makes uneven firing intervals (V8, odd-fire V6) come out right.
"""

from __future__ import annotations

import numpy as np

from fpem.definition import Engine, EngineDefinitionError, register_engine_check
from fpem.mechanism.tables import per_engine

__all__ = ["tdc_angles", "firing_angles", "cycle_angle", "firing_table", "describe_firing",
           "FOUR_PI"]

FOUR_PI = 4.0 * np.pi


def tdc_angles(engine: Engine) -> np.ndarray:
    """Crank angle in [0, 2 pi) of each cylinder's TDC, rad, shape (n_cylinders,)."""
    a = engine.arrays
    a_tdc = np.arcsin(a.pin_offset / (a.rod_length + a.radius))
    return _wrap(a_tdc - a.pin_phase, 2 * np.pi)


def _wrap(x, period):
    """``x mod period`` in [0, period): np.mod(-1e-16, p) rounds to p itself."""
    x = np.mod(x, period)
    return np.where(x >= period, x - period, x)


def firing_angles(engine: Engine) -> np.ndarray:
    """Crank angle in [0, 4 pi) of each cylinder's firing TDC, rad, shape (n_cylinders,).

    The first cylinder of the firing order fires at its TDC in [0, 2 pi) (cylinder 1 at
    theta = 0); each next one at its first TDC after the previous firing.  Without a
    firing order, cylinders fire in index order.  Computed once per engine and kept on it
    (a run of the whole engine reads it some ten times, 10-40 us each); each call returns
    its own copy.
    """
    return _firing_angles(engine).copy()


@per_engine
def _firing_angles(engine: Engine) -> np.ndarray:
    """:func:`firing_angles` computed, kept on the engine (ValueError when the firings do
    not fit: nothing is kept then)."""
    order = engine.firing_order or tuple(range(1, engine.n_cylinders + 1))
    tdc = tdc_angles(engine)
    out = np.empty(engine.n_cylinders)
    prev = None
    for cyl in order:
        t = tdc[cyl - 1]
        if prev is not None:
            while t <= prev + 1e-9:
                t += 2 * np.pi
        out[cyl - 1] = t
        prev = t
    if out.max() - out.min() >= FOUR_PI - 1e-9:
        raise ValueError(f"{engine.source}: firing_order: the firings do not fit in one 720 deg "
                         "cycle")
    return _wrap(out, FOUR_PI)


def firing_order_problem(engine: Engine) -> str | None:
    """Why the engine's firing order (index order when none is given) does not fit in one
    720 deg cycle, with each cylinder's TDC angles to choose a better one; None if it fits."""
    try:
        firing_angles(engine)
    except ValueError:
        order = list(engine.firing_order or range(1, engine.n_cylinders + 1))
        tdc = np.degrees(tdc_angles(engine))
        where = ", ".join(f"{i}: {t:.0f}/{t + 360:.0f}" for i, t in enumerate(tdc, start=1))
        return (f"{order} does not fit in one 720 deg cycle with these throws and banks "
                "(each cylinder fires at its first TDC after the previous firing; the last "
                f"would come 720 deg or more after the first). TDCs in deg of theta: {where}")
    return None


def _check_firing_order(engine: Engine) -> None:
    """A ``firing_order`` given in the file must fit the layout (:func:`firing_order_problem`)."""
    if engine.firing_order is None:
        return
    problem = firing_order_problem(engine)
    if problem:
        raise EngineDefinitionError(engine.source, "firing_order", problem)


register_engine_check(_check_firing_order)


def cycle_angle(engine: Engine, theta) -> np.ndarray:
    """Each cylinder's crank angle after its firing TDC, in [-2 pi, 2 pi), shape (..., N).

    Compression is (-pi, 0), expansion (0, pi), exhaust (pi, 2 pi), intake (-2 pi, -pi).
    """
    theta = np.asarray(theta, dtype=float)[..., None]
    return np.mod(theta - firing_angles(engine) + 2 * np.pi, FOUR_PI) - 2 * np.pi


def firing_table(engine: Engine) -> list[dict]:
    """One row per cylinder, in firing order: ``cylinder``, ``throw_deg``, ``bank_deg``,
    ``tdc_deg`` (its two TDCs in the 720 deg cycle, deg of theta), ``firing_deg`` (the one
    it fires at) and ``interval_deg`` (to the next firing, wrapping to the first).

    Raises
    ------
    ValueError
        The firing order does not fit in one cycle (:func:`firing_order_problem`).
    """
    fire = np.degrees(firing_angles(engine))
    tdc = np.degrees(tdc_angles(engine))
    order = list(engine.firing_order or range(1, engine.n_cylinders + 1))
    rows = []
    for k, cyl in enumerate(order):
        nxt = fire[order[(k + 1) % len(order)] - 1]
        gap = (nxt - fire[cyl - 1]) % 720.0 or 720.0
        c = engine.cylinders[cyl - 1]
        rows.append(dict(cylinder=cyl, throw_deg=float(c.throw_deg), bank_deg=float(c.bank_deg),
                         tdc_deg=[float(tdc[cyl - 1]), float(tdc[cyl - 1] + 360.0)],
                         firing_deg=float(fire[cyl - 1]), interval_deg=float(gap)))
    return rows


def describe_firing(engine: Engine) -> str:
    """:func:`firing_table` as text: a line per cylinder in firing order and the intervals."""
    rows = firing_table(engine)
    out = [f"{'cylinder':>8}  {'throw_deg':>9}  {'bank_deg':>8}  {'TDCs, deg of theta':>18}"
           f"  {'fires at':>8}  {'next after':>10}"]
    for r in rows:
        t1, t2 = r["tdc_deg"]
        out.append(f"{r['cylinder']:>8}  {r['throw_deg']:>9.4g}  {r['bank_deg']:>8.4g}  "
                   f"{t1:>8.4g} / {t2:<7.4g}  {r['firing_deg']:>8.4g}  "
                   f"{r['interval_deg']:>10.4g}")
    order = "-".join(str(r["cylinder"]) for r in rows)
    gaps = " / ".join(f"{r['interval_deg']:.4g}" for r in rows)
    even = len({round(r["interval_deg"], 6) for r in rows}) == 1
    out.append(f"firing order {order}; intervals {gaps} deg CA"
               f" ({'even' if even else 'uneven'})")
    return "\n".join(out)
