"""Air path, fuel film, friction and load of the mean-value part of the engine model.

Thesis sections 3.3.1 and 4.3 (the Hendricks mean value model, thesis refs. [1], [9]):

* throttle mass flow (eq. 3.21)
  ``m_ai = C_D P_amb sqrt(gamma') / sqrt(R T_amb) beta_1(alpha) beta_2(P_r) + m_aio``,
  ``beta_1 = (pi/4) D^2 (1 - cos alpha)``, ``gamma' = 2 gamma / (gamma - 1)``,
  ``P_r = P_man / P_amb``; ``beta_2 = sqrt(P_r^(2/gamma) - P_r^((gamma+1)/gamma))`` at or
  above the critical ratio ``(2/(gamma+1))^(gamma/(gamma-1))`` and, below it (choked), the
  value of that expression at the critical ratio,
  ``sqrt((gamma-1)/(gamma+1)) (2/(gamma+1))^(1/(gamma-1))``.  (The thesis prints the choked
  constant as ``sqrt((1/gamma') (2/(gamma+1))^((gamma+1)/(gamma-1)))``, which is smaller by
  ``sqrt(gamma)`` and makes the flow jump at the critical ratio; see docs/engine_sections.md.)
* throttle positioner (not in the thesis; the engine controller's overrun "dashpot"): the
  plate angle the air path sees is ``max(alpha, alpha_pos(omega))``, ``alpha`` the input
  (pedal) angle and ``alpha_pos`` a table over crank speed in ``[intake]``
  (``positioner_speed_points``, ``positioner_throttle_deg``; linear between the points,
  constant beyond, no positioner when absent) -- see :func:`plate_angle`;
* isothermal manifold (eqs. 3.22, 4.22a) ``dP_man/dt = (T_amb gamma R / V_man)(m_ai - m_ao)``,
  ``T_man = T_amb``;
* port flow (eq. 3.23) ``m_ao = eta_v V_d omega P_man / (R T_man 4 pi)``, ``eta_v`` the cubic
  of eq. A.1 (Table A.2);
* fuel film ``dm_ff/dt = eps m_fi - m_ff / tau_f``, ``m_fo = (1 - eps) m_fi + m_ff / tau_f``;
* friction (eqs. 3.25, 4.23) ``fmep = a_0 + a_1 omega + ... + a_4 omega^4``,
  ``tau_fr = V_d fmep / (4 pi)``;
* load torque ``tau_L`` (constant or a table over speed); net crank torque
  ``tau_N = -tau_fr - tau_L`` (eq. 4.23c).

Every function broadcasts its array arguments (numpy rules) and returns arrays (or floats for
scalar input).  Units are SI; throttle angles are in degrees (``_deg``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fpem.definition import Engine, EngineDefinitionError, Key, register_section
from fpem.definition import float_key as _f
from fpem.mechanism.closed_form import dead_centre_positions
from fpem.engine.air.fuel_cutoff import CUTOFF_KEYS, FuelCutoff, validate_cutoff
from fpem.engine.air.positioner import plate_angle, positioner_slope, validate_positioner

__all__ = [
    "INTAKE_KEYS", "FUEL_KEYS", "FRICTION_KEYS", "LOAD_KEYS", "FRICTION_SIGN_SPEED",
    "IntakeParameters", "FuelParameters", "FrictionParameters", "LoadParameters",
    "displacement", "critical_pressure_ratio", "plate_angle", "positioner_slope",
    "throttle_area", "throttle_outside", "throttle_range_text", "throttle_angle_text",
    "pressure_ratio_function",
    "throttle_mass_flow", "volumetric_efficiency", "port_mass_flow", "manifold_pressure_rate",
    "fuel_film_rate", "fuel_into_cylinders", "injected_fuel_for_air",
    "friction_mean_effective_pressure", "friction_torque", "load_torque",
]

_FOUR_PI = 4.0 * math.pi


def _gamma_check(value):
    if not 1.0 < value < 5.0 / 3.0 + 1e-12:
        return f"must lie in (1, 5/3] (a heat capacity ratio), got {value:g}"
    return None


def _unit_interval(value):
    if not 0.0 < value <= 1.0:
        return f"must lie in (0, 1] (a discharge coefficient), got {value:g}"
    return None


def _fraction(value):
    if not 0.0 <= value < 1.0:
        return f"must lie in [0, 1) (a fraction of the injected fuel), got {value:g}"
    return None


def _cubic(value):
    if len(value) != 4:
        return f"must hold the 4 coefficients [b0, b1, b2, b3] of eq. A.1, got {len(value)}"
    return None


#: ``[intake]``: throttle, intake manifold and port flow.
INTAKE_KEYS: dict[str, Key] = {
    "ambient_pressure": _f("Pa, P_amb upstream of the throttle", 101325.0, positive=True),
    "ambient_temperature": _f("K, T_amb (= T_man, eq. 3.22b)", 298.15, positive=True),
    "manifold_volume": _f("m^3, V_man (thesis Table A.1: 1127 cc)", required=True, positive=True),
    "throttle_diameter": _f("m, D of the throttle bore (eq. 3.21b)", required=True,
                            positive=True),
    "discharge_coefficient": _f("C_D (Table 4.3: 0.32; Table 3.4: 0.35)", required=True,
                                check=_unit_interval),
    "idle_air_mass_flow": _f("kg/s, m_aio: idle air valve and leaks (Tables 3.4, 4.3: 0.1 g/s)",
                             1.0e-4, nonnegative=True),
    "gas_constant": _f("J/(kg K), R of air", 287.0, positive=True),
    "heat_capacity_ratio": _f("gamma of air", 1.4, check=_gamma_check),
    "volumetric_efficiency": Key("float_list", required=True, check=_cubic,
                                 doc="[b0, b1, b2, b3] of eta_v = b0 + b1 w + b2 w^2 + b3 w^3, "
                                     "w in rad/s (eq. A.1, Table A.2)"),
    "max_speed": _f("rad/s, highest speed the eta_v fit is used at; eta_v must be in (0, 1.5] "
                    "on [0, max_speed]", 650.0, positive=True),
    "throttle_min_deg": _f("deg, throttle angle alpha when closed (beta_1 = 0 at 0 deg)", 0.0),
    "throttle_max_deg": _f("deg, throttle angle alpha wide open", 90.0),
    "positioner_speed_points": Key("float_list", default=(), nonnegative=True,
                                   doc="rad/s, strictly increasing crank speeds of the throttle "
                                       "positioner (overrun dashpot) table"),
    "positioner_throttle_deg": Key("float_list", default=(),
                                   doc="deg, least plate angle the engine controller holds at "
                                       "positioner_speed_points (linear between, constant "
                                       "beyond); the plate is max(input, this)"),
}

#: ``[fuel]``: port-injection wall film (thesis ref. [9]).
FUEL_KEYS: dict[str, Key] = {
    "film_fraction": _f("epsilon, fraction of the injected fuel that lands in the wall film",
                        0.3, check=_fraction),
    "film_time_constant": _f("s, tau_f, evaporation time constant of the film", 0.3,
                             positive=True),
    "air_fuel_ratio": _f("A/F target of the injection controller", 14.67, positive=True),
    **CUTOFF_KEYS,                   # overrun fuel cut-off (fpem.engine.air.fuel_cutoff)
}

#: ``[friction]``: fmep polynomial (eq. 4.23a; Table 4.3 for the I4, Table 3.4 lumped).
FRICTION_KEYS: dict[str, Key] = {
    "a0": _f("Pa", required=True),
    "a1": _f("Pa s/rad", 0.0),
    "a2": _f("Pa (s/rad)^2", 0.0),
    "a3": _f("Pa (s/rad)^3", 0.0),
    "a4": _f("Pa (s/rad)^4", 0.0),
    "max_speed": _f("rad/s, fmep must not be negative on [0, max_speed]", 650.0, positive=True),
}

#: ``[load]``: load torque on the crank (tau_L > 0 brakes the engine).
LOAD_KEYS: dict[str, Key] = {
    "torque": _f("N m, constant load torque (0 when a table is given)", 0.0),
    "speed_points": Key("float_list", default=(), nonnegative=True,
                        doc="rad/s, strictly increasing speeds of a load table"),
    "torque_points": Key("float_list", default=(),
                         doc="N m, load torque at speed_points (linear between, constant beyond)"),
}


def _poly(coefficients, x):
    """``sum_k c_k x^k`` by Horner, coefficients lowest order first."""
    out = np.zeros_like(np.asarray(x, dtype=float))
    for c in reversed(coefficients):
        out = out * x + c
    return out


def _validate_intake(source, v):
    def fail(key, problem):
        raise EngineDefinitionError(source, f"intake.{key}", problem)
    lo, hi = v["throttle_min_deg"], v["throttle_max_deg"]
    if not 0.0 <= lo:
        fail("throttle_min_deg", f"{lo:g} deg: beta_1 = (pi/4) D^2 (1 - cos alpha) grows with "
                                 "alpha only on [0, 180] deg; the minimum must not be negative")
    if not hi <= 180.0:
        fail("throttle_max_deg", f"{hi:g} deg: beyond 180 deg beta_1 decreases again")
    if not lo < hi:
        fail("throttle_max_deg", f"{hi:g} deg must exceed throttle_min_deg = {lo:g} deg")
    validate_positioner(fail, v)
    w = np.linspace(0.0, v["max_speed"], 401)
    eta = _poly(v["volumetric_efficiency"], w)
    if not (np.all(eta > 0.0) and np.all(eta <= 1.5)):
        bad = w[np.argmax((eta <= 0.0) | (eta > 1.5))]
        fail("volumetric_efficiency",
             f"eta_v({bad:.0f} rad/s) = {_poly(v['volumetric_efficiency'], bad):.3g} is outside "
             f"(0, 1.5] on [0, max_speed = {v['max_speed']:g} rad/s]")


def _validate_friction(source, v):
    coeffs = [v[f"a{k}"] for k in range(5)]
    w = np.linspace(0.0, v["max_speed"], 401)
    fmep = _poly(coeffs, w)
    if np.any(fmep < 0.0):
        bad = w[np.argmax(fmep < 0.0)]
        key = f"a{next(k for k, c in enumerate(coeffs) if c < 0)}"   # some a_k must be < 0
        raise EngineDefinitionError(source, f"friction.{key}",
                                    f"fmep({bad:.0f} rad/s) = {_poly(coeffs, bad):.3g} Pa is "
                                    "negative: friction would drive the engine")


def _validate_load(source, v):
    def fail(key, problem):
        raise EngineDefinitionError(source, f"load.{key}", problem)
    speeds, torques = v["speed_points"], v["torque_points"]
    if bool(len(speeds)) != bool(len(torques)):
        fail("speed_points" if not len(speeds) else "torque_points",
             "a load table needs both speed_points and torque_points")
    if len(speeds):
        if v["torque"] != 0.0:
            fail("torque", "give either a constant torque or a table (speed_points, "
                           "torque_points), not both")
        if len(speeds) < 2 or len(speeds) != len(torques):
            fail("torque_points", f"needs as many values as speed_points (at least 2); got "
                                  f"{len(torques)} torques for {len(speeds)} speeds")
        if np.any(np.diff(speeds) <= 0.0):
            fail("speed_points", f"must increase strictly, got {list(speeds)}")


register_section("intake", INTAKE_KEYS, _validate_intake)
register_section("fuel", FUEL_KEYS, validate_cutoff)
register_section("friction", FRICTION_KEYS, _validate_friction)
register_section("load", LOAD_KEYS, _validate_load)


def _section_or_defaults(engine: Engine, name: str, keys: dict[str, Key]) -> dict:
    section = engine.section(name)
    if section:
        return dict(section)
    missing = [k for k, spec in keys.items() if spec.required]
    if missing:
        raise EngineDefinitionError(engine.source, name,
                                    f"missing section (needs at least {', '.join(missing)})")
    return {k: spec.default for k, spec in keys.items()}


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class IntakeParameters:
    """The ``[intake]`` section (SI).

    Attributes
    ----------
    ambient_pressure, ambient_temperature : float
        ``P_amb`` (Pa), ``T_amb`` (K); the manifold is isothermal at ``T_amb``.
    manifold_volume : float
        ``V_man``, m^3.
    throttle_diameter : float
        ``D``, m.
    discharge_coefficient : float
        ``C_D``.
    idle_air_mass_flow : float
        ``m_aio``, kg/s.
    gas_constant : float
        ``R``, J/(kg K).
    heat_capacity_ratio : float
        ``gamma``.
    volumetric_efficiency : tuple of 4 float
        ``(b0, b1, b2, b3)`` of eq. A.1, ``omega`` in rad/s.
    max_speed : float
        rad/s.
    throttle_min_deg, throttle_max_deg : float
        Range of the throttle angle ``alpha``, deg.
    positioner_speed_points, positioner_throttle_deg : tuple of float
        Throttle positioner table (rad/s -> deg), empty without one (:func:`plate_angle`).
    source : str
        Engine file, for error messages.
    """

    ambient_pressure: float
    ambient_temperature: float
    manifold_volume: float
    throttle_diameter: float
    discharge_coefficient: float
    idle_air_mass_flow: float
    gas_constant: float
    heat_capacity_ratio: float
    volumetric_efficiency: tuple[float, float, float, float]
    max_speed: float
    throttle_min_deg: float
    throttle_max_deg: float
    positioner_speed_points: tuple[float, ...] = ()
    positioner_throttle_deg: tuple[float, ...] = ()
    source: str = "<parameters>"

    @classmethod
    def from_engine(cls, engine: Engine) -> "IntakeParameters":
        """Read ``[intake]``; :class:`EngineDefinitionError` when the section is missing."""
        v = _section_or_defaults(engine, "intake", INTAKE_KEYS)
        for key in ("volumetric_efficiency", "positioner_speed_points",
                    "positioner_throttle_deg"):
            v[key] = tuple(float(b) for b in v[key])
        return cls(source=engine.source, **v)

    @property
    def manifold_temperature(self) -> float:
        """``T_man = T_amb`` (eq. 3.22b), K."""
        return self.ambient_temperature


@dataclass(frozen=True)
class FuelParameters:
    """The ``[fuel]`` section.

    Attributes
    ----------
    film_fraction : float
        ``epsilon``.
    film_time_constant : float
        ``tau_f``, s.
    air_fuel_ratio : float
        A/F target.
    cutoff : FuelCutoff
        The overrun fuel cut-off (:mod:`fpem.engine.air.fuel_cutoff`; disabled by default).
    """

    film_fraction: float
    film_time_constant: float
    air_fuel_ratio: float
    cutoff: FuelCutoff = FuelCutoff()

    @classmethod
    def from_engine(cls, engine: Engine) -> "FuelParameters":
        """Read ``[fuel]`` (defaults when the section is missing)."""
        v = _section_or_defaults(engine, "fuel", FUEL_KEYS)
        cutoff = FuelCutoff.from_section(v)
        for k in CUTOFF_KEYS:
            v.pop(k, None)
        return cls(cutoff=cutoff, **v)


@dataclass(frozen=True)
class FrictionParameters:
    """The ``[friction]`` section: ``fmep = sum_k a_k omega^k`` (eq. 4.23a).

    Attributes
    ----------
    coefficients : tuple of 5 float
        ``(a0, a1, a2, a3, a4)``, Pa (s/rad)^k.
    max_speed : float
        rad/s.
    """

    coefficients: tuple[float, float, float, float, float]
    max_speed: float = 650.0

    @classmethod
    def from_engine(cls, engine: Engine) -> "FrictionParameters":
        """Read ``[friction]``; :class:`EngineDefinitionError` when the section is missing."""
        v = _section_or_defaults(engine, "friction", FRICTION_KEYS)
        return cls(coefficients=tuple(float(v[f"a{k}"]) for k in range(5)),
                   max_speed=float(v["max_speed"]))


@dataclass(frozen=True)
class LoadParameters:
    """The ``[load]`` section.

    Attributes
    ----------
    torque : float
        Constant load torque, N m (used when there is no table).
    speed_points, torque_points : tuple of float or None
        Load table, rad/s -> N m, linear between the points, constant beyond.
    """

    torque: float = 0.0
    speed_points: tuple[float, ...] | None = None
    torque_points: tuple[float, ...] | None = None

    @classmethod
    def from_engine(cls, engine: Engine) -> "LoadParameters":
        """Read ``[load]`` (zero load when the section is missing)."""
        v = _section_or_defaults(engine, "load", LOAD_KEYS)
        table = len(v["speed_points"]) > 0
        return cls(torque=float(v["torque"]),
                   speed_points=tuple(v["speed_points"]) if table else None,
                   torque_points=tuple(v["torque_points"]) if table else None)


# --------------------------------------------------------------------------- geometry

def displacement(engine: Engine) -> float:
    """Engine displacement ``V_d``: sum of the swept volumes ``A_p (s_TDC - s_BDC)``, m^3.

    With pin offset ``e`` the piston travel is
    ``sqrt((l + r)^2 - e^2) - sqrt((l - r)^2 - e^2)`` (2 r without offset).
    """
    s_top, s_bottom = dead_centre_positions(engine)
    return float(np.sum(engine.arrays.piston_area * (s_top - s_bottom)))


# --------------------------------------------------------------------------- throttle

def critical_pressure_ratio(gamma: float) -> float:
    """``(2/(gamma+1))^(gamma/(gamma-1))``, 0.528 for air."""
    return (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))


def _in_range(alpha: np.ndarray, intake: IntakeParameters) -> np.ndarray:
    return (alpha >= intake.throttle_min_deg) & (alpha <= intake.throttle_max_deg)


def throttle_outside(throttle_deg, intake: IntakeParameters) -> int | None:
    """The flat index of the first angle outside ``[throttle_min_deg, throttle_max_deg]``
    (NaN included), or None."""
    bad = ~_in_range(np.asarray(throttle_deg, dtype=float), intake)
    return int(np.argmax(bad)) if np.any(bad) else None


def throttle_range_text(intake: IntakeParameters) -> str:
    """``the throttle range [lo, hi] deg of the engine's [intake] (FILE)``, for messages."""
    return (f"the throttle range [{intake.throttle_min_deg:g}, {intake.throttle_max_deg:g}] "
            f"deg of the engine's [intake] ({intake.source})")


