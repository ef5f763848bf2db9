"""The air path of the model users run, checked on its own: the manifold mass balance
integrated independently against the flows of a ``simulate_engine`` run.

``simulate_engine`` (realization b, conserved charge: what scenarios, identification,
sweeps and the FMU run) reports the manifold pressure ``P_man``, the crank speed, the
throttle input and the port flow ``m_ao`` at every node of its crank-angle grid.  The
manifold is isothermal (thesis eqs. 3.22a, 4.22a)::

    dP_man/dtheta = (T_amb gamma R / V_man) (m_ai - m_ao) / omega

with ``V_man``, ``T_amb``, ``gamma``, ``R`` read here from the *definition* (the true engine:
the sensitivity self-test gives the FPEM a wrong one), ``m_ai`` the throttle flow of the
plate angle at the reported throttle, manifold pressure and speed (eq. 3.21 of
:func:`fpem.engine.air.airpath.throttle_mass_flow` with the definition's intake), and ``m_ao``
as the run reports it.  The rate at the nodes is interpolated by a cubic spline in crank
angle and integrated exactly from the first node; the result must be the run's
``P_man`` at every node.

Tolerance: the quadrature error of that spline integral, bounded by the same integral on
every second node (a rule of order ``p >= 1`` on the finer nodes errs by at most
``|I_h - I_2h| / (2^p - 1) <= |I_h - I_2h|``), plus the run's own convergence: the
fixed-point sweeps stop at a relative change ``rtol`` of the manifold pressure per
segment, ``rtol x max P_man x segments``.
"""

from __future__ import annotations

import numpy as np

from fpem.engine.air.airpath import IntakeParameters, throttle_mass_flow
from fpem.engine.air.positioner import plate_angle

__all__ = ["manifold_balance"]


def _integral(theta, rate):
    """``int rate dtheta`` from the first node to each node (cubic spline, exact)."""
    from scipy.interpolate import CubicSpline
    return CubicSpline(theta, rate).antiderivative()(theta)


def manifold_balance(result, engine) -> dict:
    """The independent balance of the module docstring.

    Parameters
    ----------
    result : fpem.engine.march.result.EngineResult
        Realization b (``port_air_mass_flow`` set).
    engine : Engine
        The definition whose manifold the balance integrates.

    Returns
    -------
    dict
        ``error`` (largest ``|P_balance - P_man|``, Pa), ``quadrature`` (the every-second-
        node bound, Pa), ``swing`` (``max P_man - min P_man``, Pa), ``balance`` (Pa at the
        nodes).
    """
    if result.port_air_mass_flow is None:
        raise ValueError("result: needs a run of realization b (the port flow)")
    ia = IntakeParameters.from_engine(engine)
    # the balance's constant straight from the definition's [intake] keys (not through the
    # FPEM's IntakeParameters, which the run itself uses)
    v = engine.section("intake")
    k = v["ambient_temperature"] * v["heat_capacity_ratio"] * v["gas_constant"] \
        / v["manifold_volume"]
    th, w, p = result.crank_angle, result.speed, result.manifold_pressure
    m_ai = throttle_mass_flow(plate_angle(result.throttle_deg, w, ia), p, ia)
    rate = k * (m_ai - result.port_air_mass_flow) / w            # Pa/rad
    fine = p[0] + _integral(th, rate)
    coarse = p[0] + _integral(th[::2], rate[::2])
    quad = float(np.max(np.abs(fine[::2] - coarse)))
    return dict(error=float(np.max(np.abs(fine - p))), quadrature=quad,
                swing=float(p.max() - p.min()), balance=fine, nodes=int(th.size))
