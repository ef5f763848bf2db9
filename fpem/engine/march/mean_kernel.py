"""The cycle-mean gas torque at one node of the step march (realizations a and MVEM).

:func:`mean_gas` is ``EngineParams.indicated_torques``' sum at one node, inlined into
:func:`fpem.engine.march.step_kernel.march`; :mod:`fpem.engine.march.mean_step` packs its
tables and runs the march (module docstring there).
"""

from __future__ import annotations

import math

import numba

from fpem.engine.cylinder.charge_kernel import _heat_release_ln
from fpem.engine.march.sweep_kernel import _interp, _spark_map

__all__ = ["mean_gas"]

_FOUR_PI = 4.0 * math.pi


@numba.njit(inline="always")
def mean_gas(k, p, w, t, eta_w, fired, fired_work, motored_work, work_table, work_axis,
             rise, spark_kind, spark_const, spark_s, spark_l, spark_a, heat_on, axes, sizes,
             flat, offsets):
    """``(tau_i - tau_p, its slope in P_man)`` at node ``k`` of state ``(P_man, omega) =
    (p, w)`` at time ``t`` (``eta_w = eta_v(omega)``; ``fired`` (m, N), or (1, 1): every
    cycle fired): ``EngineParams.indicated_torques``' sums, the cylinders in order."""
    adv = 0.0
    if spark_kind == 1:
        adv = _spark_map(w, p, spark_s, spark_l, spark_a)
    elif spark_kind == 2:
        adv = _interp(t, spark_s, spark_l)
    ln_x, ln_w = math.log(p), math.log(w)
    total = 0.0
    slope = 0.0
    for b in range(motored_work.shape[2]):
        if fired.shape[0] == 1 or fired[k, b]:
            if spark_kind == 0:
                adv = spark_const[b]
            soc = -(adv * (math.pi / 180.0))
            eta = _heat_release_ln(ln_x, ln_w, soc, b, axes, sizes, flat, offsets) \
                if heat_on else 1.0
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
