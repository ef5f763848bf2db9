"""Realizations a and MVEM on the step march (:mod:`fpem.engine.march.kernels.step_kernel`).

Their gas side is the cycle-mean torque of the quasi-steady charge at the node's own state,
``tau_i - tau_p = W_net / (4 pi)`` (:meth:`fpem.engine.params.EngineParams.
indicated_torques`: per cylinder ``c0 + (c1 + c2) P_man + c3 Y`` of the fired cycle's work
coefficients, or of the motored cycle's for a misfire, with ``Y`` the rise of the charge
``eta_v(omega) V_d,i P_man / (R T_man)`` traps at the tabulated heat-release efficiency).
:func:`fpem.engine.march.kernels.mean_kernel.mean_gas` is that sum at one node, with its slope
in ``P_man`` for the march's Newton step; the march's node loop, throttle, manifold,
friction, load, the run's start and the throttle breakpoints' correction are realization
b's.  The gas term depends on the
node's speed and pressure (not only on charges latched at events), so each node is
corrected until its change is below ``rtol`` (the one-evaluation shortcut of
:func:`fpem.engine.march.kernels.step_kernel._next_change` assumes realization b's coupling).

:func:`mean_data` packs a run's tables (None where the compiled path does not run:
``FPEM_COMPILED=0``; the numpy sweeps take those; a callable input is called from the
march, :mod:`fpem.engine.march.kernels.input_calls`), and :func:`march` runs one segment.
The sweeps of both realizations stay available as ``march="sweeps"``; the two marches
agree within the grid error (``tests/engine/march/kernels/test_mean_kernel.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fpem.engine.march import segment_sweep
from fpem.engine.march.kernels import step_kernel

__all__ = ["MeanData", "mean_data", "march"]


@dataclass
class MeanData:
    """A mean-torque run's compiled tables: :class:`fpem.engine.march.segment_sweep.
    SweepData`'s air path, inputs and heat-release table (``sweep``), and the charge's:
    the fired cycles' work coefficients at a constant spark (2, 4, N; else unused), the
    motored cycles' (2, 4, N), the 0.5 deg spark grid's (S, 2, 4, N) with its axis
    ``(first soc, step, last position)`` for a spark that varies, and ``Y`` per pascal of
    ``eta_v P_man`` and unit ``eta_hr`` per cylinder (N)."""

    sweep: segment_sweep.SweepData
    fired_work: np.ndarray
    motored_work: np.ndarray
    work_table: np.ndarray
    work_axis: np.ndarray
    rise: np.ndarray


def mean_data(params, inputs, rel_step: float, slope_renewal: float) -> MeanData | None:
    """The tables of a run of realization a or MVEM, or None where the numpy sweeps run."""
    if params.realization not in ("a", "mvem"):
        return None
    sched = params.spark_schedule(inputs)
    commands = segment_sweep.input_tables(params, inputs, sched, callables=True)
    if commands is None:
        return None
    ch, n = params.charge, params.engine.n_cylinders
    empty = np.zeros(1)
    sweep = segment_sweep.common_data(params, commands, segment_sweep.heat_table(ch),
                                      rel_step, slope_renewal, rise_per_air=empty,
                                      wiebe=empty)
    motored = np.ascontiguousarray(ch.work_coefficients(np.zeros(n), False), float)
    if sched.is_constant:
        fired = np.ascontiguousarray(
            ch.work_coefficients(-np.radians(np.asarray(sched.constant, float)), True), float)
        table, axis = np.zeros((2, 2, 4, n)), np.zeros(3)
    else:
        grid, table, _ = ch._work_grid
        fired = motored
        axis = np.array([grid[0], grid[1] - grid[0], grid.size - 1.000001])
    rise = segment_sweep.rise_per_pascal(params, inputs)
    return MeanData(sweep=sweep, fired_work=fired, motored_work=motored,
                    work_table=np.ascontiguousarray(table, float), work_axis=axis, rise=rise)


_NO_FIRED = np.ones((1, 1), bool)


def march(run, data: MeanData, seg: dict, theta, inertia, start, hist, kinks):
    """One segment of realization a or MVEM on the step march: ``(t, P_man, E, omega, tau,
    evaluations, derivatives)`` as :func:`fpem.engine.march.segment_sweep.march`
    returns them."""
    h, m = run.grid.h, theta.size
    n = run.params.engine.n_cylinders
    sw = data.sweep
    y_t, y_p, y_e, w, tau, f, mass = (np.empty(m) for _ in range(7))
    der = np.empty((4, m))
    info = np.zeros(3)
    gravity = run.grid.gravity_torque
    g0 = np.zeros(m) if gravity is None else np.ascontiguousarray(gravity[seg["j"]], float)
    fired = _NO_FIRED if seg["fired"] is None else np.ascontiguousarray(seg["fired"])
    th, ld, sp, ht = sw.throttle, sw.load, sw.spark, sw.heat
    status, evals = step_kernel.march(            # (no events: no event speed, -1)
        float(start[0]), float(start[1]), float(start[2]),
        segment_sweep._EMPTY_HIST if hist is None else hist, 0 if hist is None else 5,
        -1.0, kinks, y_t, y_p, y_e, np.ascontiguousarray(inertia, float), h, seg["e_min"],
        float(run.t_end), float(run.rtol), int(run.max_sweeps), sw.air, sw.eta_v, sw.fmep,
        th[0], th[1], th[2], th[3], th[4], ld[0], ld[1], ld[2], g0, np.zeros(1), False,
        *_NO_CHARGE, sw.wiebe, np.zeros((6, 1)), np.zeros((1, n), np.int64),
        *_NO_EVENTS, 0.0, 0.0, sp[0], sp[1], sp[2], sp[3], sp[4], ht[0], ht[1], ht[2],
        ht[3], ht[4], sw.rise_per_air, sw.cutoff, 0.0, segment_sweep._EMPTY_2,
        False, segment_sweep._EMPTY_2, *_NO_LOSS,
        1, fired, data.fired_work, data.motored_work, data.work_table, data.work_axis,
        data.rise, sw.call_addresses,
        np.empty((step_kernel.BASE_ROWS, 1)), np.empty(n), np.empty((3, 4)), w, tau, f, mass,
        segment_sweep._EMPTY_2, segment_sweep._EMPTY_2, segment_sweep._EMPTY_2,
        segment_sweep._EMPTY_2, np.zeros((11, 0)), der, info)
    return segment_sweep.finish_march(run, status, info, theta, start[0], y_t, y_p, y_e, w,
                                      tau, f, mass, evals, der, sw.calls)


# realization b's arguments the mean march does not read: the charge's shape parts
# (wa, wb, wc, burn, burnt_after, u_cyc), the events (ev_q, ev_s, ev_b, due, port_mass0 and
# last_m follow), the wall loss's tables (laxes .. roffsets)
_NO_CHARGE = (np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1), bool),
              np.zeros((1, 1)), np.zeros((1, 1)))
_NO_EVENTS = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))
_NO_LOSS = (np.zeros((3, 3)), np.zeros(3, np.int64), np.zeros(1), np.zeros(2),
            np.zeros((3, 3)), np.zeros(3, np.int64), np.zeros(1), np.zeros(16, np.int64))
