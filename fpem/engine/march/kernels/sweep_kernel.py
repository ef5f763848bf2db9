"""Compiled fixed-point sweeps of one crank-angle segment (realization b, conserved charge).

:func:`converge` is :meth:`fpem.engine.march.run.Run.converge` with the gas term of
:meth:`fpem.engine.march.cycle_forcing.GasForcing.gas_term` (``charge="conserved"``) as one numba
kernel: throttle and port flow (:mod:`fpem.engine.air.airpath`), friction and load, the
integrating-factor solve of the manifold equation, the per-cycle events at IVC (port mass by
cubic Hermite interpolation, the spark of the schedule, the heat-release efficiency of the
tabulated Woschni integral), the burnt fraction in the burn window and the sums over the
cylinders.  Every expression is the numpy path's in its order of operations (no
``fastmath``: IEEE semantics, no reassociation, no fused multiply-add); the numbers differ
only where libm's ``pow``, ``exp``, ``log``, ``cos``, ``tanh`` round differently from numpy's
loops (at most an ulp an operation).  The parameters come in as arrays built from the
run's :class:`fpem.engine.params.EngineParams` and inputs at each run (:class:`SweepData`),
never as constants here.

The segment's first guess and its cylinder pressures are the compiled loops of
:mod:`fpem.engine.march.kernels.segment_kernels`.

Status codes of :func:`converge`: 0 converged, 1 not converged in ``max_sweeps``, 2 stalled
(``info[1]`` holds the node), 3 a manifold pressure <= 0 (``info[0]`` its value,
``info[1]`` the node; both paths raise :class:`fpem.engine.commands.inputs.
ManifoldPressureError`, which the integrator retries like a stall).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# the heat-release lookup of one event, in numpy's order of operations
from fpem.engine.cylinder.charge_kernel import heat_release, loss_at, loss_axes
# the step march's calls of an input's Python callable (the sweeps' kernel has none)
from fpem.engine.march.kernels.input_calls import NONE as _NO_CALLS, call_input
# the quadrature's correction at a throttle profile's breakpoints
from fpem.engine.march.kernels.kink_kernel import throttle_kinks
# numba.njit(cache=True, nogil=True, error_model="numpy"), in memory when no cache location
# is writable (fpem.mechanism.kernels.CACHED then says so)
from fpem.mechanism.kernels import _jit

__all__ = ["converge"]


@_jit
def _cumint(f, h, out):
    """:func:`fpem.engine.march.crank_grid.cumint` of one row (same order of operations)."""
    m = f.size - 1
    acc = 0.0
    out[0] = 0.0
    for k in range(1, m + 1):
        if k == 1:
            inc = 9.0 * f[0] + 19.0 * f[1] - 5.0 * f[2] + f[3]
        elif k == m:
            inc = f[m - 3] - 5.0 * f[m - 2] + 19.0 * f[m - 1] + 9.0 * f[m]
        else:
            inc = 13.0 * (f[k - 1] + f[k]) - (f[k - 2] + f[k + 1])
        acc += inc
        out[k] = acc
    scale = h / 24.0
    for k in range(m + 1):
        out[k] *= scale


@_jit
def _interp(x, xp, fp):
    """``np.interp(x, xp, fp)`` for one value (numpy's formula and end rules)."""
    return _interp_from(x, xp, fp, -1, 0.0)[0]


@_jit
def _slope(xp, fp, j):
    """The slope of interval ``j`` of ``np.interp``'s table."""
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])


@_jit
def _interp_from(x, xp, fp, hint, slope):
    """``np.interp(x, xp, fp)`` for one value, the interval it found and that interval's
    slope: ``(value, j, slope)``.

    ``hint``: the interval of the previous call (-1: none), ``slope``: its slope as this
    function returned it.  Along a sweep's nodes the speed and the time move little from
    node to node, so the interval is nearly always the last one; it is taken when
    ``xp[hint] <= x < xp[hint + 1]``, which makes it the largest ``j`` with ``xp[j] <= x``
    (``xp`` sorted), the bisection's own answer, and its slope is the one already divided
    out: the same value, without the bisection's unpredictable branches or a division."""
    n = xp.size
    if n == 1:
        return fp[0], hint, slope
    if x > xp[n - 1]:
        return fp[n - 1], hint, slope
    if x < xp[0]:
        return fp[0], hint, slope
    if 0 <= hint < n - 1 and xp[hint] <= x < xp[hint + 1]:
        j = hint
    elif math.isnan(x):
        return x, hint, slope       # np.interp: NaN (a table of one value: that value)
    else:
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) >> 1
            if xp[mid] <= x:
                lo = mid + 1
            else:
                hi = mid
        j = lo - 1
        if j >= n - 1:
            return fp[n - 1], hint, slope
        slope = _slope(xp, fp, j)
    if xp[j] == x:
        return fp[j], j, slope
    r = slope * (x - xp[j]) + fp[j]
    if math.isnan(r):
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if math.isnan(r) and fp[j] == fp[j + 1]:
            r = fp[j]
    return r, j, slope


