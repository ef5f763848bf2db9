"""What makes the informational rows of the Cantera family fail: a decomposition per engine
and operating point (docs/validation.md, "Why the exponent and figure rows fail, measured").

    python scripts/cantera_exponent_analysis.py [ENGINE ...]     (default: every shipped
                                                                   engine with [combustion])

For each operating point of :func:`fpem.validation.cantera_checks.operating_points` it
prints, beside the rows' own figures:

* the reference's secant exponents split into the real gas and the wall: the same
  first-law cylinder run again with the wall switched off (on compression: the whole
  motored run; on expansion: only after 99 % burnt, :class:`_NoWallAfter`);
* the wall heat of the reference before the spark, during the burn (spark to 99 % burnt)
  and after it, against the heat released, and the FPEM's ``1 - eta_hr`` (its burn loss);
* the peak pressure taken apart: the FPEM at its nominal parameters; with ``k_c`` the
  reference's compression secant at TDC (same motored TDC pressure); then also with the
  Wiebe blend's burn term ``x_b Y (V_3/V)^k_e`` replaced by what it approximates, the
  first law of a constant-exponent gas with the heat released at the volume where it is
  released, ``Y (V_3/V)^k_e int (V'/V_3)^(k_e - 1) dx_b`` (:func:`_first_law_trace`);
* the expansion of a prototype of the post-burn wall loss: from the reference's state at
  99 % burnt, ``d(p V^k)/dtheta = -(k - 1) V^(k - 1) dQ_w/dtheta`` with ``k`` the
  reference's own burnt-gas isentrope (the no-wall run) and ``Q_w`` Woschni's
  correlation on the prototype's own pressure and temperature (:func:`_post_burn_loss`),
  and its secant exponent against the reference's range;
* the rows of a prototype of the whole change (:func:`_prototype`): the blend with
  ``k_c = 1.31``, the burnt asymptote an isentrope ``k_b``, no ``eta_hr``, and the wall
  loss from the spark to EVO by the first law on its own trace, with the check's own box
  tolerances (:func:`_prototype_rows`);
* what a single loss shape per spark would cost: each point's prototype with the other
  point's loss profile ``I(theta)/I(EVO)`` scaled to its own total, and with two
  amplitudes (the loss to 99 % burnt and after it) each on the other point's shape
  (:func:`separability`);
* the reference again with the engine file's constant ``c_v`` and ``R`` (no composition
  term) against its variable-property run, beside the FPEM's own error
  (:func:`constant_properties`).

About 10 s per engine.  Nothing here changes the model: it measures what a change would
have to carry.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

import numpy as np

from fpem.definition import load_engine
from fpem.engine.params import EngineParams
from fpem.engine.cylinder.heat_transfer import (chamber_area, mean_piston_speed,
                                                woschni_coefficient)
from fpem.shipped import resolve_engine
from fpem.validation import cantera_checks as cc
from reference_sims.cantera_cylinder import (CanteraCylinder, OperatingPoint, _mixtures,
                                             mixture_properties)

#: (k_c, k_b, c_v) of the prototype: k_c inside every shipped engine's compression range,
#: k_b the burnt gas's secant isentrope at EVO (1.244-1.245 at both points of thesis_i4),
#: c_v the engine file's, and 1090 J/(kg K): the reference's own pressure rise of a
#: constant-volume burn at TDC per joule is 0.913-0.920 of the file's R/c_v (the column
#: "rise" of the first table), 1000 / 0.917
PROTOTYPES = ((1.31, 1.245, 1000.0), (1.31, 1.245, 1090.0))
ENGINES = ("flat_twin", "inline3", "single_offset", "thesis_i4", "thesis_lumped", "v6_60")


class _NoWallAfter(CanteraCylinder):
    """The reference cylinder without wall loss after ``after_deg`` (deg after firing TDC):
    the same right-hand side, the wall term put back into ``dT``."""

    def __init__(self, engine, after_deg: float):
        super().__init__(engine)
        self.after = math.radians(after_deg)

    def _rhs(self, op, mass, q_fuel, v_ivc):
        base = super()._rhs(op, mass, q_fuel, v_ivc)
        r_u, r_b, *_ = _mixtures(self.lam * self.combustion["stoichiometric_afr"])
        x_r = op.residual_fraction

        def rhs(angle, temp, p_mot):
            d_t, p, wall, xb = base(angle, temp, p_mot)
            if angle > self.after and wall != 0.0:
                xb_all = x_r + (1.0 - x_r) * xb
                cv = float(mixture_properties(self, temp, xb, x_r)) * (
                    (1.0 - xb_all) * r_u + xb_all * r_b)
                d_t += wall / (mass * cv)
                wall = 0.0
            return d_t, p, wall, xb
        return rhs


def _secant(ang, p, vol, start, stop, origin):
    lo, hi, _ = cc._secant_range(ang, p, vol, start, stop, origin)
    return lo, hi


def _wall_rate(ref, op, run, p_mot):
    """Woschni's ``dQ_w/dtheta`` (J/rad) along a reference run, as its right-hand side."""
    c = ref.combustion
    ang = np.radians(run.angle_deg)
    spark = -math.radians(op.spark_advance_deg)
    sp = ref.stroke * op.omega / math.pi
    v_ivc = float(ref.volume(math.radians(c["ivc_deg"])))
    gas = 3.24e-3 * ref.swept_volume * op.ivc_temperature / (op.manifold_pressure * v_ivc)
    w = 2.28 * sp + np.where(ang > spark, gas * np.maximum(run.pressure - p_mot, 0.0), 0.0)
    h = woschni_coefficient(run.pressure, run.temperature, w, ref.bore, c["woschni_multiplier"])
    return h * chamber_area(run.volume, ref.piston_area, ref.bore) * (
        run.temperature - c["wall_temperature"]) / op.omega


