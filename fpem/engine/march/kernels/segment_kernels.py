"""Compiled loops around a march's segments: the sweeps' first guess, and for both marches
a segment's recorded cylinder pressures and fuel film and a run's cycle work, each the
numpy path's expressions in their order (the same numbers; :mod:`fpem.engine.march.
segment_sweep` and :mod:`fpem.engine.march.cycle_work` call them).  The fuel film takes the
sweeps' quadrature and polynomial (:mod:`fpem.engine.march.kernels.sweep_kernel`).
"""

from __future__ import annotations

import math

import numpy as np

from fpem.engine.march.kernels.sweep_kernel import _DEN, _VD, _cumint, _poly
# numba.njit(cache=True, nogil=True, error_model="numpy"), in memory when no cache location
# is writable (fpem.mechanism.kernels.CACHED then says so)
from fpem.mechanism.kernels import _jit

__all__ = ["pressures", "first_guess", "fuel_film", "cycle_work"]


@_jit
def pressures(a, b, cu, cg, db, x_b, xn, yn, p_man, varying, cut_on, cutn, cm, loss_on, lw,
              zf, out):
    """``GasForcing.pressures``: ``a + b P_man + c X + d Y`` (varying spark:
    ``c = cu + x_b cg``, ``d = x_b db``; else ``cu, db`` are ``c, d``; ``c = cm`` on the
    nodes ``cutn`` of cycles without fuel), less the first-law wall loss ``lw Z F`` with
    ``loss_on`` (``zf``: ``Z F``; none on the cut cycles' nodes), Pa, (m, N)."""
    for i in range(out.shape[0]):
        for k in range(out.shape[1]):
            if varying:
                c = cu[i, k] + x_b[i, k] * cg[i, k]
                d = x_b[i, k] * db[i, k]
            else:
                c, d = cu[i, k], db[i, k]
            cut = cut_on and cutn[i, k]
            if cut:
                c = cm[i, k]
            v = a[i, k] + b[i, k] * p_man[i] + c * xn[i, k] + d * yn[i, k]
            if loss_on:
                # numpy's out - where(cutn, 0, lw zf): v - 0.0 is v (also -0.0)
                v = v - (0.0 if cut else lw[i, k] * zf[i, k])
            out[i, k] = v


@_jit
def first_guess(theta, inertia, t0, p0, e0, mode, a_t, a_p, a_e, b_t, b_p, b_e, y_t, y_p, y_e):
    """:meth:`fpem.engine.march.run.Run.first_guess` (the same expressions): ``mode`` 0
    constant speed, 1 the increments of the last segment ``a``, 2 those of ``a`` and ``b``
    extrapolated linearly; written into ``y_t, y_p, y_e``."""
    m = theta.size
    bad = False
    for i in range(m):
        if mode == 0:
            w_g = math.sqrt(2.0 * e0 / inertia[i])
            y_t[i] = t0 + (theta[i] - theta[0]) / w_g
            y_p[i] = p0
            y_e[i] = e0 * inertia[i] / inertia[0]
        elif mode == 1:
            y_t[i] = t0 + (a_t[i] - a_t[0])
            y_p[i] = p0 + (a_p[i] - a_p[0])
            y_e[i] = e0 + (a_e[i] - a_e[0])
        else:
            y_t[i] = t0 + 2.0 * (a_t[i] - a_t[0]) - (b_t[i] - b_t[0])
            y_p[i] = p0 + 2.0 * (a_p[i] - a_p[0]) - (b_p[i] - b_p[0])
            y_e[i] = e0 + 2.0 * (a_e[i] - a_e[0]) - (b_e[i] - b_e[0])
        if y_e[i] <= 0.0 or y_p[i] <= 0.0:
            bad = True
    if bad:
        for i in range(m):
            y_e[i] = e0
            y_p[i] = p0


