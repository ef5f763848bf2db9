"""Compiled right-hand side and fixed-step RK4 of the cranking engine
(:mod:`fpem.engine.cranking.simulation` builds the arguments; the equations are in its
docstring and in :mod:`fpem.engine.cranking.cylinder`).

State ``y = [theta, omega, m_1..m_n, T_1..T_n, omega_a]`` (rad, rad/s, kg, K, rad/s), with
``omega_a`` the starter's armature speed referred to the crank (pinion speed / ratio).

The starter drives the ring gear through an overrunning (one-way) clutch: while it pushes,
armature and crank turn together, ``(J + J_r) omega' = tau_m(omega) + tau_rest`` with
``J_r = ratio^2 J_pinion``; when the crank would have to pull the armature along (the clutch
torque ``tau_m - J_r omega'`` would turn negative: an expansion stroke accelerating the
crank faster than the motor can follow) they part, the crank runs alone,
``J omega' = tau_rest``, and the armature, ``J_r omega_a' = tau_m(omega_a)``, until it catches
up again: then the two speeds merge conserving angular momentum.  The mode is decided at the
start of each step and held over it.  The mechanism's
``J(theta)``, ``J'(theta)/2``, ``s_b'(theta)`` and the cylinder volumes ``V_b(theta)`` come
from tables over one revolution (linear interpolation, periodic).  ``P`` holds the scalar
parameters at the indices named below.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["P_SIZE", "rhs", "rk4", "orifice_flow", "motor_torque"]

(J_EXTRA, STALL, FREE, ENGAGE, T0, VISC, W_S, P_AMB, T_AMB, T_WALL, R_GAS, CV, CD, A_BB,
 A_PLUG, C_W, BORE, STROKE, AREA, IVC, EVO, P_CC, J_ARM, RAMP) = range(24)
P_SIZE = 24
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
    """Mass flow into the cylinder (kg/s) and the enthalpy it carries in (W) through one
    orifice to a reservoir at ``p_out``, ``t_out`` (out: ``-mdot cp T``; in:
    ``mdot cp T_out``)."""
    cp = cv + r_gas
    if p >= p_out:
        out = orifice_flow(p, temp, p_out, area, cd, r_gas, gamma)
        return -out, -out * cp * temp
    inflow = orifice_flow(p_out, t_out, p, area, cd, r_gas, gamma)
    return inflow, inflow * cp * t_out


@_jit
def _interp(table, x_over_h, n_grid):
    k = math.floor(x_over_h)
    f = x_over_h - k
    i = int(k) % n_grid
    j = (i + 1) % n_grid
    return table[i] + f * (table[j] - table[i])


@_jit
def motor_torque(t, omega_a, P):
    """Starter torque on the crank at armature speed ``omega_a`` (crank-referred), N m: the
    line, 0 before engagement and above the free speed, ramped in linearly over ``RAMP`` s
    (the solenoid closing its contacts, the pinion meshing)."""
    if t < P[ENGAGE]:
        return 0.0
    tau = P[STALL] * (1.0 - omega_a / P[FREE])
    if tau < 0.0:
        tau = 0.0
    if P[RAMP] > 0.0 and t < P[ENGAGE] + P[RAMP]:
        tau *= (t - P[ENGAGE]) / P[RAMP]
    return tau


@_jit
def rhs(t, y, closed, engaged, P, J, HDJ, SP, VOL, fire, dy, pres):
    """``dy/dt`` of the state ``y`` with each cylinder's valves ``closed`` and the starter's
    clutch ``engaged`` (frozen over a step); the cylinder pressures land in ``pres`` (Pa)."""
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
    rest = -(P[T0] * math.tanh(omega / P[W_S]) + P[VISC] * omega) - hdj * omega * omega \
        - force_work
    k = 2 + 2 * n
    dy[0] = omega
    if engaged:
        dy[1] = (motor_torque(t, omega, P) + rest) / (j + P[J_ARM])
        dy[k] = dy[1]
    else:
        dy[1] = rest / j
        dy[k] = motor_torque(t, y[k], P) / P[J_ARM]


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
    into ``out_t`` (n_steps + 1), ``out_y`` (n_steps + 1, 3 + 2n), ``out_p`` (.., n)."""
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
    ka = 2 + 2 * n
    engaged = True
    j_crank = 0.0
    for i in range(n_steps + 1):
        _valves(y[0], P, fire, closed)
        _ambient_fill(y[0], P, VOL, closed, y, J.size, False)
        if P[J_ARM] > 0.0:
            if not engaged and y[ka] >= y[1]:
                # the armature catches the ring gear: one speed, momentum kept
                j_crank = _interp(J, (y[0] % TWO_PI) / (TWO_PI / J.size), J.size) + P[J_EXTRA]
                y[1] = (j_crank * y[1] + P[J_ARM] * y[ka]) / (j_crank + P[J_ARM])
                y[ka] = y[1]
                engaged = True
            if engaged:
                rhs(t, y, closed, True, P, J, HDJ, SP, VOL, fire, k1, pres)
                # the clutch's torque on the armature side: tau_m - J_r omega'
                if motor_torque(t, y[1], P) - P[J_ARM] * k1[1] < 0.0:
                    engaged = False
        rhs(t, y, closed, engaged, P, J, HDJ, SP, VOL, fire, k1, pres)
        out_t[i] = t
        out_y[i, :] = y
        out_p[i, :] = pres
        if i == n_steps:
            break
        for q in range(m):
            tmp[q] = y[q] + 0.5 * dt * k1[q]
        rhs(t + 0.5 * dt, tmp, closed, engaged, P, J, HDJ, SP, VOL, fire, k2, pres)
        for q in range(m):
            tmp[q] = y[q] + 0.5 * dt * k2[q]
        rhs(t + 0.5 * dt, tmp, closed, engaged, P, J, HDJ, SP, VOL, fire, k3, pres)
        for q in range(m):
            tmp[q] = y[q] + dt * k3[q]
        rhs(t + dt, tmp, closed, engaged, P, J, HDJ, SP, VOL, fire, k4, pres)
        for q in range(m):
            y[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        t += dt
    return i