def throttle_angle_text(value: float) -> str:
    """``12.5 deg``, or ``not a number``, for messages."""
    return "not a number" if math.isnan(value) else f"{value:g} deg"


def throttle_area(throttle_deg, intake: IntakeParameters):
    """``beta_1 = (pi/4) D^2 (1 - cos alpha)``, m^2 (eq. 3.21b).

    Raises
    ------
    ValueError
        Naming ``throttle_deg`` when an angle lies outside
        ``[throttle_min_deg, throttle_max_deg]``.
    """
    alpha = np.asarray(throttle_deg, dtype=float)
    bad = throttle_outside(alpha, intake)
    if bad is not None:
        what = throttle_angle_text(alpha.flat[bad])
        n_bad = int(np.count_nonzero(~_in_range(alpha, intake)))
        where = "" if alpha.ndim == 0 else \
            f" ({n_bad} of {alpha.size} values; the first: {what})"
        raise ValueError(f"throttle_deg: {what if alpha.ndim == 0 else 'an angle'} lies "
                         f"outside {throttle_range_text(intake)}{where}")
    return 0.25 * math.pi * intake.throttle_diameter ** 2 * (1.0 - np.cos(np.radians(alpha)))


def pressure_ratio_function(pressure_ratio, gamma: float):
    """``beta_2(P_r)`` of eq. 3.21c, continuous at the critical ratio (see module docstring).

    Parameters
    ----------
    pressure_ratio : array_like
        ``P_man / P_amb``; values above 1 give 0 (no reverse flow in this model).
    gamma : float
    """
    pr = np.clip(np.asarray(pressure_ratio, dtype=float), 0.0, 1.0)
    crit = critical_pressure_ratio(gamma)
    pr_sub = np.maximum(pr, crit)
    subsonic = np.sqrt(np.maximum(pr_sub ** (2.0 / gamma) - pr_sub ** ((gamma + 1.0) / gamma),
                                  0.0))
    return subsonic   # below crit, pr_sub == crit: the choked value


