"""The burnt gas's wall heat loss by the first law (``combustion.heat_transfer = "woschni"``).

The analytic pressure of :mod:`fpem.engine.cylinder.charge` blends the compression
polytrope and the burnt gas's isentrope (exponent ``k_e``) by the Wiebe fraction ``x_b``.
Heat the burnt gas gives to the walls lowers its pressure by the first law of a gas of
constant exponent ``k`` (``= k_e``):

    d(p V^k)/dtheta = -(k - 1) V^(k - 1) dQ_w/dtheta,   so
    L(theta) = (k - 1) V^-k  int_soc^theta V^(k - 1) dQ_w

is what the wall has taken off the pressure by ``theta``.  The flux is Woschni's (Woschni
1967; Heywood section 12.4, :mod:`fpem.engine.cylinder.heat_transfer`).  Computing it on each
cycle's own trace would cost a march per cycle, so it is split into a shape and an amplitude:

* **the shape**: the burnt fraction times the flux the fully burnt gas would have at that
  angle, ``dQ_w/dtheta = Z x_b(theta) q_b(theta; omega)``.  ``q_b`` is Woschni's flux on the
  burnt gas's isentrope ``p_b = (X R_c(theta_c) + Y) (V_3/V)^k`` (``x_b = 1``) of a cycle
  at :data:`X_SHAPE` and speed ``omega``.  Along that isentrope the flux's shape does not
  depend on ``X`` (``p_b`` and the combustion term of Woschni's gas speed scale with ``X``,
  the temperature does not), only on the speed (the piston-speed term of the gas speed
  against the combustion term), so

      F(theta; soc, omega) = int_soc^theta x_b(theta' - soc) V^(k - 1) q_b(theta'; omega) dtheta'

  is tabulated once per cylinder geometry over ``ln omega`` (the heat table's 11 speeds),
  the spark (2 deg) and ``z = theta - soc`` (1 deg), trilinear between the points
  (:func:`loss_table`; the integral at 0.25 deg, the trapezoid rule), frozen at EVO (the
  blow-down weight then takes the pressure to the exhaust's);
* **the amplitude** ``Z`` of a cycle: the same first law's total, Woschni's flux on the
  cycle's *own* pressure and temperature (the model's trace less its own loss), from the
  spark to EVO, ``Z F(EVO) = int_soc^EVO V^(k - 1) dQ_w``.  The trace depends on ``Z``, so
  ``Z`` is the root of that equation (regula falsi, :func:`loss_ratio_direct`: 41 nodes from
  the spark to EVO, within 5e-5 of the root on 321 nodes); it is tabulated as
  ``r = Z / Y`` (``Y`` without loss) over the heat table's axes (ln X, ln omega, spark),
  kept times ``eta_v(omega)`` (:func:`wall_tables`).

The pressure is then ``p = A + B P_man + C X + D Y - E Z`` with ``E = w_bd (k - 1) V^-k F``.
For the cycle-mean work (realization a, the MVEM, the steady state, the spark calibration)
the loss term's work is carried by a work-equivalent heat-release efficiency,
``eta_hr = 1 - r e / d`` with ``e = oint E dV`` and ``d = oint D dV`` (gross, of the same
spark and speed), so ``D Y eta_hr`` does the same work as ``D Y - E Z``.

Why this split, measured against the first-law cylinder (docs/validation.md, "The wall
loss by the first law"): a flux shape fixed in crank angle (not weighted by ``x_b``) misses
2-3 of the Cantera family's five figures at every point, and a shape of one speed for every
cycle misses the idle expansion exponent of every engine; the shape of the cycle's own
speed, weighted by ``x_b``, passes them all (as Woschni on each cycle's own trace marched
by the first law, with no table, nearly does: 59 of 60).
"""

from __future__ import annotations

import math

import numpy as np

from fpem.engine.cylinder.heat_transfer import (chamber_area, mean_piston_speed,
                                                woschni_coefficient)
from fpem.mechanism import tables

__all__ = ["X_SHAPE", "loss_table", "loss_integral", "loss_weight", "loss_shape", "wall_tables", "loss_ratio_direct",
           "loss_work", "LOSS_SOC_DEG", "LOSS_Z_STEP_DEG"]