def _first_law_trace(charge, ang, p_man, y, spark_deg):
    """The FPEM's closed-part trace with the blend's burn term replaced by the first law's
    (module docstring); with ``x~_b = x_b`` it is the FPEM's own trace (checked)."""
    m = charge.model
    u = np.radians(ang)
    vol = m._volume_psi(u, 0)
    v3, kc, ke = m.volume_combustion[0], m._kc, m._ke
    r_c, r_e = (m.volume_ivc[0] / vol) ** kc, (v3 / vol) ** ke
    x_b = charge.burn_fraction(u, -math.radians(spark_deg))
    weight = (vol / v3) ** (ke - 1.0)
    x_t = np.concatenate([[0.0], np.cumsum(0.5 * (weight[1:] + weight[:-1]) * np.diff(x_b))])
    comp = p_man * ((1.0 - x_b) * r_c + x_b * m._compression_at_c[0] * r_e)
    return comp + y * x_b * r_e, comp + y * x_t * r_e


def _post_burn_loss(ref, op, run, i0, k, p_mot):
    """Prototype expansion from the reference's state at index ``i0`` (99 % burnt) to EVO:
    ``d ln p = -k d ln V - (k - 1) dQ_w / (p V)``, ``T = p V / (m R_b)``, Woschni on its own
    pressure (Heun's method on the reference's grid)."""
    c = ref.combustion
    r_u, r_b, *_ = _mixtures(ref.lam * c["stoichiometric_afr"])
    ang = np.radians(run.angle_deg)
    mr = run.pressure[i0] * run.volume[i0] / run.temperature[i0]      # m R, J/K
    sp = ref.stroke * op.omega / math.pi
    v_ivc = float(ref.volume(math.radians(c["ivc_deg"])))
    gas = 3.24e-3 * ref.swept_volume * op.ivc_temperature / (op.manifold_pressure * v_ivc)

    def rate(j, lnp):
        p, v = math.exp(lnp), float(run.volume[j])
        t = p * v / mr
        w = 2.28 * sp + gas * max(p - p_mot[j], 0.0)
        q = float(woschni_coefficient(p, t, w, ref.bore, c["woschni_multiplier"])) * float(
            chamber_area(v, ref.piston_area, ref.bore)) * (t - c["wall_temperature"]) / op.omega
        return q, p, v
    lnp = np.empty(ang.size - i0)
    lnp[0] = math.log(run.pressure[i0])
    dlnv = np.diff(np.log(run.volume[i0:]))
    h = ang[1] - ang[0]
    for n in range(lnp.size - 1):
        j = i0 + n
        q, p, v = rate(j, lnp[n])
        f1 = -k * dlnv[n] - (k - 1.0) * q * h / (p * v)
        q2, p2, v2 = rate(j + 1, lnp[n] + f1)
        lnp[n + 1] = lnp[n] + 0.5 * (f1 - k * dlnv[n] - (k - 1.0) * q2 * h / (p2 * v2))
    return np.exp(lnp)


