"""Reduced crank-rod-piston dynamics (FPEM, thesis eq. 4.17) in closed form, vectorized numpy.

For any planar layout the format describes, the constrained Lagrangian system of the thesis
(chapter 3: 7 coordinates and 6 constraints; chapter 4: 17 and 16) reduces to one ODE in the
crank angle.  With the crank angle ``theta`` as the independent coordinate, every other
coordinate is a function of it (the constraints solved), and the equation of motion is

    J(theta) theta'' + J'(theta)/2 omega^2 = tau - sum_b F_b s_b'(theta)

so that, in the control-affine form of eq. 4.17,

    f(theta, omega) = -J'(theta) omega^2 / (2 J(theta)),
    g_tau(theta)    = 1 / J(theta),
    g_b(theta)      = -s_b'(theta) / J(theta)     (F_b > 0 pushes piston b toward the crank).

``J`` is the effective inertia: crank inertia plus, per cylinder, piston mass times the
square of the piston velocity ratio ``s'``, rod mass times the square of its CoM velocity
ratio and rod inertia times the square of the rod angular-velocity ratio.

Kinematics of cylinder i (cylinder frame, docs/conventions.md): crank-pin angle from the cylinder
axis ``a = theta + throw - bank``, crank pin ``P = r (cos a, sin a)``, piston pin
``S = (s, e)`` with ``e`` the pin offset, rod vector ``S - P = (c, u)`` with
``u = e - r sin a`` and ``c = sqrt(l^2 - u^2)``, so ``s = r cos a + c`` (eq. 1.1 when e = 0)
and the rod angle ``phi = asin(u / l)``.  The thesis measures the rod angle the same way:
eq. 3.6f, ``l_1 sin theta_1 + l_2 sin theta_2 = 0``, is ``u = 0 - r sin a`` with e = 0.

The symbolic derivation in :mod:`fpem.mechanism.symbolic` follows the thesis's own procedure (all
coordinates, multipliers eliminated) and is checked against this module in the tests.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
import math
import os

import numpy as np

from fpem.definition import Engine
from fpem.mechanism import tables as _t

__all__ = [
    "Kinematics",
    "JointReactions",
    "ControlAffine",
    "kinematics",
    "crank_acceleration",
    "control_affine",
    "effective_inertia",
    "kinetic_energy",
    "potential_energy",
    "joint_reactions",
    "piston_position",
    "dead_centre_positions",
]

def crank_acceleration(engine: Engine, theta, omega, crank_torque, piston_forces):
    """Crank angular acceleration of the reduced FPEM (thesis eq. 4.17), rad/s^2.

    Parameters
    ----------
    engine : Engine
    theta : array_like, shape (...)
        Crank angle, rad (docs/conventions.md: 0 with cylinder 1's pin on its axis).
    omega : array_like, shape (...)
        Crank speed, rad/s.
    crank_torque : array_like, shape (...)
        Torque on the crank about +z, N m (> 0 accelerates the crank).
    piston_forces : array_like, shape (..., n_cylinders)
        Force on each piston, N (> 0 pushes the piston toward the crank).

    Returns
    -------
    ndarray, shape (...)
        ``f + g_tau tau + sum_b g_b F_b``; all arguments broadcast over leading dimensions.
    """
    if type(theta) is type(omega) is type(crank_torque) is float and _t.COMPILED:
        # one state in plain floats (ODE right-hand sides): the compiled kernel at once,
        # its forces converted by the kernel's own entry point (float() of each; a
        # TypeError sends bad input to the general path below, which names it)
        one = engine.__dict__.get("_cache_one_state") or _t.one_state(engine)
        kind = type(piston_forces)
        if kind is list or kind is tuple:
            if len(piston_forces) == one[2]:
                try:
                    return one[0](theta, omega, crank_torque, tuple(piston_forces), one[1])
                except TypeError:
                    pass
        elif kind is np.ndarray and piston_forces.dtype is _t.F64 \
                and piston_forces.shape == one[3] and piston_forces.flags.carray:
            return one[4](theta, omega, crank_torque, piston_forces, one[1])
    if isinstance(theta, _t.SCALARS) and isinstance(omega, _t.SCALARS) \
            and isinstance(crank_torque, _t.SCALARS):
        # one state (ODE right-hand sides): no array machinery
        if _t.COMPILED:
            value = _acceleration_one_compiled(engine, theta, omega, crank_torque,
                                               piston_forces)
            if value is not None:
                return value
        else:
            forces = piston_forces.tolist() if isinstance(piston_forces, np.ndarray) \
                else list(piston_forces) if isinstance(piston_forces, (list, tuple)) else None
            if forces is not None and len(forces) == engine.n_cylinders \
                    and all(isinstance(f, _t.SCALARS) for f in forces):
                return _t.acceleration_one(engine, float(theta), float(omega),
                                         float(crank_torque), forces)
    shape, th, om, tau, forces = _t.prepare(engine, theta, omega, crank_torque, piston_forces)
    if _t.COMPILED:
        c = _t.compiled_tables(engine)
        out = np.empty(th.shape)
        _t.kernels().acceleration(*_t.contiguous(th, om, tau, forces), c["table"], out)
        return out.reshape(shape)
    g = _t.groups(engine)
    grav = _t.gravity(engine)
    if grav.on:                                        # tables.Gravity: exact
        forces = forces + grav.force_shift
    fg = g.incidence.T @ forces.T                      # group force sums, (n_groups, size)
    out = np.empty(th.shape)
    for b in _t.blocks(th.size):
        t = th[b]
        ct, st = np.cos(t), np.sin(t)
        j, half_dj, s1 = _t.inertia_terms(engine, g, ct, st)
        w = om[b]
        tq = tau[b] + (grav.torque_cos * ct + grav.torque_sin * st) if grav.on else tau[b]
        out[b] = (tq - (s1 * fg[:, b]).sum(axis=0) - half_dj * w * w) / j
    return out.reshape(shape)


def _acceleration_one_compiled(engine: Engine, theta, omega, tau, piston_forces):
    """The compiled one-state kernel, or None when ``piston_forces`` is not n numbers."""
    one = _t.one_state(engine)
    forces = piston_forces
    kind = type(forces)
    if kind is np.ndarray:
        if forces.ndim != 1 or forces.size != engine.n_cylinders \
                or not np.issubdtype(forces.dtype, np.number):
            return None
        # the array entry point takes an aligned, writeable, C-contiguous float64 array
        forces = np.array(forces, dtype=float) if not forces.flags.carray \
            or forces.dtype is not _t.F64 else forces
        return one[4](float(theta), float(omega), float(tau), forces, one[1])
    if kind is list or kind is tuple:
        if len(forces) != engine.n_cylinders \
                or not all(isinstance(f, _t.SCALARS) for f in forces):
            return None
        return one[0](float(theta), float(omega), float(tau), tuple(map(float, forces)),
                      one[1])
    return None


@dataclass(frozen=True)
class ControlAffine:
    """The control-affine coefficients of eq. 4.17: ``theta'' = f + g_tau tau + sum_b g_b F_b``.

    Attributes
    ----------
    f : ndarray, shape (...)
        Drift, rad/s^2 (with ``[world] gravity``, its generalized force
        ``tau_g(theta) - sum_b shift_b s_b'`` over ``J``: :class:`fpem.mechanism.tables.Gravity`).
    g_tau : ndarray, shape (...)
        Gain of the crank torque, 1/(kg m^2).
    g_b : ndarray, shape (..., n_cylinders)
        Gain of each piston force, 1/(kg m).
    """

    f: np.ndarray
    g_tau: np.ndarray
    g_b: np.ndarray


def control_affine(engine: Engine, theta, omega) -> ControlAffine:
    """``f(theta, omega)``, ``g_tau(theta)`` and ``g_b(theta)`` of eq. 4.17, separately."""
    theta, omega = np.broadcast_arrays(np.asarray(theta, float), np.asarray(omega, float))
    shape = theta.shape
    j, half_dj, s1 = _full_inertia(engine, theta.ravel())
    w = omega.ravel()
    drift = -half_dj * w * w
    grav = _t.gravity(engine)
    if grav.on:
        drift = drift + grav.torque(theta.ravel()) - s1 @ grav.force_shift
    return ControlAffine(
        f=(drift / j).reshape(shape),
        g_tau=(1.0 / j).reshape(shape),
        g_b=(-s1 / j[:, None]).reshape(shape + (engine.n_cylinders,)),
    )


def _full_inertia(engine: Engine, theta_flat: np.ndarray):
    """J, J'/2 and the per-cylinder ``s'`` for a flat array of angles."""
    if _t.COMPILED:
        c = _t.compiled_tables(engine)
        theta_flat = np.ascontiguousarray(theta_flat, dtype=float)
        j, half_dj = np.empty(theta_flat.size), np.empty(theta_flat.size)
        s1 = np.empty((theta_flat.size, engine.n_cylinders))
        _t.kernels().inertia_terms(theta_flat, c["table"], c["index"], j, half_dj, s1)
        return j, half_dj, s1
    g = _t.groups(engine)
    j, half_dj, s1g = _t.inertia_terms(engine, g, np.cos(theta_flat), np.sin(theta_flat))
    return j, half_dj, s1g[g.index].T


def effective_inertia(engine: Engine, theta):
    """Effective inertia ``J(theta)`` about the crank axis, kg m^2 (``T = J omega^2 / 2``)."""
    theta = np.asarray(theta, float)
    return _full_inertia(engine, theta.ravel())[0].reshape(theta.shape)


def kinetic_energy(engine: Engine, theta, omega):
    """Kinetic energy of the whole mechanism, J."""
    theta, omega = np.broadcast_arrays(np.asarray(theta, float), np.asarray(omega, float))
    return 0.5 * effective_inertia(engine, theta) * omega ** 2


def potential_energy(engine: Engine, theta):
    """Potential energy of the mechanism's weights under ``[world] gravity``, J (0 without).

    ``V(theta) = -sum_b (m_piston + k m_rod) g_b s_b - g . R(theta) M``
    (:class:`fpem.mechanism.tables.Gravity`), up to a constant; ``T + V`` is conserved
    with no crank torque and no piston forces.
    """
    theta = np.asarray(theta, float)
    grav = _t.gravity(engine)
    if not grav.on:
        return np.zeros(theta.shape)
    s = piston_position(engine, theta)
    mx, my = grav.mass_moment
    c, sn = np.cos(theta), np.sin(theta)
    gx, gy = grav.world
    w = -grav.force_shift                      # (m_piston + k m_rod) g_along, N
    return -(s * w).sum(axis=-1) - ((c * mx - sn * my) * gx + (sn * mx + c * my) * gy)


def dead_centre_positions(engine: Engine):
    """Piston position at top and bottom dead centre, m, two arrays of shape (N,).

    The rod and crank line up: ``s_TDC = sqrt((l + r)^2 - e^2)``,
    ``s_BDC = sqrt((l - r)^2 - e^2)``; the stroke ``s_TDC - s_BDC`` is ``2 r`` when e = 0.
    """
    a = engine.arrays
    e2 = a.pin_offset ** 2
    return (np.sqrt((a.rod_length + a.radius) ** 2 - e2),
            np.sqrt((a.rod_length - a.radius) ** 2 - e2))


def piston_position(engine: Engine, theta):
    """Piston-pin distance from the crank axis along each cylinder axis, m, shape (..., N).

    ``s = r cos a + sqrt(l^2 - (e - r sin a)^2)``: thesis eq. 1.1 (and 3.28) when e = 0.
    """
    return kinematics(engine, theta).piston_position


# --------------------------------------------------------------------------- kinematics

@dataclass(frozen=True)
class Kinematics:
    """Positions, velocities and accelerations of every body, shape (..., n_cylinders[, 2]).

    Vectors are in each cylinder's frame (x along the axis toward the head) unless the name
    says ``world``.
    """

    crank_pin_angle: np.ndarray      # a = theta + throw - bank, rad
    crank_pin: np.ndarray            # (..., N, 2), m
    crank_pin_world: np.ndarray      # (..., N, 2), m
    piston_position: np.ndarray      # s, m
    piston_velocity: np.ndarray      # m/s
    piston_acceleration: np.ndarray  # m/s^2
    rod_angle: np.ndarray            # phi, rad, angle of (piston pin - crank pin) from the axis
    rod_angular_velocity: np.ndarray
    rod_angular_acceleration: np.ndarray
    rod_com: np.ndarray              # (..., N, 2), m
    rod_com_velocity: np.ndarray
    rod_com_acceleration: np.ndarray
    rod_com_world: np.ndarray        # (..., N, 2), m
    piston_pin_world: np.ndarray     # (..., N, 2), m


def kinematics(engine: Engine, theta, omega=0.0, alpha=0.0) -> Kinematics:
    """Kinematics of every cylinder at crank angle ``theta``, speed ``omega`` and acceleration
    ``alpha`` (rad, rad/s, rad/s^2; broadcast together)."""
    theta, omega, alpha = np.broadcast_arrays(*(np.asarray(x, float) for x in
                                                (theta, omega, alpha)))
    shape = theta.shape
    a = engine.arrays
    t = theta.reshape(-1, 1)
    w = omega.reshape(-1, 1)
    al = alpha.reshape(-1, 1)
    ang = t + a.pin_phase
    r = a.radius
    if _t.COMPILED:
        comp = _t.compiled_tables(engine)
        out = np.empty((13, t.shape[0], engine.n_cylinders))
        _t.kernels().cylinder_ratios(np.ascontiguousarray(t[:, 0]), comp["cylinders"],
                                   comp["phase"], out)
        s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, _, ca, sa = out
    else:
        ca, sa = np.cos(ang), np.sin(ang)
        g = _t.cylinder_groups(engine)
        s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, _ = (
            x.T for x in _t.ratios(g, np.cos(t[:, 0]), np.sin(t[:, 0])))
    k = a.rod_com
    s = r * ca + c
    gx = r * ca + k * c
    gy = r * sa + k * u
    vel = lambda d1: d1 * w
    acc = lambda d1, d2: d1 * al + d2 * w * w
    pair = lambda x, y: np.stack([x, y], axis=-1)

    def world(x, y):
        cb, sb = a.cos_bank, a.sin_bank
        return pair(cb * x - sb * y, sb * x + cb * y)

    shp = lambda x: x.reshape(shape + x.shape[1:])
    return Kinematics(
        crank_pin_angle=shp(ang),
        crank_pin=shp(pair(r * ca, r * sa)),
        crank_pin_world=shp(world(r * ca, r * sa)),
        piston_position=shp(s),
        piston_velocity=shp(vel(s1)),
        piston_acceleration=shp(acc(s1, s2)),
        rod_angle=shp(np.arcsin(u / a.rod_length)),
        rod_angular_velocity=shp(vel(p1)),
        rod_angular_acceleration=shp(acc(p1, p2)),
        rod_com=shp(pair(gx, gy)),
        rod_com_velocity=shp(pair(vel(gx1), vel(gy1))),
        rod_com_acceleration=shp(pair(acc(gx1, gx2), acc(gy1, gy2))),
        rod_com_world=shp(world(gx, gy)),
        piston_pin_world=shp(world(s, np.broadcast_to(a.pin_offset, s.shape))),
    )


# --------------------------------------------------------------------------- reactions

@dataclass(frozen=True)
class JointReactions:
    """Joint forces of the reduced model (docs/conventions.md), N.

    Attributes
    ----------
    piston_pin : ndarray, shape (..., n_cylinders, 2)
        Force of the rod on the piston, cylinder frame (x along the axis, y = z x x).
    crank_pin : ndarray, shape (..., n_cylinders, 2)
        Force of the crank on the rod, cylinder frame.
    side_thrust : ndarray, shape (..., n_cylinders)
        Force of the cylinder wall on the piston along y.
    rod_tension : ndarray, shape (..., n_cylinders)
        The thesis's "translational tension" ``sqrt(lambda_a^2 + lambda_b^2)`` (eq. 3.27;
        eq. 4.25 as printed lacks the squares).  The multipliers of the rod's translational
        equations are ``lambda = -m_rod * (CoM acceleration)`` (eqs. 3.15d-e, 4.12a-b), so
        the "tension" is the magnitude of the *net* force on the rod, ``m_rod |a_CoM|``:
        the vector sum of the two pin forces, not the axial load the rod carries.  The axial
        load is :attr:`rod_axial_force`.
    rod_axial_force : ndarray, shape (..., n_cylinders)
        Force along the rod, > 0 in tension: the component along the rod, from the piston
        pin toward the crank pin, of the force of the rod on the piston.  A rod in tension
        pulls the piston toward the crank (< 0 when it pushes the piston toward the head,
        in compression).
    main_bearing : ndarray, shape (..., 2)
        Total force of the main bearings on the crank, world frame (x, y).
    crank_acceleration : ndarray, shape (...)
        The crank acceleration these forces belong to, rad/s^2.
    """

    piston_pin: np.ndarray
    crank_pin: np.ndarray
    side_thrust: np.ndarray
    rod_tension: np.ndarray
    rod_axial_force: np.ndarray
    main_bearing: np.ndarray
    crank_acceleration: np.ndarray


def joint_reactions(engine: Engine, theta, omega, crank_torque, piston_forces) -> JointReactions:
    """Joint reactions of the reduced FPEM at the state (theta, omega) under the given inputs.

    Arguments as for :func:`crank_acceleration`.  The crank acceleration is solved first;
    then, per cylinder, the piston's axial equation gives the rod force along the cylinder
    axis, the rod's moment equation the transverse component, the rod's Newton equation the
    crank-pin force, and the crank's Newton equation the main-bearing force.
    """
    shape, th, om, tau, forces = _t.prepare(engine, theta, omega, crank_torque, piston_forces)
    if _t.COMPILED:
        return _joint_reactions_compiled(engine, shape, th, om, tau, forces)
    g = _t.groups(engine)
    a = engine.arrays
    n = engine.n_cylinders
    size = th.size
    # outputs in (component, cylinder, state) layout, long axis innermost; transposed at the end
    pin = np.empty((2, n, size))
    cpin = np.empty((2, n, size))
    side = np.empty((n, size))
    tension = np.empty((n, size))
    axial = np.empty((n, size))
    bearing = np.empty((2, size))
    alpha_out = np.empty(size)
    idx = g.index
    mp, mr, ir, k = g.unit_piston_mass, g.unit_rod_mass, g.unit_rod_inertia, g.com
    length = np.sqrt(g.length_sq)
    cb, sb = a.cos_bank, a.sin_bank
    crank = engine.crankshaft
    mcx, mcy = crank.mass_moment
    grav = _t.gravity(engine)
    f_eff = forces + grav.force_shift if grav.on else forces
    fg_all = g.incidence.T @ f_eff.T                   # (n_groups, size)
    forces_t = np.ascontiguousarray(forces.T)          # (n, size): rows read contiguously
    for b in _t.blocks(size):
        t = th[b]
        cosw, sinw = np.cos(t), np.sin(t)
        ratios = _t.ratios(g, cosw, sinw)
        s1, s2, p1, p2, gx1, gx2, gy1, gy2, u, c, inv_c = ratios
        j, half_dj, _ = _t.inertia_from(engine, g, ratios)
        w2 = om[b] * om[b]
        tq = tau[b] + (grav.torque_cos * cosw + grav.torque_sin * sinw) if grav.on else tau[b]
        alpha = (tq - (s1 * fg_all[:, b]).sum(0) - half_dj * w2) / j
        # inertial parts per group (n_groups, n); the piston force enters linearly below
        axx = gx1 * alpha + gx2 * w2
        ayy = gy1 * alpha + gy2 * w2
        rx0 = mp * (s1 * alpha + s2 * w2)
        ry0 = (u * rx0 - ir * (p1 * alpha + p2 * w2) - k * mr * (c * ayy - u * axx)) * inv_c
        f = forces_t[:, b]
        # per cylinder: the group's inertial part plus the piston force's linear part,
        # written straight into the outputs
        rx, ry, cx, cy = pin[0, :, b], pin[1, :, b], cpin[0, :, b], cpin[1, :, b]
        np.add(rx0[idx], f, out=rx)
        np.multiply((u * inv_c)[idx], f, out=ry)      # d(ry)/dF = u / c
        ry += ry0[idx]
        np.negative(ry, out=side[:, b])
        np.add((mr * axx)[idx], rx, out=cx)
        np.add((mr * ayy)[idx], ry, out=cy)
        np.take(mr * np.sqrt(axx * axx + ayy * ayy), idx, axis=0, out=tension[:, b])
        ax = axial[:, b]                                # tension > 0: minus the component
        np.multiply((-length * inv_c)[idx], f, out=ax)  # along crank pin -> piston pin
        ax -= ((c * rx0 + u * ry0) / length)[idx]
        if grav.on:
            _gravity_reactions(g, grav, rx, ry, cx, cy, side[:, b], ax, (u * inv_c)[idx],
                               (-length * inv_c)[idx])
        bx, by = bearing[0, b], bearing[1, b]
        np.subtract(cb @ cx, sb @ cy, out=bx)
        np.add(sb @ cx, cb @ cy, out=by)
        if mcx or mcy:                                 # crank CoM off the axis
            px = mcx * cosw - mcy * sinw               # R(theta) (m c), world
            py = mcx * sinw + mcy * cosw
            bx += -alpha * py - w2 * px
            by += alpha * px - w2 * py
        if grav.on:                                    # the crank's own weight
            bx -= grav.crank_weight[0]
            by -= grav.crank_weight[1]
        alpha_out[b] = alpha
    return _reactions_result(shape, pin, cpin, side, tension, axial, bearing, alpha_out)


def _gravity_reactions(g, grav, rx, ry, cx, cy, side, ax, u_over_c, minus_l_over_c):
    """Add the weights to one block's per-cylinder reactions (n, m) in place: every Newton
    equation with ``a - g`` for ``a`` (the piston's, the rod's), the rod's moment equation
    unchanged (the kernels' ``_cylinder_gravity``, the same expressions).  ``u_over_c``,
    ``minus_l_over_c`` (n, m): each cylinder's ``u / c`` and ``-l / c``."""
    idx = g.index
    mp, mr, k = g.unit_piston_mass[idx], g.unit_rod_mass[idx], g.com[idx]
    gx, gy = grav.along[:, None], grav.across[:, None]
    drx = -mp * gx
    dry = -(mp + k * mr) * gx * u_over_c + k * mr * gy
    rx += drx
    ry += dry
    side -= dry + mp * gy
    dcx = drx - mr * gx
    dcy = dry - mr * gy
    cx += dcx
    cy += dcy
    ax += (drx + u_over_c * dry) / minus_l_over_c      # -(c drx + u dry) / l


def _joint_reactions_compiled(engine: Engine, shape, th, om, tau, forces) -> JointReactions:
    c = _t.compiled_tables(engine)
    n = engine.n_cylinders
    size = th.size
    # (component, cylinder, state) layout as in the numpy path: contiguous stores per cylinder
    pin, cpin = np.empty((2, n, size)), np.empty((2, n, size))
    side, tension, axial = np.empty((n, size)), np.empty((n, size)), np.empty((n, size))
    bearing, alpha = np.empty((2, size)), np.empty(size)
    _t.kernels().reactions(*_t.contiguous(th, om, tau, forces), c["table"], c["unit"],
                         c["index"], c["bank"], c["m_c"], c["grav"], c["weight"], c["grav_on"],
                         pin, cpin, side, tension, axial, bearing, alpha)
    return _reactions_result(shape, pin, cpin, side, tension, axial, bearing, alpha)


def _reactions_result(shape, pin, cpin, side, tension, axial, bearing, alpha) -> JointReactions:
    """JointReactions in the public layout from the (component, cylinder, state) buffers
    that both the numpy path and the compiled kernel fill."""
    n = side.shape[0]
    per_cyl = lambda x: x.T.reshape(shape + (n,))
    vec = lambda x: np.moveaxis(x, 0, -1).transpose(1, 0, 2).reshape(shape + (n, 2))
    return JointReactions(
        piston_pin=vec(pin),
        crank_pin=vec(cpin),
        side_thrust=per_cyl(side),
        rod_tension=per_cyl(tension),
        rod_axial_force=per_cyl(axial),
        main_bearing=bearing.T.reshape(shape + (2,)),
        crank_acceleration=alpha.reshape(shape),
    )