def throttle_mass_flow(throttle_deg, manifold_pressure, intake: IntakeParameters):
    """Air mass flow past the throttle ``m_ai``, kg/s (eq. 3.21a).

    Parameters
    ----------
    throttle_deg : array_like
        Throttle angle ``alpha``, deg, within the section's range.
    manifold_pressure : array_like
        ``P_man``, Pa.
    intake : IntakeParameters

    Raises
    ------
    ValueError
        Naming ``throttle_deg`` (out of range) or ``manifold_pressure`` (not positive).
    """
    p_man = np.asarray(manifold_pressure, dtype=float)
    if np.any(~(p_man > 0.0)):
        raise ValueError(f"manifold_pressure: must be positive, got {manifold_pressure!r}")
    g = intake.heat_capacity_ratio
    g_prime = 2.0 * g / (g - 1.0)
    scale = (intake.discharge_coefficient * intake.ambient_pressure * math.sqrt(g_prime)
             / math.sqrt(intake.gas_constant * intake.ambient_temperature))
    beta1 = throttle_area(throttle_deg, intake)
    beta2 = pressure_ratio_function(p_man / intake.ambient_pressure, g)
    return scale * beta1 * beta2 + intake.idle_air_mass_flow


# --------------------------------------------------------------------------- manifold, port

