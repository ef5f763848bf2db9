"""Compiled step-by-step march of one crank-angle segment (realization b with either charge;
realizations a and MVEM through :mod:`fpem.engine.march.mean_step`).

:func:`march` solves the same equations as the fixed-point sweeps of
:mod:`fpem.engine.march.kernels.sweep_kernel` on the same crank-angle grid, but visits each node
once: ``t``, ``P_man``, ``E`` and the port mass advance from node to node by the
fourth-order Adams-Moulton rule

    y_k = y_(k-1) + h/24 (9 f_k + 19 f_(k-1) - 5 f_(k-2) + f_(k-3)),

implicit in ``f_k`` only, solved at each node by ordered corrections: ``P_man`` by Newton's
step on its own equation (the manifold equation's slope in ``P_man`` analytic, so its
stiffness near the ambient pressure costs nothing), then ``E`` with the pumping term at the
new ``P_man``, then ``t`` from the new ``E`` (``dt/dtheta = 1/omega(E)``: exact at once).
What the next correction would change then comes from the speed's change alone (through
the throttle and port flows per angle, the friction and the load), and it is predicted in
closed form (:func:`_next_change`; measured against the next correction on the users'
workload: within 1 % at 99 % of the nodes, and never off where it matters, the rest being
changes of 4e-12); below half of ``rtol`` the node is kept after one evaluation, with
that change made and the node's derivatives carried to the kept state on their tangents
(1.03 evaluations a node on the users' workload, against 2.2 for corrections to
convergence).  A node with events, a throttle breakpoint, a moving plate (of a profile: a
Python callable's plate is taken as fixed over the correction, which is not called for
it again) or the positioner in charge, or in the friction's sign region is corrected to
convergence (a change below ``rtol``).  Python callables of the throttle, load and spark
are called where the tables would be looked up (:mod:`fpem.engine.march.kernels.
input_calls`; kinds 2, 3 and 3).  The node's events at IVC (trapped air by cubic Hermite
interpolation of the port mass, the speed by the quadratic through the nodes before, at
and after the step (:func:`fpem.engine.march.kernels.sweep_kernel._event_speed`), the
spark of the schedule, the heat-release efficiency, the
overrun fuel cut-off) are computed when the node after the event is (or the node itself
when the event lies on it, :func:`_due`): every node before an IVC in its cycle has no
charge term (its shape coefficients are exactly zero, the open part), so the charges a
node needs are known when it is solved.  At a breakpoint of a throttle profile the
manifold equation's integrand jumps or kinks; as in :mod:`fpem.engine.march.kernels.kink_kernel`
its singular part is integrated in closed form and the rule's integral of its nodal values
taken off, on each of the (four) steps whose stencil straddles the breakpoint, so a
tip-in keeps the order (breakpoints within a run's first three steps are not corrected).  The burnt fraction, the throttle, the positioner, friction and
load are the sweeps' own functions, so the two marches differ only in the rule that
integrates the same right-hand sides (the sweeps' rule is the centred four-point rule on
the whole segment).

A run's first three nodes have no history: they are solved together on the four-point
rule of :func:`fpem.engine.march.crank_grid.cumint` (a sweep of four nodes), after which the
march carries the last four nodes' derivatives from segment to segment (``hist``), so the
segments' length does not change the result (to rounding).  The march stops at the first node at or past
``t_end`` (no node beyond it is solved).

The throttle look-up, the polynomials, the burnt fraction and the throttle area are the
sweeps' functions inlined (compiled calls cost the arrays' reference counts: the march
was 15 % slower with them called).

Why :func:`march` is one long loop: the node's evaluation reads some forty arrays and
scalars.  numba inlines a helper only below about thirty arguments (``inline="always"``
fails above), a helper called with the arrays costs their reference counts at every node
(the node's evaluation as a called function ran the march 5 times slower; keeping each
node's values through a helper of 25 arguments, 15 % slower; measured on the users'
workload), and an inlined evaluation taking them grouped in tuples ran it twice as slow;
so the evaluation and the keeping
are written out in the loop, and only helpers of few arguments are separate.

Those helpers are inlined, but numba's runtime still counted each array they take in and
out at every call (``NRT_incref``/``NRT_decref``: a call and an atomic add each; some
thirty a node).  :func:`march` is therefore compiled without the runtime
(:func:`fpem.mechanism.kernels._jit_without_refcounts`: it allocates nothing, its scratch
comes from the caller): the users' workload's march 4.80-4.92 -> 3.75-3.90 ms, about a
fifth less, with the same numbers bit for bit (docs/performance.md).

Status codes: 0 done, 1 a node's corrections did not converge, 2 stalled (``info[1]``: the
node), 3 a manifold pressure <= 0 (``info[0]``: its value, ``info[1]``: the node), 4 an
input's Python callable failed (:mod:`fpem.engine.march.kernels.input_calls`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fpem.engine.march.kernels.kink_kernel import crossing, kinks_known, remember
from fpem.engine.march.kernels import sweep_kernel as _sweep
from fpem.engine.march.kernels.sweep_kernel import _event, _positioner_free
from fpem.engine.cylinder.charge_kernel import loss_at, loss_axes
from fpem.engine.march.kernels.input_calls import call_input
from fpem.engine.march.kernels.mean_kernel import mean_gas, quasi_steady_slots
# the sweeps' look-up, polynomial, burnt fraction and throttle area, inlined into the node's
# loop (called, they cost the arrays' reference counts: three to five calls a correction)
_interp_from = numba.njit(inline="always")(_sweep._interp_from.py_func)
_poly = numba.njit(inline="always")(_sweep._poly.py_func)
_burnt_fraction = numba.njit(inline="always")(_sweep._burnt_fraction.py_func)
_throttle_area = numba.njit(inline="always")(_sweep._throttle_area.py_func)
# numba.njit(cache=True, nogil=True, error_model="numpy"), in memory when no cache location
# is writable (fpem.mechanism.kernels.CACHED then says so); the march without numba's
# runtime (no reference counts: march's docstring)
from fpem.mechanism.kernels import _jit, _jit_without_refcounts

__all__ = ["march", "BASE_ROWS"]

# the air path scalars (segment_sweep.SweepData.air), as in sweep_kernel
_K_MAN, _SCALE, _EXP1, _EXP2, _CRIT, _P_AMB, _IDLE, _VD, _DEN, _FSIGN, _CHOKED = \
    0, 1, 3, 4, 5, 6, 7, 8, 9, 11, 12

@numba.njit(inline="always")
def _manifold(beta1, p, w, air, eta_w):
    """The manifold equation's rate ``P_dot`` at one node and its slope in ``P_man``
    (``sweep_kernel._manifold_rate``'s expressions; the slope is that of the same formula:
    0 where the flow is choked or the pressure ratio is clipped at 1)."""
    pr = p / air[_P_AMB]
    prc = min(max(pr, 0.0), 1.0)
    dbeta = 0.0
    if prc <= air[_CRIT]:
        beta2 = air[_CHOKED]
    else:
        a1 = prc ** air[_EXP1]
        a2 = prc ** air[_EXP2]
        beta2 = math.sqrt(max(a1 - a2, 0.0))
        if 0.0 < pr < 1.0 and beta2 > 0.0:
            dbeta = (air[_EXP1] * a1 - air[_EXP2] * a2) / (prc * 2.0 * beta2 * air[_P_AMB])
    m_ai = air[_SCALE] * beta1 * beta2 + air[_IDLE]
    port = eta_w * air[_VD] * w / air[_DEN]
    m_ao = port * p
    return air[_K_MAN] * (m_ai - m_ao), air[_K_MAN] * (air[_SCALE] * beta1 * dbeta - port)


@numba.njit(inline="always")
def _poly_slope(c, x):
    """The derivative of ``_poly(c, x)`` in ``x`` (Horner)."""
    out = 0.0
    for i in range(c.size - 1, 0, -1):
        out = out * x + i * c[i]
    return out


@numba.njit(inline="always")
def _next_change(a, w, w1, p, p1, e1, dt_it, dt_step, r_dot, newton, fk, air, eta_v, fmep,
                 g1k, dload, load_kind):
    """After a node's first correction from ``(P_man, omega) = (p, w)`` to ``(p1, w1)``
    (``E`` to ``e1``, the time by ``dt_it``; the step's time ``dt_step``; ``newton``: the
    Newton step's slope ``1 - a P_dot'/omega``): the relative
    change the next correction would make, predicted, the changes themselves, and the
    derivatives' partials in omega at fixed ``P_man`` that carry the node's values to the
    new state: ``(change, dP_man, dE, dt, d(P_dot/omega)/domega, the crank-side torque's
    change, d(port flow per angle)/domega)``.

    The corrections are ordered (``P_man`` by Newton's step with its own slope, then ``E``
    with the pumping term at the new ``P_man``, then ``t`` exactly from ``E``), so what
    the next correction changes comes from the speed's change alone, through the manifold
    equation (the throttle flow per angle, the port flow's volumetric efficiency) and the
    friction and load torques (a load of time: through the time's change; ``dload``: the
    table's slope, or a callable's change itself, ``load_kind`` 3).  Valid where the
    throttle plate, the positioner and the friction's sign are fixed (the caller checks)."""
    k_man = air[_K_MAN]
    dfk = _poly_slope(eta_v, w) * air[_VD] * p / air[_DEN]
    # P_dot / omega = K m_ai / omega - K fk, with K m_ai = r_dot + K fk omega
    dq = -(r_dot + k_man * fk * w) / (w * w) - k_man * dfk
    dw = w1 - w
    dtq_dw = -air[_VD] * _poly_slope(fmep, w) / (4.0 * math.pi)
    dtq = dtq_dw * dw
    if load_kind == 1:
        dtq -= dload * dw
    elif load_kind == 2:
        dtq -= dload * dt_it
    elif load_kind == 3:                      # a callable's: its change itself
        dtq -= dload
    dp2 = a * dq * dw / newton
    de2 = a * (dtq + g1k * dp2)
    dt2 = -0.5 * a * de2 / (e1 * w1)          # a d(1/omega) = -a dE / (2 E omega)
    est = max(abs(dp2) / p1, abs(de2) / e1, abs(dt2) / dt_step)
    return est, dp2, de2, dt2, dq, dtq, dfk


@numba.njit(inline="always")
def _gas(k, p, tau, g0, g1, varying, wa, wb, wc, burn, burnt_after, u_cyc, wiebe, z_full,
         base, slot_map, wm, x_b, xb_soc, loss_on, lw, laxes, lsizes, lflat, levo, zf):
    """``dE/dtheta`` at node ``k`` (``sweep_kernel._gas_nodes`` at one node: the cylinders'
    terms summed in their order); the burnt fractions into ``x_b[k]``, each computed again
    only when its cycle's spark changed (``xb_soc[c]``: the spark it holds, NaN: none);
    with ``loss_on`` the first-law wall loss ``- lw Z F``, ``Z F`` into ``zf[k]``."""
    total = 0.0
    for c in range(slot_map.shape[1]):
        sl = slot_map[k, c]
        x, y, soc = base[0, sl], base[1, sl], base[2, sl]
        if varying:
            if burn[k, c]:
                if soc != xb_soc[c]:
                    x_b[k, c] = _burnt_fraction(u_cyc[k, c], soc, wiebe, z_full)
                    xb_soc[c] = soc
                xb = x_b[k, c]
            else:
                xb = burnt_after[k, c]
                x_b[k, c] = xb
            term = wa[k, c] * x + xb * (wb[k, c] * x + wc[k, c] * y)
        else:
            term = wa[k, c] * x + wb[k, c] * y
        if base[3, sl] != 0.0:
            term = wm[k, c] * x
            if loss_on:
                zf[k, c] = 0.0
        elif loss_on:
            v = 0.0
            if base[4, sl] != 0.0 and u_cyc[k, c] <= levo[1]:
                # charge_kernel.loss_integral, its cycle's table positions kept in the slot
                v = base[4, sl] * loss_at(u_cyc[k, c], soc, levo[0], int(base[6, sl]),
                                          base[7, sl], int(base[8, sl]), base[9, sl], c,
                                          laxes, lsizes, lflat)
                term = term - lw[k, c] * v
            zf[k, c] = v
        total = term if c == 0 else total + term
    return g0[k] + g1[k] * p + total + tau


@numba.njit(inline="always")
def _keep_loss_axes(base, sl, laxes, lsizes):
    """The wall-loss table's positions of slot ``sl``'s speed and spark into ``base[6:10,
    sl]`` (:func:`fpem.engine.cylinder.charge_kernel.loss_axes`: a cycle's own, looked up
    once for its slot instead of at each of its nodes; 8-10 % of the march on the users'
    workload, the same numbers)."""
    if base[4, sl] != 0.0:
        j, a, i, b = loss_axes(base[5, sl], base[2, sl], laxes, lsizes)
        base[6, sl], base[7, sl], base[8, sl], base[9, sl] = j, a, i, b


#: rows of the march's slot scratch ``base``: the slots' six (``slot_base``) and the
#: wall-loss table's positions of each slot's cycle (:func:`_keep_loss_axes`)
BASE_ROWS = 10


@_jit
def _due(ev_q, ev_s, ev_b, varying, wa, wb, wc, wm):
    """The node at which each event is solved: the first node whose charge term uses it.
    That is ``q + 1`` for an event inside the interval ``(q, q + 1]``, unless node ``q``
    already has a charge term for the event's cylinder: the event lies on the node (its
    fraction ``s`` is 0, or a rounding above it where the tables' angles and the events'
    differ in the last bits), and it is solved at ``q`` from that node's values."""
    n_ev = ev_q.size
    due = np.empty(n_ev, np.int64)
    for e in range(n_ev):
        q, b = ev_q[e], ev_b[e]
        used = wa[q, b] != 0.0 or wb[q, b] != 0.0
        if varying:
            used = used or wc[q, b] != 0.0
        if wm.shape[0] > 1:
            used = used or wm[q, b] != 0.0
        due[e] = q if (ev_s[e] == 0.0 or used) else q + 1
    return due


# the four-point rule of crank_grid.cumint on nodes 0..3, in units of h/24: node k's
# weights of f_0 .. f_3 (the run's first three nodes, solved together)
_START_W = np.array([[9.0, 19.0, -5.0, 1.0], [8.0, 32.0, 8.0, 0.0], [9.0, 27.0, 27.0, 9.0]])


@numba.njit(inline="always")
def _known(k, start, der, hist, y_t, y_p, y_e, mass, h, c, pred):
    """The known part ``c`` of node ``k``'s rule (rows t, P_man, E, port mass) and the
    weight of its own derivative; returns ``(weight, t, P_man, E)``, the corrections' start:
    the current values on the run's first three nodes (the four-point rule, solved
    together), else Adams-Moulton's known terms and the derivatives' cubic extrapolation
    (``pred``)."""
    if start:
        wk = _START_W[k - 1]
        for r in range(4):
            acc = 0.0
            for jj in range(4):
                if jj != k:
                    acc += wk[jj] * der[r, jj]
            c[r] = acc * (h / 24.0)
        c[0] += y_t[0]
        c[1] += y_p[0]
        c[2] += y_e[0]
        c[3] += mass[0]
        return wk[k] * h / 24.0, y_t[k], y_p[k], y_e[k]
    for r in range(4):
        f1 = der[r, k - 1] if k >= 1 else hist[r, 3 + k]
        f2 = der[r, k - 2] if k >= 2 else hist[r, 2 + k]
        f3 = der[r, k - 3] if k >= 3 else hist[r, 1 + k]
        f4 = der[r, k - 4] if k >= 4 else hist[r, k]
        c[r] = (19.0 * f1 - 5.0 * f2 + f3) * (h / 24.0)
        pred[r] = 4.0 * f1 - 6.0 * f2 + 4.0 * f3 - f4
    c[0] += y_t[k - 1]
    c[1] += y_p[k - 1]
    c[2] += y_e[k - 1]
    c[3] += mass[k - 1]
    a9 = 9.0 * h / 24.0
    t, p, e = c[0] + a9 * pred[0], c[1] + a9 * pred[1], c[2] + a9 * pred[2]
    if not (p > 0.0 and e > 0.0):
        t, p, e = y_t[k - 1] + h * der[0, k - 1], y_p[k - 1], y_e[k - 1]
    return a9, t, p, e


@_jit_without_refcounts
def march(t0, p0, e0, hist, n_hist, w_prev, kinks, y_t, y_p, y_e, inertia, h, e_min, t_end, tol,
          max_iter, air, eta_v, fmep, thr_kind, thr_t, thr_a, pos_s, pos_a, load_kind, load_s,
          load_t, g0, g1, varying, wa, wb, wc, burn, burnt_after, u_cyc, wiebe,
          slot_base, slot_map, ev_q, ev_s, ev_b, due, port_mass0, last_m,
          spark_kind, spark_const, spark_s, spark_l, spark_a,
          heat_on, axes, sizes, flat, offsets, rise_per_air, cutoff, last_cut, wm,
          loss_on, lw, laxes, lsizes, lflat, levo, raxes, rsizes, rflat, roffsets,
          mode, fired, fired_work, motored_work, work_table, work_axis, rise, calls,
          base, xb_soc, work, w_out, tau, f, mass, xn, yn, x_b, zf, ev_out, der, info):
    """March one segment node by node from ``(t0, P_man0, E0)`` at node 0.

    ``hist`` (5, 5): the derivatives (rows dt/dtheta, dP_man/dtheta, dE/dtheta, port mass
    per angle) and the crank-side torque at the four nodes before node 0 and at node 0 (the
    last of the segment before), when ``n_hist`` is 5; otherwise the first three nodes are
    solved together (the run's start).  ``w_prev``: the speed at the node before node 0
    (the segment before's, ``GasForcing.w_before``; -1 at the run's start), for an event in
    the first step (:func:`fpem.engine.march.kernels.sweep_kernel._event_speed`).
    ``kinks`` (4, K): the throttle breakpoints still
    inside the rule's stencil (rows: position in node units, jump, kink, used; K >= 3), in
    and out (out: relative to the segment's last node).  ``due``: each event's node
    (:func:`_due`).  ``mode``: 0 realization b with the conserved charge; 1 realizations a
    and MVEM, whose gas term is :func:`fpem.engine.march.kernels.mean_kernel.mean_gas` of ``fired
    .. rise`` at the node's state (``g0`` the weights' work per angle; no events, charges
    or wall loss); 2 realization b with the quasi-steady charge, each cylinder's slot
    (``slot_map[k, c] = c``, no events) holding the charge the node's state traps
    (:func:`fpem.engine.march.kernels.mean_kernel.quasi_steady_slots`, ``rise`` per cylinder).
    ``calls``: :class:`fpem.engine.march.kernels.input_calls.InputCalls`' ``addresses``, the
    callables of a throttle of kind 2, a load of kind 3, a spark of kind 3 (status 4 once
    one failed).
    Modes 1 and 2 correct every node to convergence (:func:`_next_change` assumes the
    conserved charge's coupling); mode 0 does not read ``fired .. rise``.  ``base``
    (:data:`BASE_ROWS`, the slots of ``slot_base``), ``xb_soc`` (N), ``work`` (3, 4):
    scratch, overwritten (the march allocates nothing).  The outputs are those of
    :func:`fpem.engine.march.kernels.sweep_kernel.converge` (``y_t, y_p, y_e`` written, not read),
    plus ``der`` (4, m): the derivatives at the nodes.  ``info[0]``: a non-positive
    pressure or the last change, ``info[1]``: the node of a stall, of that pressure or of
    no convergence, ``info[2]``: the last node solved (the first at or past ``t_end``, else
    the segment's last).  Returns ``(status, evaluations)``."""
    m = y_t.size
    # the port flow per angle's constant and, at each node, 2 / J: divisions taken out of
    # the corrections (they were five of a node's some twenty-five; about 6 % of the march,
    # A/B on the users' workload; the numbers move by rounding, 5e-15 relative)
    vd_den = air[_VD] / air[_DEN]
    n_cyl = slot_map.shape[1]
    n_ev = ev_q.size
    z_full = (50.0 / wiebe[0]) ** (1.0 / wiebe[2]) if wiebe[0] > 0.0 else np.inf
    free = -np.inf
    if pos_s.size and thr_kind != 2:
        lowest = thr_a[0]              # (np.min needs numba's runtime)
        if thr_kind != 0:
            for i in range(1, thr_a.size):
                lowest = min(lowest, thr_a[i])
        free = _positioner_free(lowest, pos_s, pos_a)
    # the look-ups' intervals and slopes at the node before (throttle, positioner, load),
    # the last plate angle and its area
    j_t = j_w = j_l = -1
    s_t = s_w = s_l = 0.0
    ang_last = thr_a[0]
    area_last = _throttle_area(ang_last, air)
    # the scratch (the march allocates nothing: it runs without numba's runtime): the
    # slots' values as the events fill them, the burnt fractions' sparks, the rule's known
    # part, the derivatives' extrapolation, a breakpoint found at the node (xb, jump,
    # kink, jl)
    for r in range(slot_base.shape[0]):
        for sl in range(slot_base.shape[1]):
            base[r, sl] = slot_base[r, sl]
    if loss_on:
        for sl in range(slot_base.shape[1]):
            _keep_loss_axes(base, sl, laxes, lsizes)
    c, pred, det = work[0], work[1], work[2]
    for r in range(4):
        c[r] = pred[r] = det[r] = 0.0
    # the throttle profile's next breakpoint after t0
    nb = thr_t.size if thr_kind == 1 else 0
    jb = 0
    while jb < nb and thr_t[jb] <= t0:
        jb += 1
    prev, cut = last_m, last_cut != 0.0
    ev_next = 0
    evals = 0
    info[2] = m - 1
    start = n_hist < 5                 # solving nodes 1-3 together
    if start and m < 4:
        info[1] = 0
        return 1, 0
    sweep_err = 0.0
    sweeps = 0
    k = 0
    while k < m:
        fix = 0.0                      # the corrections of P_man for known breakpoints
        if k == 0:
            a, t, p, e = 0.0, t0, p0, e0
            c[3] = port_mass0
        else:
            a, t, p, e = _known(k, start, der, hist, y_t, y_p, y_e, mass, h, c, pred)
            if not start:
                fix = kinks_known(k, kinks, h)
        for cc in range(n_cyl):
            xb_soc[cc] = np.nan
        two_j = 2.0 / inertia[k]
        det[3] = -1.0
        converged = False
        err = 0.0
        prev_k, cut_k = prev, cut
        w = w_new = r_dot = slope = de = fk = tq = m_k = g1k = 0.0
        for it in range(max_iter):
            # --- the right-hand sides at (t, p, e) (one node of the sweeps' functions)
            if it == 0:
                w = math.sqrt(e * two_j)
            else:                      # the last correction's omega(E) (the same bits;
                w = w_new              # computing it again made the march 6 % slower)
            eta_w = _poly(eta_v, w)
            if thr_kind == 0:
                ang = thr_a[0]
            elif thr_kind == 1:
                ang, j_t, s_t = _interp_from(t, thr_t, thr_a, j_t, s_t)
            else:                      # a callable's
                ang = call_input(calls[0], t, 0.0, 0.0)
            plate = ang                # the throttle's own angle (without the positioner)
            if pos_s.size and not w <= free:
                pos, j_w, s_w = _interp_from(w, pos_s, pos_a, j_w, s_w)
                ang = max(ang, pos)
            if ang != ang_last:
                ang_last = ang
                area_last = _throttle_area(ang, air)
            r_dot, slope = _manifold(area_last, p, w, air, eta_w)
            sign = 1.0 if w > 20.0 * air[_FSIGN] else math.tanh(w / air[_FSIGN])
            fr = sign * air[_VD] * _poly(fmep, abs(w)) / (4.0 * math.pi)
            if load_kind == 0:
                load = load_t[0]
            elif load_kind == 3:       # a callable's
                load = call_input(calls[1], t, w, 0.0)
            else:
                load, j_l, s_l = _interp_from(w if load_kind == 1 else t, load_s, load_t,
                                              j_l, s_l)
                if load_kind == 2:
                    load = load + 0.0 * w
            tq = -fr - load
            fk = eta_w * vd_den * p     # the port flow m_ao = fk omega, per angle
            m_k = c[3] + a * fk
            prev_k, cut_k = prev, cut
            e_i = ev_next
            while e_i < n_ev and due[e_i] == k:
                q = ev_q[e_i]
                w_b = -1.0             # the speed at node q - 1 (the event's quadratic)
                if due[e_i] == q:      # the event on the node itself: its values alone
                    t_q, p_q, w_q, m_q, f_q = t, p, w, m_k, fk
                else:
                    t_q, p_q, w_q, m_q, f_q = y_t[q], y_p[q], w_out[q], mass[q], f[q]
                    w_b = w_out[q - 1] if q >= 1 else w_prev
                prev_k, cut_k = _event(q, ev_s[e_i], ev_b[e_i], h, t_q, p_q, w_q, m_q, f_q,
                                       t, p, w, m_k, fk, prev_k, cut_k, spark_kind,
                                       spark_const, spark_s, spark_l, spark_a, heat_on, axes,
                                       sizes, flat, offsets, rise_per_air, cutoff, thr_kind,
                                       thr_t, thr_a, loss_on, raxes, rsizes, rflat, roffsets,
                                       eta_v, ev_out, e_i, calls, w_b)
                base[0, e_i], base[1, e_i] = ev_out[1, e_i], ev_out[9, e_i]
                base[2, e_i], base[3, e_i] = ev_out[3, e_i], ev_out[8, e_i]
                base[4, e_i], base[5, e_i] = ev_out[10, e_i], math.log(max(ev_out[5, e_i], 1.0))
                if loss_on:
                    _keep_loss_axes(base, e_i, laxes, lsizes)
                e_i += 1
            if mode == 1:              # realizations a and MVEM: the cycle-mean torques
                gas, g1k = mean_gas(k, p, w, t, eta_w, fired, fired_work, motored_work,
                                    work_table, work_axis, rise, spark_kind, spark_const,
                                    spark_s, spark_l, spark_a, heat_on, axes, sizes, flat,
                                    offsets, calls)
                de = g0[k] + gas + tq
            else:
                if mode == 2:          # the quasi-steady charge: the node's own, per slot
                    quasi_steady_slots(p, w, t, eta_w, rise, spark_kind, spark_const, spark_s,
                                       spark_l, spark_a, heat_on, axes, sizes, flat, offsets,
                                       base, calls)
                de = _gas(k, p, tq, g0, g1, varying, wa, wb, wc, burn, burnt_after, u_cyc,
                          wiebe, z_full, base, slot_map, wm, x_b, xb_soc, loss_on, lw, laxes,
                          lsizes, lflat, levo, zf)
                g1k = g1[k]
                if mode == 2:          # its terms are proportional to P_man (but eta_hr)
                    g1k += (de - g0[k] - g1[k] * p - tq) / p
            evals += 1
            if calls[3] != 0:          # a callable failed (its exception waits in Python)
                info[1] = k
                return 4, evals
            if k == 0:
                converged = True
                break
            found = 0.0
            det[3] = -1.0
            if not start and jb < nb and thr_t[jb] <= t:
                found = crossing(k, t, p, w, jb, thr_t, thr_a, pos_s, pos_a, air, y_t, y_p,
                                 w_out, h, det)
            # Newton's step for P_man; then E with the pumping term at the new P_man, and t
            # from the new E (its equation is dt/dtheta = 1/omega(E): exact at once)
            a_w = a / w
            g = p - c[1] - fix - found - a_w * r_dot
            newton = 1.0 - a_w * slope      # the step's slope in P_man
            p_new = p - g / newton
            e_new = c[2] + a * (de + g1k * (p_new - p))
            if not (p_new > 0.0 and e_new > 0.0):
                # the stall's or the pressure's node at the time the corrections reached
                t_new = c[0] + a / w
                y_t[k] = t_new if t_new > y_t[k - 1] else t
                info[0], info[1] = p_new, k
                return 3 if not p_new > 0.0 else 2, evals
            w_new = math.sqrt(e_new * two_j)
            t_new = c[0] + a / w_new
            err = max(abs(p_new - p) / p_new, abs(e_new - e) / e_new,
                      abs(t_new - t) / (t_new - y_t[k - 1]))
            if it == 0 and not start and mode == 0 and det[3] < 0.0 and ang == plate \
                    and w > 20.0 * air[_FSIGN]:
                # the next correction's change, predicted from the speed's change (the only
                # coupling the ordered corrections leave, :func:`_next_change`).  Below half
                # the tolerance on a node without events (their values are the evaluated
                # state's), or wherever this change is below the tolerance, the node is kept
                # with the next change made and its derivatives carried to the corrected
                # state on their tangents (where the throttle plate stays put)
                if thr_kind == 1:
                    ang1, j_t, s_t = _interp_from(t_new, thr_t, thr_a, j_t, s_t)
                else:
                    # a callable's plate is taken as fixed over the first correction's change
                    # of time (t_new - t, the extrapolation's error: a small fraction of the
                    # step's time), so a jump of the callable inside it moves by that much;
                    # not called again, which halves its calls (U1 with an np.interp
                    # callable: 102.8 -> 61.3 ms; tests/engine/march/kernels/test_input_calls.py
                    # holds the march to the tables' runs and the fine grid either way).  A
                    # profile's breakpoints are corrected in closed form and must be seen
                    ang1 = plate
                dload = 0.0
                if load_kind == 3:     # a callable's change, called at the corrected state
                    dload = call_input(calls[1], t_new, w_new, 0.0) - load
                elif load_kind != 0 and load_s[0] < (w if load_kind == 1 else t) < load_s[-1]:
                    dload = s_l
                est, dp2, de2, dt2, dq, dtq, dfk = _next_change(
                    a, w, w_new, p, p_new, e_new, t_new - t, t_new - y_t[k - 1], r_dot, newton,
                    fk, air, eta_v, fmep, g1k, dload, load_kind)
                if ang1 == plate and (err < tol or (est < 0.5 * tol and e_i == ev_next)):
                    dw, dp = w_new - w, p_new - p
                    r_dot = ((r_dot + slope * dp) / w + dq * dw) * w_new
                    tq += dtq
                    de += g1k * dp + dtq
                    fk = fk * (p_new / p) + dfk * dw
                    m_k = c[3] + a * fk
                    w = w_new
                    # the state with that next change made (the node as the next
                    # correction would leave it, to second order)
                    t, p, e = t_new + dt2, p_new + dp2, e_new + de2
                    converged = True
                    break
            t, p, e = t_new, p_new, e_new
            if start or err < tol:
                converged = True
                break
        if not converged:
            info[0], info[1] = err, k
            return 1, evals
        # --- keep the node: its state and its last evaluation's values
        y_t[k], y_p[k], y_e[k] = t, p, e
        w_out[k] = math.sqrt(e * two_j)
        tau[k], f[k], mass[k] = tq, fk, m_k
        der[0, k], der[1, k], der[2, k], der[3, k] = 1.0 / w, r_dot / w, de, fk
        if k == 0 and not start:
            # the last node of the segment before, as solved there (one march whatever
            # the segments)
            for r in range(4):
                der[r, 0] = hist[r, 4]
            f[0], tau[0] = hist[3, 4], hist[4, 4]
        if mode != 1:
            for cc in range(n_cyl):
                sl = slot_map[k, cc]
                xn[k, cc], yn[k, cc] = base[0, sl], base[1, sl]
        prev, cut = prev_k, cut_k
        while ev_next < n_ev and due[ev_next] == k:
            ev_next += 1
        if det[3] >= 0.0:
            jb = remember(k, det, kinks)
        # --- the next node
        if k == 0:
            if start:                  # nodes 1-3 from constant speed
                _start_guess(t0, p0, e0, h, inertia, port_mass0, y_t, y_p, y_e, mass, w_out,
                             der)
            k = 1
            continue
        if start:
            sweep_err = max(sweep_err, err)
            if k < 3:
                k += 1
                continue
            sweeps += 1
            if sweep_err >= tol:
                if sweeps >= 4 * max_iter:
                    info[0], info[1] = sweep_err, 3
                    return 1, evals
                sweep_err = 0.0        # another sweep over nodes 1-3
                prev, cut = last_m, last_cut != 0.0
                ev_next = 0
                k = 1
                continue
            start = False
            while jb < nb and thr_t[jb] <= y_t[3]:
                jb += 1              # (breakpoints in the first three steps are not seen)
            for kk in range(1, 4):
                if y_e[kk] <= e_min[kk] and y_t[kk] <= t_end:
                    info[1] = kk
                    return 2, evals
                if y_t[kk] >= t_end:
                    info[2] = kk
                    return 0, evals
            k = 4
            continue
        if e <= e_min[k] and t <= t_end:
            info[1] = k
            return 2, evals
        if t >= t_end:
            info[2] = k
            break
        k += 1
    last = int(info[2])
    for i in range(kinks.shape[1]):    # the breakpoints' positions from the last node
        kinks[0, i] -= last
    return 0, evals


@numba.njit(inline="always")
def _start_guess(t0, p0, e0, h, inertia, port_mass0, y_t, y_p, y_e, mass, w_out, der):
    """Nodes 1-3 of a run's start at constant speed, with node 0's derivatives."""
    for k in range(1, 4):
        y_t[k] = t0 + k * h / w_out[0]
        y_p[k] = p0
        y_e[k] = e0 * inertia[k] / inertia[0]
        mass[k] = port_mass0
        for r in range(4):
            der[r, k] = der[r, 0]
