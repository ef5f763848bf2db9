"""Mean-value steady state of the engine: the equilibrium at a throttle, and the throttle for
a speed.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import astuple, dataclass

import numpy as np

from fpem.engine.air import airpath
from fpem.engine.commands.inputs import EngineInputs, LoadProfile
from fpem.engine.cylinder import charge_tables
from fpem.engine.params import EngineParams
from fpem.mechanism import tables

__all__ = ["SteadyState", "steady_state", "default_start", "steady_key",
           "throttle_for_speed"]

#: default starts kept by :func:`default_start` (the least recently used goes first)
MAX_STARTS = 256
_STARTS: "OrderedDict[tuple, SteadyState]" = OrderedDict()


@dataclass(frozen=True)
class SteadyState:
    """Mean-value equilibrium at a fixed throttle (MVEM balance of air and torque).

    Attributes
    ----------
    throttle_deg : float
    manifold_pressure : float
        Pa.
    speed : float
        rad/s.
    fuel_film : float
        kg.
    indicated_torque, pumping_torque, friction_torque, load_torque : float
        N m (``tau_i - tau_p = tau_fr + tau_L``).
    """

    throttle_deg: float
    manifold_pressure: float
    speed: float
    fuel_film: float
    indicated_torque: float
    pumping_torque: float
    friction_torque: float
    load_torque: float

    def state(self, theta: float = 0.0) -> np.ndarray:
        """The state vector ``[P_man, theta, omega, m_ff]``."""
        return np.array([self.manifold_pressure, theta, self.speed, self.fuel_film])


#: the manifold balance's bracket, in ambient pressures: from a near-empty manifold to the
#: first of these tops where the cylinders draw at least what the throttle passes (above
#: ambient the throttle passes only the idle air, so at low speed the balance may lie above
#: it); none: no balance (:func:`_balanced_manifold_pressure`, :func:`_scan_net_torques`)
_BRACKET_LOW = 1e-3
_BRACKET_TOPS = (1.0, 2.0, 4.0, 8.0)


def _balanced_manifold_pressure(params: EngineParams, throttle_deg: float,
                                omega: float) -> float:
    """``P_man`` where the throttle passes the port air flow at ``omega``, Pa (nan: none)."""
    from scipy.optimize import brentq

    p_amb = params.intake.ambient_pressure
    plate = airpath.plate_angle(throttle_deg, omega, params.intake)     # the positioner's
    f = lambda p: float(airpath.throttle_mass_flow(plate, p, params.intake)
                        - airpath.port_mass_flow(p, omega, params.intake, params.displacement))
    # above ambient the throttle passes only the idle air (no reverse flow), so the
    # balance may lie above P_amb at low speed: widen the bracket up to 8 P_amb
    for top in (k * p_amb for k in _BRACKET_TOPS):
        if not f(top) > 0.0:
            break
    else:
        return math.nan
    if not f(_BRACKET_LOW * p_amb) > 0.0:
        # the cylinders draw more than the throttle passes even from a near-empty manifold
        # (a speed far above the engine's range, a displacement the throttle cannot feed)
        return math.nan
    return brentq(f, _BRACKET_LOW * p_amb, top, xtol=1e-10, rtol=1e-14)


def _scan_net_torques(params: EngineParams, inputs: EngineInputs, throttle_deg: float,
                      omegas: np.ndarray) -> np.ndarray:
    """:func:`_mean_net_torque` at each of ``omegas`` at once, for :func:`steady_state`'s scan
    for the bracket of its root (its signs; the root itself is then found on the scalar
    :func:`_mean_net_torque`, so the equilibrium's numbers do not change).  The manifold
    balance by bisection, all speeds together, in the scalar bracket (:data:`_BRACKET_TOPS`;
    nan where the balance lies beyond it or no near-empty manifold fills),
    60 halvings: within 1e-12 of ``P_amb`` of the scalar root.  The scan was 40 of the
    steady state's 48 balances and about 30 ms of a new variant's start."""
    p_amb = params.intake.ambient_pressure
    omegas = np.asarray(omegas, dtype=float)
    plate = airpath.plate_angle(throttle_deg, omegas, params.intake)
    f = lambda p, w=omegas, a=plate: airpath.throttle_mass_flow(a, p, params.intake) \
        - airpath.port_mass_flow(p, w, params.intake, params.displacement)
    tops = p_amb * np.array(_BRACKET_TOPS)
    below = np.stack([~(f(np.full(omegas.shape, top)) > 0.0) for top in tops])
    lo = np.full(omegas.shape, _BRACKET_LOW * p_amb)
    ok = below.any(axis=0) & (f(lo) > 0.0)
    hi = np.where(ok, tops[np.argmax(below, axis=0)], np.nan)
    w, a = omegas[ok], np.broadcast_to(plate, omegas.shape)[ok]
    lo, hi = lo[ok], hi[ok]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        up = f(mid, w, a) > 0.0          # the throttle passes more: the root lies above
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    out = np.full(omegas.shape, np.nan)
    if w.size:
        p = 0.5 * (lo + hi)
        ti, tp = params.indicated_torques(inputs, p, np.ones(params.engine.n_cylinders,
                                                             dtype=bool), w)
        out[ok] = ti - tp + params.crank_side_torque(inputs, 0.0, w)
    return out


def _mean_net_torque(params: EngineParams, inputs: EngineInputs, throttle_deg: float,
                     omega: float) -> float:
    """Cycle-mean ``tau_i - tau_p - tau_fr - tau_L`` at ``omega`` with the manifold balanced,
    every cylinder firing, N m (nan: no manifold balance)."""
    p = _balanced_manifold_pressure(params, throttle_deg, omega)
    if not math.isfinite(p):
        return math.nan
    ti, tp = params.indicated_torques(inputs, p, np.ones(params.engine.n_cylinders, dtype=bool),
                                      omega)
    return float(ti - tp + params.crank_side_torque(inputs, 0.0, omega))


def steady_state(params: EngineParams, inputs: EngineInputs, throttle_deg: float | None = None,
                 *, speed_bounds: tuple[float, float | None] = (5.0, None)) -> SteadyState:
    """The mean-value equilibrium (air flow and cycle-mean torque balanced) at a throttle.

    Parameters
    ----------
    params : EngineParams
    inputs : EngineInputs
        Spark, A/F and load; the throttle is ``throttle_deg`` (default ``inputs`` at t = 0).
        Every cylinder fires.
    throttle_deg : float, optional
    speed_bounds : (float, float or None)
        rad/s interval searched (upper default the intake's ``max_speed``).

    Raises
    ------
    ValueError
        The throttle is out of range, or no equilibrium lies in the speed interval.
    """
    from scipy.optimize import brentq

    if throttle_deg is None:
        throttle_deg = float(inputs.throttle_deg(0.0))
    airpath.throttle_area(throttle_deg, params.intake)          # range check
    balance = lambda omega: _mean_net_torque(params, inputs, throttle_deg, omega)
    lo, hi = speed_bounds
    hi = params.intake.max_speed if hi is None else hi
    grid = np.linspace(lo, hi, 40)
    vals = _scan_net_torques(params, inputs, throttle_deg, grid)
    # the stable equilibrium: net torque falls through zero as speed rises
    stable = [k for k in range(grid.size - 1) if vals[k] > 0 > vals[k + 1]]
    if not stable:
        ok = vals[np.isfinite(vals)]
        span = f"net torque {ok.min():.3g}..{ok.max():.3g} N m" if ok.size else \
            "no manifold balance"
        raise ValueError(f"throttle_deg: no running equilibrium at {throttle_deg:g} deg between "
                         f"{lo:g} and {hi:g} rad/s ({span})")
    k = stable[0]
    omega = brentq(balance, grid[k], grid[k + 1], xtol=1e-12, rtol=1e-14)
    p = _balanced_manifold_pressure(params, throttle_deg, omega)
    ti, tp = params.indicated_torques(inputs, p, np.ones(params.engine.n_cylinders, dtype=bool),
                                      omega)
    m_ao = float(airpath.port_mass_flow(p, omega, params.intake, params.displacement))
    m_fi = float(airpath.injected_fuel_for_air(m_ao, params.fuel))
    film = params.fuel.film_fraction * m_fi * params.fuel.film_time_constant
    return SteadyState(throttle_deg=float(throttle_deg), manifold_pressure=p, speed=omega,
                       fuel_film=film, indicated_torque=float(ti), pumping_torque=float(tp),
                       friction_torque=float(airpath.friction_torque(
                           omega, params.friction, params.displacement)),
                       load_torque=float(params.load_torque(inputs, 0.0, omega)))


def steady_key(params: EngineParams) -> tuple:
    """What :func:`steady_state` reads of ``params``, exactly: every field of
    :class:`EngineParams` but the engine object, the realization (the cycle-mean torques are
    the same in all three) and the mechanism's mean inertia (a steady state has no
    acceleration); the pressure and charge models by their tables' keys
    (:mod:`fpem.engine.cylinder.charge_tables`: all of their values), and the one thing it
    reads of the engine itself, the ``[spark]`` map of the default spark.  Kept on the
    parameters."""
    cache = params.__dict__.setdefault("_cache", {})
    key = cache.get("steady key")
    if key is None:
        intake = dataclass_values(params.intake, skip=("source",))
        spark = params.engine.section("spark") or {}
        key = cache["steady key"] = (
            params.charge._table_keys,          # pressure model, charge settings, eta_v
            intake, dataclass_values(params.fuel), dataclass_values(params.friction),
            dataclass_values(params.load), float(params.displacement),
            float(params.manifold_temperature),
            tuple(sorted((k, charge_tables.frozen(v)) for k, v in spark.items())))
    return key


def dataclass_values(obj, skip=()) -> tuple:
    """The fields of a frozen parameter dataclass as an exact key (nested ones too)."""
    return tuple((name, charge_tables.frozen(getattr(obj, name)))
                 for name in obj.__dataclass_fields__ if name not in skip)


def _inputs_key(inputs: EngineInputs):
    """What :func:`steady_state` reads of ``inputs`` (throttle at t = 0, spark, A/F, load)
    by value, or None when one of them is a callable (not comparable by value)."""
    spark, load = inputs.spark_advance_deg, inputs.load_torque
    if callable(load) and not isinstance(load, LoadProfile):
        return None
    if callable(spark) and not hasattr(spark, "__dataclass_fields__"):
        return None
    try:
        return (float(inputs.throttle_deg(0.0)), charge_tables.frozen(spark),
                charge_tables.frozen(inputs.air_fuel_ratio), charge_tables.frozen(load))
    except TypeError:
        return None


def default_start(params: EngineParams, inputs: EngineInputs) -> SteadyState:
    """:func:`steady_state` at the initial throttle, the start a run takes by default,
    kept per process for each :func:`steady_key` and inputs (the same object for a variant
    that changes only masses and inertias, or the realization: it does not depend on
    them).  Inputs with a callable spark or load are not kept (computed each time)."""
    ikey = _inputs_key(inputs)
    if ikey is None:
        return steady_state(params, inputs)
    key = (steady_key(params), ikey, tables.compiled_enabled())
    hit = _STARTS.get(key)
    if hit is not None:
        _STARTS.move_to_end(key)
        return hit
    out = _STARTS[key] = steady_state(params, inputs)
    while len(_STARTS) > MAX_STARTS:
        _STARTS.popitem(last=False)
    return out


def throttle_for_speed(params: EngineParams, inputs: EngineInputs, speed: float) -> float:
    """Throttle angle, deg, whose mean-value steady state runs at ``speed`` (rad/s).

    Raises
    ------
    ValueError
        No throttle in the intake's range reaches that speed.
    """
    from scipy.optimize import brentq

    lo, hi = params.intake.throttle_min_deg, params.intake.throttle_max_deg

    def miss(thr):
        try:
            return steady_state(params, inputs, thr).speed - speed
        except ValueError:
            # no equilibrium: the engine runs away (net torque > 0 at the target speed) or
            # cannot run at all
            run_away = _mean_net_torque(params, inputs, thr, speed) > 0.0
            return params.intake.max_speed if run_away else -speed
    grid = np.linspace(lo + 1e-3 * (hi - lo), hi, 13)
    vals = [miss(g) for g in grid]
    for k in range(len(grid) - 1):
        if vals[k] <= 0.0 <= vals[k + 1]:
            thr = float(brentq(miss, grid[k], grid[k + 1], xtol=1e-8))
            # a bracket across a jump of the steady speed closes on the jump, not on a root
            if abs(miss(thr)) <= 1e-3 * speed:
                return thr
    raise ValueError(f"speed: no throttle in [{lo:g}, {hi:g}] deg gives a steady "
                     f"{speed:g} rad/s: {_reach(params, inputs, speed)}")


def _reach(params: EngineParams, inputs: EngineInputs, speed: float) -> str:
    """Why ``speed`` is out of reach: the speeds the engine holds at the throttle's ends."""
    lo, hi = params.intake.throttle_min_deg, params.intake.throttle_max_deg
    top = params.intake.max_speed
    ends = {}
    for name, thr in (("wide open", hi), ("closed", lo + 1e-3 * (hi - lo))):
        try:
            ends[name] = (thr, steady_state(params, inputs, thr).speed)
        except ValueError:
            ends[name] = (thr, None)
    t_hi, w_hi = ends["wide open"]
    t_lo, w_lo = ends["closed"]
    runs_away = w_hi is None and _mean_net_torque(params, inputs, t_hi, top) > 0.0
    at_wot = (f"at wide-open throttle ({t_hi:g} deg) it would run past {top:g} rad/s"
              if runs_away else f"at wide-open throttle ({t_hi:g} deg) it runs at "
              f"{w_hi:.1f} rad/s" if w_hi is not None else None)
    if speed > top:
        return (f"that is above intake.max_speed = {top:g} rad/s, the highest speed the model "
                "covers (its volumetric-efficiency and friction fits end there)"
                + (f"; {at_wot}" if at_wot else ""))
    if w_hi is not None and speed > w_hi:
        return (f"it reaches at most {w_hi:.1f} rad/s, its steady speed at wide-open throttle "
                f"({t_hi:g} deg): faster, the friction, pumping and load take more torque "
                "than the cylinders give")
    if w_lo is not None and speed < w_lo:
        return (f"it runs at least {w_lo:.1f} rad/s with the throttle closed ({t_lo:.3g} deg: "
                "the idle air and the leak past the plate); a lower speed needs more load "
                "or less idle air (intake.idle_air_mass_flow)")
    if w_hi is None and w_lo is None and not runs_away:
        return (f"the engine holds no steady speed between 5 and {top:g} rad/s at either end "
                "of the throttle (its torque does not balance the friction and the load)")
    got = "; ".join(x for x in (at_wot, f"closed ({t_lo:.3g} deg) it runs at {w_lo:.1f} rad/s"
                                if w_lo is not None else None) if x)
    return f"the steady speed jumps over it between the throttle's ends ({got})"