def volumetric_efficiency(omega, intake: IntakeParameters):
    """``eta_v = b0 + b1 omega + b2 omega^2 + b3 omega^3`` (eq. A.1), ``omega`` in rad/s."""
    return _poly(intake.volumetric_efficiency, np.asarray(omega, dtype=float))


def port_mass_flow(manifold_pressure, omega, intake: IntakeParameters, displacement: float):
    """Air mass flow into the cylinders ``m_ao = eta_v V_d omega P_man / (R T_man 4 pi)``,
    kg/s (eq. 3.23).

    Parameters
    ----------
    manifold_pressure : array_like
        Pa.
    omega : array_like
        Crank speed, rad/s.
    intake : IntakeParameters
    displacement : float
        ``V_d``, m^3 (:func:`displacement`).
    """
    p_man = np.asarray(manifold_pressure, dtype=float)
    omega = np.asarray(omega, dtype=float)
    return (volumetric_efficiency(omega, intake) * displacement * omega * p_man
            / (intake.gas_constant * intake.manifold_temperature * _FOUR_PI))


def manifold_pressure_rate(throttle_deg, manifold_pressure, omega, intake: IntakeParameters,
                           displacement: float):
    """``dP_man/dt = (T_amb gamma R / V_man)(m_ai - m_ao)``, Pa/s (eqs. 3.22a, 4.22a).

    ``throttle_deg`` is the input angle; the throttle flow ``m_ai`` is that of the plate
    angle :func:`plate_angle` (the input, or the positioner's angle at ``omega`` when that is
    larger)."""
    k = (intake.ambient_temperature * intake.heat_capacity_ratio * intake.gas_constant
         / intake.manifold_volume)
    plate = plate_angle(throttle_deg, omega, intake)
    return k * (throttle_mass_flow(plate, manifold_pressure, intake)
                - port_mass_flow(manifold_pressure, omega, intake, displacement))