def _rise_ratio(ref, op, mot, i_tdc, mass, r_over_cv):
    """The reference's pressure rise of a complete adiabatic burn at constant volume from
    its motored TDC state over the FPEM's ``(R/c_v) Q / V`` of the same heat: by the
    reference's tables, ``m (1 - x_r) [u_b(T_3) - u_u(T_2)] + m x_r [u_b(T_3) - u_b(T_2)]
    = Q`` and ``p_3 = m R_b T_3 / V``."""
    c = ref.combustion
    r_u, r_b, u_u, u_b, *_ = _mixtures(ref.lam * c["stoichiometric_afr"])
    from reference_sims.cantera_cylinder import _T_GRID
    x_r = op.residual_fraction
    t2, p2, v = float(mot.temperature[i_tdc]), float(mot.pressure[i_tdc]), float(
        mot.volume[i_tdc])
    q = ref.fuel_heat(op.trapped_fuel)
    u2 = (1 - x_r) * np.interp(t2, _T_GRID, u_u) + x_r * np.interp(t2, _T_GRID, u_b)
    t3 = float(np.interp(u2 + q / mass, u_b, _T_GRID))
    p3 = mass * r_b * t3 / v
    return (p3 - p2) / (r_over_cv * q / v)


def _prototype(charge, ang, p_man, omega, spark_deg, x_r, k_c, k_b, cv, shape_of=None,
               profile=False, split_at=None):
    """A prototype of the change (docs/validation.md): the FPEM's blend with the burnt
    asymptote an isentrope of exponent ``k_b`` and the heat released without loss
    (``eta_hr = 1``, ``Y`` at this ``c_v``), less the wall loss that Woschni's correlation
    takes from the spark to EVO on the prototype's own trace, by the first law of that gas,
    ``L(theta) = (k_b - 1) V^-k_b int_spark^theta V'^(k_b - 1) dQ_w``; marched forward
    (trapezoid, one correction), on cylinder 1.  Returns the pressure on ``ang``.

    ``shape_of``: ``(p_man, omega)`` of another operating point whose loss profile
    ``I(theta) / I(EVO)`` (at this spark) replaces this point's, scaled to this point's own
    total: the separable form ``L = Lambda(X, omega, spark) E(theta, spark)`` that a table
    over the axes of ``eta_hr`` would give (its error is printed); with ``split_at`` (the
    index of 99 % burnt) two amplitudes, the loss to that point and after it, each with the
    other point's shape."""
    m, s, par = charge.model, charge.settings, charge.parameters
    u = np.radians(ang)
    vol = m._volume_psi(u, 0)
    v_ivc, v3 = float(m.volume_ivc[0]), float(m.volume_combustion[0])
    soc = -math.radians(spark_deg)
    x_b = charge.burn_fraction(u, soc)
    air = charge.steady_trapped_air(p_man, omega)
    y0 = float(charge.pressure_rise(air, charge.lam(), 1.0)[0]) * par.cv / cv
    p_c = p_man * (v_ivc / vol) ** k_c
    p2 = p_man * (v_ivc / v3) ** k_c
    base = (1.0 - x_b) * p_c + x_b * (p2 + y0) * (v3 / vol) ** k_b
    t_ivc = float(charge.ivc_temperature(x_r))
    bore, area_p = float(charge.bore[0]), float(charge.piston_area[0])
    s_p = float(mean_piston_speed(omega, float(charge.stroke[0])))
    c2 = 3.24e-3 * float(charge.swept_volume[0]) * t_ivc / (p_man * v_ivc)

    def g(k, p):          # V^(k_b - 1) dQ_w/dtheta after the spark, J/rad
        if u[k] <= soc:
            return 0.0
        t = t_ivc * p * vol[k] / (p_man * v_ivc)
        w = 2.28 * s_p + c2 * max(p - p_c[k], 0.0)
        q = float(woschni_coefficient(p, t, w, bore, s.woschni_multiplier)) * float(
            chamber_area(vol[k], area_p, bore)) * (t - s.wall_temperature) / omega
        return vol[k] ** (k_b - 1.0) * q
    h = u[1] - u[0]
    p = base.copy()
    cum = np.zeros(u.size)
    integral, g_prev = 0.0, 0.0
    for k in range(1, u.size):
        guess = integral + g_prev * h
        for _ in range(2):
            p[k] = base[k] - (k_b - 1.0) * guess / vol[k] ** k_b
            g_k = g(k, p[k])
            guess = integral + 0.5 * (g_prev + g_k) * h
        integral, g_prev = guess, g_k
        p[k] = base[k] - (k_b - 1.0) * integral / vol[k] ** k_b
        cum[k] = integral
    if profile:
        return cum
    if shape_of is None:
        return p
    other = _prototype(charge, ang, shape_of[0], shape_of[1], spark_deg, x_r, k_c, k_b, cv,
                       profile=True)
    if split_at is None:
        return base - (k_b - 1.0) * cum[-1] * (other / other[-1]) / vol ** k_b
    # two amplitudes: the loss to 99 % burnt and the loss after it, each with its shape
    k = split_at
    burn = np.where(np.arange(u.size) <= k, cum[k] * other / other[k], cum[k])
    after = np.where(np.arange(u.size) <= k, 0.0,
                     (cum[-1] - cum[k]) * (other - other[k]) / (other[-1] - other[k]))
    return base - (k_b - 1.0) * (burn + after) / vol ** k_b


