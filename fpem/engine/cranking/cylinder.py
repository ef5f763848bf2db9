"""The motored cylinder of a cranking engine, and the ``[cranking]`` section (registered on
import): gas exchange through the valves, the rings and the spark-plug hole, wall heat and
the friction at cranking speed.

Each cylinder holds air (ideal gas, ``R`` and ``cv`` of ``[combustion]``, ``gamma = 1 +
R/cv``).  While a valve is open (from EVO to the next IVC, ``[combustion] evo_deg`` and
``ivc_deg`` after the cylinder's firing TDC) it is at the ambient state (a cranking engine
draws and pushes so little air that the manifold and exhaust stay at ambient pressure).
From IVC to EVO the trapped charge (mass ``m``, temperature ``T``) follows

    dm/dt       = - mdot_out
    m cv dT/dt  = - p dV/dt - Q_wall - mdot_out R T              (flow out, enthalpy h = u + RT)
                = - p dV/dt - Q_wall + mdot_in (cp T_0 - cv T)   (flow in from ambient at T_0)

with ``p = m R T / V`` and the flows through

* the rings (blow-by) to the crankcase at ambient pressure, an orifice of effective area
  ``blowby_area``;
* with the spark plug out, the plug hole to the atmosphere: an orifice of the hole's
  diameter (``plug_hole_diameter``; the thread's minor diameter, ~12.2 mm for M14 x 1.25)
  with ``discharge_coefficient``.

Each orifice is the isentropic nozzle (Heywood, *Internal Combustion Engine Fundamentals*,
appendix C): ``mdot = C_d A p_up / sqrt(R T_up) psi(p_dn / p_up)``, choked below the critical
pressure ratio, and flows either way.  Wall heat is Woschni's motored correlation
(the same formula as :mod:`fpem.engine.cylinder.heat_transfer`, with the combustion term 0):
``h = C_w 3.26 B^-0.2 p[kPa]^0.8 T^-0.55 (2.28 S_p)^0.8`` over ``A = 2 A_p + 4 V / B``, to walls
at ``wall_temperature`` (a cold engine: ambient).

Friction on the crank at cranking speed: ``tau_f = T_0 tanh(omega / omega_s) + b omega``
(a breakaway-like constant ``friction_torque`` smoothed over ``omega_s`` =
:data:`FRICTION_SMOOTHING` and a viscous ``friction_viscous``): the thesis's fmep
polynomial was fitted from idle up and says nothing below it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from fpem.definition import Engine, EngineDefinitionError, float_key as _f, register_section
from fpem.engine.cylinder.combustion_params import COMBUSTION_KEYS

__all__ = ["CRANKING_KEYS", "CrankingGas", "FRICTION_SMOOTHING", "M14_HOLE"]

#: The hole of an M14 x 1.25 spark plug (nearly every car engine): the thread's minor
#: diameter (ISO 68-1: D1 = D - 1.0825 P = 12.65 mm), less a little for the thread's flanks
#: and the seat: 12.2 mm.
M14_HOLE = 0.0122

#: Crank speed over which the constant friction torque rises from 0 to its value, rad/s
#: (a smooth Coulomb law: the crank at rest stays at rest without the starter).
FRICTION_SMOOTHING = 0.2

CRANKING_KEYS = {
    "friction_torque": _f("N m, constant part of the crank friction at cranking speed "
                          "(T_0)", 20.0, nonnegative=True),
    "friction_viscous": _f("N m s/rad, viscous part (b)", 0.3, nonnegative=True),
    "blowby_area": _f("m^2 per cylinder, effective area of the leak past the rings", 1.0e-6,
                      nonnegative=True),
    "plug_hole_diameter": _f("m, the spark-plug hole (with the plug out)", M14_HOLE,
                             positive=True, bounds=(1e-3, 0.05)),
    "discharge_coefficient": _f("C_d of the plug hole and the blow-by orifice", 0.8,
                                positive=True, bounds=(0.0, 1.0)),
    "woschni_multiplier": _f("C_w, scales Woschni's wall-heat coefficient at cranking speed "
                             "(0 = adiabatic)", 1.0, nonnegative=True, bounds=(0.0, 100.0)),
    "wall_temperature": _f("K, cylinder walls (a cold start: ambient)", 293.15, positive=True),
    "ambient_pressure": _f("Pa, atmosphere, manifolds and crankcase", 101325.0, positive=True),
    "ambient_temperature": _f("K, the air drawn in", 293.15, positive=True),
    "wheel_tdc_deg": _f("deg, wheel angle of cylinder 1's firing TDC (the crank wheel's "
                        "first tooth is the wheel's 0): found from a capture", 0.0,
                        bounds=(-720.0, 720.0)),
}


register_section("cranking", CRANKING_KEYS)


@dataclass(frozen=True)
class CrankingGas:
    """What the motored cylinders and the friction need, SI (module docstring).

    Attributes
    ----------
    compression_ratio : float
        ``[combustion] compression_ratio``.
    ivc_deg, evo_deg : float
        Inlet valve closing and exhaust valve opening, deg after firing TDC.
    gas_constant, cv : float
        J/(kg K) of the air.
    friction_torque, friction_viscous, blowby_area, plug_hole_diameter,
    discharge_coefficient, woschni_multiplier, wall_temperature, ambient_pressure,
    ambient_temperature, wheel_tdc_deg : float
        ``[cranking]``.
    """

    compression_ratio: float
    ivc_deg: float = COMBUSTION_KEYS["ivc_deg"].default
    evo_deg: float = COMBUSTION_KEYS["evo_deg"].default
    gas_constant: float = COMBUSTION_KEYS["gas_constant"].default
    cv: float = 717.5
    friction_torque: float = CRANKING_KEYS["friction_torque"].default
    friction_viscous: float = CRANKING_KEYS["friction_viscous"].default
    blowby_area: float = CRANKING_KEYS["blowby_area"].default
    plug_hole_diameter: float = CRANKING_KEYS["plug_hole_diameter"].default
    discharge_coefficient: float = CRANKING_KEYS["discharge_coefficient"].default
    woschni_multiplier: float = CRANKING_KEYS["woschni_multiplier"].default
    wall_temperature: float = CRANKING_KEYS["wall_temperature"].default
    ambient_pressure: float = CRANKING_KEYS["ambient_pressure"].default
    ambient_temperature: float = CRANKING_KEYS["ambient_temperature"].default
    wheel_tdc_deg: float = CRANKING_KEYS["wheel_tdc_deg"].default

    @classmethod
    def from_engine(cls, engine: Engine) -> "CrankingGas":
        comb = engine.section("combustion")
        if "compression_ratio" not in comb:
            raise EngineDefinitionError(engine.source, "combustion.compression_ratio",
                                        "a cranking engine needs its compression ratio "
                                        "([combustion] compression_ratio)")
        crank = engine.section("cranking")
        if not crank:
            crank = {k: key.default for k, key in CRANKING_KEYS.items()}
        # cv of [combustion] is the burnt gas's (1000 J/(kg K)); a cranking engine holds air
        return cls(compression_ratio=float(comb["compression_ratio"]),
                   ivc_deg=float(comb["ivc_deg"]), evo_deg=float(comb["evo_deg"]),
                   gas_constant=float(comb["gas_constant"]),
                   **{f.name: float(crank[f.name]) for f in fields(cls)
                      if f.name in CRANKING_KEYS})

    def with_values(self, **kw) -> "CrankingGas":
        return replace(self, **kw)

    @property
    def gamma(self) -> float:
        return 1.0 + self.gas_constant / self.cv

    @property
    def plug_hole_area(self) -> float:
        return math.pi / 4.0 * self.plug_hole_diameter ** 2