# --------------------------------------------------------------------------- fuel film

def fuel_film_rate(film_mass, injected_rate, fuel: FuelParameters):
    """``dm_ff/dt = epsilon m_fi - m_ff / tau_f``, kg/s.

    Parameters
    ----------
    film_mass : array_like
        ``m_ff``, kg.
    injected_rate : array_like
        ``m_fi``, kg/s.
    fuel : FuelParameters
    """
    return (fuel.film_fraction * np.asarray(injected_rate, dtype=float)
            - np.asarray(film_mass, dtype=float) / fuel.film_time_constant)


def fuel_into_cylinders(film_mass, injected_rate, fuel: FuelParameters):
    """``m_fo = (1 - epsilon) m_fi + m_ff / tau_f``, kg/s."""
    return ((1.0 - fuel.film_fraction) * np.asarray(injected_rate, dtype=float)
            + np.asarray(film_mass, dtype=float) / fuel.film_time_constant)


def injected_fuel_for_air(air_rate, fuel: FuelParameters, film_mass=None):
    """Injected fuel flow ``m_fi`` for the A/F target, kg/s.

    Without ``film_mass``: the steady state of the film, where ``m_fo = m_fi``, so
    ``m_fi = m_ao / (A/F)``.  With ``film_mass``: the film-compensating injection that makes
    ``m_fo = m_ao / (A/F)`` now, ``m_fi = (m_ao/(A/F) - m_ff/tau_f) / (1 - epsilon)``,
    clipped at 0.

    Parameters
    ----------
    air_rate : array_like
        ``m_ao``, kg/s.
    fuel : FuelParameters
    film_mass : array_like, optional
        ``m_ff``, kg.
    """
    target = np.asarray(air_rate, dtype=float) / fuel.air_fuel_ratio
    if film_mass is None:
        return target
    release = np.asarray(film_mass, dtype=float) / fuel.film_time_constant
    return np.maximum((target - release) / (1.0 - fuel.film_fraction), 0.0)


