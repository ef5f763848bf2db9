"""Fit of the volumetric efficiency's cubic (eq. A.1, thesis Appendix A.1) to the
quasi-steady points of a log, with the throttle model of step 1
(:mod:`fpem.measurements.identification`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fpem.definition import Engine
from fpem.engine.air.airpath import displacement, throttle_mass_flow
from fpem.engine.params import EngineParams
from fpem.errors import UsageError
from fpem.measurements.logs import EngineLog

__all__ = ["EtaFit", "steady_points", "fit_volumetric_efficiency"]


@dataclass
class EtaFit:
    """Cubic ``eta_v = b0 + b1 w + b2 w^2 + b3 w^3`` fitted to steady points (eq. A.1)."""

    coefficients: np.ndarray          # b0..b3
    initial: np.ndarray
    speed: np.ndarray                 # rad/s of the steady points
    eta: np.ndarray                   # eta_v of the points
    manifold_pressure: np.ndarray
    throttle_deg: np.ndarray
    rms: float                        # sqrt(SSE / (n - 4)), as Matlab's curve fitting RMSE
    rms_plain: float                  # sqrt(SSE / n)


def steady_points(log: EngineLog, *, window: float = 1.0, throttle_tol_deg: float = 0.2,
                  speed_tol: float = 0.03, pressure_tol: float = 0.02) -> np.ndarray:
    """Means of ``(throttle, speed, pressure, dP/dt)`` over quasi-steady windows, (k, 4).

    The log is cut into windows of ``window`` s; a window counts when no throttle step lies
    inside it (the means of its halves differ by less than ``throttle_tol_deg``, its range
    is below 1 deg) and speed and pressure drift by less than the relative tolerances
    between its halves (means: logger noise and quantisation do not break a plateau).
    ``dP/dt`` is the slope of a straight line through the window's pressure samples.
    Consecutive windows at one throttle whose speeds differ by less than 1 % are merged."""
    t = log.time
    edges = np.arange(t[0], t[-1] + 1e-9, window)
    rows = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (t >= a) & (t < b)
        if np.count_nonzero(sel) < 6:
            continue
        thr, w, p = log["throttle_deg"][sel], log["crank_speed"][sel], \
            log["manifold_pressure"][sel]
        h = sel.sum() // 2
        drift = [abs(x[:h].mean() - x[h:].mean()) for x in (thr, w, p)]
        if (drift[0] < throttle_tol_deg and np.ptp(thr) < 1.0
                and drift[1] < speed_tol * w.mean() and drift[2] < pressure_tol * p.mean()):
            slope = float(np.polyfit(t[sel], p, 1)[0])
            rows.append((thr.mean(), w.mean(), p.mean(), slope, a))
    groups: list[list] = []
    for r in rows:
        g = groups[-1] if groups else None
        if g and abs(g[-1][0] - r[0]) <= throttle_tol_deg and abs(g[-1][4] + window - r[4]) \
                < 1e-9 and abs(g[-1][1] - r[1]) < 0.01 * r[1]:
            g.append(r)
        else:
            groups.append([r])
    return np.array([np.mean([x[:4] for x in g], axis=0) for g in groups]).reshape(-1, 4)


def fit_volumetric_efficiency(engine: Engine, log: EngineLog, **kw) -> EtaFit:
    """Fit eq. A.1 from a log's quasi-steady points.

    The port flow follows from the manifold equation (3.22) at each point,
    ``m_ao = m_ai(alpha, P_man) - V_man dP_man/dt / (gamma R T_amb)`` (at a steady point the
    throttle flow; the slope term corrects a manifold still settling), with the engine's
    throttle model (its ``discharge_coefficient`` and ``idle_air_mass_flow``, e.g. from
    step 1); then ``eta_v = m_ao R T_man 4 pi / (V_d omega P_man)`` (eq. 3.23).  The cubic
    is fitted by linear least squares (``numpy.polyfit``).

    Raises
    ------
    UsageError
        Fewer than 5 points (4 coefficients and one degree of freedom).
    """
    params = EngineParams.from_engine(engine)
    pts = steady_points(log, **kw)
    if pts.shape[0] < 5:
        raise UsageError(f"{log.source}: {pts.shape[0]} quasi-steady points found; the eta_v "
                         "cubic needs at least 5 (hold the throttle at 5 or more levels, "
                         "2 s each)")
    thr, w, p, slope = pts.T
    intake = params.intake
    m_ao = throttle_mass_flow(thr, p, intake) - intake.manifold_volume * slope / (
        intake.heat_capacity_ratio * intake.gas_constant * intake.ambient_temperature)
    eta = m_ao * intake.gas_constant * intake.manifold_temperature * 4.0 * math.pi / (
        displacement(engine) * w * p)
    coef = np.polyfit(w, eta, 3)[::-1]
    resid = eta - np.polyval(coef[::-1], w)
    sse = float(resid @ resid)
    return EtaFit(coefficients=coef, initial=np.asarray(intake.volumetric_efficiency, float),
                  speed=w, eta=eta, manifold_pressure=p, throttle_deg=thr,
                  rms=math.sqrt(sse / (w.size - 4)), rms_plain=math.sqrt(sse / w.size))
