"""The quadrature's correction at the breakpoints of a piecewise-linear throttle.

The manifold equation's integrand on a segment, ``g = (P_dot / omega - b P_man) / phi``
(:func:`fpem.engine.march.crank_grid.linear_solve`), follows the throttle area, so at a
breakpoint ``t_b`` of a :class:`fpem.engine.commands.inputs.ThrottleProfile` it has a kink
(the angle's slope changes) or a jump (a step: two breakpoints at one time).  The
fourth-order cumulative rule of :func:`fpem.engine.march.crank_grid.cumint` integrates
such a ``g`` only to ``O(h^2)`` (kink) or ``O(h)`` (jump) on the intervals whose stencil
straddles the breakpoint, and that error stays in ``P_man`` after it: on a sharp tip-in
it is the largest error left once the slope is smooth (9 Pa at 4 deg CA, issue 23).

Write ``g = g_s + J H(theta - theta_b) + K (theta - theta_b)_+`` with ``g_s`` smooth to
the first derivative; the rule integrates ``g_s`` to ``O(h^3)``, and the singular part is
known in closed form: :func:`throttle_kinks` adds its exact integral minus the rule's
integral of its nodal values to the cumulative integral, interval by interval near each
breakpoint (elsewhere the rule integrates it exactly).  ``theta_b`` is where the sweep's
time crosses ``t_b`` (linear between nodes, an ``O(h^2)`` position: an ``O(h^3)``
correction error); ``J``, ``K`` are the jumps of the throttle area and of its time
derivative through ``dP_dot/dA = k_man C_d p_amb sqrt(2 gamma / (gamma - 1)) beta(P_man)
/ sqrt(R T_amb)`` (eq. 3.21), divided by ``omega`` (``omega^2`` for the slope) and
``phi``, all at ``theta_b``.  A breakpoint where the throttle positioner holds the plate
(:mod:`fpem.engine.air.positioner`) on either side is left alone.

One function serves both sweeps: the compiled sweeps (:mod:`fpem.engine.march.kernels.sweep_kernel`)
call it compiled, the numpy sweeps (:class:`fpem.engine.march.run.Run`) its Python
original (``throttle_kinks.py_func``): the same operations on the same floats.  The step
march (:mod:`fpem.engine.march.kernels.step_kernel`) corrects each Adams-Moulton step the same
way (:func:`crossing`, :func:`kinks_known`, :func:`remember`, inlined there).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# numba.njit(cache=True, nogil=True, error_model="numpy"), in memory when no cache location
# is writable (fpem.mechanism.kernels.CACHED then says so)
from fpem.mechanism.kernels import _jit

__all__ = ["throttle_kinks", "crossing", "kinks_known", "remember"]

# the air path scalars of segment_sweep.SweepData.air used here (the indices of
# sweep_kernel's _K_MAN, _SCALE, _AREA, _EXP1, _EXP2, _CRIT, _P_AMB, _CHOKED)
_K_MAN, _SCALE, _AREA, _EXP1, _EXP2, _CRIT, _P_AMB, _CHOKED = 0, 1, 2, 3, 4, 5, 6, 12


@_jit
def _flow_factor(p, air):
    """``beta2`` of the throttle flow at ``P_man = p`` (airpath.pressure_ratio_function)."""
    pr = min(max(p / air[_P_AMB], 0.0), 1.0)
    if pr <= air[_CRIT]:
        return air[_CHOKED]
    return math.sqrt(max(pr ** air[_EXP1] - pr ** air[_EXP2], 0.0))


@_jit
def _singular(x, xb, jump, kink, h):
    """``J H(x - xb) + K h (x - xb)_+`` at the node ``x`` (node units)."""
    d = x - xb
    if d < 0.0:
        return 0.0
    return jump + kink * h * d


@_jit
def _interval_error(k, last, xb, jump, kink, h):
    """The exact integral of the singular part over interval ``k`` (nodes ``k - 1, k``)
    minus the rule's (the weights of crank_grid.cumint)."""
    if k == 1:
        rule = (9.0 * _singular(0.0, xb, jump, kink, h) + 19.0 * _singular(1.0, xb, jump, kink, h)
                - 5.0 * _singular(2.0, xb, jump, kink, h) + _singular(3.0, xb, jump, kink, h))
    elif k == last:
        x = float(last)
        rule = (_singular(x - 3.0, xb, jump, kink, h) - 5.0 * _singular(x - 2.0, xb, jump, kink, h)
                + 19.0 * _singular(x - 1.0, xb, jump, kink, h)
                + 9.0 * _singular(x, xb, jump, kink, h))
    else:
        x = float(k)
        rule = (13.0 * (_singular(x - 1.0, xb, jump, kink, h) + _singular(x, xb, jump, kink, h))
                - (_singular(x - 2.0, xb, jump, kink, h) + _singular(x + 1.0, xb, jump, kink, h)))
    hi = max(float(k) - xb, 0.0)           # the interval's part after the breakpoint,
    lo = max(float(k) - 1.0 - xb, 0.0)     # in node units: hi - lo
    exact = jump * h * (hi - lo) + 0.5 * kink * h * h * (hi * hi - lo * lo)
    return exact - rule * (h / 24.0)