@_jit
def _poly_nodes(c, x, out):
    """``out[i] = _poly(c, x[i])`` (the same Horner steps, coefficient by coefficient)."""
    for i in range(x.size):
        out[i] = 0.0
    for k in range(c.size - 1, -1, -1):
        ck = c[k]
        for i in range(x.size):
            out[i] = out[i] * x[i] + ck


@_jit
def _poly(c, x):
    """``airpath._poly``: Horner from 0, coefficients lowest order first."""
    out = 0.0
    for i in range(c.size - 1, -1, -1):
        out = out * x + c[i]
    return out


# air path scalars (SweepData.air): indices
_K_MAN, _SCALE, _AREA, _EXP1, _EXP2, _CRIT, _P_AMB, _IDLE, _VD, _DEN, _REL, _FSIGN, _CHOKED, \
    _RENEW = range(14)


@_jit
def _throttle_area(thr, air):
    """``airpath.throttle_area``, m^2."""
    return air[_AREA] * (1.0 - math.cos(thr * (math.pi / 180.0)))


@_jit
def _manifold_rate(beta1, p, w, air, eta_w):
    """``airpath.manifold_pressure_rate`` at one node (``beta1``: the throttle area,
    ``eta_w``: the volumetric efficiency at ``w``)."""
    pr = min(max(p / air[_P_AMB], 0.0), 1.0)
    if pr <= air[_CRIT]:
        beta2 = air[_CHOKED]        # the same formula at the critical ratio, once per run
    else:
        beta2 = math.sqrt(max(pr ** air[_EXP1] - pr ** air[_EXP2], 0.0))
    m_ai = air[_SCALE] * beta1 * beta2 + air[_IDLE]
    m_ao = eta_w * air[_VD] * w * p / air[_DEN]
    return air[_K_MAN] * (m_ai - m_ao)


@_jit
def _spark_map(w, p, s, ld, a):
    """``SparkMap.__call__`` for one event, deg."""
    w = min(max(w, s[0]), s[s.size - 1])
    p = min(max(p, ld[0]), ld[ld.size - 1])
    i = min(max(np.searchsorted(s, w, side="right") - 1, 0), s.size - 2)
    j = min(max(np.searchsorted(ld, p, side="right") - 1, 0), ld.size - 2)
    u = (w - s[i]) / (s[i + 1] - s[i])
    v = (p - ld[j]) / (ld[j + 1] - ld[j])
    return ((1 - u) * (1 - v) * a[i, j] + u * (1 - v) * a[i + 1, j]
            + (1 - u) * v * a[i, j + 1] + u * v * a[i + 1, j + 1])


@numba.njit(inline="always")
def spark_advance(p, w, t, spark_kind, spark_s, spark_l, spark_a, calls):
    """The spark advance of a state ``(P_man, omega, t) = (p, w, t)``, deg: of the map
    (``spark_kind`` 1) at ``(omega, P_man)``, of the profile (2) at ``t``, of the callable
    (3, ``calls[2]``) at ``(t, omega, P_man)``; 0 for a constant spark (per cylinder: the
    caller's).  The events' look-up (:func:`_event`) and the step march's at a node
    (:mod:`fpem.engine.march.kernels.mean_kernel`)."""
    if spark_kind == 1:
        return _spark_map(w, p, spark_s, spark_l, spark_a)
    if spark_kind == 2:
        return _interp(t, spark_s, spark_l)
    if spark_kind == 3:
        return call_input(calls[2], t, w, p)
    return 0.0


