"""One pressure path: the cylinder pressure ``simulate_engine`` runs held to the stand-alone
model at round-off.

Two classes compute the analytic cylinder pressure of Eriksson and Andersson:
:class:`fpem.engine.cylinder.charge.ChargeModel` (``p = A + B P_man + C X + D Y``, the path of
``simulate_engine``, the sweeps, identification and the FMU) and
:class:`fpem.engine.cylinder.combustion.CylinderPressureModel` (the trace of the stand-alone model,
vectorized and a scalar fast path).  They are the same physics when ``X`` is the manifold
pressure and ``Y`` the constant-volume rise of the stand-alone model's own charge,
``Y = R m_f q_HV eta_f / (c_v V_3)`` with ``m_f`` of
:meth:`~fpem.engine.cylinder.combustion.CylinderPressureModel.trapped_mass` and no wall loss
(``eta_hr = 1``).  :func:`pressure_path_check` compares the three evaluations over the full
720 deg of every cylinder, fired and misfired, at three sparks and two manifold pressures.

Tolerance: the two paths evaluate the same expressions in a different order (``p_3 = p_2 T_3
/ T_2`` against ``X R_c + Y``; ``T_2 = T_ivc R_c^((k_c - 1)/k_c)`` and back), a few dozen
rounded operations on each value: each rounding is at most 2^-53 relative, so 1e-12 of the
largest pressure is ~50 roundings at the largest magnitude, and far below any change of
the physics (a compression exponent moved by 1e-6 moves the TDC pressure by ~2e-6).
"""

from __future__ import annotations

import math

import numpy as np

from fpem.engine.params import EngineParams
from fpem.validation.checks import CheckResult

__all__ = ["pressure_path_check", "pressure_path_errors", "PRESSURE_PATH_TOLERANCE"]

#: Relative tolerance of the two paths (module docstring).
PRESSURE_PATH_TOLERANCE = 1e-12


def pressure_path_errors(engine, manifold_pressures=(35e3, 90e3), sparks_deg=None,
                         n: int = 1441) -> dict:
    """Largest differences of the ``ChargeModel`` path from the stand-alone model.

    Returns
    -------
    dict
        ``vector`` and ``scalar``: largest ``|p_charge - p_standalone|``, Pa;
        ``scale``: largest pressure, Pa; ``cases``: how many traces were compared.
    """
    params = EngineParams.from_engine(engine, "b")
    model, charge = params.pressure_model, params.charge
    par = model.parameters
    nc = engine.n_cylinders
    t_man = params.manifold_temperature
    if sparks_deg is None:
        base = par.spark_advance_deg
        sparks_deg = (base - 10.0, base, base + 10.0)
    theta = np.linspace(0.0, 4.0 * math.pi, n)
    psi = model.cycle_angle(theta)
    lam = float(model._lambda(None))
    err_v = err_s = scale = 0.0
    cases = 0
    for p_man in manifold_pressures:
        _, _, fuel = model.trapped_mass(p_man, t_man)
        y = (par.gas_constant * fuel * par.heating_value
             * float(_eta_f(par, lam)) / (par.cv * model.volume_combustion))
        x = np.full(nc, p_man)
        for spark in sparks_deg:
            for fired in (True, False):
                soc = np.full(nc, -math.radians(spark))
                p_charge = charge.pressure(psi, p_man, x, y if fired else 0.0 * y, soc, fired)
                p_vec = model.pressure(theta, p_man, t_man, spark_advance_deg=spark,
                                       fired=fired)
                p_sc = np.array([model.pressure(float(t), p_man, t_man,
                                                spark_advance_deg=spark, fired=fired)
                                 for t in theta[::8]])
                err_v = max(err_v, float(np.max(np.abs(p_charge - p_vec))))
                err_s = max(err_s, float(np.max(np.abs(p_charge[::8] - p_sc))))
                scale = max(scale, float(np.max(np.abs(p_vec))))
                cases += 1
    return dict(vector=err_v, scalar=err_s, scale=scale, cases=cases)


def _eta_f(par, lam):
    """``eta_f`` of the section (the stand-alone model's formula)."""
    from fpem.engine.cylinder.combustion_params import combustion_efficiency
    return combustion_efficiency(lam, par.combustion_efficiency)


def pressure_path_check(run) -> None:
    """The check of the module docstring, on the FPEM side's engine (engines with
    ``[combustion]``)."""
    if not run.engine.sections.get("combustion"):
        return

    def rows():
        e = pressure_path_errors(run.fpem_engine)
        err = max(e["vector"], e["scalar"])
        return [CheckResult.from_errors(
            "cylinder-pressure-path", "fpem-combustion", err, e["scale"],
            PRESSURE_PATH_TOLERANCE, "Pa",
            tolerance_reason=("1e-12 of the largest pressure: the same expressions in another "
                              "order (fpem/validation/pressure_path.py)"),
            detail=(f"ChargeModel.pressure against CylinderPressureModel.pressure (vector "
                    f"{e['vector']:.2e} Pa, scalar {e['scalar']:.2e} Pa) over 720 deg, "
                    f"{e['cases']} traces (fired and misfired, 3 sparks, 2 manifold "
                    "pressures)"),
            extra=e)]
    run.guarded("cylinder-pressure-path", "fpem-combustion", "Pa",
                "the pressure path check is required", rows)
