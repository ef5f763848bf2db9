"""Cantera family: the FPEM's cylinder against an independent first-law cylinder.

:class:`reference_sims.cantera_cylinder.CanteraCylinder` integrates the first law with
Cantera's variable properties and Woschni's wall loss (its docstring).  The FPEM's cylinder
(:class:`fpem.engine.cylinder.charge.ChargeModel`, the path ``simulate_engine`` runs) replaces that
process by a compression polytrope of constant exponent ``k_c``, the burnt gas's isentrope
of constant exponent ``k_e`` from a constant-volume rise ``Y = R m_f q_HV eta_f / (c_v V_3)``
with constant ``R`` and ``c_v``, blended by the Wiebe fraction, less Woschni's wall loss
taken off the burnt gas by the first law (:mod:`fpem.engine.cylinder.wall_loss`: its shape
tabulated, its amplitude the cycle's own, as the march takes it).
Both run cylinder 1 at two operating points of every engine with
``[combustion]``: **idle** (the no-load steady state at 75 rad/s, as the whole-engine checks)
and **part load** (60 kPa at 2000 rpm), at the engine's spark (its ``[spark]`` map, else
``combustion.spark_advance_deg``, else the map calibrated on its model), both from the same charge at IVC (manifold pressure,
``T_ivc`` and residual fraction of the definition, trapped fuel ``eta_v V_d P_man / (R
T_man lambda (A/F)_s)``).

Tolerances: the analytic model's stated approximation, constant exponents and properties
against variable ones, measured on the *reference alone*:

* the **exponents**.  Along the reference's compression the secant exponent
  ``n(theta) = ln(p / p_ivc) / ln(V_ivc / V)`` runs over a range ``[n_lo, n_hi]`` (from IVC +
  40 deg, where ``ln(V_ivc/V)`` exceeds 0.1, to TDC; on expansion from 99 % burnt + 10 deg to
  EVO, measured from 99 % burnt).  A constant exponent represents that process only if it
  lies in the range, so the FPEM trace's own secant exponent at TDC (resp. EVO) must lie
  within half the range of its middle: error ``|k_fpem - (n_lo + n_hi)/2|``, tolerance
  ``(n_hi - n_lo)/2``.
* the **fired figures** (peak pressure, its angle, the closed-part IMEP ``int p dV / V_d``
  from IVC to EVO): the FPEM's figure is evaluated again over the box of constant-property
  approximations consistent with the reference, ``k_c`` over the compression range,
  ``k_e`` over the burnt gas's own isentrope (the reference run again with its wall switched
  off after 99 % burnt, from 99 % burnt + 10 deg to EVO; with ``heat_transfer = "none"``,
  where ``k_e`` stands for the wall too, the expansion range) and ``c_v R_file / R_ref`` over the reference's
  ``c_v / R`` from the spark to the peak temperature (8 corners); the tolerance is the box's
  reach from the FPEM's nominal figure toward the reference's, ``max_corner Q - Q_nominal``
  when the reference lies above, ``Q_nominal - min_corner Q`` below.  A figure outside the
  box cannot be explained by constant exponents and properties.

The **motored strokes** are compared with the reference's ideal-gas adiabats of constant
``gamma`` (:meth:`reference_sims.cantera_cylinder.CanteraCylinder.adiabat`: the first law
of a closed adiabatic charge, ``m c_v dT = -p dV``, on the reference's own geometry): with
``gamma = k_c`` from IVC to ``theta_c`` and from there on to EVO, which is exactly what
the FPEM's misfire trace claims to be (the unburnt charge on its compression polytrope).  These rows are required (tolerance
:data:`ADIABAT_REL_TOL`): they check the exponent the FPEM uses on each stroke, its
cylinder volume and compression ratio against the definition (a compression polytrope with
the expansion exponent, or an exponent or compression ratio off by 0.5 %, fails them; the
sensitivity self-test claims both), not whether constant exponents fit real gas (the rows
above).

The residual fraction is compared for information (``required=False``): the reference's
is the clearance estimate (isentropic blow-down to the exhaust pressure, no back-flow over
the overlap), the FPEM's a correlation or a fixed value; no derivable bound joins them.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from fpem.engine.cylinder.combustion import CylinderPressureModel
from fpem.engine.cylinder.charge import ChargeModel
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.validation.checks import CheckResult

__all__ = ["cantera_checks", "cantera_rows", "operating_points", "compare_point"]

#: Part load of every engine: manifold pressure, Pa, and speed, rad/s (2000 rpm).
PART_LOAD = (60.0e3, 2000.0 * math.pi / 30.0)
#: Idle: the no-load steady state at this speed, rad/s (the whole-engine checks' idle).
IDLE_SPEED = 75.0


def operating_points(engine) -> list[tuple[str, float, float]]:
    """``(label, manifold pressure Pa, speed rad/s)`` of the family (module docstring)."""
    params = EngineParams.from_engine(engine, "b")
    base = EngineInputs(throttle=0.0)
    thr = throttle_for_speed(params, base, IDLE_SPEED)
    ss = steady_state(params, base, thr)
    return [("idle", float(ss.manifold_pressure), float(ss.speed)),
            ("part-load", *PART_LOAD)]


def _spark_deg(engine, p_man, omega) -> float:
    """The engine's own spark there (its [spark] map, its constant, or the map calibrated on
    the model: :meth:`fpem.engine.params.EngineParams.spark_schedule`)."""
    sched = EngineParams.from_engine(engine, "b").spark_schedule(EngineInputs(throttle=0.0))
    return float(sched.advance_deg(0.0, omega, p_man)[0])


def _charge(engine, p_man, omega):
    """The charge at IVC of the definition: (trapped fuel, x_r, T_ivc, T_man), cylinder 1."""
    params = EngineParams.from_engine(engine, "b")
    ch = params.charge
    air = ch.steady_trapped_air(p_man, omega)[..., 0]
    lam = float(ch.lam())
    fuel = float(air / (lam * ch.parameters.stoichiometric_afr))
    x_r = float(np.atleast_1d(ch.residual_fraction(p_man, omega, lam))[0])
    return fuel, x_r, float(np.atleast_1d(ch.ivc_temperature(x_r))[0]), \
        float(ch.intake.manifold_temperature)


def _fpem_trace(engine, p_man, omega, spark_deg, angle_deg, overrides=None, fired=True,
                charge=None):
    """The FPEM's cylinder-1 pressure on ``angle_deg`` (deg after firing TDC), with
    ``overrides`` of the combustion parameters (the box corners); ``charge``: the engine's
    :class:`ChargeModel` when already built."""
    ch = charge if charge is not None else EngineParams.from_engine(engine, "b").charge
    if overrides:
        par = dataclasses.replace(ch.parameters, **overrides)
        model = CylinderPressureModel(engine, parameters=par)
        ch = ChargeModel(model, ch.intake, ch.settings)
    n = engine.n_cylinders
    soc = np.full(n, -math.radians(spark_deg))
    psi = np.radians(angle_deg)[:, None] + np.zeros(n)
    if fired:
        # the model as the march runs it: the tabulated amplitude of the wall loss
        air = ch.steady_trapped_air(p_man, omega)
        p = ch.steady_pressure(psi, p_man, omega, air, soc)[:, 0]
    else:
        p = ch.pressure(psi, p_man, np.full(n, p_man), np.zeros(n), soc, False)[:, 0]
    return p, ch.model.volume_combustion[0]


def _secant_range(angle, p, vol, start, stop, origin):
    """Secant exponents ``ln(p_o/p)/ln(V/V_o)`` from ``origin`` over ``[start, stop]`` deg."""
    i0 = int(np.argmin(np.abs(angle - origin)))
    sel = (angle >= start) & (angle <= stop)
    n = np.log(p[i0] / p[sel]) / np.log(vol[sel] / vol[i0])
    return float(n.min()), float(n.max()), i0


def _peak(angle, p):
    k = int(np.argmax(p))
    if 0 < k < p.size - 1:                  # parabola through the three points
        y0, y1, y2 = p[k - 1], p[k], p[k + 1]
        d = y0 - 2 * y1 + y2
        s = 0.5 * (y0 - y2) / d if d != 0 else 0.0
        return float(y1 - 0.25 * (y0 - y2) * s), float(angle[k] + s * (angle[1] - angle[0]))
    return float(p[k]), float(angle[k])


def compare_point(ref_engine, fpem_engine, label, p_man, omega, cylinder_ref=None,
                  cache: dict | None = None) -> dict:
    """Every figure of one operating point: the reference's, the FPEM's, the box, the
    tolerances (module docstring).  ``cache`` keeps the reference's runs (the sensitivity
    self-test gives the FPEM another engine, the reference keeps the true one)."""
    from reference_sims.cantera_cylinder import CanteraCylinder, OperatingPoint
    ref = cylinder_ref or CanteraCylinder(ref_engine)
    c = ref_engine.section("combustion")
    spark = _spark_deg(ref_engine, p_man, omega)
    fuel, x_r, t_ivc, t_man = _charge(ref_engine, p_man, omega)
    op = OperatingPoint(p_man, t_man, omega, spark, fuel, x_r, t_ivc)
    cache = {} if cache is None else cache
    key = ("cantera-run", label, p_man, omega)
    if key not in cache:
        mot = ref.run(dataclasses.replace(op, fired=False))
        cache[key] = (mot, ref.run(op, mot))
    mot, fir = cache[key]
    ang, vol = fir.angle_deg, fir.volume
    ivc, evo = c["ivc_deg"], c["evo_deg"]
    # end of burn (99 %) of the definition's Wiebe curve, on the reference's grid
    eob = float(ang[np.argmax(fir.burnt_fraction >= 0.99)])
    c_lo, c_hi, i_ivc = _secant_range(ang, mot.pressure, vol, ivc + 40.0, 0.0, ivc)
    e_lo, e_hi, _ = _secant_range(ang, fir.pressure, vol, eob + 10.0, evo, eob)
    # the burnt gas's own isentrope: the same run with the wall off after 99 % burnt
    gkey = ("cantera-gas", label, p_man, omega)
    if gkey not in cache:
        from reference_sims.cantera_cylinder import CanteraCylinder as _Cyl
        cache[gkey] = _Cyl(ref_engine, step_deg=ref.step_deg, wall_until_deg=eob).run(op, mot)
    g_lo, g_hi, _ = _secant_range(ang, cache[gkey].pressure, vol, eob + 10.0, evo, eob)
    # c_v / R of the reference's mixture from the spark to the peak temperature
    sel = (ang >= -spark) & (ang <= ang[np.argmax(fir.temperature)])
    cv_over_r = _cv_over_r(ref, fir, sel, x_r)
    r_file = fpem_engine.section("combustion")["gas_constant"]
    cv_box = (float(cv_over_r.min()) * r_file, float(cv_over_r.max()) * r_file)

    charge = EngineParams.from_engine(fpem_engine, "b").charge
    # the box's expansion exponent: with the first-law wall loss, the FPEM's k_e is the burnt
    # gas's isentrope (the loss apart); without it, a polytrope standing for both
    k_box = (e_lo, e_hi) if charge.settings.heat_transfer == "none" else (g_lo, g_hi)
    p_f, _ = _fpem_trace(fpem_engine, p_man, omega, spark, ang, charge=charge)
    p_m, _ = _fpem_trace(fpem_engine, p_man, omega, spark, ang, fired=False, charge=charge)
    i_tdc = int(np.argmin(np.abs(ang)))
    k_c = float(np.log(p_m[i_tdc] / p_m[i_ivc]) / np.log(vol[i_ivc] / vol[i_tdc]))
    i_eob = int(np.argmin(np.abs(ang - eob)))
    k_e = float(np.log(p_f[i_eob] / p_f[-1]) / np.log(vol[-1] / vol[i_eob]))
    swept = ref.swept_volume

    def figures(p):
        pk, pk_deg = _peak(ang, p)
        imep = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(vol))) / swept
        return {"peak_pressure": pk, "peak_angle_deg": pk_deg, "closed_imep": imep}

    nominal = figures(p_f)
    corners = [figures(_fpem_trace(fpem_engine, p_man, omega, spark, ang,
                                   dict(polytropic_compression=kc, polytropic_expansion=ke,
                                        cv=cv), charge=charge)[0])
               for kc in (c_lo, c_hi) for ke in k_box for cv in cv_box]
    reference = figures(fir.pressure)
    adiabats = _adiabat_points(ref, ref_engine, fpem_engine, p_man, omega, spark, charge,
                               cache, label)
    return dict(adiabats=adiabats, label=label, manifold_pressure=p_man, omega=omega, spark_advance_deg=spark,
                compression=dict(fpem=k_c, lo=c_lo, hi=c_hi),
                expansion=dict(fpem=k_e, lo=e_lo, hi=e_hi, from_deg=eob),
                expansion_box=k_box, burnt_gas=dict(lo=g_lo, hi=g_hi),
                cv_box=cv_box, nominal=nominal, reference=reference,
                box={k: (min(cn[k] for cn in corners), max(cn[k] for cn in corners))
                     for k in nominal},
                residual=dict(fpem=x_r, reference=fir.residual_fraction),
                motored_tdc=dict(fpem=float(p_m[i_tdc]), reference=float(mot.pressure[i_tdc])),
                heat=dict(released=fir.heat_released, wall=fir.heat_to_wall))


#: Relative tolerance of the motored strokes against the ideal-gas adiabat: RK4 of
#: ``d ln T/dtheta = f(theta)`` is Simpson's rule, whose step error at 0.1 deg,
#: ``(h^4/180) max|f^(4)|``, is below 1e-13; measured 6e-14..1e-13 on every shipped
#: engine (2.6e-13 at 0.05 deg, where the round-off of 2800 steps dominates).  1e-10 leaves
#: a factor of 400 for other machines; the errors it must catch (an exponent or a
#: compression ratio off by 0.5 %) move the trace by more than 1e-3.
ADIABAT_REL_TOL = 1e-10


def _adiabat_points(ref, ref_engine, fpem_engine, p_man, omega, spark, charge, cache,
                    label) -> dict:
    """The FPEM's motored strokes against the reference's ideal-gas adiabats of the true
    engine's exponents: compression with ``k_c`` from IVC at ``P_man`` to ``theta_c``,
    expansion with ``k_c`` from the adiabat's state there to EVO (the FPEM's misfire trace
    is exactly this polytrope, :mod:`fpem.engine.cylinder.charge`)."""
    c = ref_engine.section("combustion")
    key = ("adiabat", label, p_man)
    if key not in cache:
        comp = ref.adiabat(p_man, c["ivc_deg"], c["combustion_angle_deg"],
                           c["polytropic_compression"])
        exp = ref.adiabat(float(comp[1][-1]), c["combustion_angle_deg"], c["evo_deg"],
                          c["polytropic_compression"])
        cache[key] = (comp, exp)
    out = {}
    for stroke, (ang, p_ref) in zip(("compression", "expansion"), cache[key]):
        p_f, _ = _fpem_trace(fpem_engine, p_man, omega, spark, ang, fired=False,
                             charge=charge)
        k = int(np.argmax(np.abs(p_f - p_ref)))
        out[stroke] = dict(error=float(abs(p_f[k] - p_ref[k])), at_deg=float(ang[k]),
                           scale=float(np.max(np.abs(p_ref))), fpem=float(p_f[k]),
                           reference=float(p_ref[k]))
    return out


def _cv_over_r(ref, run, sel, x_r):
    """``c_v / R`` of the reference's zone along ``sel`` of ``run``."""
    from reference_sims.cantera_cylinder import mixture_properties
    return mixture_properties(ref, run.temperature[sel], run.burnt_fraction[sel], x_r)