@_jit
def _events(ev_q, ev_s, ev_b, y_t, p, w, f, mass, last_m, h, spark_kind, spark_const,
            spark_s, spark_l, spark_a, heat_on, axes, sizes, flat, offsets, rise_per_air,
            cutoff, last_cut, thr_kind, thr_t, thr_a, loss_on, raxes, rsizes, rflat, roffsets,
            eta_v, out, w_prev):
    """``GasForcing._event_values``: rows of ``out`` air, X, Y, soc, t, omega, M, eta, cut,
    Y of the gas term and Z (the overrun fuel cut-off of :mod:`fpem.engine.air.fuel_cutoff`,
    ``cutoff``: its ``as_array()``; ``loss_on``: the first-law wall loss, its ``r`` table
    ``raxes .. roffsets``; ``w_prev``: the speed at the node before node 0, the segment
    before's, or -1 at the run's start)."""
    prev = last_m
    cut = last_cut != 0.0
    for e in range(ev_q.size):
        q = ev_q[e]
        w_before = w[q - 1] if q >= 1 else w_prev
        prev, cut = _event(q, ev_s[e], ev_b[e], h, y_t[q], p[q], w[q], mass[q], f[q],
                           y_t[q + 1], p[q + 1], w[q + 1], mass[q + 1], f[q + 1], prev, cut,
                           spark_kind, spark_const, spark_s, spark_l, spark_a, heat_on, axes,
                           sizes, flat, offsets, rise_per_air, cutoff, thr_kind, thr_t, thr_a,
                           loss_on, raxes, rsizes, rflat, roffsets, eta_v, out, e, _NO_CALLS,
                           w_before)


@_jit
def _event_speed(s, w_before, w_q, w_1):
    """The crank speed at an event a fraction ``s`` of the step after node ``q``: the
    quadratic through the nodes ``q - 1, q, q + 1`` (``w_before > 0``), else the straight
    line of ``q, q + 1``.  The firing ripple curves the speed between nodes, and the event's
    speed sets its spark (the ``[spark]`` map's speed axis) and its heat-release
    efficiency; on a straight line it was the largest error of a coarse grid wherever the
    IVC falls between nodes (thesis_i4, IVC 50 deg after a multiple of 180: on the nodes
    of the 1 and 2 deg grids, between those of 3, 4 and 6 deg).  Measured at idle, 0.45 s
    against a 0.1 deg run: the largest speed error at 4 deg 4.8e-3 -> 1.1e-3 rad/s, the
    time's drift 13.7 -> 2.5 us; a sharp tip-in's manifold-pressure error at 4 deg 2.3 ->
    0.46 Pa (docs/performance.md).  ``GasForcing._event_values`` has the same expression."""
    if w_before > 0.0:
        return w_q + s * 0.5 * (w_1 - w_before) + 0.5 * s * s * (w_1 - 2.0 * w_q + w_before)
    return w_q + s * (w_1 - w_q)


@_jit
def _event(q, s, b, h, t_q, p_q, w_q, m_q, f_q, t_1, p_1, w_1, m_1, f_1, prev, cut_before,
           spark_kind, spark_const, spark_s, spark_l, spark_a, heat_on, axes, sizes, flat,
           offsets, rise_per_air, cutoff, thr_kind, thr_t, thr_a, loss_on, raxes, rsizes,
           rflat, roffsets, eta_v, out, e, calls, w_before):
    """Event ``e`` of :func:`_events` (``GasForcing._event_values``' expressions) from the
    nodes ``q`` and ``q + 1`` (``_q``, ``_1``: time, manifold pressure, speed, port mass
    and its rate per angle) into column ``e`` of ``out``, chained from the port mass
    ``prev`` and the cut-off state ``cut_before`` of the event before; returns ``(port
    mass, cut)``.  The step march (:mod:`fpem.engine.march.kernels.step_kernel`) calls it too,
    with the run's callables (``calls``: a spark of kind 3, a throttle of kind 2; the
    sweeps' kernel takes neither).  ``w_before``: the speed at node ``q - 1`` (> 0), or
    -1 where there is none (:func:`_event_speed`)."""
    u2 = s * s
    u3 = s * s * s
    h00 = 2 * u3 - 3 * u2 + 1
    h10 = u3 - 2 * u2 + s
    h01 = -2 * u3 + 3 * u2
    h11 = u3 - u2
    m_e = h00 * m_q + h10 * h * f_q + h01 * m_1 + h11 * h * f_1
    p_e = p_q + s * (p_1 - p_q)
    w_e = _event_speed(s, w_before, w_q, w_1)
    t_e = t_q + s * (t_1 - t_q)
    air = m_e - prev
    if spark_kind == 0:
        adv = spark_const[b] + 0.0 * t_e
    else:
        adv = spark_advance(p_e, w_e, t_e, spark_kind, spark_s, spark_l, spark_a, calls)
    soc = -(adv * (math.pi / 180.0))
    eta = heat_release(p_e, w_e, soc, b, axes, sizes, flat, offsets) if heat_on else 1.0
    y0 = air * rise_per_air[b]
    y = y0 * eta
    cut = cut_before
    if cutoff[0] != 0.0:
        if thr_kind == 0:
            ang = thr_a[0]
        elif thr_kind == 1:
            ang = _interp(t_e, thr_t, thr_a)
        else:
            ang = call_input(calls[0], t_e, 0.0, 0.0)
        if not ang <= cutoff[3]:
            cut = False
        elif w_e > cutoff[1]:
            cut = True
        else:
            cut = cut and w_e >= cutoff[2]
        if cut:
            y = 0.0
            y0 = 0.0
    else:
        cut = False
    out[0, e], out[1, e], out[2, e], out[3, e] = air, p_e, y, soc
    out[4, e], out[5, e], out[6, e], out[7, e] = t_e, w_e, m_e, eta
    out[8, e] = 1.0 if cut else 0.0
    if loss_on:
        out[9, e] = y0
        # the table holds r eta_v(omega) (ChargeModel.loss_ratio)
        out[10, e] = heat_release(p_e, w_e, soc, b, raxes, rsizes, rflat, roffsets) * y0 \
            / _poly(eta_v, w_e)
    else:
        out[9, e] = y
        out[10, e] = 0.0
    return m_e, cut