@_jit
def _area(ang, air):
    """``airpath.throttle_area``, m^2."""
    return air[_AREA] * (1.0 - math.cos(ang * (math.pi / 180.0)))


@_jit
def _area_slope(ang, air):
    """d(throttle area)/d(angle), m^2/deg."""
    return air[_AREA] * math.sin(ang * (math.pi / 180.0)) * (math.pi / 180.0)


@_jit
def _plate_held(w, ang, pos_s, pos_a):
    """True where the throttle positioner's angle at ``w`` reaches ``ang``."""
    n = pos_s.size
    if n == 0:
        return False
    if w <= pos_s[0]:
        pos = pos_a[0]
    elif w >= pos_s[n - 1]:
        pos = pos_a[n - 1]
    else:
        j = 0
        while pos_s[j + 1] < w:
            j += 1
        pos = pos_a[j] + (pos_a[j + 1] - pos_a[j]) * (w - pos_s[j]) / (pos_s[j + 1] - pos_s[j])
    return pos >= ang


@_jit
def breakpoint_jump(j, jl, tb, w_b, p_b, phi_b, thr_t, thr_a, air):
    """The jump ``J`` and the kink ``K`` of the integrand at the profile's breakpoints
    ``j .. jl`` (one time ``tb``: a step when ``jl > j``), at the speed ``w_b``, manifold
    pressure ``p_b`` and integrating factor ``phi_b`` there (1: the step march's
    ``P_dot / omega``, :mod:`fpem.engine.march.kernels.step_kernel`)."""
    nb = thr_t.size
    a_lo, a_hi = thr_a[j], thr_a[jl]
    s_lo = (thr_a[j] - thr_a[j - 1]) / (tb - thr_t[j - 1]) if j > 0 else 0.0
    s_hi = (thr_a[jl + 1] - thr_a[jl]) / (thr_t[jl + 1] - tb) if jl + 1 < nb else 0.0
    gain = air[_K_MAN] * air[_SCALE] * _flow_factor(p_b, air) / (w_b * phi_b)
    jump = gain * (_area(a_hi, air) - _area(a_lo, air))
    kink = gain * (_area_slope(a_hi, air) * s_hi - _area_slope(a_lo, air) * s_lo) / w_b
    return jump, kink


@_jit
def throttle_kinks(y_t, y_p, w, phi, h, thr_t, thr_a, pos_s, pos_a, air, cum):
    """Add the correction of the module docstring to ``cum``, the cumulative integral of
    ``g`` from the segment's first node (``y_t, y_p, w, phi``: the sweep's time, manifold
    pressure, speed and integrating factor at the nodes; ``thr_t, thr_a``: the profile's
    breakpoints; ``pos_s, pos_a``: the positioner's table; ``air``: SweepData.air)."""
    m = y_t.size
    last = m - 1
    nb = thr_t.size
    inc = np.zeros(m)                            # the correction of each interval
    j = 0
    q = 0
    any_kink = False
    while j < nb:
        jl = j                                   # the last breakpoint at this time (a step)
        while jl + 1 < nb and thr_t[jl + 1] == thr_t[j]:
            jl += 1
        tb = thr_t[j]
        if tb > y_t[last]:
            break
        if tb > y_t[0]:
            a_lo, a_hi = thr_a[j], thr_a[jl]
            while y_t[q + 1] < tb:               # the interval (y_t[q], y_t[q + 1]] of tb
                q += 1
            s = (tb - y_t[q]) / (y_t[q + 1] - y_t[q])
            w_b = w[q] + s * (w[q + 1] - w[q])
            if not _plate_held(w_b, min(a_lo, a_hi), pos_s, pos_a):
                p_b = y_p[q] + s * (y_p[q + 1] - y_p[q])
                phi_b = phi[q] + s * (phi[q + 1] - phi[q])
                jump, kink = breakpoint_jump(j, jl, tb, w_b, p_b, phi_b, thr_t, thr_a, air)
                xb = q + s
                # the intervals whose stencil straddles the breakpoint (the rule is exact
                # for the singular part on every other)
                for k in range(max(1, q - 1), min(last, q + 4) + 1):
                    inc[k] += _interval_error(k, last, xb, jump, kink, h)
                any_kink = True
        j = jl + 1
    if any_kink:
        acc = 0.0
        for k in range(1, m):
            acc += inc[k]
            cum[k] += acc
    return any_kink


