"""The grid error of a run, estimated from the same run on half the step.

``simulate_engine(..., grid_error=True)`` (and :func:`fpem.engine.march.batch.
simulate_batch`, ``fpem simulate --grid-error``) runs the same inputs from the same start on
half the crank-angle step and puts :func:`compare`'s dict into ``result.info
["grid_error"]``: the largest differences of speed and manifold pressure between the two
runs at the run's node times (the half-step run's nodes include the run's crank angles, so
its linear interpolation there adds next to nothing), and the Richardson estimate of the
run's own error from them, ``e_h = D 2^p / (2^p - 1)`` for a scheme of order ``p``.  The
estimate takes ``p = 2``: the order the march keeps on a sharp tip-in
(``tests/engine/march/test_integrator.py`` holds it to that; 3 to 4.7 was measured), so it
errs on the large side (``4/3 D``; ``16/15 D`` for ``p = 4``).  It costs about twice the
run.

:func:`requested` asks for it in every :func:`simulate_engine` call made inside a ``with``
block (how ``fpem simulate --grid-error`` reaches the scenarios' runs).
"""

from __future__ import annotations

import contextlib
import contextvars

import numpy as np

__all__ = ["ORDER", "compare", "describe", "requested", "is_requested"]

#: the scheme's order the estimate assumes (see the module docstring)
ORDER = 2

_REQUESTED: contextvars.ContextVar = contextvars.ContextVar("grid_error", default=False)


@contextlib.contextmanager
def requested(on: bool = True):
    """Within the block, ``simulate_engine``'s ``grid_error`` defaults to ``on``."""
    token = _REQUESTED.set(bool(on))
    try:
        yield
    finally:
        _REQUESTED.reset(token)


def is_requested() -> bool:
    """The default of ``simulate_engine``'s ``grid_error`` here (:func:`requested`)."""
    return _REQUESTED.get()


def _largest(coarse_t, coarse_v, fine_t, fine_v):
    """``(max |coarse - fine|, time of it)`` at the coarse nodes both runs cover."""
    keep = coarse_t <= fine_t[-1]
    diff = np.abs(coarse_v[keep] - np.interp(coarse_t[keep], fine_t, fine_v))
    k = int(np.argmax(diff))
    return float(diff[k]), float(coarse_t[keep][k])


def compare(coarse, fine, order: int = ORDER) -> dict:
    """The grid error of ``coarse`` (an :class:`EngineResult`) from ``fine``, the same run
    on half its step: the largest differences ``*_difference`` (speed rad/s, manifold
    pressure Pa, at the time ``*_time`` s), the Richardson estimates ``*_error`` of the
    coarse run's error, and the same relative to the coarse run's largest value."""
    factor = 2.0 ** order / (2.0 ** order - 1.0)
    out = dict(step_deg=float(coarse.info["step_deg"]), half_step_deg=float(
        fine.info["step_deg"]), order=order)
    for name, unit in (("speed", "rad/s"), ("manifold_pressure", "Pa")):
        d, t = _largest(coarse.time, getattr(coarse, name), fine.time, getattr(fine, name))
        scale = float(np.max(np.abs(getattr(coarse, name))))
        out[f"{name}_difference"] = d
        out[f"{name}_time"] = t
        out[f"{name}_error"] = factor * d
        out[f"{name}_relative_error"] = factor * d / scale if scale > 0 else 0.0
    out["units"] = dict(speed="rad/s", manifold_pressure="Pa", time="s")
    out["wall_time_s"] = float(fine.info["wall_time_s"])
    return out


def describe(est: dict) -> str:
    """One line for a person: ``grid 2 deg: speed ... rad/s, manifold pressure ... Pa``."""
    if "half_step_stall_time" in est:
        return (f"grid {est['step_deg']:g} deg: the run on {est['half_step_deg']:g} deg "
                f"stalled at t = {est['half_step_stall_time']:.3f} s where this one did not: "
                "the grid error is not small; use a finer step_deg")
    return (f"grid {est['step_deg']:g} deg: estimated error speed "
            f"{est['speed_error']:.3g} rad/s ({est['speed_relative_error']:.1e} of its "
            f"largest), manifold pressure {est['manifold_pressure_error']:.3g} Pa "
            f"({est['manifold_pressure_relative_error']:.1e}) (against "
            f"{est['half_step_deg']:g} deg, order {est['order']} assumed)")