@_jit
def _positioner_free(ang, pos_s, pos_a):
    """The speed up to which the throttle positioner's table stays below the plate angle
    ``ang``: the table's last speed ``pos_s[j]`` such that every angle ``pos_a[:j + 1]`` is
    below ``ang`` by more than 1e-9 of it (-inf: none).  Up to it ``max(ang, table(w))`` is
    ``ang`` exactly: a linear interpolation between two angles exceeds the larger by a few
    ulps at most, far less than the margin."""
    free = -np.inf
    below = ang - 1e-9 * abs(ang) - 1e-300
    for j in range(pos_s.size):
        if not pos_a[j] < below:
            break
        free = pos_s[j]
    return free


@_jit
def _throttle_rates(y_t, y_p, w, eta_w, air, thr_kind, thr_t, thr_a, pos_s, pos_a, ang_last,
                    area_last, thr, r0):
    """The throttle area ``thr`` and the manifold equation's rate ``r0`` at the nodes;
    ``(ang_last, area_last)``: the last plate angle and its area (the same angle: the same
    area, no cosine), returned updated."""
    j_t = j_w = -1                   # the tables' intervals at the node before, their slopes
    s_t = s_w = 0.0
    # a constant throttle: the speeds at which the positioner cannot open the plate wider
    # (a throttle profile: below its smallest angle, which no interpolation between its
    # angles undercuts)
    free = -np.inf
    if pos_s.size:
        free = _positioner_free(thr_a[0] if thr_kind == 0 else np.min(thr_a), pos_s, pos_a)
    for i in range(y_t.size):
        if thr_kind == 0:
            ang = thr_a[0]
        else:
            ang, j_t, s_t = _interp_from(y_t[i], thr_t, thr_a, j_t, s_t)
        if pos_s.size and not w[i] <= free:
            # the throttle positioner (fpem.engine.air.positioner.plate_angle): the plate
            # angle is max(input, table over the speed)
            pos, j_w, s_w = _interp_from(w[i], pos_s, pos_a, j_w, s_w)
            ang = max(ang, pos)
        if ang != ang_last:
            ang_last = ang
            area_last = _throttle_area(ang, air)
        thr[i] = area_last
        r0[i] = _manifold_rate(thr[i], y_p[i], w[i], air, eta_w[i])
    return ang_last, area_last


