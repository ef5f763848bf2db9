"""Net IMEP of every complete cycle of every cylinder of a march, from ``oint p dV`` on the
crank-angle grid (the result's ``cycle_imep`` and ``cycle_firing_time``;
:func:`fpem.engine.march.integrator.simulate_engine` calls :func:`cycle_imep`)."""

from __future__ import annotations

import numpy as np

from fpem.engine.commands.inputs import _TWO_PI, cycle_index
from fpem.engine.march.crank_grid import cumint
from fpem.mechanism import tables
from fpem.mechanism.phasing import FOUR_PI, firing_angles

__all__ = ["cycle_imep"]


def cycle_imep(engine, params, grid, idx, t, pressure):
    """Net IMEP of each complete cycle of each cylinder from ``oint p dV`` on the grid."""
    n = grid.n
    if idx.size < n + 4:
        return np.zeros((0, engine.n_cylinders)), np.zeros((0, engine.n_cylinders))
    if tables.compiled_enabled():
        return _cycle_imep_compiled(engine, params, grid, idx, t, pressure)
    area = params.pressure_model.piston_area
    s1 = grid.ratio[idx % n]
    # dV/dtheta = -A_p s'
    work_density = -pressure * area * s1
    cum = cumint(work_density.T, grid.h).T             # (n_nodes, N)
    theta = grid.theta(idx)
    # cycle of each node, with the node before the run first: a cycle that begins at the
    # run's first node counts as well
    k = cycle_index(engine, np.concatenate([grid.theta(idx[:1] - 1), theta]))  # (1 + nodes, N)
    swept = params.pressure_model.swept_volume
    phi = firing_angles(engine)
    rows, times = [], []
    for b in range(engine.n_cylinders):
        starts = np.nonzero(np.diff(k[:, b]) != 0)[0]     # first node of each cycle
        s, e = starts[:-1], starts[1:]
        rows.append((cum[e, b] - cum[s, b]) / swept[b])
        times.append(np.interp(phi[b] + FOUR_PI * k[s + 1, b], theta, t))
    return _stack_cycles(rows, times)


def _cycle_imep_compiled(engine, params, grid, idx, t, pressure):
    """:func:`cycle_imep` with the work integral and the cycle starts compiled
    (:func:`fpem.engine.march.kernels.segment_kernels.cycle_work`: the same numbers)."""
    from fpem.engine.march.kernels import segment_kernels
    n_nodes, n_cyl = pressure.shape
    theta = grid.theta(idx)
    phi = firing_angles(engine)
    width = n_nodes // grid.n + 3                       # cycles a cylinder can start
    cum = np.empty((n_cyl, width))                      # the work at each start
    starts = np.empty((n_cyl, width), np.int64)
    k_start = np.empty((n_cyl, width), np.int64)
    counts = np.empty(n_cyl, np.int64)
    segment_kernels.cycle_work(np.ascontiguousarray(pressure, float), grid.ratio,
                               np.ascontiguousarray(idx, np.int64),
                               params.pressure_model.piston_area, grid.h, theta,
                               float(grid.theta(idx[0] - 1)), phi, _TWO_PI, FOUR_PI, cum,
                               starts, k_start, counts)
    swept = params.pressure_model.swept_volume
    rows, times = [], []
    for b in range(n_cyl):
        at = cum[b, :counts[b]]
        rows.append((at[1:] - at[:-1]) / swept[b])
        times.append(np.interp(phi[b] + FOUR_PI * k_start[b, :counts[b] - 1], theta, t))
    return _stack_cycles(rows, times)


def _stack_cycles(rows, times):
    """Each cylinder's cycle IMEPs and times, ``(cycles, N)``: the cycles all cylinders
    completed."""
    kmax = min(r.size for r in rows)
    return (np.stack([r[:kmax] for r in rows], axis=1),
            np.stack([r[:kmax] for r in times], axis=1))