@_jit
def fuel_film(y_p, w, m0, h, air, eta_v, fuel, masked, inject, y_m, m_ao, m_fo):
    """:meth:`fpem.engine.march.run.Run.fuel_film` (``fuel``: A/F, film fraction, film
    time constant; ``masked``: the injector is off where ``inject`` is False):
    ``y_m, m_ao, m_fo`` written in place."""
    m = y_p.size
    afr, eps, tau_f = fuel[0], fuel[1], fuel[2]
    m_fi = np.empty(m)
    a = np.empty(m)
    cum = np.empty(m)
    phi = np.empty(m)
    for i in range(m):
        m_ao[i] = _poly(eta_v, w[i]) * air[_VD] * w[i] * y_p[i] / air[_DEN]
        m_fi[i] = m_ao[i] / afr
        if masked and not inject[i]:
            m_fi[i] = 0.0
        dm0 = eps * m_fi[i] - 0.0 / tau_f
        dm1 = eps * m_fi[i] - 1.0 / tau_f
        inv_w = 1.0 / w[i]
        a[i] = (dm1 - dm0) * inv_w
        phi[i] = dm0 * inv_w            # kept until the factor is known
    _cumint(a, h, cum)
    for i in range(m):
        f = math.exp(cum[i])
        a[i] = phi[i] / f
        phi[i] = f
    _cumint(a, h, cum)
    for i in range(m):
        y_m[i] = phi[i] * (m0 + cum[i])
        m_fo[i] = (1.0 - eps) * m_fi[i] + y_m[i] / tau_f


@_jit
def cycle_work(pressure, ratio, idx, area, h, theta, theta_before, phi, two_pi, four_pi,
               cum, starts, k_start, counts):
    """The indicated work at the cycle starts of :func:`fpem.engine.march.cycle_work.
    cycle_imep` (the same expressions in their order).

    ``pressure`` (M, N) at the grid nodes ``idx`` (angles ``theta``; ``theta_before``: the
    node before the first), ``ratio`` the grid's ``s'`` (n, N), ``area`` the piston areas.
    For each cylinder the nodes where its cycle index ``floor((theta - phi_b + 2 pi) /
    (4 pi) + 1e-12)`` changes (``starts[b, :counts[b]]``, the new index in ``k_start``)
    and ``cum[b, :counts[b]]``: ``int -p A s' dtheta`` from the first node to each of them
    (:func:`fpem.engine.march.crank_grid.cumint`'s fourth-order rule and its order of
    operations: the cumulative integral's values at the starts, bit for bit)."""
    m, n_cyl = pressure.shape
    n_grid = ratio.shape[0]
    wd = np.empty(m)
    rows = np.empty(m, np.int64)          # idx % n_grid, counted on along consecutive nodes
    for i in range(m):
        if i > 0 and idx[i] == idx[i - 1] + 1:
            j = rows[i - 1] + 1
            rows[i] = 0 if j == n_grid else j
        else:
            rows[i] = idx[i] % n_grid
    row = np.empty(m)
    for b in range(n_cyl):
        for i in range(m):
            wd[i] = -pressure[i, b] * area[b] * ratio[rows[i], b]
        _cumint(wd, h, row)
        k_prev = math.floor((theta_before - phi[b] + two_pi) / four_pi + 1e-12)
        c = 0
        # the index is evaluated only near its next change: the formula is monotone in
        # theta (each rounding is), so on increasing angles below the change's angle less a
        # margin far above the 1e-12 it is k_prev (the same starts)
        last = theta_before
        near = _next_start(k_prev, phi[b], two_pi, four_pi)
        for i in range(m):
            th = theta[i]
            if th < near and th >= last:
                last = th
                continue
            last = th
            k = math.floor((th - phi[b] + two_pi) / four_pi + 1e-12)
            if k != k_prev:
                starts[b, c] = i
                k_start[b, c] = k
                cum[b, c] = row[i]
                c += 1
                near = _next_start(k, phi[b], two_pi, four_pi)
            k_prev = k
        counts[b] = c


@_jit
def _next_start(k, phi, two_pi, four_pi):
    """An angle below which the cycle index of :func:`cycle_work` stays ``k`` (its change's
    angle less a margin of 1e-9 relative: the 1e-12 of the index and rounding are far
    below it)."""
    edge = (k + 1) * four_pi + phi - two_pi
    return edge - 1e-9 * (abs(edge) + 1.0)