@_jit
def _crank_torque(y_t, w, air, fmep, load_kind, load_s, load_t, tmp, fpoly, tau):
    """The crank-side torque ``-tau_fr - tau_L`` at the nodes (``tmp``, ``fpoly``: work
    arrays)."""
    m = w.size
    for i in range(m):
        tmp[i] = abs(w[i])
    _poly_nodes(fmep, tmp, fpoly)             # the fmep polynomial at |omega|
    j = -1                                    # the load table's interval at the node before
    s_j = 0.0                                 # and its slope
    for i in range(m):
        wi = w[i]
        # tanh(20) is 1.0 in double precision (a test checks it): the same sign, no call
        sign = 1.0 if wi > 20.0 * air[_FSIGN] else math.tanh(wi / air[_FSIGN])
        fr = sign * air[_VD] * fpoly[i] / (4.0 * math.pi)
        if load_kind == 0:
            ld = load_t[0]
        elif load_kind == 1:                 # the engine file's table over the speed
            ld, j, s_j = _interp_from(wi, load_s, load_t, j, s_j)
        else:                                # LoadProfile: over the time
            ld, j, s_j = _interp_from(y_t[i], load_s, load_t, j, s_j)
            ld = ld + 0.0 * wi
        tau[i] = -fr - ld


@_jit
def _burnt_fraction(u, soc, wiebe, z_full):
    """``ChargeModel.burn_fraction`` (Wiebe: ``wiebe`` = a, duration, m + 1) at cycle angle
    ``u`` for the spark ``soc``; exactly 0 and 1 without ``pow``/``expm1`` where the formula
    gives them (``z_full``: the z from which ``a z^(m+1) >= 50``)."""
    z = max(u - soc, 0.0) / wiebe[1]
    if z == 0.0:
        return 0.0               # -expm1(-a 0^(m+1)) = -expm1(-0.0)
    if z >= z_full:
        return 1.0               # expm1 of an argument below -38.9 (56 ln 2): -1 exactly
    return -math.expm1(-wiebe[0] * z ** wiebe[2])


@_jit
def _gas_nodes(slot_t, base, varying, burn_t, u_cyc_t, wiebe, z_full, burnt_after_t, wa_t,
               wb_t, wc_t, wm_t, g0, g1, p_new, tau, x_b_t, work, soc_done, loss_on, lw_t,
               laxes, lsizes, lflat, levo, zf_t):
    """``dE/dtheta`` at the nodes into ``work``: the gas term of every cylinder from its
    cycle's slot in ``base`` (X, Y, soc, cut), plus ``g0 + g1 P_man`` and the crank-side
    torque; the burnt fractions into ``x_b_t`` (varying spark).  ``soc_done[sl]``: the
    spark of slot ``sl`` whose burnt fractions ``x_b_t`` holds from the sweep before (NaN:
    none); a slot whose spark is the same number again (a cycle latched before the
    segment, or an event whose spark has settled) keeps them, the values the burnt
    fraction would give again, and ``soc_done`` is updated.

    The node arrays come cylinder by cylinder (``(N, m)``, the transposes of the segment's
    ``(m, N)``), and each cylinder's nodes are taken run by run of nodes of one cycle (one
    slot: the same X, Y, spark and cut), so the inner loops read memory in order and branch
    only where the burn window starts and ends; at each node the cylinders' terms are
    summed in their order, the same sums as a loop over the cylinders at each node.
    ``loss_on``: the first-law wall loss, ``- lw Z F`` (slot rows 4, 5: Z, ln omega; ``F``
    of :func:`fpem.engine.cylinder.charge_kernel.loss_integral`), ``Z F`` into ``zf_t``."""
    n_cyl, m = slot_t.shape
    for c in range(n_cyl):
        i = 0
        while i < m:
            sl = slot_t[c, i]
            j = i + 1
            while j < m and slot_t[c, j] == sl:
                j += 1
            _gas_run(c, i, j, base[0, sl], base[1, sl], base[2, sl], base[3, sl] != 0.0,
                     varying, base[2, sl] == soc_done[sl], burn_t, u_cyc_t, wiebe, z_full,
                     burnt_after_t, wa_t, wb_t, wc_t, wm_t, x_b_t, work)
            if loss_on and base[4, sl] != 0.0 and base[3, sl] == 0.0:
                _loss_run(c, i, j, base[4, sl], base[2, sl], base[5, sl], u_cyc_t, lw_t,
                          laxes, lsizes, lflat, levo, zf_t, work)
            elif loss_on:
                for k in range(i, j):
                    zf_t[c, k] = 0.0
            i = j
    for sl in range(soc_done.size):
        soc_done[sl] = base[2, sl]
    for i in range(m):
        work[i] = g0[i] + g1[i] * p_new[i] + work[i] + tau[i]


