"""The ``[combustion]`` section of an engine file: its keys and checks (registered with
:mod:`fpem.definition` on import), :class:`CombustionParameters` with defaults filled in, and
the Wiebe and combustion-efficiency helpers of the cylinder-pressure model
(:mod:`fpem.engine.cylinder.combustion`).

The keys that end in ``_deg`` are in degrees after each cylinder's firing TDC (the
gas-exchange TDC is at +-360 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from fpem.definition import Engine, EngineDefinitionError, Key, register_section
from fpem.definition import float_key as _f
from fpem.mechanism.phasing import firing_order_problem

__all__ = [
    "COMBUSTION_KEYS",
    "CombustionParameters",
    "wiebe_parameters",
    "combustion_efficiency",
]


# --------------------------------------------------------------------------- section

#: The spark of a held operating point (:class:`fpem.engine.cylinder.combustion.
#: CylinderPressureModel` called without one) when the file gives no
#: ``combustion.spark_advance_deg``; runs take the calibrated map instead
#: (:meth:`fpem.engine.params.EngineParams.spark_schedule`).
DEFAULT_SPARK_DEG = 25.0

def _gt(limit: float, what: str):
    def check(value):
        if not value > limit:
            return f"must be greater than {limit:g} ({what}), got {value:g}"
        return None
    return check


def _between(lo: float, hi: float, what: str):
    def check(value):
        if not lo < value < hi:
            return f"must lie between {lo:g} and {hi:g} ({what}), got {value:g}"
        return None
    return check


def _one_of(choices):
    def check(value):
        if value not in choices:
            return f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}"
        return None
    return check


def _fraction(value):
    if not 0.0 <= value < 1.0:
        return f"must lie in [0, 1) (a mass fraction), got {value:g}"
    return None


def _efficiency(value):
    if not 0.0 < value <= 1.0:
        return f"must lie in (0, 1] (an efficiency), got {value:g}"
    return None


#: Keys of the ``[combustion]`` section: name -> :class:`fpem.definition.Key`.
COMBUSTION_KEYS: dict[str, Key] = {
    "compression_ratio": _f("(V_d + V_c) / V_c per cylinder, r_c (thesis Table A.1: 10.5)",
                            required=True, check=_gt(1.0, "the clearance volume is V_d/(r_c - 1)")),
    "crankcase_pressure": _f("Pa, P_ck, constant (thesis eq. 4.18b)", 1.0e5, positive=True),
    "exhaust_pressure": _f("Pa, exhaust back pressure on the exhaust stroke", 1.1e5,
                           positive=True),
    "polytropic_compression": _f("k_c, compression polytrope exponent (thesis gamma_c)", 1.31,
                                 check=_gt(1.0, "a polytropic compression exponent"),
                                 bounds=(0.0, 2.0)),
    "polytropic_expansion": _f("k_e, expansion polytrope exponent (thesis gamma_e; with "
                               "heat_transfer = \"woschni\" the burnt gas's isentrope, the wall "
                               "loss apart)", 1.245,
                               check=_gt(1.0, "a polytropic expansion exponent"),
                               bounds=(0.0, 2.0)),
    "heating_value": _f("J/kg, lower heating value of the fuel, q_HV", 44.0e6, positive=True),
    "stoichiometric_afr": _f("(A/F)_s, stoichiometric air-fuel mass ratio", 14.67,
                             positive=True),
    "relative_air_fuel_ratio": _f("lambda of the trapped charge when the caller gives no A/F",
                                  1.0, positive=True),
    "residual_fraction": _f("x_r, residual gas mass fraction", 0.07, check=_fraction),
    "residual_temperature": _f("K, T_r, residual gas temperature", 1000.0, positive=True),
    "cv": _f("J/(kg K), c_v of the cylinder charge", 1000.0, positive=True),
    "gas_constant": _f("J/(kg K), R of the cylinder charge", 287.0, positive=True),
    "combustion_efficiency": _f("eta_max, eta_f = eta_max min(1, 1.2 lambda - 0.2)", 0.95,
                                check=_efficiency),
    "ivc_deg": _f("deg after firing TDC, inlet valve closing", -130.0,
                  check=_between(-360.0, 0.0, "between the gas-exchange and the firing TDC")),
    "evo_deg": _f("deg after firing TDC, exhaust valve opening", 140.0,
                  check=_between(0.0, 360.0, "between the firing and the gas-exchange TDC")),
    "ivo_deg": _f("deg after firing TDC, inlet valve opening (near +360)", 350.0),
    "evc_deg": _f("deg after firing TDC, exhaust valve closing (near -360, i.e. +360 + overlap)",
                  -350.0),
    "blowdown_deg": _f("deg, angle after EVO over which the pressure blends to exhaust_pressure",
                       40.0, positive=True),
    "spark_advance_deg": _f("deg before firing TDC, a constant default spark (start of "
                            "combustion); without it and without a [spark] map, runs take the "
                            "map calibrated on the model (MBT, knock limit: "
                            "fpem/engine/cylinder/spark_calibration.py)", None),
    "octane_number": _f("octane number of the fuel (Douaud-Eyzat knock limit of the calibrated "
                        "spark map, fpem/engine/cylinder/knock.py)", 95.0, positive=True,
                        bounds=(40.0, 130.0)),
    "knock_margin_deg": _f("deg, the calibrated spark map's retard from the knock-limited "
                           "advance", 2.0, nonnegative=True, bounds=(0.0, 30.0)),
    "burn_delay_deg": _f("deg, flame development 0-10 % burnt, Delta theta_d", 15.0,
                         positive=True, bounds=(0.1, 180.0)),
    "burn_duration_deg": _f("deg, rapid burn 10-85 % burnt, Delta theta_b", 25.0, positive=True,
                            bounds=(0.1, 360.0)),
    "residual_model": Key("str", default="fox-cheng-heywood",
                          check=_one_of(("fixed", "fox-cheng-heywood")),
                          doc="x_r: 'fox-cheng-heywood' (default; fpem/engine/cylinder/residual_gas.py) "
                              "or 'fixed' (residual_fraction)"),
    "residual_overlap_coefficient": _f("rad s^-1 Pa^-1/2, K_ov of the Fox-Cheng-Heywood "
                                       "back-flow term (default: x_r about 20 % at idle, "
                                       "7 % at full load, Heywood section 6.4)", 0.004,
                                       nonnegative=True, bounds=(0.0, 1.0)),
    "heat_transfer": Key("str", default="woschni", check=_one_of(("none", "woschni")),
                         doc="wall heat loss of the burn: 'woschni' (default) or 'none' "
                             "(fpem/engine/cylinder/heat_transfer.py)"),
    "wall_temperature": _f("K, T_wall of the Woschni heat loss", 400.0, positive=True,
                           bounds=(200.0, 1500.0)),
    "woschni_multiplier": _f("C_w, multiplier of Woschni's coefficient", 1.0, positive=True,
                             bounds=(0.01, 100.0)),
    "combustion_angle_deg": _f("deg after firing TDC, theta_c of the constant-volume "
                               "temperature rise that defines the expansion asymptote", 0.0),
}


def _unwrap_after(angle: float, start: float) -> float:
    """``angle`` shifted by multiples of 720 deg into ``[start, start + 720)``."""
    return start + (angle - start) % 720.0


def _validate_combustion(source: str, v) -> None:
    """Rules of ``[combustion]`` that involve several keys (valve and spark order)."""
    def fail(key, problem):
        raise EngineDefinitionError(source, f"combustion.{key}", problem)

    ivc, evo = v["ivc_deg"], v["evo_deg"]
    soc = -(DEFAULT_SPARK_DEG if v["spark_advance_deg"] is None else v["spark_advance_deg"])
    if v["spark_advance_deg"] is not None and not ivc < soc < evo:
        fail("spark_advance_deg",
             f"{v['spark_advance_deg']:g} deg before TDC puts the spark at {soc:g} deg, outside "
             f"the closed part of the cycle between IVC ({ivc:g}) and EVO ({evo:g})")
    theta_c = v["combustion_angle_deg"]
    if not ivc < theta_c < evo:
        fail("combustion_angle_deg",
             f"{theta_c:g} deg lies outside the closed part of the cycle between IVC ({ivc:g}) "
             f"and EVO ({evo:g})")
    ivo = v["ivo_deg"]
    if not evo < ivo < 720.0 + ivc:
        fail("ivo_deg", f"{ivo:g} deg: the inlet valve must open after EVO ({evo:g}) and before "
                        f"IVC of the next cycle ({720.0 + ivc:g})")
    evc = _unwrap_after(v["evc_deg"], evo)      # in (evo, evo + 720)
    if not evc > ivo:
        fail("evc_deg", f"{v['evc_deg']:g} deg: EVC ({evc:g} deg after EVO's cycle) must come "
                        f"after IVO ({ivo:g}); the model blends exhaust to manifold pressure over "
                        "the valve overlap, which must be positive")
    if not evc < 720.0 + ivc:
        fail("evc_deg", f"{v['evc_deg']:g} deg: the exhaust valve must close before IVC "
                        f"({ivc:g} deg, i.e. {720.0 + ivc:g})")
    if not evo + v["blowdown_deg"] <= ivo:
        fail("blowdown_deg", f"{v['blowdown_deg']:g} deg: the blow-down after EVO ({evo:g}) must "
                             f"end by IVO ({ivo:g})")
    delay, burn = v["burn_delay_deg"], v["burn_duration_deg"]
    if not burn >= 0.1 * delay:
        # the Wiebe exponent m ~ 2.9 delay / burn - 1 (wiebe_parameters): at burn = delay/10
        # it is 30 and (total/delay)^(m+1) ~ 1e10; far below, it overflows
        fail("burn_duration_deg", f"{burn:g} deg is shorter than a tenth of burn_delay_deg "
                                  f"({delay:g} deg): the Wiebe curve would be a step")
    lam = v["relative_air_fuel_ratio"]
    if not lam > 1.0 / 6.0:
        fail("relative_air_fuel_ratio", f"lambda = {lam:g}: eta_f = eta_max min(1, 1.2 lambda "
                                        "- 0.2) needs lambda > 1/6")


def _check_firing_order(engine: Engine) -> None:
    """Once combustion is simulated, every cylinder must fire once within one 720 deg cycle,
    also when no ``firing_order`` is given (index order then)."""
    problem = firing_order_problem(engine)
    if problem:
        raise EngineDefinitionError(engine.source, "firing_order",
                                    problem + ("" if engine.firing_order else
                                               "; give a firing_order that fits"))


register_section("combustion", COMBUSTION_KEYS, _validate_combustion,
                 engine_check=_check_firing_order)


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class CombustionParameters:
    """The ``[combustion]`` section with defaults filled in (SI; ``_deg`` in degrees).

    Attributes
    ----------
    compression_ratio : float
        ``r_c``; clearance volume per cylinder ``V_c = V_d,i / (r_c - 1)``.
    crankcase_pressure, exhaust_pressure : float
        Pa (thesis ``P_ck``; exhaust back pressure).
    polytropic_compression, polytropic_expansion : float
        ``k_c``, ``k_e`` (thesis ``gamma_c``, ``gamma_e``).
    heating_value : float
        ``q_HV``, J/kg.
    stoichiometric_afr : float
        ``(A/F)_s``.
    air_fuel_ratio : float
        A/F used when a call gives none: ``relative_air_fuel_ratio * stoichiometric_afr``.
    residual_fraction : float
        ``x_r``.
    residual_temperature : float
        ``T_r``, K.
    cv, gas_constant : float
        ``c_v`` and ``R`` of the charge, J/(kg K).
    combustion_efficiency : float
        ``eta_max`` of ``eta_f(lambda)``.
    ivc_deg, evo_deg, ivo_deg, evc_deg : float
        Valve events, deg after firing TDC.
    blowdown_deg : float
        Blow-down blend angle after EVO, deg.
    spark_advance_deg : float
        Default spark advance of a held operating point, deg before firing TDC
        (:data:`DEFAULT_SPARK_DEG` when the file gives none).
    burn_delay_deg, burn_duration_deg : float
        Wiebe burn angles ``Delta theta_d`` (0-10 %) and ``Delta theta_b`` (10-85 %), deg.
    combustion_angle_deg : float
        ``theta_c``, deg after firing TDC.
    """

    compression_ratio: float
    crankcase_pressure: float
    exhaust_pressure: float
    polytropic_compression: float
    polytropic_expansion: float
    heating_value: float
    stoichiometric_afr: float
    air_fuel_ratio: float
    residual_fraction: float
    residual_temperature: float
    cv: float
    gas_constant: float
    combustion_efficiency: float
    ivc_deg: float
    evo_deg: float
    ivo_deg: float
    evc_deg: float
    blowdown_deg: float
    spark_advance_deg: float
    burn_delay_deg: float
    burn_duration_deg: float
    combustion_angle_deg: float
    #: ``combustion.spark_advance_deg`` was in the file (else runs take the calibrated map)
    spark_given: bool = True

    @classmethod
    def from_engine(cls, engine: Engine) -> "CombustionParameters":
        """Read the engine's ``[combustion]`` section.

        Raises
        ------
        EngineDefinitionError
            When the engine has no ``[combustion]`` section (``compression_ratio`` has no
            default).
        """
        section = engine.section("combustion")
        if not section:
            raise EngineDefinitionError(engine.source, "combustion",
                                        "missing section: the cylinder-pressure model needs at "
                                        "least combustion.compression_ratio")
        values = dict(section)
        values["air_fuel_ratio"] = values["relative_air_fuel_ratio"] * values["stoichiometric_afr"]
        values["spark_given"] = values.get("spark_advance_deg") is not None
        if not values["spark_given"]:
            values["spark_advance_deg"] = DEFAULT_SPARK_DEG
        return cls(**{f.name: (bool(values[f.name]) if f.name == "spark_given"
                               else float(values[f.name])) for f in fields(cls)})

    @property
    def evc_unwrapped_deg(self) -> float:
        """EVC in (EVO, EVO + 720) deg: after the gas-exchange TDC of the same cycle."""
        return _unwrap_after(self.evc_deg, self.evo_deg)

    @property
    def heat_capacity_ratio(self) -> float:
        """``gamma = 1 + R / c_v`` of the charge, used for the internal energy ``pV/(gamma-1)``."""
        return 1.0 + self.gas_constant / self.cv


def wiebe_parameters(burn_delay_deg: float, burn_duration_deg: float) -> tuple[float, float, float]:
    """Wiebe ``(a, m, Delta theta)`` from the burn angles (Eriksson and Andersson).

    ``Delta theta = 2 Delta theta_d + Delta theta_b``,
    ``m = ln(ln 0.9 / ln 0.15) / (ln Delta theta_d - ln(Delta theta_d + Delta theta_b)) - 1``,
    ``a = -ln(0.9) (Delta theta / Delta theta_d)^(m + 1)``, so that 10 % is burnt after
    ``Delta theta_d`` and 85 % after ``Delta theta_d + Delta theta_b``.

    Parameters
    ----------
    burn_delay_deg, burn_duration_deg : float
        deg.

    Returns
    -------
    a, m : float
        Shape factors (dimensionless).
    total_deg : float
        ``Delta theta``, deg.
    """
    d, b = float(burn_delay_deg), float(burn_duration_deg)
    m = math.log(math.log(0.9) / math.log(0.15)) / (math.log(d) - math.log(d + b)) - 1.0
    total = 2.0 * d + b
    a = -math.log(0.9) * (total / d) ** (m + 1.0)
    return a, m, total


def combustion_efficiency(lam, maximum: float = 0.95):
    """``eta_f = maximum * min(1, 1.2 lambda - 0.2)``, clipped at 0 (Eriksson and Andersson)."""
    return maximum * np.clip(1.2 * np.asarray(lam, dtype=float) - 0.2, 0.0, 1.0)
