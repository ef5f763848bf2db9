"""A spark map calibrated on the model itself: MBT, the knock limit, and the idle retard of
engine controllers.

MBT (minimum advance for best torque) at a steady operating point ``(P_man, omega)`` is the
advance of the largest gross IMEP of the cylinder-pressure model there
(:meth:`fpem.engine.cylinder.charge.ChargeModel.steady_cycle`), found by bounded scalar
minimisation to :data:`MBT_TOLERANCE_DEG`.  Production controllers run below MBT at idle
and low speed: the retard is their torque reserve (a spark advance step gives torque at
once while the air path takes a manifold time constant) and keeps the idle calm.
:data:`IDLE_RETARD_DEG` is the retard over speed that ``thesis_i4``'s map uses (8 deg at
idle, 4 deg at 100 rad/s, none from 150 rad/s).  At high load and low speed the end gas
would knock at MBT: the advance is held ``combustion.knock_margin_deg`` below the
knock-limited advance of :mod:`fpem.engine.cylinder.knock` (Douaud and Eyzat's induction
time for ``combustion.octane_number``).  The map's advance is

    min(MBT - idle retard, KLSA - knock margin),

a calibration for a real engine replaces it.

:func:`mbt_spark_map` returns the ``[spark]`` section of the engine definition
(``speed_points``, ``load_points``, ``advance_deg``); :func:`spark_section_toml` writes it
as TOML (``python scripts/mbt_spark_map.py ENGINE`` prints it).  An engine whose file has
neither a ``[spark]`` map nor a ``combustion.spark_advance_deg`` runs on this map
(:meth:`fpem.engine.params.EngineParams.spark_schedule`).
"""

from __future__ import annotations

import numpy as np

from fpem.engine.cylinder.knock import knock_limited_advance

__all__ = ["mbt_advance", "mbt_spark_map", "spark_section_toml", "calibrated_advance",
           "SPEED_POINTS", "LOAD_POINTS", "IDLE_RETARD_DEG", "MBT_TOLERANCE_DEG"]

#: Speeds of the map, rad/s (idle to 6200 rpm), and its manifold pressures, Pa.
SPEED_POINTS = (50.0, 75.0, 100.0, 150.0, 250.0, 400.0, 650.0)
LOAD_POINTS = (15.0e3, 30.0e3, 50.0e3, 75.0e3, 101.0e3)
#: Retard below MBT over speed, ``((speed rad/s, deg), ...)``, linear between, held outside.
IDLE_RETARD_DEG = ((75.0, 8.0), (100.0, 4.0), (150.0, 0.0))
#: Bracket of the MBT search, deg before firing TDC, and its tolerance.
MBT_BRACKET_DEG = (0.0, 50.0)
MBT_TOLERANCE_DEG = 0.05


def _charge(model):
    """The :class:`fpem.engine.cylinder.charge.ChargeModel` of ``model`` (an
    :class:`fpem.engine.params.EngineParams` or the charge model itself)."""
    return getattr(model, "charge", model)


def mbt_advance(model, manifold_pressure: float, omega: float) -> float:
    """MBT at ``(manifold_pressure Pa, omega rad/s)``, deg before firing TDC (the mean gross
    IMEP over the cylinders is the torque measure).  ``model``: EngineParams or ChargeModel."""
    from scipy.optimize import minimize_scalar
    ch = _charge(model)

    def minus_imep(advance):
        cycle = ch.steady_cycle(manifold_pressure, omega, advance, peak=False)
        return -float(np.mean(cycle.gross_imep))
    res = minimize_scalar(minus_imep, bounds=MBT_BRACKET_DEG, method="bounded",
                          options=dict(xatol=MBT_TOLERANCE_DEG))
    return float(res.x)


def idle_retard(omega: float) -> float:
    """Retard below MBT at ``omega`` (rad/s), deg (:data:`IDLE_RETARD_DEG`)."""
    w, r = zip(*IDLE_RETARD_DEG)
    return float(np.interp(omega, w, r))


def calibrated_advance(model, manifold_pressure: float, omega: float) -> float:
    """``min(MBT - idle retard, KLSA - knock margin)`` at ``(manifold_pressure Pa, omega
    rad/s)``, deg before firing TDC (module docstring)."""
    ch = _charge(model)
    par = ch.settings
    mbt = mbt_advance(ch, manifold_pressure, omega)
    klsa = knock_limited_advance(ch, manifold_pressure, omega, par.octane_number, mbt)
    return min(mbt - idle_retard(omega),
               klsa - par.knock_margin_deg if klsa < mbt else np.inf)


def mbt_spark_map(model, speeds=SPEED_POINTS, loads=LOAD_POINTS,
                  step_deg: float = 0.5, progress=None) -> dict:
    """The ``[spark]`` section: :func:`calibrated_advance` at every ``(speed, load)``,
    rounded to ``step_deg``.  ``model``: EngineParams or ChargeModel.  ``progress``:
    optional callable given each finished speed row."""
    rows = []
    for w in speeds:
        row = [calibrated_advance(model, p, w) for p in loads]
        rows.append([round(a / step_deg) * step_deg for a in row])
        if progress is not None:
            progress(w, rows[-1])
    return {"speed_points": [float(w) for w in speeds],
            "load_points": [float(p) for p in loads],
            "advance_deg": [a for row in rows for a in row]}


def spark_section_toml(section: dict, comment: str = "") -> str:
    """``[spark]`` as TOML text, one row of ``advance_deg`` per speed."""
    n = len(section["load_points"])
    adv = section["advance_deg"]
    lines = [f"[spark]{'  # ' + comment if comment else ''}",
             "speed_points = [" + ", ".join(f"{w:g}" for w in section["speed_points"])
             + "]   # rad/s",
             "load_points = [" + ", ".join(f"{p:.6g}" for p in section["load_points"])
             + "]   # Pa, manifold pressure",
             "advance_deg = [                      # deg before TDC, one row per speed"]
    for k, w in enumerate(section["speed_points"]):
        vals = ", ".join(f"{a:4.1f}" for a in adv[k * n:(k + 1) * n])
        lines.append(f"    {vals},   # {w:g} rad/s")
    lines.append("]")
    return "\n".join(lines) + "\n"