@_jit
def _loss_run(c, i, j, z, soc, ln_w, u_cyc_t, lw_t, laxes, lsizes, lflat, levo, zf_t, work):
    """The first-law wall loss of cylinder ``c`` at its nodes ``i .. j - 1`` (one cycle:
    amplitude ``z``, spark ``soc``, ``ln omega``) taken off ``work``; ``Z F`` into ``zf_t``."""
    lw, u, zf = lw_t[c], u_cyc_t[c], zf_t[c]
    # loss_integral with the cycle's table positions of its speed and spark looked up once
    ja, a, ib, b = loss_axes(ln_w, soc, laxes, lsizes)
    for k in range(i, j):
        if u[k] <= levo[1]:              # the closed part (its work ratio is 0 at TDC/BDC)
            v = z * loss_at(u[k], soc, levo[0], ja, a, ib, b, c, laxes, lsizes, lflat)
            zf[k] = v
            work[k] = work[k] - lw[k] * v
        else:
            zf[k] = 0.0


@_jit
def _gas_run(c, i, j, x, y, soc, cut, varying, kept, burn_t, u_cyc_t, wiebe, z_full,
             burnt_after_t, wa_t, wb_t, wc_t, wm_t, x_b_t, work):
    """The gas term of cylinder ``c`` at its nodes ``i .. j - 1``, which belong to one cycle
    (charge ``x, y``, spark ``soc``, ``cut``: no fuel), added to ``work`` (set at
    ``c = 0``); ``kept``: ``x_b_t`` holds these nodes' burnt fractions for this spark."""
    wa, wb = wa_t[c], wb_t[c]
    first = c == 0
    if varying:
        burn, u, after, wc, xb_c = burn_t[c], u_cyc_t[c], burnt_after_t[c], wc_t[c], x_b_t[c]
        for k in range(i, j):
            if kept:
                xb = xb_c[k]
            elif burn[k]:
                xb = _burnt_fraction(u[k], soc, wiebe, z_full)
            else:
                xb = after[k]
            xb_c[k] = xb
            term = wa[k] * x + xb * (wb[k] * x + wc[k] * y)
            if cut:
                term = wm_t[c, k] * x
            work[k] = term if first else work[k] + term
    else:
        for k in range(i, j):
            term = wa[k] * x + wb[k] * y
            if cut:
                term = wm_t[c, k] * x
            work[k] = term if first else work[k] + term


@_jit
def _change(w_new, w, p_new, p, t_new, t, t0):
    """The sweep's largest relative change of speed and manifold pressure, and of time
    relative to the segment's duration."""
    m = w.size
    e_w = 0.0
    e_p = 0.0
    e_t = 0.0
    for i in range(m):
        e_w = max(e_w, abs(w_new[i] - w[i]) / w_new[i])
        e_p = max(e_p, abs(p_new[i] - p[i]) / p_new[i])
        e_t = max(e_t, abs(t_new[i] - t[i]))
    return max(e_w, e_p, e_t / max(t_new[m - 1] - t0, 1e-300))


@_jit
def _manifold_solve(new_slope, y_t, y_p, w, eta_w, inv_w, thr, r0, air, h, p0, b, phi, work,
                    cum, p_new, thr_kind, thr_t, thr_a, pos_s, pos_a):
    """The manifold equation on the segment by its integrating factor: ``p_new``.  With
    ``new_slope`` the slope ``b`` in ``P_man`` and its factor ``phi`` first (quasi-Newton:
    kept from sweep 1 and taken once more when the sweeps come within ``air[_RENEW]``:
    :meth:`fpem.engine.march.run.Run.converge` says why); the
    quadrature corrected at the breakpoints of a throttle profile (``thr_kind`` 1,
    :mod:`fpem.engine.march.kernels.kink_kernel`).  Returns the first node with ``p_new <= 0``,
    else -1."""
    m = y_p.size
    if new_slope:
        for i in range(m):
            dpp = air[_REL] * y_p[i]
            r1 = _manifold_rate(thr[i], y_p[i] + dpp, w[i], air, eta_w[i])
            b[i] = (r1 - r0[i]) / dpp * inv_w[i]
        _cumint(b, h, cum)
        for i in range(m):
            phi[i] = math.exp(cum[i])
    for i in range(m):
        work[i] = (r0[i] * inv_w[i] - b[i] * y_p[i]) / phi[i]
    _cumint(work, h, cum)
    if thr_kind == 1:
        throttle_kinks(y_t, y_p, w, phi, h, thr_t, thr_a, pos_s, pos_a, air, cum)
    for i in range(m):
        p_new[i] = phi[i] * (p0 + cum[i])
        if not p_new[i] > 0.0:
            return i
    return -1