def _prototype_rows(charge, ang, vol, swept, pt, spark, x_r, i_eob, nominal):
    """The informational rows for the prototype: figures, the box over the reference's
    compression range, its burnt-gas isentrope range and its c_v, and pass/fail."""
    p_man, omega = pt["manifold_pressure"], pt["omega"]

    def figures(p):
        pk, pk_deg = cc._peak(ang, p)
        imep = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(vol))) / swept
        k_e = math.log(p[i_eob] / p[-1]) / math.log(vol[-1] / vol[i_eob])
        return {"peak_pressure": pk, "peak_angle_deg": pk_deg, "closed_imep": imep,
                "k_e": k_e}
    k_c, k_b, cv = nominal
    nom = figures(_prototype(charge, ang, p_man, omega, spark, x_r, k_c, k_b, cv))
    corners = [figures(_prototype(charge, ang, p_man, omega, spark, x_r, a, b, v))
               for a in (pt["compression"]["lo"], pt["compression"]["hi"])
               for b in pt["exp_gas"] for v in pt["cv_box"]]
    rows = {}
    e = pt["expansion"]
    c_lo, c_hi = pt["compression"]["lo"], pt["compression"]["hi"]
    rows["compression-exponent"] = (abs(k_c - 0.5 * (c_lo + c_hi)) <= 0.5 * (c_hi - c_lo),
                                    k_c, (c_lo, c_hi))
    rows["expansion-exponent"] = (abs(nom["k_e"] - 0.5 * (e["lo"] + e["hi"]))
                                  <= 0.5 * (e["hi"] - e["lo"]), nom["k_e"], (e["lo"], e["hi"]))
    for key in ("peak_pressure", "peak_angle_deg", "closed_imep"):
        q, r = nom[key], pt["reference"][key]
        lo, hi = min(c[key] for c in corners), max(c[key] for c in corners)
        tol = max(hi - q, 0.0) if r >= q else max(q - lo, 0.0)
        rows[key] = (abs(q - r) <= tol, q, (r, tol, lo, hi))
    return rows


