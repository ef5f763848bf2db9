"""The quasi-steady charge at one node of the step march.

:func:`mean_gas` is the cycle-mean gas torque of realizations a and MVEM,
``EngineParams.indicated_torques``' sum at one node (:mod:`fpem.engine.march.mean_step`
packs its tables and runs the march); :func:`quasi_steady_slots` is realization b's
quasi-steady charge (``charge="quasi-steady"``), the ``X, Y, soc`` that
``EngineParams.quasi_steady_rise`` gives the node's state.  Both are inlined into
:func:`fpem.engine.march.kernels.step_kernel.march`.
"""

from __future__ import annotations

import math

import numba

from fpem.engine.cylinder.charge_kernel import _heat_release_ln
from fpem.engine.march.kernels.sweep_kernel import spark_advance

__all__ = ["mean_gas", "quasi_steady_slots"]

_FOUR_PI = 4.0 * math.pi


@numba.njit(inline="always")
def _soc_eta(c, adv, ln_x, ln_w, spark_kind, spark_const, heat_on, axes, sizes, flat,
             offsets):
    """Cylinder ``c``'s spark ``soc`` (rad after firing TDC; a constant spark's own) and
    the tabulated ``eta_hr`` at ``(ln X, ln omega) = (ln_x, ln_w)`` (1 without heat
    transfer)."""
    if spark_kind == 0:
        adv = spark_const[c]
    soc = -(adv * (math.pi / 180.0))
    eta = _heat_release_ln(ln_x, ln_w, soc, c, axes, sizes, flat, offsets) if heat_on else 1.0
    return soc, eta


@numba.njit(inline="always")
def mean_gas(k, p, w, t, eta_w, fired, fired_work, motored_work, work_table, work_axis,
             rise, spark_kind, spark_const, spark_s, spark_l, spark_a, heat_on, axes, sizes,
             flat, offsets, calls):
    """``(tau_i - tau_p, its slope in P_man)`` at node ``k`` of state ``(P_man, omega) =
    (p, w)`` at time ``t`` (``eta_w = eta_v(omega)``; ``fired`` (m, N), or (1, 1): every
    cycle fired): ``EngineParams.indicated_torques``' sums, the cylinders in order."""
    adv = spark_advance(p, w, t, spark_kind, spark_s, spark_l, spark_a, calls)
    ln_x, ln_w = math.log(p), math.log(w)
    total = 0.0
    slope = 0.0
    for b in range(motored_work.shape[2]):
        if fired.shape[0] == 1 or fired[k, b]:
            soc, eta = _soc_eta(b, adv, ln_x, ln_w, spark_kind, spark_const, heat_on, axes,
                                sizes, flat, offsets)
            y = eta_w * p * rise[b] * eta
            if spark_kind == 0:
                c0, c1, c2 = fired_work[1, 0, b], fired_work[1, 1, b], fired_work[1, 2, b]
                c3 = fired_work[1, 3, b]
            else:                      # linear between the 0.5 deg spark grid's
                pos = min(max((soc - work_axis[0]) / work_axis[1], 0.0), work_axis[2])
                j = int(pos)
                u = pos - j
                lo = work_table[j, 1, 0, b]
                c0 = lo + u * (work_table[j + 1, 1, 0, b] - lo)
                lo = work_table[j, 1, 1, b]
                c1 = lo + u * (work_table[j + 1, 1, 1, b] - lo)
                lo = work_table[j, 1, 2, b]
                c2 = lo + u * (work_table[j + 1, 1, 2, b] - lo)
                lo = work_table[j, 1, 3, b]
                c3 = lo + u * (work_table[j + 1, 1, 3, b] - lo)
            total += (c0 + (c1 + c2) * p) + c3 * y
            # Y is proportional to P_man but for eta_hr's weak dependence (left out: the
            # slope only steers the corrections)
            slope += (c1 + c2) + c3 * y / p
        else:
            c1, c2 = motored_work[1, 1, b], motored_work[1, 2, b]
            total += motored_work[1, 0, b] + (c1 + c2) * p
            slope += c1 + c2
    return total / _FOUR_PI, slope / _FOUR_PI


@numba.njit(inline="always")
def quasi_steady_slots(p, w, t, eta_w, rise, spark_kind, spark_const, spark_s, spark_l,
                       spark_a, heat_on, axes, sizes, flat, offsets, base, calls):
    """Realization b's quasi-steady charge at a node of state ``(P_man, omega) = (p, w)``
    at time ``t`` into the slots ``base[:, c]`` of the cylinders: ``X = P_man``, ``Y =
    eta_v V_d,i P_man / (R T_man)`` times the rise per kg of air (``rise[c]`` per pascal
    of ``eta_v P_man``) and ``eta_hr`` at the node's spark, and ``soc``
    (:meth:`fpem.engine.params.EngineParams.quasi_steady_rise` at one node; no cut-off,
    no wall-loss term: ``GasForcing.gas_term``'s quasi-steady branch)."""
    adv = spark_advance(p, w, t, spark_kind, spark_s, spark_l, spark_a, calls)
    ln_x, ln_w = math.log(p), math.log(w)
    for c in range(rise.size):
        soc, eta = _soc_eta(c, adv, ln_x, ln_w, spark_kind, spark_const, heat_on, axes, sizes,
                            flat, offsets)
        base[0, c], base[1, c], base[2, c] = p, eta_w * p * rise[c] * eta, soc
        base[3, c] = base[4, c] = 0.0
        base[5, c] = ln_w