#: IVC pressure of the flux shape's isentrope, Pa (the shape does not depend on it)
X_SHAPE = 1.0e5
#: the spark axis of the table, deg after firing TDC (first, last, step)
LOSS_SOC_DEG = (-60.0, 40.0, 2.0)
#: the table's step in ``z = theta - soc``, deg, and the step of its integral
LOSS_Z_STEP_DEG = 1.0
_FINE_DEG = 0.25
#: the speeds of the table, ln(rad/s): the heat table's
LN_OMEGA = np.log(np.geomspace(20.0, 700.0, 11))


def _wall_flux(charge, cylinder, vol, p, p_mot, x, omega, x_r):
    """Woschni's ``dQ_w/dtheta`` (J/rad) of cylinder ``cylinder`` at volume ``vol``, pressure
    ``p`` and motored pressure ``p_mot`` of a cycle at IVC pressure ``x`` and speed
    ``omega`` with residual fraction ``x_r`` (temperature ``T_ivc p V / (X V_ivc)``; the
    model's own assumption, :mod:`fpem.engine.cylinder.heat_transfer`)."""
    s = charge.settings
    v_ivc = float(charge._v_ivc[cylinder])
    t_ivc = charge.ivc_temperature(x_r)
    bore = float(charge.bore[cylinder])
    s_p = mean_piston_speed(omega, float(charge.stroke[cylinder]))
    c2 = 3.24e-3 * float(charge.swept_volume[cylinder]) * t_ivc / (x * v_ivc)
    p = np.maximum(p, 1.0)            # a trial loss larger than the gas's pressure
    temp = t_ivc * p * vol / (x * v_ivc)
    w = 2.28 * s_p + c2 * np.maximum(p - p_mot, 0.0)
    area = chamber_area(vol, float(charge.piston_area[cylinder]), bore)
    return woschni_coefficient(p, temp, w, bore, s.woschni_multiplier) \
        * area * (temp - s.wall_temperature) / omega


def _burnt_shape(charge, cylinder, u, omega):
    """``V^(k - 1) q_b`` on angles ``u`` (rad, (n,)) at speeds ``omega`` (rad/s, (W,)):
    (W, n)."""
    m = charge.model
    k, kc = m._ke, m._kc
    vol = m._volume_psi(u, cylinder)
    v_ivc, v3 = float(charge._v_ivc[cylinder]), float(charge._v3[cylinder])
    x = X_SHAPE
    omega = np.asarray(omega, dtype=float)[:, None]
    air = charge.steady_trapped_air(x, omega[:, 0])                   # (W, N)
    y0 = charge.pressure_rise(air, charge.lam(), 1.0)[:, cylinder][:, None]
    p_b = (x * float(charge._rc_c[cylinder]) + y0) * (v3 / vol) ** k
    p_mot = x * (v_ivc / vol) ** kc
    x_r = np.asarray(charge.residual_fraction(x, omega[:, 0], charge.lam()), float)
    x_r = np.broadcast_to(x_r, omega[:, 0].shape)[:, None]
    return vol ** (k - 1.0) * _wall_flux(charge, cylinder, vol, p_b, p_mot, x, omega, x_r)


