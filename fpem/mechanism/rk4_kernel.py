"""Compiled RK4 of the reduced mechanism under a tabulated force law
(:class:`fpem.mechanism.forcelaw.CycleTable`): the loop of
``fpem.mechanism.simulation.simulate_mechanism_rk4`` without a Python call per stage.

The law is evaluated with the expressions of the one-state paths of
``fpem.engine.march.pressure_law.PressureForceLaw`` in their order, and the acceleration by
:func:`fpem.mechanism.kernels.acceleration_one`, so the compiled and the Python loops
give the same trajectory.  Cached on disk as the kernels of :mod:`fpem.mechanism.kernels`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fpem.mechanism.kernels import _jit, acceleration_one

__all__ = ["rk4_table"]

_TWO_PI = 2.0 * math.pi
_FOUR_PI = 4.0 * math.pi


@numba.njit(inline="always")
def _law_forces(theta, table, motored, phi, never, events, forces):
    """Forces of a cycle table (cubic Hermite rows) into ``forces``, a cylinder whose cycle
    does not burn from ``motored`` (when ``motored`` has rows).

    The expressions of ``PressureForceLaw.piston_forces`` (its one-state path):
    ``x = (theta mod 4 pi) / h``, interval ``i = min(int(x), n - 1)``, weights of (value,
    h slope) at both ends; cylinder ``b`` burns unless ``never[b]`` or ``(b, k)`` is a row
    of ``events`` (0-based cylinder), ``k = floor((theta - phi_b + 2 pi) / (4 pi) + 1e-12)``
    as ``fpem.engine.commands.inputs.cycle_coordinate``.
    """
    n = table.shape[0]
    h = _FOUR_PI / n
    x = (theta % _FOUR_PI) / h
    i = min(int(x), n - 1)
    u = x - i
    u2 = u * u
    u3 = u2 * u
    w0, w1, w2, w3 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    for b in range(forces.size):
        forces[b] = (w0 * table[i, 0, b] + w1 * table[i, 1, b]) + w2 * table[i, 2, b] \
            + w3 * table[i, 3, b]
    if motored.shape[0] > 0:
        for b in range(forces.size):
            fired = never[b] == 0
            if fired:
                k = math.floor((theta - phi[b] + _TWO_PI) / _FOUR_PI + 1e-12)
                for e in range(events.shape[0]):
                    if events[e, 0] == b and events[e, 1] == k:
                        fired = False
            if not fired:
                forces[b] = (w0 * motored[i, 0, b] + w1 * motored[i, 1, b]) \
                    + w2 * motored[i, 2, b] + w3 * motored[i, 3, b]


@numba.njit(inline="always")
def _law_torque(omega, poly, scale, sign_speed, load, load_x, load_y):
    """``-(s scale poly(|omega|)) - L(omega)``, ``s = tanh(omega / sign_speed)`` (1 when
    sign_speed = 0), ``L`` the constant ``load`` or, when ``load_x`` has points, the load
    table interpolated as ``pressure_law._torque_from_terms`` does (numpy.interp's
    values: linear inside, the end values beyond)."""
    acc = 0.0
    a = abs(omega)
    for c in poly:
        acc = acc * a + c
    if sign_speed > 0.0:
        fr = math.tanh(omega / sign_speed) * scale * acc
    else:
        fr = scale * acc
    m = load_x.size
    if m == 0:
        ld = load
    elif omega <= load_x[0]:
        ld = load_y[0]
    elif omega >= load_x[m - 1]:
        ld = load_y[m - 1]
    else:
        j = 0                               # bisect_right(load_x, omega) - 1
        while load_x[j + 1] <= omega:
            j += 1
        ld = load_y[j] + (omega - load_x[j]) * (load_y[j + 1] - load_y[j]) \
            / (load_x[j + 1] - load_x[j])
    return -fr - ld


@numba.njit(inline="always")
def _alpha_law(theta, omega, G, law_f, law_i, law_t, forces):
    table, motored, phi = law_f
    never, events = law_i
    poly, scale, sign_speed, load, load_x, load_y = law_t
    tau = _law_torque(omega, poly, scale, sign_speed, load, load_x, load_y)
    _law_forces(theta, table, motored, phi, never, events, forces)
    return acceleration_one(theta, omega, tau, forces, G)


@_jit
def rk4_table(theta0, omega0, n_steps, dt, record_every, G, law_f, law_i, law_t, out):
    """Classical RK4 of ``theta'' = crank_acceleration`` under a tabulated cycle law.

    The scheme of ``simulation.simulate_mechanism_rk4`` (same stages, same updates); the
    law (a ``fpem.mechanism.forcelaw.CycleTable``) as :func:`_law_forces` and
    :func:`_law_torque`: ``law_f = (table, motored, phi)`` float arrays (n, 4, N),
    (n or 0, 4, N), (N,); ``law_i = (never, events)`` int arrays (N,), (m, 2);
    ``law_t = (poly, scale, sign_speed, load, load_x, load_y)``.  ``out`` (3, rows):
    time, theta, omega at step 0, every ``record_every`` steps and the last step.
    Returns the number of rows written, or ``-k`` when the state turned non-finite at
    step ``k``.
    """
    forces = np.empty(law_f[0].shape[2])
    th, w = theta0, omega0
    out[0, 0], out[1, 0], out[2, 0] = 0.0, th, w
    row = 1
    t = 0.0
    h2, h6 = dt / 2.0, dt / 6.0
    for k in range(1, n_steps + 1):
        a1 = _alpha_law(th, w, G, law_f, law_i, law_t, forces)
        w2 = w + h2 * a1
        a2 = _alpha_law(th + h2 * w, w2, G, law_f, law_i, law_t, forces)
        w3 = w + h2 * a2
        a3 = _alpha_law(th + h2 * w2, w3, G, law_f, law_i, law_t, forces)
        w4 = w + dt * a3
        a4 = _alpha_law(th + dt * w3, w4, G, law_f, law_i, law_t, forces)
        th += h6 * (w + 2.0 * w2 + 2.0 * w3 + w4)
        w += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        t = k * dt
        if not (math.isfinite(th) and math.isfinite(w)):
            return -k
        if k % record_every == 0 or k == n_steps:
            out[0, row], out[1, row], out[2, row] = t, th, w
            row += 1
    return row