# --------------------------------------------------------------------------- torques

def friction_mean_effective_pressure(omega, friction: FrictionParameters):
    """``fmep = a0 + a1 omega + a2 omega^2 + a3 omega^3 + a4 omega^4``, Pa (eq. 4.23a)."""
    return _poly(friction.coefficients, np.asarray(omega, dtype=float))


#: Speed scale of the sign of the friction torque, rad/s: ``tanh(omega / 1 rad/s)`` turns it
#: smoothly through ``omega = 0`` (no jump for the integrators).  Far below any running
#: speed (idle is ~80 rad/s): above 19 rad/s ``tanh`` is 1 to double precision, so every
#: running engine sees exactly the thesis's eq. 4.23b.
FRICTION_SIGN_SPEED = 1.0


def friction_torque(omega, friction: FrictionParameters, displacement: float):
    """``tau_fr = tanh(omega / omega_s) V_d fmep(|omega|) / (4 pi)``, N m (eq. 4.23b).

    The polynomial of the thesis is evaluated at ``|omega|`` and the torque opposes the
    motion: > 0 brakes a crank turning forwards (``omega > 0``), < 0 brakes one turning
    backwards, so ``tau_fr * omega >= 0`` always.  The sign goes smoothly through zero over
    :data:`FRICTION_SIGN_SPEED` (``omega_s``).

    Parameters
    ----------
    omega : array_like, shape (...)
        Crank speed, rad/s.
    friction : FrictionParameters
    displacement : float
        ``V_d``, m^3.

    Returns
    -------
    ndarray, shape (...)
        N m; > 0 acts against +theta.
    """
    omega = np.asarray(omega, dtype=float)
    sign = np.tanh(omega / FRICTION_SIGN_SPEED)
    return sign * displacement * friction_mean_effective_pressure(np.abs(omega), friction) \
        / _FOUR_PI


def load_torque(t, omega, load: LoadParameters):
    """Load torque ``tau_L``, N m (> 0 brakes the engine), at time ``t`` (s) and speed
    ``omega`` (rad/s); constant or interpolated in the speed table, constant beyond it."""
    omega = np.asarray(omega, dtype=float)
    if load.speed_points is None:
        return np.full_like(omega, load.torque) if omega.ndim else float(load.torque)
    out = np.interp(omega, load.speed_points, load.torque_points)
    return out if np.ndim(out) else float(out)