def loss_table(charge) -> dict:
    """``F(z; soc, omega)`` of every cylinder (module docstring), with its axes:
    ``axes`` (3, 3) float rows ``(first, step, n)`` of ln omega, soc (rad) and z (rad),
    ``flat`` the values and slopes (R, W, S, Z, 2) flattened, ``sizes`` (W, S, Z, then the
    row of each cylinder) int64, ``evo`` (rad).  Cylinders of the same swept volume and bore
    share their row."""
    m = charge.model
    lo, hi, step = (math.radians(v) for v in LOSS_SOC_DEG)
    n_s = int(round((hi - lo) / step)) + 1
    socs = lo + step * np.arange(n_s)
    fine = math.radians(_FINE_DEG)
    z_step = math.radians(LOSS_Z_STEP_DEG)
    ratio = int(round(z_step / fine))
    n_z = int(math.ceil((m._evo - lo) / z_step)) + 1
    n_fine = (n_z - 1) * ratio + 1
    z = fine * np.arange(n_fine)                                 # (nf,)
    x_b = charge.burn_fraction(z, 0.0)                           # depends on z alone
    # the angles soc_i + z_m lie on the fine grid from the first spark (the sparks' step is
    # a whole number of fine steps), and the burnt gas's flux depends on the angle alone:
    # it is computed once an angle (51 times fewer than per spark and angle), capped at
    # EVO (the loss is frozen there)
    per_soc = int(round(step / fine))
    assert abs(per_soc * fine - step) < 1e-12 * step, "the sparks' step: whole fine steps"
    index = per_soc * np.arange(n_s)[:, None] + np.arange(n_fine)[None, :]    # (S, nf)
    angles = np.minimum(lo + fine * np.arange(index.max() + 1), m._evo)
    frozen = socs[:, None] + z[None, :] > m._evo
    rows, distinct, row_of = [], {}, []
    for c in range(charge.n_cylinders):
        key = (round(float(charge.swept_volume[c]), 15), round(float(charge.bore[c]), 12))
        if key not in distinct:
            g = _burnt_shape(charge, c, angles, np.exp(LN_OMEGA))[:, index]   # (W, S, nf)
            f = np.where(frozen, 0.0, x_b * g)
            cum = np.concatenate([np.zeros(f.shape[:-1] + (1,)),
                                  np.cumsum(0.5 * (f[..., 1:] + f[..., :-1]) * fine, axis=-1)],
                                 axis=-1)
            # F and its slope x_b V^(k-1) q_b at the nodes: cubic Hermite in z between them
            distinct[key] = len(rows)
            rows.append((np.ascontiguousarray(cum[..., ::ratio]),
                         np.ascontiguousarray(f[..., ::ratio])))
        row_of.append(distinct[key])
    table = np.stack([r[0] for r in rows])                        # (R, W, S, Z)
    slope = np.stack([r[1] for r in rows])
    axes = np.array([[LN_OMEGA[0], LN_OMEGA[1] - LN_OMEGA[0], LN_OMEGA.size],
                     [lo, step, n_s], [0.0, z_step, n_z]], dtype=float)
    # values and slopes interleaved: flat[2 q] = F, flat[2 q + 1] = dF/dz at node q
    flat = np.empty(2 * table.size)
    flat[0::2], flat[1::2] = table.ravel(), slope.ravel()
    # sizes: W, S, Z, then each cylinder's row (one row per distinct geometry)
    return dict(axes=axes, flat=flat,
                sizes=np.array(list(table.shape[1:]) + row_of, np.int64),
                evo=float(m._evo), table=table)


def _position(val, lo, step, n):
    pos = (np.clip(val, lo, lo + step * (n - 1)) - lo) / step
    k = np.minimum(pos.astype(np.intp), n - 2)
    return k, pos - k


def loss_integral(tab: dict, u, soc, omega, cylinder):
    """``F`` at cycle angles ``u`` (rad) for sparks ``soc`` (rad after firing TDC), speeds
    ``omega`` (rad/s) and cylinder indices ``cylinder`` (broadcast): cubic Hermite in ``z``
    (the tabulated values and slopes, so ``F`` is C1 along a cycle and the march's
    quadrature keeps its order), linear in the spark and ``ln omega``; 0 before the spark,
    frozen at EVO; the same arithmetic as the compiled
    :func:`fpem.engine.cylinder.charge_kernel.loss_integral`, which it runs value by value
    (:func:`~fpem.engine.cylinder.charge_kernel.loss_integral_rows`) unless inside
    :func:`fpem.mechanism.tables.numpy_path`."""
    if tables.compiled_enabled():
        return _loss_integral_compiled(tab, u, soc, omega, cylinder)
    u, soc, omega, cylinder = np.broadcast_arrays(
        np.asarray(u, float), np.asarray(soc, float), np.asarray(omega, float),
        np.asarray(cylinder, np.intp))
    ax = tab["axes"]
    nw, ns, nz = (int(v) for v in tab["sizes"][:3])
    row = np.asarray(tab["sizes"][3:])[cylinder]
    z = np.minimum(u, tab["evo"]) - soc
    j, a = _position(np.log(omega), ax[0, 0], ax[0, 1], nw)
    i, b = _position(soc, ax[1, 0], ax[1, 1], ns)
    m, c = _position(z, ax[2, 0], ax[2, 1], nz)
    flat = tab["flat"]
    base = ((row * nw + j) * ns + i) * nz + m
    dz = ax[2, 1]
    c2 = c * c
    c3 = c2 * c
    h00, h10, h01, h11 = (2 * c3 - 3 * c2 + 1, (c3 - 2 * c2 + c) * dz, -2 * c3 + 3 * c2,
                          (c3 - c2) * dz)

    def along(q):                # cubic Hermite in z from node q
        return (h00 * flat[2 * q] + h10 * flat[2 * q + 1]) \
            + (h01 * flat[2 * q + 2] + h11 * flat[2 * q + 3])

    def plane(off):              # Hermite in z, linear in soc, at speed row j + off
        q = base + off * ns * nz
        lo = along(q)
        hi = along(q + nz)
        return lo + b * (hi - lo)
    f0 = plane(0)
    out = f0 + a * (plane(1) - f0)
    # the cubic may dip below 0 by a few 1e-9 of the pressure in the first degree after
    # the spark (where x_b grows as z^(m+1)): the loss is never a gain
    return np.where(z > 0.0, np.maximum(out, 0.0), 0.0)