def _reference_parts(eng, ref, op, mot, fir, eob):
    """The reference's exponents with and without its wall, its wall heat by phase, the
    post-burn prototype's EVO secant and the rise ratio's ingredients."""
    c = eng.section("combustion")
    ang, vol = fir.angle_deg, fir.volume
    ivc, evo = c["ivc_deg"], c["evo_deg"]
    i_eob = int(np.argmin(np.abs(ang - eob)))
    # real gas alone: no wall on compression, none after 99 % burnt
    mot_a = _NoWallAfter(eng, ivc - 1.0).run(dataclasses.replace(op, fired=False))
    fir_a = _NoWallAfter(eng, eob).run(op, mot)
    dq = _wall_rate(ref, op, fir, mot.pressure)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (dq[1:] + dq[:-1]) * np.diff(
        np.radians(ang)))])
    # the reference's own RK4 total: the flux recomputed here must add up to it (the
    # trapezoid against RK4 on the 0.1 deg grid: measured 3e-8..5e-8 of it, thesis_i4)
    assert abs(cum[-1] - fir.heat_to_wall) < 1e-5 * fir.heat_to_wall, "wall heat"
    i_sp = int(np.argmin(np.abs(ang + op.spark_advance_deg)))
    i_pk = int(np.argmax(fir.pressure))

    def secant_evo(p):
        return math.log(p[i_eob] / p[-1]) / math.log(vol[-1] / vol[i_eob])
    k_gas_evo = secant_evo(fir_a.pressure)
    return dict(
        comp_gas=_secant(ang, mot_a.pressure, vol, ivc + 40.0, 0.0, ivc),
        exp_gas=_secant(ang, fir_a.pressure, vol, eob + 10.0, evo, eob),
        walls=(cum[i_sp], cum[i_eob] - cum[i_sp], cum[-1] - cum[i_eob]),
        wall_to_peak=(cum[i_pk] - cum[i_sp]) / fir.heat_released,
        burn_loss_ref=(cum[i_eob] - cum[i_sp]) / fir.heat_released,
        k_gas_evo=k_gas_evo, k_ref_evo=secant_evo(fir.pressure),
        k_proto_evo=secant_evo(np.concatenate([
            np.full(i_eob, np.nan),
            _post_burn_loss(ref, op, fir, i_eob, k_gas_evo, mot.pressure)])),
        q_fuel=fir.heat_released, i_eob=i_eob)


def _peak_parts(eng, ref, op, mot, pt, ang):
    """The FPEM's burn loss and its peak pressure taken apart (module docstring)."""
    from fpem.engine.cylinder.charge import ChargeModel
    from fpem.engine.cylinder.combustion import CylinderPressureModel
    p_man, omega, spark, x_r = (op.manifold_pressure, op.omega, op.spark_advance_deg,
                                op.residual_fraction)
    charge = EngineParams.from_engine(eng, "b").charge
    n = eng.n_cylinders
    air = charge.steady_trapped_air(p_man, omega)
    lam = charge.lam()
    y0 = charge.pressure_rise(air, lam, 1.0)
    soc = np.full(n, -math.radians(spark))

    def eta_of(ch):
        return float(ch.heat_release_efficiency_direct(
            np.full(n, p_man), y0, np.full(n, omega), soc, np.full(n, x_r), cylinder=0)[0])
    i_tdc = int(np.argmin(np.abs(ang)))
    vol = mot.volume
    n_tdc = math.log(mot.pressure[i_tdc] / mot.pressure[0]) / math.log(vol[0] / vol[i_tdc])
    over = dict(polytropic_compression=n_tdc)
    ch_kc = ChargeModel(CylinderPressureModel(
        eng, parameters=dataclasses.replace(charge.parameters, **over)), charge.intake,
        charge.settings)
    p_kc, _ = cc._fpem_trace(eng, p_man, omega, spark, ang, overrides=over)
    blend, first = _first_law_trace(ch_kc, ang, p_man,
                                    float(ch_kc.pressure_rise(air, lam, eta_of(ch_kc))[0]),
                                    spark)
    assert np.max(np.abs(blend - p_kc)) < 1e-9 * np.max(p_kc), "blend != FPEM trace"
    r_over_cv = charge.parameters.gas_constant / charge.parameters.cv
    return dict(charge=charge, eta_hr=eta_of(charge), n_tdc=n_tdc,
                rise=_rise_ratio(ref, op, mot, i_tdc, mot.mass, r_over_cv),
                peaks={"nominal": pt["nominal"]["peak_pressure"],
                       "k_c at TDC secant": cc._peak(ang, p_kc)[0],
                       "+ first-law burn term": cc._peak(ang, first)[0]})


