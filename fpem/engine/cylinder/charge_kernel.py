"""Compiled lookups of the quasi-steady charge (realization a, the MVEM, the steady state).

:meth:`fpem.engine.cylinder.charge.ChargeModel.heat_release_efficiency` (the tabulated Woschni
integral) and :meth:`~fpem.engine.cylinder.charge.ChargeModel.work_coefficients` between the points
of the 0.5 deg spark grid are evaluated at every node of every sweep of the mean-value
realizations; in numpy they build ``(nodes, N, 16)`` and ``(nodes, N, 2, 4)`` temporaries
and take 60 % of an MVEM run.  These kernels evaluate the same expressions in the same
order, value by value (the heat-release sum of 16 terms in the order of numpy's pairwise
summation), so the numbers are numpy's, bit for bit where libm's ``log`` and numpy's agree
(``tests/engine/cylinder/test_charge_kernel.py`` compares both paths).
"""

from __future__ import annotations

import numpy as np

import math

import numba
import numpy as np

from fpem.mechanism.kernels import _jit, _jit_without_refcounts

__all__ = ["heat_release", "heat_release_rows", "work_rows", "mean_works"]


@numba.njit(inline="always")
def _axis(val, lo, step, n):
    """Index and fraction of ``val`` on the uniform axis ``lo + step k``, ``k < n``
    (clipped to it)."""
    pos = (min(max(val, lo), lo + step * (n - 1)) - lo) / step
    k = min(int(pos), n - 2)
    return k, pos - k


@_jit
def heat_release(x, w, soc, cyl, axes, sizes, flat, offsets):
    """``ChargeModel.heat_release_efficiency`` of one cycle of cylinder ``cyl`` (the
    tabulated Woschni integral: linear in ln X and ln omega, Catmull-Rom in the spark).

    The 16 weighted corner values are summed as numpy's ``add.reduce`` of 16 contiguous
    values does (numpy 2: eight partial sums ``a_j + a_(8+j)``, combined as a tree).
    """
    return _heat_release_ln(math.log(x), math.log(w), soc, cyl, axes, sizes, flat, offsets)


@numba.njit(inline="always")
def _heat_release_ln(ln_x, ln_w, soc, cyl, axes, sizes, flat, offsets):
    """:func:`heat_release` from ``ln X`` and ``ln omega``."""
    i, u = _axis(ln_x, axes[0, 0], axes[0, 1], int(axes[0, 2]))
    j, v = _axis(ln_w, axes[1, 0], axes[1, 1], int(axes[1, 2]))
    k, t = _axis(soc, axes[2, 0], axes[2, 1], int(axes[2, 2]))
    nx, nw, ns = sizes[0], sizes[1], sizes[2]
    base = ((cyl * nx + i) * nw + j) * ns + k
    t2 = t * t
    t3 = t2 * t
    ws = (0.5 * (-t3 + 2 * t2 - t), 0.5 * (3 * t3 - 5 * t2 + 2),
          0.5 * (-3 * t3 + 4 * t2 + t), 0.5 * (t3 - t2))
    wxw = ((1 - u) * (1 - v), (1 - u) * v, u * (1 - v), u * v)
    r0 = flat[base + offsets[0]] * (wxw[0] * ws[0]) + flat[base + offsets[8]] * (wxw[2] * ws[0])
    r1 = flat[base + offsets[1]] * (wxw[0] * ws[1]) + flat[base + offsets[9]] * (wxw[2] * ws[1])
    r2 = flat[base + offsets[2]] * (wxw[0] * ws[2]) + flat[base + offsets[10]] * (wxw[2] * ws[2])
    r3 = flat[base + offsets[3]] * (wxw[0] * ws[3]) + flat[base + offsets[11]] * (wxw[2] * ws[3])
    r4 = flat[base + offsets[4]] * (wxw[1] * ws[0]) + flat[base + offsets[12]] * (wxw[3] * ws[0])
    r5 = flat[base + offsets[5]] * (wxw[1] * ws[1]) + flat[base + offsets[13]] * (wxw[3] * ws[1])
    r6 = flat[base + offsets[6]] * (wxw[1] * ws[2]) + flat[base + offsets[14]] * (wxw[3] * ws[2])
    r7 = flat[base + offsets[7]] * (wxw[1] * ws[3]) + flat[base + offsets[15]] * (wxw[3] * ws[3])
    return ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))


@_jit
def heat_release_rows(x, w, soc, n_cyl, axes, sizes, flat, offsets, out):
    """``out[q] = eta_hr`` of value ``q`` of the flat, broadcast ``(..., N)`` arguments
    (``x`` Pa, ``w`` rad/s, ``soc`` rad), cylinder ``q % n_cyl``; the logarithms once
    for a run of equal values (the cylinders of one state)."""
    x_last = w_last = np.nan
    ln_x = ln_w = 0.0
    cyl = 0
    for q in range(x.size):
        if x[q] != x_last:
            x_last = x[q]
            ln_x = math.log(x_last)
        if w[q] != w_last:
            w_last = w[q]
            ln_w = math.log(w_last)
        out[q] = _heat_release_ln(ln_x, ln_w, soc[q], cyl, axes, sizes, flat, offsets)
        cyl = cyl + 1 if cyl + 1 < n_cyl else 0          # q % n_cyl


@_jit
def work_rows(soc, grid0, step, last, table, out):
    """``ChargeModel.work_coefficients(soc, True, exact=False)`` of the flat ``(..., N)``
    sparks ``soc``: ``out`` (values, 2, 4, N) linear between the grid's coefficients
    ``table`` (S, 2, 4, N), the grid ``grid0 + step k`` clipped to ``[0, last]`` in units
    of the step (``last = S - 1.000001``)."""
    n_cyl = table.shape[3]
    for r in range(out.shape[0]):
        for c in range(n_cyl):
            pos = min(max((soc[r, c] - grid0) / step, 0.0), last)
            k = int(pos)
            u = pos - k
            for a in range(2):
                for b in range(4):
                    lo = table[k, a, b, c]
                    out[r, a, b, c] = lo + u * (table[k + 1, a, b, c] - lo)