def _loss_integral_compiled(tab: dict, u, soc, omega, cylinder):
    """:func:`loss_integral` on the compiled kernel: in rows along the last axis when the
    spark, the speed and the cylinder are the same along it (the tables' builders: a
    cycle's angles), else value by value."""
    from fpem.engine.cylinder import charge_kernel
    u = np.asarray(u, float)
    soc, ln_w = np.asarray(soc, float), np.log(np.asarray(omega, float))
    cyl = np.asarray(cylinder, np.intp)
    shape = np.broadcast_shapes(u.shape, soc.shape, ln_w.shape, cyl.shape)
    if 0 in shape:
        return np.zeros(shape)
    if shape and all(v.ndim == 0 or v.shape[-1] == 1 for v in (soc, ln_w, cyl)):
        lead, n = shape[:-1], shape[-1]
        row = lambda v, kind: np.ascontiguousarray(np.broadcast_to(
            v[..., 0] if v.ndim else v, lead), dtype=kind).reshape(-1)
        uu = np.broadcast_to(u, shape).reshape(-1, n)
    else:
        row = lambda v, kind: np.ascontiguousarray(np.broadcast_to(v, shape),
                                                   dtype=kind).reshape(-1)
        uu = row(u, float)[:, None]
    out = np.empty(uu.shape)
    charge_kernel.loss_integral_rows(uu, row(soc, float), row(ln_w, float), row(cyl, np.intp),
                                     tab["axes"], tab["sizes"], tab["flat"],
                                     float(tab["evo"]), out)
    return out.reshape(shape)


def loss_weight(charge, psi):
    """``w_bd (k - 1) V^-k`` at cycle angles ``psi`` (rad, (..., N)) on the closed part, 0
    elsewhere: ``E / F``."""
    m = charge.model
    psi = np.asarray(psi, dtype=float)
    u = m._ivc + np.mod(psi - m._ivc, 4.0 * math.pi)
    closed = u <= m._closed_end
    vol = m._volume_psi(u)
    w_bd = 0.5 * (1.0 + np.cos(np.pi * np.clip((u - m._evo) / m._blowdown, 0.0, 1.0)))
    return np.where(closed, w_bd * (m._ke - 1.0) * vol ** -m._ke, 0.0)


def loss_shape(charge, psi, soc, omega):
    """``E = w_bd (k - 1) V^-k F`` at cycle angles ``psi`` (rad, (..., N)), sparks ``soc``
    and speeds ``omega`` (broadcast to ``psi``): the pressure the loss takes per unit of
    ``Z``, Pa; zero outside the closed part."""
    m = charge.model
    psi = np.asarray(psi, dtype=float)
    shape = np.broadcast_shapes(psi.shape, np.shape(soc), np.shape(omega))
    u = np.broadcast_to(m._ivc + np.mod(psi - m._ivc, 4.0 * math.pi), shape)
    cyl = np.broadcast_to(np.arange(charge.n_cylinders), shape)
    closed = u <= m._closed_end
    f = loss_integral(charge._loss_table, np.where(closed, u, m._ivc), soc, omega, cyl)
    return np.broadcast_to(loss_weight(charge, psi), shape) * f