def analyse(name: str) -> list[dict]:
    """Every figure of the module docstring at both operating points of engine ``name``."""
    eng = load_engine(resolve_engine(name))
    ref = CanteraCylinder(eng)
    out = []
    for label, p_man, omega in cc.operating_points(eng):
        pt = cc.compare_point(eng, eng, label, p_man, omega, ref)
        spark = pt["spark_advance_deg"]
        fuel, x_r, t_ivc, t_man = cc._charge(eng, p_man, omega)
        op = OperatingPoint(p_man, t_man, omega, spark, fuel, x_r, t_ivc)
        mot = ref.run(dataclasses.replace(op, fired=False))
        fir = ref.run(op, mot)
        parts = _reference_parts(eng, ref, op, mot, fir, pt["expansion"]["from_deg"])
        peak = _peak_parts(eng, ref, op, mot, pt, fir.angle_deg)
        pt["exp_gas"] = parts["exp_gas"]
        proto = {nom: _prototype_rows(peak["charge"], fir.angle_deg, fir.volume,
                                      ref.swept_volume, pt, spark, x_r, parts["i_eob"],
                                      nom) for nom in PROTOTYPES}
        out.append(dict(
            parts, engine=name, label=label, point=pt, proto=proto,
            eta_hr=peak["eta_hr"], rise=peak["rise"], peaks=peak["peaks"],
            p_ref_peak=pt["reference"]["peak_pressure"],
            imep=(pt["nominal"]["closed_imep"], pt["reference"]["closed_imep"],
                  pt["box"]["closed_imep"])))
        print(f"  {name} {label} done", file=sys.stderr, flush=True)
    return out


def report(rows: list[dict]) -> str:
    """Two markdown tables: the decomposition, and the prototype's rows."""
    lines = [
        "| engine | point | k_c: ref (gas alone) | k_e: ref (gas alone; at EVO) / post-burn "
        "prototype at EVO | "
        "wall J: to spark / burn / after 99 % (Q) | burn loss: ref by the peak, by 99 % / "
        "FPEM | rise | peak bar: FPEM / k_c / + first-law burn / ref |",
        "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pt = r["point"]
        cm, ex = pt["compression"], pt["expansion"]
        w, pk = r["walls"], r["peaks"]
        lines.append(
            f"| {r['engine']} | {r['label']} | {cm['lo']:.3f}-{cm['hi']:.3f} "
            f"({r['comp_gas'][0]:.3f}-{r['comp_gas'][1]:.3f}) | {ex['lo']:.3f}-{ex['hi']:.3f} "
            f"({r['exp_gas'][0]:.3f}-{r['exp_gas'][1]:.3f}; {r['k_gas_evo']:.3f}) / "
            f"{r['k_proto_evo']:.3f} | "
            f"{w[0]:.0f} / {w[1]:.0f} / {w[2]:.0f} ({r['q_fuel']:.0f}) | "
            f"{r['wall_to_peak']:.3f}, {r['burn_loss_ref']:.3f} / {1 - r['eta_hr']:.3f} | "
            f"{r['rise']:.3f} | "
            f"{pk['nominal'] / 1e5:.2f} / {pk['k_c at TDC secant'] / 1e5:.2f} / "
            f"{pk['+ first-law burn term'] / 1e5:.2f} / {r['p_ref_peak'] / 1e5:.2f} |")
    lines += ["", "| engine | point | prototype (k_c, k_b, c_v) | k_c | k_e | peak bar (tol) "
              "| peak deg (tol) | closed IMEP bar (tol) | FPEM today: closed IMEP bar |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for nom, pr in r["proto"].items():
            def mark(key):
                return "" if pr[key][0] else " **fail**"
            ke = pr["expansion-exponent"]
            cells = []
            for key, scale, fmt in (("peak_pressure", 1e5, ".2f"), ("peak_angle_deg", 1.0, ".1f"),
                                    ("closed_imep", 1e5, ".3f")):
                ok, q, (ref, tol, _, _) = pr[key]
                cells.append(f"{q / scale:{fmt}} / {ref / scale:{fmt}} ({tol / scale:{fmt}})"
                             f"{mark(key)}")
            lines.append(
                f"| {r['engine']} | {r['label']} | {nom[0]:.3f}, {nom[1]:.3f}, {nom[2]:.0f} | "
                f"{nom[0]:.3f}{mark('compression-exponent')} | {ke[1]:.3f} "
                f"({ke[2][0]:.3f}-{ke[2][1]:.3f}){mark('expansion-exponent')} | "
                + " | ".join(cells) + f" | {r['imep'][0] / 1e5:.3f} |")
    return "\n".join(lines) + "\n"


def separability(name: str) -> list[str]:
    """Each operating point's prototype with the other point's loss profile (at its own
    spark), against its own: what one loss shape per spark would cost."""
    eng = load_engine(resolve_engine(name))
    ch = EngineParams.from_engine(eng, "b").charge
    c = eng.section("combustion")
    pts = cc.operating_points(eng)
    ang = np.arange(c["ivc_deg"], c["evo_deg"] + 1e-9, 0.1)
    vol = ch.model._volume_psi(np.radians(ang), 0)
    lines = []
    k_c, k_b, cv = PROTOTYPES[0]
    for (lab, p, w), (lab2, p2, w2) in ((pts[0], pts[1]), (pts[1], pts[0])):
        spark = cc._spark_deg(eng, p, w)
        x_r = float(np.atleast_1d(ch.residual_fraction(p, w, float(ch.lam())))[0])
        own = _prototype(ch, ang, p, w, spark, x_r, k_c, k_b, cv)
        i_eob = int(np.argmax(ch.burn_fraction(np.radians(ang), -math.radians(spark))
                              >= 0.99))

        def figs(q):
            pk, pa = cc._peak(ang, q)
            return pk, pa, float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(vol)))
        pk, pa, im = figs(own)
        for how, split in (("one amplitude", None), ("two (burn, after)", i_eob)):
            pk2, pa2, im2 = figs(_prototype(ch, ang, p, w, spark, x_r, k_c, k_b, cv,
                                            shape_of=(p2, w2), split_at=split))
            lines.append(f"{name} {lab} with {lab2}'s loss profile, {how}: peak "
                         f"{pk2 / pk - 1:+.2%}, angle {pa2 - pa:+.2f} deg, closed IMEP "
                         f"{im2 / im - 1:+.2%}")
    return lines


