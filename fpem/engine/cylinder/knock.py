"""Knock onset of the end gas: Douaud and Eyzat's induction time integrated as Livengood and Wu.

The unburnt end gas ahead of the flame autoignites (knocks) when the chemistry of its
compression-heated mixture runs to completion before the flame consumes it.  Livengood and
Wu (1955) sum the progress of that chemistry as

    I(theta) = integral from IVC to theta of  dt / tau(p(t), T_u(t)),

and knock occurs where ``I`` reaches 1.  The induction time ``tau`` is the correlation of
Douaud and Eyzat (SAE 780080, 1978; Heywood, *Internal Combustion Engine Fundamentals*,
2nd ed., section 9.6.3), fitted on primary reference fuels in a CFR engine:

    tau = 17.68 ms (ON / 100)^3.402 (p / 1 atm)^-1.7 exp(3800 K / T_u).

On the analytic cylinder-pressure model (:mod:`fpem.engine.cylinder.charge`) ``p`` is the
cycle's trace ``A + B P_man + C X + D Y - E Z`` (the first-law wall loss included) and the unburnt gas is compressed from its IVC
state isentropically with the compression exponent: ``T_u = T_ivc (p / X)^((k_c - 1)/k_c)``
(the burnt gas expands behind the flame; the end gas only sees the pressure).  The integral
runs at the engine speed ``omega`` (``dt = dpsi / omega``) up to :data:`END_OF_KNOCK_BURNT`
burnt: once 90 % of the charge has burnt, the little end gas left cannot knock harmfully.

:func:`knock_integral` is ``I`` at that angle; :func:`knock_limited_advance` is the largest
advance with ``I < 1`` (the knock-limited spark advance, KLSA).  The correlation has no
knowledge of the real combustion chamber (turbulence, hot spots, the residual gas's
chemistry); a calibration for a real engine replaces the limit.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["induction_time", "knock_integral", "knock_limited_advance", "TAU_REF_S",
           "PRESSURE_EXPONENT", "ACTIVATION_TEMPERATURE_K", "OCTANE_EXPONENT",
           "END_OF_KNOCK_BURNT"]

#: Douaud and Eyzat's constants (SAE 780080): tau in s, p in atm, T in K.
TAU_REF_S = 17.68e-3
OCTANE_EXPONENT = 3.402
PRESSURE_EXPONENT = 1.7
ACTIVATION_TEMPERATURE_K = 3800.0
ATM = 101325.0
#: The integral ends when this fraction of the charge has burnt.
END_OF_KNOCK_BURNT = 0.9
#: Crank-angle step of the integral, rad (0.25 deg: the integrand peaks over some 10 deg).
STEP = math.radians(0.25)


def induction_time(pressure, temperature, octane_number):
    """Douaud and Eyzat's induction time, s, of an end gas at ``pressure`` (Pa) and
    ``temperature`` (K) for a fuel of ``octane_number``."""
    p = np.asarray(pressure, dtype=float) / ATM
    return (TAU_REF_S * (float(octane_number) / 100.0) ** OCTANE_EXPONENT
            * p ** -PRESSURE_EXPONENT
            * np.exp(ACTIVATION_TEMPERATURE_K / np.asarray(temperature, dtype=float)))


def _burn_end_angle(charge, soc: float) -> float:
    """Cycle angle (rad after firing TDC) where :data:`END_OF_KNOCK_BURNT` has burnt."""
    m = charge.model
    x = (-math.log1p(-END_OF_KNOCK_BURNT) / m._wiebe_a) ** (1.0 / (m._wiebe_m + 1.0))
    return soc + x * m._wiebe_total


def knock_integral(charge, manifold_pressure: float, omega: float, advance_deg: float,
                   octane_number: float) -> float:
    """Livengood and Wu's integral at 90 % burnt of the steady cycle at ``(manifold_pressure
    Pa, omega rad/s)`` with the spark ``advance_deg`` (deg before firing TDC), largest over
    the cylinders; ``>= 1`` knocks.

    ``charge`` is a :class:`fpem.engine.cylinder.charge.ChargeModel`; the cycle is its
    steady cycle there (the trapped charge and heat release of ``steady_cycle``)."""
    m = charge.model
    soc = -math.radians(float(advance_deg))
    p = float(manifold_pressure)
    air = charge.steady_trapped_air(p, omega)
    x, _, x_r, _ = charge.cycle_values(p, omega, air, soc)
    n = charge.n_cylinders
    x = np.broadcast_to(x, (n,))
    t_ivc = np.broadcast_to(charge.ivc_temperature(x_r), (n,))
    end = _burn_end_angle(charge, soc)
    k = max(2, int(math.ceil((end - m._ivc) / STEP)))
    psi = np.linspace(m._ivc, end, k + 1)[:, None] + np.zeros(n)
    # the trace as the march runs it: the first-law wall loss, not eta_hr
    trace = charge.steady_pressure(psi, p, omega, air, np.full(n, soc))
    kc = charge.parameters.polytropic_compression
    t_u = t_ivc * (trace / x) ** ((kc - 1.0) / kc)
    rate = 1.0 / (float(omega) * induction_time(trace, t_u, octane_number))   # per rad
    h = (end - m._ivc) / k
    integral = h * (0.5 * (rate[0] + rate[-1]) + rate[1:-1].sum(axis=0))
    return float(np.max(integral))


def knock_limited_advance(charge, manifold_pressure: float, omega: float,
                          octane_number: float, upper_deg: float,
                          lower_deg: float = -10.0, tol_deg: float = 0.05) -> float:
    """The largest advance in ``[lower_deg, upper_deg]`` (deg before firing TDC) whose
    :func:`knock_integral` stays below 1: ``upper_deg`` when it does not knock there,
    ``lower_deg`` when even that knocks (bisection to ``tol_deg``)."""
    def knocks(a):
        return knock_integral(charge, manifold_pressure, omega, a, octane_number) >= 1.0
    if not knocks(upper_deg):
        return float(upper_deg)
    if knocks(lower_deg):
        return float(lower_deg)
    lo, hi = float(lower_deg), float(upper_deg)
    while hi - lo > tol_deg:
        mid = 0.5 * (lo + hi)
        if knocks(mid):
            hi = mid
        else:
            lo = mid
    return lo