def loss_work(charge, soc, omega, cylinder: int, gross: bool = True):
    """``(e, d)``: ``oint E dV`` and ``oint D dV`` of cylinder ``cylinder`` (the trapezoid
    rule on the work coefficients' 0.25 deg nodes, those of the closed part: both are zero
    elsewhere; gross: from -180 to 180 deg) at sparks ``soc`` and speeds ``omega`` (each
    (M,)): two (M,) arrays."""
    soc = np.atleast_1d(np.asarray(soc, dtype=float))
    omega = np.broadcast_to(np.asarray(omega, dtype=float), soc.shape)
    m = charge.model
    step = math.pi / 720.0
    psi = np.linspace(-2.0 * math.pi, 2.0 * math.pi, 2881)
    psi = psi[(psi >= m._ivc - step) & (psi <= m._closed_end + step)]
    u = m._ivc + np.mod(psi - m._ivc, 4.0 * math.pi)
    vol = m._volume_psi(u, cylinder)
    dv = np.diff(vol)
    keep = np.abs(0.5 * (psi[1:] + psi[:-1])) < math.pi if gross else np.ones(psi.size - 1, bool)
    closed = u <= m._closed_end
    w_bd = 0.5 * (1.0 + np.cos(np.pi * np.clip((u - m._evo) / m._blowdown, 0.0, 1.0)))
    f = loss_integral(charge._loss_table, np.where(closed, u, m._ivc)[None, :],
                      soc[:, None], omega[:, None], cylinder)
    e_nodes = np.where(closed, w_bd * (m._ke - 1.0) * vol ** -m._ke, 0.0) * f     # (M, n)
    x_b = charge.burn_fraction(u[None, :], soc[:, None])
    d_nodes = np.where(closed, w_bd * x_b * (float(charge._v3[cylinder]) / vol) ** m._ke, 0.0)
    trap = lambda v: (0.5 * (v[:, 1:] + v[:, :-1]) * dv * keep).sum(-1)
    return trap(e_nodes), trap(d_nodes)


def loss_ratio_direct(charge, x, y0, omega, soc, residual_fraction, cylinder: int = 0,
                      n_nodes: int = 41, iterations: int = 6):
    """``r = Z / Y`` of cycles (module docstring): Woschni's flux on the cycle's own trace,
    from the spark to EVO, by the first law, against the table's shape.

    Parameters
    ----------
    x, y0, omega, soc, residual_fraction : array_like, shape (M,)
        ``X`` (Pa), ``Y`` without loss (Pa), rad/s, spark (rad after firing TDC), ``x_r``.
    cylinder : int
        Geometry of this cylinder (0-based).
    """
    m = charge.model
    x, y0, omega, soc, x_r = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (
        x, y0, omega, soc, residual_fraction)))
    k, kc = m._ke, m._kc
    frac = np.linspace(0.0, 1.0, n_nodes)
    u = soc[..., None] + (m._evo - soc[..., None]) * frac            # (M, n)
    vol = m._volume_psi(u, cylinder)
    v_ivc, v3 = float(charge._v_ivc[cylinder]), float(charge._v3[cylinder])
    x_b = charge.burn_fraction(u, soc[..., None])
    p_mot = x[..., None] * (v_ivc / vol) ** kc
    base = (1.0 - x_b) * p_mot + x_b * (x[..., None] * float(charge._rc_c[cylinder])
                                        + y0[..., None]) * (v3 / vol) ** k
    f = loss_integral(charge._loss_table, u, soc[..., None], omega[..., None], cylinder)
    per_z = (k - 1.0) * vol ** -k * f                                 # Pa per unit Z
    du = np.diff(u, axis=-1)
    total = np.maximum(f[..., -1], 1e-300)
    xr, xx, ww = x_r[..., None], x[..., None], omega[..., None]

    def excess(z):
        """``Z - Z_new(Z)``: increasing in ``Z`` (a larger loss cools the gas)."""
        p = base - z[..., None] * per_z
        q = vol ** (k - 1.0) * _wall_flux(charge, cylinder, vol, p, p_mot, xx, ww, xr)
        return z - (0.5 * (q[..., 1:] + q[..., :-1]) * du).sum(-1) / total

    # the bound: no loss takes the gas below the wall's temperature (where Woschni's flux
    # would turn), ``p >= X V_ivc T_wall / (T_ivc V)`` at every node (reached only at
    # idle-less extremes: IVC pressures near 10 kPa at 20 rad/s)
    t_ivc = charge.ivc_temperature(xr)
    floor = xx * v_ivc * charge.settings.wall_temperature / (t_ivc * vol)
    room = np.where(per_z > 0.0, (base - floor) / np.where(per_z > 0.0, per_z, 1.0), np.inf)
    cap = np.maximum(room.min(-1), 0.0)
    lo = np.zeros_like(x)
    g_lo = excess(lo)
    hi = np.minimum(-g_lo, cap)                 # Z_new(0): the loss of the lossless trace
    g_hi = excess(hi)
    capped = g_hi < 0.0                         # the root lies beyond the bound
    side = np.zeros(x.shape)
    z = hi.copy()
    for _ in range(iterations):
        z = np.where(g_hi != g_lo, hi - g_hi * (hi - lo) / (g_hi - g_lo), 0.5 * (lo + hi))
        g = excess(z)
        up = g > 0.0
        hi, g_hi = np.where(up, z, hi), np.where(up, g, g_hi)
        lo, g_lo = np.where(up, lo, z), np.where(up, g_lo, g)
        g_lo = np.where(up & (side > 0), 0.5 * g_lo, g_lo)
        g_hi = np.where(~up & (side < 0), 0.5 * g_hi, g_hi)
        side = np.where(up, 1.0, -1.0)
    z = np.where(capped, cap, z)
    return np.where(y0 > 0.0, z / np.where(y0 > 0.0, y0, 1.0), 0.0)