def constant_properties(name: str) -> list[str]:
    """The reference run again with the engine file's constant ``c_v`` and ``R`` for the
    unburnt and the burnt gas alike (no composition term): how far constant properties
    alone move the figures, the approximation the FPEM makes by construction, against the
    FPEM's own error (a candidate tolerance of the figure rows, docs/validation.md)."""
    import reference_sims.cantera_cylinder as cyl
    eng = load_engine(resolve_engine(name))
    c = eng.section("combustion")
    r, cv = float(c["gas_constant"]), float(c["cv"])
    grid = cyl._T_GRID
    u = cv * (grid - cyl._T_REF)
    const = (r, r, u, u, np.full(grid.size, cv), np.full(grid.size, cv),
             cv * np.log(grid / cyl._T_REF))
    lines = []
    for label, p_man, omega in cc.operating_points(eng):
        pt = cc.compare_point(eng, eng, label, p_man, omega, CanteraCylinder(eng))
        fuel, x_r, t_ivc, t_man = cc._charge(eng, p_man, omega)
        op = OperatingPoint(p_man, t_man, omega, pt["spark_advance_deg"], fuel, x_r, t_ivc)
        original = cyl._mixtures
        cyl._mixtures = lambda afr: const
        try:
            ref = CanteraCylinder(eng)
            fir = ref.run(op)
        finally:
            cyl._mixtures = original
        fig = {"peak_pressure": cc._peak(fir.angle_deg, fir.pressure)[0],
               "closed_imep": fir.work / ref.swept_volume}
        parts = []
        for key, lab in (("peak_pressure", "peak"), ("closed_imep", "closed IMEP")):
            var, fp = pt["reference"][key], pt["nominal"][key]
            parts.append(f"{lab} variable {var / 1e5:.3f} bar, constant {fig[key] / 1e5:.3f} "
                         f"({fig[key] / var - 1:+.1%}), FPEM {fp / 1e5:.3f} "
                         f"({fp / var - 1:+.1%})")
        lines.append(f"{name} {label}: " + "; ".join(parts))
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("engines", nargs="*", default=list(ENGINES))
    args = ap.parse_args(argv)
    rows = [r for name in args.engines for r in analyse(name)]
    sys.stdout.write(report(rows))
    sys.stdout.write("\n" + "\n".join(line for name in args.engines
                                       for line in separability(name)) + "\n")
    sys.stdout.write("\n" + "\n".join(line for name in args.engines
                                       for line in constant_properties(name)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
