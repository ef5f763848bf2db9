"""The mechanism of the model users run, against a reference driven by that run's forces.

``simulate_engine`` (realization b, conserved charge, its default 2 deg grid) integrates the
crank under the gas forces of its own cylinders (:mod:`fpem.engine.march.cycle_forcing`), the
friction and the load, with the air path and the fuel film moving.  Here a reference
simulator integrates the rigid mechanism under *the forces that run produced along its own
trajectory*: each piston force and the crank torque at the run's nodes, interpolated by a
cubic spline in crank angle (the gas forces are functions of the crank angle; the crank
torque along the run's speed).  From the run's initial state the reference's crank speed
must follow the run's.

Tolerance (each term in the result's ``tolerance_reason``)::

    tol = 2 e_fpem + 2 e_step + e_law + floor

* ``e_fpem = max|omega_2h - omega_h|``: the run on its grid against the run on half the
  grid (same inputs), at equal crank angle; the coarse run errs by ``e_fpem 2^p/(2^p - 1)
  <= 2 e_fpem`` for an order ``p >= 1``;
* ``e_step = max|omega_dt - omega_dt/2|`` of the reference, which errs by ``<= 2 e_step``;
* ``e_law = max|omega_ref(all nodes) - omega_ref(every second node)|``: the reference driven
  by the spline through every second node, the bound of the interpolation error of the law
  on all nodes (an order ``>= 1`` in the node spacing);
* ``floor``: the reference's constraint floor (:data:`HARD_CONSTRAINT_FLOOR` x mean speed).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from fpem.validation.checks import CheckResult
from fpem.validation.references import HARD_CONSTRAINT_FLOOR

__all__ = ["RunForceLaw", "run_force_check"]


class RunForceLaw:
    """The forces of an :class:`~fpem.engine.march.result.EngineResult` as a force law: cubic
    splines in crank angle through the run's nodes (``every``-th node)."""

    def __init__(self, result, every: int = 1):
        from scipy.interpolate import CubicSpline
        th = result.crank_angle[::every]
        self._forces = CubicSpline(th, result.piston_force[::every], axis=0)
        self._torque = CubicSpline(th, result.crank_torque[::every])
        self.theta_range = (float(th[0]), float(th[-1]))

    def piston_forces(self, t, theta, omega):
        return self._forces(theta)

    def crank_torque(self, t, theta, omega):
        return float(self._torque(theta))


def run_force_check(result, half_grid, ref, *, dt: float = 2e-4, duration: float | None = None,
                    progress: bool = True) -> CheckResult:
    """``engine-run-forces`` of ``result`` (its step is ``result.info['step_deg']``) against
    ``ref`` (a hard-constraint reference); ``half_grid`` is the same run on half the grid.

    Parameters
    ----------
    duration : float, optional
        Seconds to compare (default: the run, less one step).
    """
    from scipy.interpolate import CubicSpline
    t_end = duration if duration is not None else float(result.time[-1]) - dt
    steps = int(t_end / dt)
    t_end = steps * dt
    wall = time.perf_counter()
    th0, w0 = float(result.crank_angle[0]), float(result.speed[0])
    full = ref.simulate(RunForceLaw(result), th0, w0, t_end, dt=dt)
    if getattr(ref, "tolerance_runs", True):
        half = ref.simulate(RunForceLaw(result), th0, w0, t_end, dt=dt / 2)
        law2 = ref.simulate(RunForceLaw(result, every=2), th0, w0, t_end, dt=dt)
        n = min(full.omega.size, half.omega[::2].size)
        e_step = float(np.max(np.abs(half.omega[::2][:n] - full.omega[:n])))
        e_law = float(np.max(np.abs(law2.omega - full.omega)))
    else:      # the sensitivity self-test's FPEM of the true engine: only its error is used
        e_step = e_law = 0.0
    wall = time.perf_counter() - wall
    fine_w = CubicSpline(half_grid.crank_angle, half_grid.speed)
    inside = result.crank_angle <= half_grid.crank_angle[-1]
    e_fpem = float(np.max(np.abs(fine_w(result.crank_angle[inside]) - result.speed[inside])))
    w_run = CubicSpline(result.crank_angle, result.speed)(full.theta)
    err = float(np.max(np.abs(full.omega - w_run)))
    mean = float(np.mean(full.omega))
    floor = HARD_CONSTRAINT_FLOOR * mean
    tol = 2 * e_fpem + 2 * e_step + e_law + floor
    if progress:
        print(f"  engine-run-forces vs {ref.name}: max |d omega| {err:.2e} rad/s, tolerance "
              f"{tol:.2e} ({wall:.1f} s)", file=sys.stderr, flush=True)
    return CheckResult(
        name="engine-run-forces", reference=ref.name, passed=bool(err <= tol),
        max_abs_error=err, max_rel_error=err / mean, tolerance=float(tol), unit="rad/s",
        scale=mean,
        tolerance_reason=(f"2 x FPEM grid error {e_fpem:.2e} [{result.info['step_deg']:g} vs "
                          f"{half_grid.info['step_deg']:g} deg CA] + 2 x reference step error "
                          f"{e_step:.2e} [dt = {dt:g} s vs dt/2] + law interpolation "
                          f"{e_law:.2e} [spline on all nodes vs every second node] + "
                          f"constraint floor {floor:.2e}"),
        detail=(f"simulate_engine's run (gas forcing, air path and fuel film, conserved "
                f"charge) for {t_end:.2f} s through a throttle step; the reference driven by "
                f"its piston forces and crank torque along its own crank angle"),
        extra=dict(e_fpem=e_fpem, e_step=e_step, e_law=e_law, floor=floor, dt=dt,
                   duration=t_end, reference_wall_time=wall, mean_speed=mean))