# --- the step march's correction (fpem.engine.march.kernels.step_kernel.march, inlined there): the
# same singular part, on each Adams-Moulton step whose stencil straddles a breakpoint
@numba.njit(inline="always")
def _step_error(k, xb, jump, kink, h):
    """The exact integral of the singular part over the step to node ``k`` minus the
    Adams-Moulton rule's of its nodal values (a breakpoint at ``xb``, node units)."""
    x = float(k)
    rule = (9.0 * _singular(x, xb, jump, kink, h) + 19.0 * _singular(x - 1.0, xb, jump, kink, h)
            - 5.0 * _singular(x - 2.0, xb, jump, kink, h)
            + _singular(x - 3.0, xb, jump, kink, h))
    hi = max(x - xb, 0.0)
    lo = max(x - 1.0 - xb, 0.0)
    exact = jump * h * (hi - lo) + 0.5 * kink * h * h * (hi * hi - lo * lo)
    return exact - rule * (h / 24.0)


@numba.njit(inline="always")
def kinks_known(k, kinks, h):
    """The correction of ``P_man`` at node ``k`` from the breakpoints found at earlier
    nodes and still inside the stencil."""
    fix = 0.0
    for i in range(kinks.shape[1]):
        if kinks[3, i] != 0.0 and kinks[0, i] > k - 3.0:
            fix += _step_error(k, kinks[0, i], kinks[1, i], kinks[2, i], h)
    return fix


@numba.njit(inline="always")
def crossing(k, t, p, w, jb, thr_t, thr_a, pos_s, pos_a, air, y_t, y_p, w_out, h, det):
    """The correction of ``P_man`` at node ``k`` (time ``t``) for the throttle breakpoint
    ``jb`` crossed since the node before (with those at the same time: a step); ``det``:
    its position, jump, kink and last index."""
    nb = thr_t.size
    jl = jb
    while jl + 1 < nb and thr_t[jl + 1] == thr_t[jb]:
        jl += 1
    tb = thr_t[jb]
    s_b = (tb - y_t[k - 1]) / (t - y_t[k - 1])
    w_b = w_out[k - 1] + s_b * (w - w_out[k - 1])
    p_b = y_p[k - 1] + s_b * (p - y_p[k - 1])
    jump = kink = 0.0
    if not _plate_held(w_b, min(thr_a[jb], thr_a[jl]), pos_s, pos_a):
        jump, kink = breakpoint_jump(jb, jl, tb, w_b, p_b, 1.0, thr_t, thr_a, air)
    det[0], det[1], det[2], det[3] = k - 1.0 + s_b, jump, kink, jl
    return _step_error(k, det[0], jump, kink, h)


@numba.njit(inline="always")
def remember(k, det, kinks):
    """Keep the breakpoint ``det`` found at node ``k`` for the next steps' corrections (in
    a slot whose breakpoint has left the stencil); returns the next breakpoint's index."""
    slot = kinks.shape[1] - 1
    for i in range(kinks.shape[1]):
        if kinks[3, i] == 0.0 or kinks[0, i] <= k - 3.0:
            slot = i
            break
    kinks[0, slot], kinks[1, slot], kinks[2, slot], kinks[3, slot] = det[0], det[1], det[2], 1.0
    return int(det[3]) + 1
