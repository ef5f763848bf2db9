"""Residual gas fraction of the trapped charge against manifold and exhaust pressure.

The form of Fox, Cheng and Heywood (SAE 931025; Heywood, *Internal Combustion Engine
Fundamentals*, 2nd ed., section 6.4) has two parts:

* the burnt gas left in the clearance volume at exhaust pressure, which grows as the
  manifold pressure falls: ``0.632 (phi / r_c) (p_man / p_exh)^(-0.74)``;
* the back-flow of exhaust into the inlet port during the valve overlap, proportional to
  the overlap time ``1/omega`` and to ``sqrt(|p_exh - p_man|)``:
  ``K_ov (p_man / p_exh)^(-0.87) sqrt(|p_exh - p_man|) / omega``.

Fox, Cheng and Heywood write the second term as ``1.266 (OF / N) (p_i/p_e)^(-0.87)
sqrt(|p_e - p_i|)`` with N in rev/min, pressures in kPa and the overlap factor OF
(valve overlap angle and valve geometry).  In SI, ``K_ov = 1.266 OF (2 pi / 60) /
sqrt(1000 Pa)``, in rad s^-1 Pa^-1/2; it is the ``[combustion]`` key
``residual_overlap_coefficient``.  ``phi = 1/lambda`` is the equivalence ratio.

The fraction is clipped to [0, 0.5]: the correlation was fitted to fractions up to about
0.3, and beyond one half the charge would not burn.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fox_cheng_heywood", "MAX_RESIDUAL_FRACTION"]

#: Upper clip of the correlated residual fraction (module docstring).
MAX_RESIDUAL_FRACTION = 0.5


def fox_cheng_heywood(manifold_pressure, exhaust_pressure: float, omega,
                      compression_ratio: float, overlap_coefficient: float, lam=1.0):
    """Residual gas mass fraction ``x_r`` of the trapped charge.

    Parameters
    ----------
    manifold_pressure : array_like
        ``p_man``, Pa (> 0).
    exhaust_pressure : float
        ``p_exh``, Pa.
    omega : array_like
        Crank speed, rad/s (> 0).
    compression_ratio : float
        ``r_c``.
    overlap_coefficient : float
        ``K_ov``, rad s^-1 Pa^-1/2 (module docstring); 0 drops the overlap term.
    lam : array_like
        Relative air-fuel ratio ``lambda`` (``phi = 1/lambda``).

    Returns
    -------
    ndarray or float
        ``x_r`` in [0, 0.5], shape of the broadcast arguments.
    """
    p_i = np.asarray(manifold_pressure, dtype=float)
    omega = np.asarray(omega, dtype=float)
    ratio = p_i / exhaust_pressure
    clearance = 0.632 / (np.asarray(lam, dtype=float) * compression_ratio) * ratio ** -0.74
    overlap = (overlap_coefficient * ratio ** -0.87
               * np.sqrt(np.abs(exhaust_pressure - p_i)) / np.maximum(omega, 1e-9))
    return np.clip(clearance + overlap, 0.0, MAX_RESIDUAL_FRACTION)
