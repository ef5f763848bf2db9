"""Compiled loops around the segment sweeps of :mod:`fpem.engine.march.kernels.sweep_kernel`: a
segment's first guess and the cylinder pressures of a converged segment, each the numpy
path's expressions in their order (the same numbers; :mod:`fpem.engine.march.segment_sweep`
calls them).  They call no other compiled function, so numba's disk cache of each stays
valid by this file alone.
"""

from __future__ import annotations

import math

# numba.njit(cache=True, nogil=True, error_model="numpy"), in memory when no cache location
# is writable (fpem.mechanism.kernels.CACHED then says so)
from fpem.mechanism.kernels import _jit

__all__ = ["pressures", "first_guess"]


@_jit
def pressures(a, b, cu, cg, db, x_b, xn, yn, p_man, varying, cut_on, cutn, cm, out):
    """``GasForcing.pressures``: ``a + b P_man + c X + d Y`` (varying spark:
    ``c = cu + x_b cg``, ``d = x_b db``; else ``cu, db`` are ``c, d``; ``c = cm`` on the
    nodes ``cutn`` of cycles without fuel), Pa, (m, N)."""
    for i in range(out.shape[0]):
        for k in range(out.shape[1]):
            if varying:
                c = cu[i, k] + x_b[i, k] * cg[i, k]
                d = x_b[i, k] * db[i, k]
            else:
                c, d = cu[i, k], db[i, k]
            if cut_on and cutn[i, k]:
                c = cm[i, k]
            out[i, k] = a[i, k] + b[i, k] * p_man[i] + c * xn[i, k] + d * yn[i, k]


@_jit
def first_guess(theta, inertia, t0, p0, e0, mode, a_t, a_p, a_e, b_t, b_p, b_e, y_t, y_p, y_e):
    """:meth:`fpem.engine.march.integrator._Run.first_guess` (the same expressions): ``mode`` 0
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