#: Whether the exponent and figure rows fail the run: yes.  With the files' ``k_c = 1.31``
#: (inside the compression range of every shipped engine), ``k_e`` the burnt gas's
#: isentrope (1.245) and the wall loss taken by the first law through the whole trace
#: (:mod:`fpem.engine.cylinder.wall_loss`), every row passes on every shipped engine; with
#: the former ``eta_hr`` (the burn's loss from the spark on, none after 99 % burnt, a
#: constant ``k_e = 1.30``) the expansion, idle peak and idle IMEP rows failed on the model
#: itself (docs/validation.md, "The exponent and figure rows, measured").
REQUIRED = True

_UNITS = {"peak_pressure": "Pa", "peak_angle_deg": "deg", "closed_imep": "Pa"}


def cantera_rows(point: dict) -> list[CheckResult]:
    """The checks of one operating point's figures (:func:`compare_point`)."""
    lab = point["label"]
    rows = []
    for stroke in ("compression", "expansion"):
        e = point[stroke]
        mid, half = 0.5 * (e["lo"] + e["hi"]), 0.5 * (e["hi"] - e["lo"])
        err = abs(e["fpem"] - mid)
        rows.append(CheckResult(
            name=f"cantera-{lab}-{stroke}-exponent", reference="cantera-cylinder",
            passed=bool(err <= half), max_abs_error=err, max_rel_error=err / mid,
            tolerance=half, unit="-", scale=mid,
            tolerance_reason=(f"half the range {e['lo']:.4f}..{e['hi']:.4f} of the reference's "
                              f"secant exponent over the {stroke} (a constant exponent "
                              "represents it only inside that range)"),
            detail=f"FPEM trace's exponent {e['fpem']:.4f}", extra=dict(e),
            required=REQUIRED))
    for key, unit in _UNITS.items():
        q, r = point["nominal"][key], point["reference"][key]
        lo, hi = point["box"][key]
        tol = max(hi - q, 0.0) if r >= q else max(q - lo, 0.0)
        err = abs(q - r)
        scale = abs(r) if key != "peak_angle_deg" else 1.0
        rows.append(CheckResult(
            name=f"cantera-{lab}-{key.replace('_', '-')}", reference="cantera-cylinder",
            passed=bool(err <= tol), max_abs_error=err, max_rel_error=err / scale,
            tolerance=tol, unit=unit, scale=scale,
            tolerance_reason=("reach of the FPEM over the box of constant exponents and c_v "
                              "consistent with the reference (k_c {:.3f}..{:.3f}, k_e "
                              "{:.3f}..{:.3f}, c_v {:.0f}..{:.0f} J/(kg K))").format(
                point["compression"]["lo"], point["compression"]["hi"],
                *point["expansion_box"], *point["cv_box"]),
            detail=(f"FPEM {q:.6g}, Cantera {r:.6g} {unit} at {point['manifold_pressure']:.0f} "
                    f"Pa, {point['omega']:.1f} rad/s, spark {point['spark_advance_deg']:.1f} "
                    "deg BTDC"),
            extra={"fpem": q, "cantera": r, "box": [lo, hi]}, required=REQUIRED))
    for stroke, a in point["adiabats"].items():
        tol = ADIABAT_REL_TOL * a["scale"]
        rows.append(CheckResult(
            name=f"cantera-{lab}-motored-{stroke}", reference="ideal-gas-adiabat",
            passed=bool(a["error"] <= tol), max_abs_error=a["error"],
            max_rel_error=a["error"] / a["scale"], tolerance=tol, unit="Pa", scale=a["scale"],
            tolerance_reason=("the reference's step error (RK4 of d ln T/dtheta, Simpson's "
                              "rule at 0.1 deg: < 1e-13 relative, measured 6e-14..1e-13) "
                              "with a factor 400 for other machines: 1e-10 of the peak"),
            detail=(f"largest difference at {a['at_deg']:.1f} deg: FPEM {a['fpem']:.6g} Pa, "
                    f"adiabat {a['reference']:.6g} Pa (the definition's k_c, geometry "
                    "and compression ratio)"),
            extra=dict(a), required=True))
    res = point["residual"]
    err = abs(res["fpem"] - res["reference"])
    rows.append(CheckResult(
        name=f"cantera-{lab}-residual-fraction", reference="cantera-cylinder",
        passed=bool(err <= 0.5 * res["reference"]), max_abs_error=err,
        max_rel_error=err / res["reference"], tolerance=0.5 * res["reference"], unit="-",
        scale=res["reference"], required=False,
        tolerance_reason=("informational: the reference's clearance estimate has no "
                          "back-flow over the overlap; half of it is shown as a band"),
        detail=f"FPEM x_r {res['fpem']:.4f}, Cantera clearance estimate "
               f"{res['reference']:.4f}", extra=dict(res)))
    return rows


def cantera_checks(run) -> None:
    """The family on ``run`` (engines with ``[combustion]``): the reference on the true
    engine, the FPEM on ``run.fpem_engine``."""
    if not run.engine.sections.get("combustion"):
        return
    if not run.sizes.whole_engine:        # the quick runs of the report tests
        run.log("Cantera cylinder: switched off with the whole-engine checks (Sizes)")
        return
    t0 = time.perf_counter()
    from reference_sims.cantera_cylinder import CanteraCylinder
    ref = run.cached(("cantera-cylinder",), lambda: CanteraCylinder(run.engine))
    points = run.cached(("cantera-points",), lambda: operating_points(run.engine))
    for label, p_man, omega in points:
        def rows(label=label, p_man=p_man, omega=omega):
            return cantera_rows(compare_point(run.engine, run.fpem_engine, label, p_man,
                                              omega, ref, run.cache))
        run.guarded(f"cantera-{label}", "cantera-cylinder", "-",
                    "the Cantera cylinder checks are required", rows)
    run.log(f"Cantera cylinder ({time.perf_counter() - t0:.1f} s)")