@_jit
def mean_works(cf, cm, p, y, fired, wg, wn):
    """Gross and net work of each state's cycles (``EngineParams.indicated_torques``):
    per cylinder ``c0 + (c1 + c2) P_man + c3 Y`` of the fired coefficients ``cf``
    (states or 1, 2, 4, N) where ``fired``, else of the misfired ``cm`` (2, 4, N) with
    ``Y = 0``; summed over the cylinders in order from 0.0, as numpy sums fewer than
    eight values."""
    n_cyl = cm.shape[2]
    one = cf.shape[0] == 1
    for r in range(p.size):
        c = cf[0] if one else cf[r]
        pr = p[r]
        g = 0.0
        nt = 0.0
        for b in range(n_cyl):
            if fired[r, b]:
                yb = y[r, b]
                g += (c[0, 0, b] + (c[0, 1, b] + c[0, 2, b]) * pr) + c[0, 3, b] * yb
                nt += (c[1, 0, b] + (c[1, 1, b] + c[1, 2, b]) * pr) + c[1, 3, b] * yb
            else:
                g += (cm[0, 0, b] + (cm[0, 1, b] + cm[0, 2, b]) * pr) + cm[0, 3, b] * 0.0
                nt += (cm[1, 0, b] + (cm[1, 1, b] + cm[1, 2, b]) * pr) + cm[1, 3, b] * 0.0
        wg[r] = g
        wn[r] = nt


@numba.njit(inline="always")
def _hermite_z(lflat, q, h00, h10, h01, h11):
    """Cubic Hermite in z from node ``q`` (values and slopes interleaved)."""
    return (h00 * lflat[2 * q] + h10 * lflat[2 * q + 1]) \
        + (h01 * lflat[2 * q + 2] + h11 * lflat[2 * q + 3])


@numba.njit(inline="always")
def loss_integral(u, soc, ln_w, cyl, laxes, lsizes, lflat, evo):
    """:func:`fpem.engine.cylinder.wall_loss.loss_integral` of one node (the same
    arithmetic): ``F`` at cycle angle ``u`` for the spark ``soc`` and ``ln omega`` of its
    cycle, cylinder ``cyl``; 0 before the spark."""
    j, a, i, b = loss_axes(ln_w, soc, laxes, lsizes)
    return loss_at(u, soc, evo, j, a, i, b, cyl, laxes, lsizes, lflat)


@_jit_without_refcounts
def loss_integral_rows(u, soc, ln_w, cyl, laxes, lsizes, lflat, evo, out):
    """:func:`loss_integral` on rows: ``u`` (M, n) (any strides: a broadcast row too), each
    row's spark, ``ln omega`` and cylinder ``soc, ln_w, cyl`` (M,), into ``out`` (M, n); the
    positions of a row's spark and speed looked up once, as the marches do a cycle's.
    Without numba's runtime: with it, the three tables' reference counts at each value
    took most of the time (286 000 values, a new pressure model's ``loss_work``: 14.6 ms
    against 3.3; numpy's lookup 55 ms)."""
    for r in range(u.shape[0]):
        j, a, i, b = loss_axes(ln_w[r], soc[r], laxes, lsizes)
        for k in range(u.shape[1]):
            out[r, k] = loss_at(u[r, k], soc[r], evo, j, a, i, b, cyl[r], laxes, lsizes,
                                lflat)


@numba.njit(inline="always")
def loss_axes(ln_w, soc, laxes, lsizes):
    """The speed's and the spark's positions on the loss table, ``(j, a, i, b)``: a
    cycle's own, the same at each of its nodes (the marches look them up once a cycle)."""
    j, a = _axis(ln_w, laxes[0, 0], laxes[0, 1], lsizes[0])
    i, b = _axis(soc, laxes[1, 0], laxes[1, 1], lsizes[1])
    return j, a, i, b


@numba.njit(inline="always")
def loss_at(u, soc, evo, j, a, i, b, cyl, laxes, lsizes, lflat):
    """:func:`loss_integral` from the cycle's positions of :func:`loss_axes`: cubic
    Hermite in ``z = min(u, evo) - soc``, linear in the spark and ``ln omega``; 0 before
    the spark."""
    z = min(u, evo) - soc
    if not z > 0.0:
        return 0.0
    nw, ns, nz = lsizes[0], lsizes[1], lsizes[2]
    m, c = _axis(z, laxes[2, 0], laxes[2, 1], nz)
    dz = laxes[2, 1]
    c2 = c * c
    c3 = c2 * c
    h00 = 2 * c3 - 3 * c2 + 1
    h10 = (c3 - 2 * c2 + c) * dz
    h01 = -2 * c3 + 3 * c2
    h11 = (c3 - c2) * dz
    q = ((lsizes[3 + cyl] * nw + j) * ns + i) * nz + m      # the cylinder's row
    lo = _hermite_z(lflat, q, h00, h10, h01, h11)
    hi = _hermite_z(lflat, q + nz, h00, h10, h01, h11)
    f0 = lo + b * (hi - lo)
    q = q + ns * nz
    lo = _hermite_z(lflat, q, h00, h10, h01, h11)
    hi = _hermite_z(lflat, q + nz, h00, h10, h01, h11)
    f1 = lo + b * (hi - lo)
    return max(f0 + a * (f1 - f0), 0.0)
