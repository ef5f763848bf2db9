"""Woschni's wall heat transfer: the correlation and the chamber's area.

The analytic pressure model (Eriksson and Andersson) releases the fuel's heat as a
constant-volume temperature rise; its compression polytrope (``k_c``) carries the heat lost
on compression.  The heat the burnt gas gives to the walls is Woschni's correlation
(Woschni 1967; Heywood, *Internal Combustion Engine Fundamentals*, section 12.4) along the
model's pressure and temperature, taken off the pressure by the first law in
:mod:`fpem.engine.cylinder.wall_loss`:

    h = C_w 3.26 B^-0.2 p^0.8 T^-0.55 w^0.8         (W/(m^2 K), p in kPa, B in m)
    w = 2.28 S_p + 3.24e-3 (V_d T_ivc / (p_ivc V_ivc)) (p - p_mot)     (m/s)
    dQ_wall/dtheta = h A (T - T_wall) / omega,   A = 2 A_p + 4 V / B

with ``S_p`` the mean piston speed, ``p_mot`` the motored (compression-polytrope) pressure,
``A`` the area of a flat head and crown plus the liner above the piston, and ``C_w`` the
multiplier ``combustion.woschni_multiplier``.

The loss grows as the manifold pressure and the speed fall (``Q_wall / Q_fuel`` scales about
as ``p^-0.2 omega^-0.2`` at fixed phasing) and as the spark advances (the burn then sits
near TDC, where the gas is hottest): that moves the efficiency with the operating point and
puts the best spark after the no-loss optimum.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["woschni_coefficient", "chamber_area", "END_OF_BURN"]

#: Burnt fraction that ends the burn (the Cantera family's expansion starts there).
END_OF_BURN = 0.99


def woschni_coefficient(pressure, temperature, gas_speed, bore: float, multiplier: float = 1.0):
    """Woschni's heat-transfer coefficient, W/(m^2 K).

    Parameters
    ----------
    pressure : array_like
        Pa (converted to kPa inside, as the correlation is written).
    temperature : array_like
        K.
    gas_speed : array_like
        Characteristic gas speed ``w``, m/s.
    bore : float
        m.
    multiplier : float
        ``C_w``.
    """
    p_kpa = np.asarray(pressure, dtype=float) * 1e-3
    return (multiplier * 3.26 * bore ** -0.2 * p_kpa ** 0.8
            * np.asarray(temperature, dtype=float) ** -0.55
            * np.maximum(np.asarray(gas_speed, dtype=float), 0.0) ** 0.8)


def chamber_area(volume, piston_area: float, bore: float):
    """Wall area of the chamber, m^2: flat head and crown plus the liner, ``2 A_p + 4 V/B``."""
    return 2.0 * piston_area + 4.0 * np.asarray(volume, dtype=float) / bore


def mean_piston_speed(omega, stroke: float):
    """``S_p = 2 stroke n = stroke omega / pi``, m/s."""
    return stroke * np.asarray(omega, dtype=float) / math.pi
