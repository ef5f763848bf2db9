"""The settled start of a run: the cycle-resolved periodic steady state of its initial
inputs (``simulate_engine(..., start="settled")``).

The mean-value steady state (:func:`fpem.engine.operating.steady.steady_state`, the default
start) balances cycle-mean torques at a constant speed.  The crank-angle model is not at
rest there: its speed swings over each firing interval, so its state at ``theta = 0`` is
not the mean-value one, and its cycle mean settles on a slightly different speed (thesis_i4
at idle: +0.18 rad/s; a start-up transient of 1.5 rad/s in the cycle-mean speed that takes
about 1.5 s to die out, docs/performance.md).  The settled start is the fixed point of the
one-cycle map: with the inputs held at their values at ``t = 0`` (every cylinder firing),
march one 720 deg cycle from ``(P_man, theta_0, omega, m_ff)`` and require the same
``P_man`` and ``omega`` at ``theta_0 + 4 pi``.  Newton's method on ``(P_man, omega)`` from the mean-value
state, the Jacobian of the map by finite differences there and Broyden's rank-one update
after each step.  With the conserved charge the cycles whose inlet valve closed before the start are
part of the state: the first map latches them with the steady charge of its start state
(:meth:`fpem.engine.march.cycle_forcing.GasForcing._init_start`), every later one with the
cycles the map before latched one cycle on, as ratios to the steady charge of its end
state applied to the steady charge of the new start (``shifted_start``: the shape of the
orbit's charges, which hardly depends on the state, carried; their level following the
state, so that Newton's method sees it), until those ratios, too, change by less than the
tolerance; the run starts from the same ones, so its first cycle
is the last map's.  Then the fuel film, which is linear and feeds nothing back, is made
periodic exactly (``m_ff(T) = a m_ff(0) + b`` with ``a = exp(-T / tau_f)``).

The marching of one cycle is the integrator's own (:func:`fpem.engine.march.integrator`
passes it in as ``advance``); this module holds the fixed-point search and the held inputs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fpem.engine.commands.inputs import EngineInputs, LoadProfile, MisfirePattern
from fpem.engine.commands.spark import SparkProfile

__all__ = ["START_MODES", "held_inputs", "settle"]

#: how a run starts: the mean-value steady state at its initial inputs (default), or the
#: periodic orbit of those inputs; a run given ``x0`` reports ``"given"``
START_MODES = ("mean-value", "settled")


def held_inputs(inputs: EngineInputs) -> EngineInputs:
    """``inputs`` held at their values at ``t = 0``: the throttle, a load profile and a
    spark profile become constants, callables are evaluated at ``t = 0``, every cylinder
    fires (a spark or load that depends on speed or pressure keeps doing so)."""
    lt = inputs.load_torque
    if isinstance(lt, LoadProfile):
        lt = float(np.interp(0.0, lt.times, lt.torques))
    elif callable(lt):
        f_load = lt
        lt = lambda t, w: f_load(0.0, w)            # noqa: E731
    spark = inputs.spark_advance_deg
    if isinstance(spark, SparkProfile):
        spark = float(np.interp(0.0, spark.times, spark.advance_deg))
    elif callable(spark) and not hasattr(spark, "range_deg"):
        f_spark = spark
        spark = lambda t, w, p: f_spark(0.0, w, p)   # noqa: E731
    return dataclasses.replace(inputs, throttle=float(inputs.throttle_deg(0.0)),
                               load_torque=lt, spark_advance_deg=spark,
                               misfire=MisfirePattern())


def settle(advance, x_guess, film_time_constant: float, *, tol: float = 1e-6,
           max_iterations: int = 20) -> tuple[np.ndarray, dict]:
    """The fixed point of the one-cycle map ``advance``.

    Parameters
    ----------
    advance : callable
        ``advance(x0, cycles) -> (x1, period, cycles1)``: the state ``[P_man, theta, omega,
        m_ff]`` one cycle (720 deg) after ``x0``, the cycle's duration (s), and the start's
        latched cycles of a run from ``x1`` (None: the steady charge of the state; both None
        without a conserved charge).
    x_guess : array_like, shape (4,)
        First guess (the mean-value steady state).
    film_time_constant : float
        ``tau_f`` of the fuel film, s.
    tol : float
        Largest relative change of ``P_man`` and ``omega`` over the cycle at the fixed point,
        and of the start's charges between the last two maps.

    Returns
    -------
    x0 : ndarray, shape (4,)
    info : dict
        ``iterations``, ``cycles_marched`` (one-cycle marches), ``residual`` (relative, of
        the last map), ``period`` (s), ``cycles`` (the start's latched cycles, or None).

    Raises
    ------
    RuntimeError
        No fixed point within ``max_iterations`` (the message gives the last residual).
    """
    x = np.array(x_guess, dtype=float)
    marched = 0

    def gap(state, cycles):
        nonlocal marched
        marched += 1
        out, period, nxt = advance(state, cycles)
        return np.array([out[0] - state[0], out[2] - state[2]]), out, period, nxt

    cycles = None
    g, out, period, nxt = gap(x, cycles)
    jac = None
    for it in range(max_iterations + 1):
        res = max(abs(g[0]) / x[0], abs(g[1]) / x[2], _charge_change(cycles, nxt))
        if res < tol:
            break
        if it == max_iterations:
            raise RuntimeError(f"start='settled': no periodic state in {max_iterations} "
                               f"iterations (last relative change over a cycle {res:.1e}); "
                               "the engine may not hold a steady speed at these inputs")
        if jac is None:
            jac = np.empty((2, 2))
            for col, k in enumerate((0, 2)):
                xs = x.copy()
                xs[k] += 1e-4 * x[k]
                jac[:, col] = (gap(xs, cycles)[0] - g) / (1e-4 * x[k])
        dz = np.linalg.solve(jac, -g)
        x[0] += dz[0]
        x[2] += dz[1]
        cycles = nxt
        g_old = g
        g, out, period, nxt = gap(x, cycles)
        # Broyden's update of the Jacobian: a far guess (a single cylinder's mean-value
        # state lies 9 % off its orbit) would otherwise converge only linearly
        jac += np.outer(g - g_old - jac @ dz, dz) / float(dz @ dz)
    # the fuel film: linear, m(T) = a m(0) + b along the orbit, periodic at b / (1 - a)
    a = math.exp(-period / film_time_constant)
    x[3] = (out[3] - a * x[3]) / (1.0 - a)
    return x, dict(iterations=it, cycles_marched=marched, residual=float(res),
                   period=period, cycles=cycles)


def _charge_change(before, after) -> float:
    """Largest relative change of the start's trapped air, X and Y between two maps (0
    without a conserved charge; 1 when there is nothing to compare yet)."""
    if after is None:
        return 0.0
    if before is None:
        return 1.0
    out = abs(after["port_mass"] - before["port_mass"])
    for key, v in after["shape"].items():
        u = before["shape"][key]
        for (r1, a1), (r0, a0) in zip(v[:4], u[:4]):  # X, Y, air, eta_hr: ratios to steady
            if r1 is not None and r0 is not None:
                out = max(out, abs(r1 - r0))
            elif r1 is None and r0 is None:
                out = max(out, abs(a1 - a0) / max(abs(a1), 1e-300))
            else:
                out = max(out, 1.0)
    return out
