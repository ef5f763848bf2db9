"""Compiled right-hand side and fixed-step RK4 of the cranking engine
(:mod:`fpem.engine.cranking.simulation` builds the arguments; the equations are in its
docstring and in :mod:`fpem.engine.cranking.cylinder`).

State ``y = [theta, omega, m_1..m_n, T_1..T_n]`` (rad, rad/s, kg, K).  The mechanism's
``J(theta)``, ``J'(theta)/2``, ``s_b'(theta)`` and the cylinder volumes ``V_b(theta)`` come
from tables over one revolution (linear interpolation, periodic).  ``P`` holds the scalar
parameters at the indices named below.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["P_SIZE", "rhs", "rk4", "orifice_flow"]

(J_EXTRA, STALL, FREE, ENGAGE, T0, VISC, W_S, P_AMB, T_AMB, T_WALL, R_GAS, CV, CD, A_BB,
 A_PLUG, C_W, BORE, STROKE, AREA, IVC, EVO, P_CC) = range(22)
P_SIZE = 22
TWO_PI = 2.0 * math.pi


def _jit(fn):
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    except RuntimeError:          # no writable cache location
        return numba.njit(cache=False, nogil=True, error_model="numpy")(fn)


@_jit
def orifice_flow(p_up, t_up, p_dn, area, cd, r_gas, gamma):
    """Isentropic nozzle mass flow from ``p_up`` to ``p_dn`` (>= 0; ``p_dn <= p_up``), kg/s."""
    if area <= 0.0 or p_up <= p_dn:
        return 0.0
    pr = p_dn / p_up
    crit = (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))
    if pr < crit:
        psi = math.sqrt(gamma) * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (2.0 * (gamma - 1.0)))
    else:
        psi = math.sqrt(2.0 * gamma / (gamma - 1.0)
                        * (pr ** (2.0 / gamma) - pr ** ((gamma + 1.0) / gamma)))
    return cd * area * p_up / math.sqrt(r_gas * t_up) * psi


@_jit
def _exchange(p, temp, p_out, t_out, area, cd, r_gas, cv, gamma):
    """Mass flow into the cylinder (kg/s) and the energy term it adds to ``m cv dT/dt`` (W)
    through one orifice to a reservoir at ``p_out``, ``t_out``."""
    if p >= p_out:
        out = orifice_flow(p, temp, p_out, area, cd, r_gas, gamma)
        return -out, -out * r_gas * temp
    inflow = orifice_flow(p_out, t_out, p, area, cd, r_gas, gamma)
    return inflow, inflow * ((cv + r_gas) * t_out - cv * temp)


@_jit
def _interp(table, x_over_h, n_grid):
    k = math.floor(x_over_h)
    f = x_over_h - k
    i = int(k) % n_grid
    j = (i + 1) % n_grid
    return table[i] + f * (table[j] - table[i])


@_jit
def rhs(t, y, closed, P, J, HDJ, SP, VOL, fire, dy, pres):
    """``dy/dt`` of the state ``y`` with each cylinder's valves ``closed`` (frozen over a
    step); the cylinder pressures land in ``pres`` (Pa)."""
    n = fire.size
    n_grid = J.size
    h = TWO_PI / n_grid
    theta, omega = y[0], y[1]
    x = (theta % TWO_PI) / h
    r_gas, cv = P[R_GAS], P[CV]
    gamma = 1.0 + r_gas / cv
    sp_mean = P[STROKE] * abs(omega) / math.pi
    force_work = 0.0
    for b in range(n):
        vol = _interp(VOL[b], x, n_grid)
        s1 = _interp(SP[b], x, n_grid)
        dvol = -P[AREA] * s1 * omega
        if not closed[b]:
            pres[b] = P[P_AMB]
            dy[2 + b] = 0.0
            dy[2 + n + b] = 0.0
        else:
            m, temp = y[2 + b], y[2 + n + b]
            p = m * r_gas * temp / vol
            pres[b] = p
            dm, de = _exchange(p, temp, P[P_CC], P[T_AMB], P[A_BB], P[CD], r_gas, cv, gamma)
            dm2, de2 = _exchange(p, temp, P[P_AMB], P[T_AMB], P[A_PLUG], P[CD], r_gas, cv,
                                 gamma)
            q = 0.0
            if P[C_W] > 0.0:
                hc = (P[C_W] * 3.26 * P[BORE] ** -0.2 * (p / 1000.0) ** 0.8 * temp ** -0.55
                      * (2.28 * sp_mean) ** 0.8)
                q = hc * (2.0 * P[AREA] + 4.0 * vol / P[BORE]) * (temp - P[T_WALL])
            dy[2 + b] = dm + dm2
            dy[2 + n + b] = (-p * dvol - q + de + de2 - cv * temp * (dm + dm2)) / (m * cv)
        force_work += (pres[b] - P[P_CC]) * P[AREA] * s1
    j = _interp(J, x, n_grid) + P[J_EXTRA]
    hdj = _interp(HDJ, x, n_grid)
    tau = 0.0
    if t >= P[ENGAGE]:
        tau = P[STALL] * (1.0 - omega / P[FREE])
        if tau < 0.0:
            tau = 0.0
    tau -= P[T0] * math.tanh(omega / P[W_S]) + P[VISC] * omega
    dy[0] = omega
    dy[1] = (tau - hdj * omega * omega - force_work) / j


@_jit
def _valves(theta, P, fire, closed):
    """Which cylinders have both valves closed at ``theta`` (IVC <= cycle angle < EVO)."""
    n = fire.size
    for b in range(n):
        phi = (theta - fire[b] + TWO_PI) % (2.0 * TWO_PI) - TWO_PI
        closed[b] = P[IVC] <= phi < P[EVO]


@_jit
def _ambient_fill(theta, P, VOL, closed, y, n_grid, every):
    h = TWO_PI / n_grid
    x = (theta % TWO_PI) / h
    n = closed.size
    for b in range(n):
        if every or not closed[b]:
            vol = _interp(VOL[b], x, n_grid)
            y[2 + n + b] = P[T_AMB]
            y[2 + b] = P[P_AMB] * vol / (P[R_GAS] * P[T_AMB])


@_jit
def rk4(y0, t0, dt, n_steps, P, J, HDJ, SP, VOL, fire, out_t, out_y, out_p):
    """Fixed-step RK4 from ``(t0, y0)``; every step's time, state and cylinder pressures
    into ``out_t`` (n_steps + 1), ``out_y`` (n_steps + 1, 2 + 2n), ``out_p`` (.., n)."""
    n = fire.size
    m = y0.size
    y = y0.copy()
    closed = np.zeros(n, dtype=np.bool_)
    k1, k2, k3, k4 = (np.empty(m), np.empty(m), np.empty(m), np.empty(m))
    tmp = np.empty(m)
    pres = np.empty(n)
    t = t0
    # at rest every cylinder has leaked down to the ambient state
    _ambient_fill(y[0], P, VOL, closed, y, J.size, True)
    for i in range(n_steps + 1):
        _valves(y[0], P, fire, closed)
        _ambient_fill(y[0], P, VOL, closed, y, J.size, False)
        rhs(t, y, closed, P, J, HDJ, SP, VOL, fire, k1, pres)
        out_t[i] = t
        out_y[i, :] = y
        out_p[i, :] = pres
        if i == n_steps:
            break
        for q in range(m):
            tmp[q] = y[q] + 0.5 * dt * k1[q]
        rhs(t + 0.5 * dt, tmp, closed, P, J, HDJ, SP, VOL, fire, k2, pres)
        for q in range(m):
            tmp[q] = y[q] + 0.5 * dt * k2[q]
        rhs(t + 0.5 * dt, tmp, closed, P, J, HDJ, SP, VOL, fire, k3, pres)
        for q in range(m):
            tmp[q] = y[q] + dt * k3[q]
        rhs(t + dt, tmp, closed, P, J, HDJ, SP, VOL, fire, k4, pres)
        for q in range(m):
            y[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        t += dt
    return i