@_jit
def _advance(de, h, e0, e_min, t0, y_t, t_end, inertia, cum, e_new, w_new, t_new):
    """``E``, omega and t on the segment from ``dE/dtheta`` (``de``, overwritten).  Returns
    the node where the energy first falls to ``e_min`` at or before ``t_end`` (a stall),
    else -1 (past ``t_end`` the energy is held at ``e_min``: those nodes are discarded)."""
    m = de.size
    _cumint(de, h, cum)
    stall = -1
    for i in range(m):
        e_new[i] = e0 + cum[i]
        if stall < 0 and e_new[i] <= e_min[i]:
            stall = i
    if stall >= 0:
        if y_t[stall] <= t_end:
            return stall
        for i in range(m):
            e_new[i] = max(e_new[i], e_min[i])
    for i in range(m):
        w_new[i] = math.sqrt(2.0 * e_new[i] / inertia[i])
        de[i] = 1.0 / w_new[i]
    _cumint(de, h, cum)
    for i in range(m):
        t_new[i] = t0 + cum[i]
    return -1


@_jit
def converge(t0, p0, e0, y_t, y_p, y_e, inertia, h, e_min, t_end, rtol, max_sweeps,
             air, eta_v, fmep, thr_kind, thr_t, thr_a, pos_s, pos_a, load_kind, load_s, load_t,
             g0, g1, varying, wa, wb, wc, burn, burnt_after, u_cyc, wiebe,
             slot_base, slot_map, ev_q, ev_s, ev_b, port_mass0, last_m,
             spark_kind, spark_const, spark_s, spark_l, spark_a,
             heat_on, axes, sizes, flat, offsets, rise_per_air, cutoff, last_cut, wm,
             loss_on, lw, laxes, lsizes, lflat, levo, raxes, rsizes, rflat, roffsets,
             w_prev, w_out, tau, f, mass, xn, yn, x_b, zf, ev_out, info):
    """The sweeps of one segment; ``y_t, y_p, y_e`` (guess in, result out) and the output
    arrays are written in place.  ``info[0]``: the last relative change, ``info[1]``: the
    node of a stall.  Returns ``(status, sweeps)``.  ``w_prev``: the speed at the node
    before node 0 (the segment before's; -1 at the run's start), for the events' speed in
    the segment's first step (:func:`_event_speed`).

    ``varying``: ``wa, wb, wc`` are the work ratios of ``C_unburnt, C_gain, D_burnt`` and the
    burnt fraction is computed in the ``burn`` window (else ``burnt_after``); otherwise
    ``wa, wb`` multiply X and Y directly.  A node of a cycle the fuel cut-off left without
    fuel (slot row 3) takes ``wm`` X, the misfire's shape.  ``loss_on``: the first-law
    wall loss (``lw`` its work ratios at the nodes, ``laxes .. levo`` the table of ``F``,
    ``raxes .. roffsets`` the table of ``r``; ``u_cyc`` given); ``zf`` (m, N): ``Z F`` at
    the nodes, out.
    """
    m = y_t.size
    n_cyl = slot_map.shape[1]
    thr = np.empty(m)                # the throttle area at the nodes
    r0 = np.empty(m)
    inv_w = np.empty(m)
    b = np.empty(m)
    phi = np.empty(m)
    work = np.empty(m)
    cum = np.empty(m)
    p_new = np.empty(m)
    e_new = np.empty(m)
    w_new = np.empty(m)
    t_new = np.empty(m)
    base = slot_base.copy()
    n_ev = ev_q.size
    # the burnt fraction's z beyond which a z^(m+1) >= 50 (> 56 ln 2, where libm's expm1
    # returns -1 exactly; the margin covers the rounding of this root)
    z_full = (50.0 / wiebe[0]) ** (1.0 / wiebe[2]) if wiebe[0] > 0.0 else np.inf
    err = np.inf
    renewed = False                  # the slope taken once more near the fixed point
    eta_w = np.empty(m)              # the volumetric efficiency at the nodes' speeds
    r1n = np.empty(m)                # the friction polynomial at the nodes' speeds
    # the throttle area of the last plate angle (the same angle: the same area, no cosine)
    ang_last = thr_a[0]
    area_last = _throttle_area(ang_last, air)
    # the gas term's node arrays cylinder by cylinder, the sparks of the burnt fractions
    # they hold (_gas_nodes)
    soc_done = np.full(base.shape[1], np.nan)
    slot_t = np.ascontiguousarray(slot_map.T)
    wa_t, wb_t = np.ascontiguousarray(wa.T), np.ascontiguousarray(wb.T)
    wm_t = np.ascontiguousarray(wm.T)
    if varying:
        wc_t, burn_t = np.ascontiguousarray(wc.T), np.ascontiguousarray(burn.T)
        burnt_after_t = np.ascontiguousarray(burnt_after.T)
        x_b_t = np.empty((n_cyl, m))
    else:
        wc_t, burn_t, burnt_after_t = wc, burn, burnt_after
        x_b_t = x_b
    u_cyc_t = np.ascontiguousarray(u_cyc.T) if (varying or loss_on) else u_cyc
    lw_t = np.ascontiguousarray(lw.T) if loss_on else lw
    zf_t = np.zeros((n_cyl, m)) if loss_on else zf
    for sweep in range(max_sweeps):
        # the arithmetic alone first (loops the compiler vectorizes; the same operations)
        for i in range(m):
            w_out[i] = math.sqrt(2.0 * y_e[i] / inertia[i])
            inv_w[i] = 1.0 / w_out[i]
        _poly_nodes(eta_v, w_out, eta_w)
        ang_last, area_last = _throttle_rates(y_t, y_p, w_out, eta_w, air, thr_kind, thr_t,
                                              thr_a, pos_s, pos_a, ang_last, area_last, thr,
                                              r0)
        new_slope = sweep < 2 or (not renewed and err < air[_RENEW])
        renewed = renewed or (new_slope and sweep >= 2)
        bad = _manifold_solve(new_slope, y_t, y_p, w_out, eta_w, inv_w,
                              thr, r0, air, h, p0, b, phi, work, cum, p_new, thr_kind, thr_t,
                              thr_a, pos_s, pos_a)
        if bad >= 0:
            info[0] = p_new[bad]
            info[1] = bad
            return 3, sweep + 1
        # crank-side torque: -tau_fr - tau_L
        _crank_torque(y_t, w_out, air, fmep, load_kind, load_s, load_t, cum, r1n, tau)
        # gas term: port mass, events, node values
        for i in range(m):
            wi = w_out[i]
            f[i] = eta_w[i] * air[_VD] * wi * p_new[i] / air[_DEN] / wi
        _cumint(f, h, cum)
        for i in range(m):
            mass[i] = port_mass0 + cum[i]
        if n_ev:
            _events(ev_q, ev_s, ev_b, y_t, p_new, w_out, f, mass, last_m, h, spark_kind,
                    spark_const, spark_s, spark_l, spark_a, heat_on, axes, sizes, flat,
                    offsets, rise_per_air, cutoff, last_cut, thr_kind, thr_t, thr_a, loss_on,
                    raxes, rsizes, rflat, roffsets, eta_v, ev_out, w_prev)
            for e in range(n_ev):
                base[0, e], base[1, e], base[2, e] = ev_out[1, e], ev_out[9, e], ev_out[3, e]
                base[3, e] = ev_out[8, e]
                base[4, e], base[5, e] = ev_out[10, e], math.log(max(ev_out[5, e], 1.0))
        _gas_nodes(slot_t, base, varying, burn_t, u_cyc_t, wiebe, z_full, burnt_after_t, wa_t,
                   wb_t, wc_t, wm_t, g0, g1, p_new, tau, x_b_t, work, soc_done, loss_on, lw_t,
                   laxes, lsizes, lflat, levo, zf_t)
        stall = _advance(work, h, e0, e_min, t0, y_t, t_end, inertia, cum, e_new, w_new,
                         t_new)
        if stall >= 0:
            info[1] = stall
            return 2, sweep + 1
        err = _change(w_new, w_out, p_new, y_p, t_new, y_t, t0)
        for i in range(m):
            y_t[i], y_p[i], y_e[i] = t_new[i], p_new[i], e_new[i]
        info[0] = err
        if err < rtol:
            for i in range(m):
                w_out[i] = w_new[i]
                for c in range(n_cyl):
                    # the charges of the nodes' cycles in the converged sweep
                    sl = slot_map[i, c]
                    xn[i, c], yn[i, c] = base[0, sl], base[1, sl]
                    if varying:
                        x_b[i, c] = x_b_t[c, i]
                    if loss_on:
                        zf[i, c] = zf_t[c, i]
            return 0, sweep + 1
    return 1, max_sweeps