def wall_tables(charge):
    """``((axes, eta_hr), (axes, r eta_v))`` of every cylinder on the heat table's grid (9 x
    11 x 21 over ln X, ln omega, spark): ``r`` by :func:`loss_ratio_direct` on each grid
    point's own trace at its steady charge, ``eta_hr = 1 - r e / d`` with the work
    integrals of its spark and speed (:func:`loss_work`).  ``r`` is kept times
    ``eta_v(omega)``: ``r`` divides by the steady charge's ``Y``, whose ``eta_v`` bends hard
    at the top speeds (the cubic of eq. A.1: 0.79 at 490 rad/s, 0.50 at 700), which the
    product leaves out of the interpolation (:meth:`ChargeModel.loss_ratio` divides)."""
    from fpem.engine.air.airpath import volumetric_efficiency
    ln_x = np.log(np.geomspace(8e3, 2.0e5, 9))
    omega = LN_OMEGA                                  # the loss table's speeds
    soc = np.radians(np.arange(-60.0, 40.01, 5.0))        # spark 60 BTDC .. 40 ATDC
    gx, gw_ln, gs = np.meshgrid(ln_x, omega, soc, indexing="ij")
    gw = np.exp(gw_ln)
    etas, ratios = [], []
    distinct = {}
    for i in range(charge.n_cylinders):
        key = (round(float(charge.swept_volume[i]), 15), round(float(charge.bore[i]), 12))
        if key not in distinct:
            xx = np.exp(gx.ravel())
            air = charge.steady_trapped_air(xx, gw.ravel())
            lam = float(charge.lam())
            y0 = charge.pressure_rise(air, lam, 1.0)[:, i]
            x_r = charge.residual_fraction(xx, gw.ravel(), lam)
            r = loss_ratio_direct(charge, xx, y0, gw.ravel(), gs.ravel(), x_r, cylinder=i)
            # e / d at the grid's (speed, spark) pairs, the same for every X
            w2, s2 = np.meshgrid(np.exp(omega), soc, indexing="ij")
            e, d = loss_work(charge, s2.ravel(), w2.ravel(), i)
            ed = np.broadcast_to((e / d).reshape(w2.shape), gx.shape)
            r = r.reshape(gx.shape)
            veff = volumetric_efficiency(np.exp(omega), charge.intake)[None, :, None]
            distinct[key] = (1.0 - r * ed, r * veff)
        etas.append(distinct[key][0])
        ratios.append(distinct[key][1])
    axes = (ln_x, omega, soc)
    return (axes, np.stack(etas)), (axes, np.stack(ratios))
