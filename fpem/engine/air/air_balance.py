"""Air conserved between the air path and the cylinders: the trapped air of every cycle
against the port flow integrated over its induction interval.

An independent check of :mod:`fpem.engine.march.cycle_forcing`: the port mass flow ``m_ao`` the
run recorded at its grid nodes is interpolated by a cubic spline in crank angle
(``m_ao / omega``, so that ``int m_ao dt = int (m_ao / omega) dtheta``) and integrated
exactly between consecutive inlet-valve closings; the air each cycle trapped must equal that
integral.  The spline and the integrator's fourth-order quadrature are different rules on
the same nodes, so their difference is the quadrature error (~h^4), far below 1e-6.
"""

from __future__ import annotations

import numpy as np

__all__ = ["air_balance"]


def air_balance(result) -> dict:
    """Trapped air of every complete induction interval of a run against the port flow.

    Parameters
    ----------
    result : fpem.engine.march.result.EngineResult
        Realization b with the conserved charge (``result.cycles`` set).

    Returns
    -------
    dict
        ``trapped`` and ``port`` (kg, per cycle whose whole interval lies inside the run),
        ``relative_error`` (``trapped / port - 1``), ``cylinder`` (1-based),
        ``ivc_time`` (s).

    Raises
    ------
    ValueError
        The result has no per-cycle charges.
    """
    from scipy.interpolate import CubicSpline

    cyc = result.cycles
    if cyc is None or result.port_air_mass_flow is None:
        raise ValueError("result: needs realization b with the conserved charge "
                         "(simulate_engine(..., charge='conserved'))")
    theta = result.crank_angle
    spline = CubicSpline(theta, result.port_air_mass_flow / result.speed)
    ang = cyc["ivc_angle"]
    inside = (ang > theta[0]) & (ang <= theta[-1])
    # an interval counts when both of its ends lie inside the run
    ok = np.nonzero(inside[1:] & inside[:-1])[0] + 1
    port = np.array([spline.integrate(ang[k - 1], ang[k]) for k in ok])
    trapped = cyc["trapped_air"][ok]
    return dict(trapped=trapped, port=port, relative_error=trapped / port - 1.0,
                cylinder=cyc["cylinder"][ok], ivc_time=cyc["ivc_time"][ok])
