"""Throttle positioner (overrun dashpot) of the engine controller: the plate angle the air
path sees (``[intake]`` ``positioner_speed_points``, ``positioner_throttle_deg``).

Not in the thesis.  Production engines hold the throttle slightly open on deceleration above
a set speed and let it close as the speed falls (a dashpot or throttle positioner), so the
cylinders do not pump the manifold down on overrun.  The plate angle is
``max(alpha, alpha_pos(omega))``, ``alpha`` the input angle and ``alpha_pos`` linear in the
table over crank speed, constant beyond its ends; without a table the plate is the input.
:func:`fpem.engine.air.airpath.manifold_pressure_rate` and the steady state use the plate angle;
``fpem.control.linear.rhs_jacobian`` its slope.  See docs/plausibility.md.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plate_angle", "positioner_slope", "validate_positioner"]


def plate_angle(throttle_deg, omega, intake):
    """Plate angle the air path sees, deg: ``max(alpha, alpha_pos(omega))``.

    ``alpha`` is the input (pedal) angle; ``alpha_pos`` the throttle positioner of the engine
    controller, linear in ``[intake]``'s ``positioner_throttle_deg`` over
    ``positioner_speed_points`` and constant beyond.  On overrun (pedal at the idle stop at
    a high speed) it holds the plate open so the manifold is not pumped down far below the
    15-20 kPa of a real engine, and closes it as the speed falls back to idle -- the
    "dashpot" or "throttle positioner" of a production engine (docs/plausibility.md).
    Without a table the plate angle is the input.  Broadcasts ``throttle_deg`` against
    ``omega``.
    """
    alpha = np.asarray(throttle_deg, dtype=float)
    if not intake.positioner_speed_points:
        return alpha if alpha.ndim else float(alpha)
    held = np.interp(np.asarray(omega, dtype=float), intake.positioner_speed_points,
                     intake.positioner_throttle_deg)
    out = np.maximum(alpha, held)
    return out if np.ndim(out) else float(out)


def positioner_slope(throttle_deg, omega, intake):
    """``d(plate angle)/d omega``, deg s/rad: the positioner table's slope where it holds the
    plate (``alpha_pos(omega) > alpha``), else 0 (for the analytic Jacobian)."""
    alpha = np.asarray(throttle_deg, dtype=float)
    omega = np.asarray(omega, dtype=float)
    sp, th = intake.positioner_speed_points, intake.positioner_throttle_deg
    if not sp:
        return np.zeros(np.broadcast(alpha, omega).shape) if np.ndim(alpha + omega) else 0.0
    sp, th = np.asarray(sp), np.asarray(th)
    k = np.clip(np.searchsorted(sp, omega, side="right") - 1, 0, sp.size - 2)
    slope = (th[k + 1] - th[k]) / (sp[k + 1] - sp[k])
    slope = np.where((omega < sp[0]) | (omega >= sp[-1]), 0.0, slope)
    held = np.interp(omega, sp, th) > alpha
    out = np.where(held, slope, 0.0)
    return out if np.ndim(out) else float(out)


def validate_positioner(fail, v) -> None:
    """Check the table of an ``[intake]`` section's values ``v``; ``fail(key, problem)``
    raises the EngineDefinitionError naming ``intake.<key>``."""
    speeds, angles = v["positioner_speed_points"], v["positioner_throttle_deg"]
    if bool(len(speeds)) != bool(len(angles)):
        fail("positioner_speed_points" if not len(speeds) else "positioner_throttle_deg",
             "a throttle positioner needs both positioner_speed_points and "
             "positioner_throttle_deg")
    if not len(speeds):
        return
    if len(speeds) < 2 or len(speeds) != len(angles):
        fail("positioner_throttle_deg", f"needs as many angles as positioner_speed_points (at "
                                        f"least 2); got {len(angles)} angles for {len(speeds)} "
                                        "speeds")
    if np.any(np.diff(speeds) <= 0.0):
        fail("positioner_speed_points", f"must increase strictly, got {list(speeds)}")
    lo, hi = v["throttle_min_deg"], v["throttle_max_deg"]
    bad = [a for a in angles if not lo <= a <= hi]
    if bad:
        fail("positioner_throttle_deg", f"{bad[0]:g} deg lies outside the throttle range "
                                        f"[throttle_min_deg, throttle_max_deg] = [{lo:g}, "
                                        f"{hi:g}] deg")
