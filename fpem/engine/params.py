"""Parameters of the engine model (:class:`EngineParams`) and its three realizations.

Three realizations share the inputs (:mod:`fpem.engine.commands.inputs`) and the air path:

``"b"`` (default; thesis section 3.3.3, second realization, Figure 3.9(b))
    Piston forces from the cylinder-pressure model (:mod:`fpem.engine.cylinder.combustion`) at each
    cylinder's cycle angle, crank torque ``tau_N = -tau_fr - tau_L`` (eq. 4.23c).
``"a"`` (first realization, Figure 3.9(a))
    No piston force; all inputs as torques on the crank,
    ``tau_N = tau_i - tau_p - tau_fr - tau_L`` with ``tau_i`` (gross indicated) and ``tau_p``
    (pumping) the cycle means of the same pressure model at the current manifold pressure,
    per cylinder, so that a misfiring cylinder contributes its motored cycle.  The
    mechanism's own inertia variation still makes the speed fluctuate.
``"mvem"`` (mean-value baseline, Table 4.4)
    ``J_mean domega/dt = tau_i - tau_fr - tau_p - tau_L`` with ``J_mean`` the mean effective
    inertia of the mechanism over a revolution.

Modelling choices (stated once, here):

* The trapped charge (:mod:`fpem.engine.cylinder.charge`): the integrator traps, per cylinder and
  cycle, the port air flow of that cylinder's induction interval (air is conserved between
  the manifold and the cylinders) and holds it, with the spark and the heat-release
  efficiency, from IVC to the end of the cycle.  The quasi-steady methods here
  (:meth:`EngineParams.piston_forces`, :meth:`EngineParams.indicated_torques`, used by
  :func:`fpem.engine.march.equations.rhs`, the mean-value steady state and realizations a and
  MVEM) take the charge the *current* state would trap at steady state,
  ``eta_v V_d,i P_man / (R T_man)``, with ``X = P_man``; both agree at steady state.
* Spark advance (:mod:`fpem.engine.commands.spark`): a constant, a profile in time or a map over speed
  and manifold pressure (default: the engine's ``[spark]`` map, else
  ``combustion.spark_advance_deg``).
* As the thesis does (section 4.2.1: "for a given air-to-fuel ratio"), combustion runs at a
  given A/F (input ``air_fuel_ratio``, default the ``[combustion]`` section's).  The fuel
  film is integrated and the A/F it delivers, ``m_ao / m_fo``, is reported
  (``EngineResult.delivered_air_fuel_ratio``) but not fed back into the burn.
* The injection is the steady-state one, ``m_fi = m_ao / (A/F)_target``
  (:func:`fpem.engine.air.airpath.injected_fuel_for_air` without film compensation).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from fpem.definition import Engine
from fpem.engine.air import airpath
from fpem.engine.cylinder.charge import ChargeModel, ChargeSettings
from fpem.engine.cylinder.combustion import CylinderPressureModel
from fpem.engine.commands.spark import SparkMap, SparkProfile, SparkSchedule
from fpem.engine.commands.inputs import EngineInputs
from fpem.mechanism import tables
from fpem.mechanism.closed_form import control_affine
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["REALIZATIONS", "EngineParams", "AffineMap", "affine_fit"]

#: Realizations of the torque production (module docstring).
REALIZATIONS = ("b", "a", "mvem")

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class AffineMap:
    """Per-cylinder ``c0 + c1 P_man`` for fired and misfired cycles, shape (..., N)."""

    fired0: np.ndarray
    fired1: np.ndarray
    misfired0: np.ndarray
    misfired1: np.ndarray

    def value(self, p_man, fired):
        p = np.asarray(p_man, dtype=float)[..., None]
        return np.where(fired, self.fired0 + self.fired1 * p, self.misfired0 + self.misfired1 * p)


def affine_fit(fun, p_values=(0.3e5, 0.9e5, 0.6e5)):
    """``c0, c1`` with ``fun(P) = c0 + c1 P``; checked at a third pressure.

    Returns ``None`` when ``fun`` is not affine in P to 1e-9 of its magnitude.
    """
    p1, p2, p3 = p_values
    f1, f2, f3 = fun(p1), fun(p2), fun(p3)
    c1 = (f2 - f1) / (p2 - p1)
    c0 = f1 - c1 * p1
    scale = max(float(np.max(np.abs(f3))), 1e-300)
    if float(np.max(np.abs(c0 + c1 * p3 - f3))) > 1e-9 * scale:
        return None
    return c0, c1


def _check_realization(realization: str) -> None:
    if realization not in REALIZATIONS:
        raise ValueError(f"realization: {realization!r} is not one of {', '.join(REALIZATIONS)}")


@dataclass(frozen=True, eq=False)
class EngineParams:
    """Everything the right-hand side needs besides the state and the inputs.

    Build with :meth:`from_engine`.  Attributes (all SI):

    engine : Engine
    realization : str
        ``"b"``, ``"a"`` or ``"mvem"`` (module docstring).
    pressure_model : CylinderPressureModel
    intake, fuel, friction, load : the airpath parameter objects
    displacement : float
        ``V_d``, m^3.
    manifold_temperature : float
        ``T_man = T_amb``, K.
    mean_inertia : float
        Mean of ``J(theta)`` over a revolution, kg m^2 (the MVEM's ``J``; computed when
        first read).
    charge : ChargeModel
        Trapped charge, residual gas, heat release (:mod:`fpem.engine.cylinder.charge`).
    """

    engine: Engine
    realization: str
    pressure_model: CylinderPressureModel
    intake: airpath.IntakeParameters
    fuel: airpath.FuelParameters
    friction: airpath.FrictionParameters
    load: airpath.LoadParameters
    displacement: float
    manifold_temperature: float
    charge: ChargeModel

    @classmethod
    def from_engine(cls, engine: Engine, realization: str = "b") -> "EngineParams":
        """Read ``[combustion]``, ``[intake]``, ``[fuel]``, ``[friction]``, ``[load]``.

        Raises
        ------
        EngineDefinitionError
            A section the model needs is missing.
        ValueError
            Unknown realization.
        """
        _check_realization(realization)
        intake = airpath.IntakeParameters.from_engine(engine)
        model = CylinderPressureModel(engine)
        _check_spark_map(engine, model)
        return cls(engine=engine, realization=realization, pressure_model=model,
                   intake=intake, fuel=airpath.FuelParameters.from_engine(engine),
                   friction=airpath.FrictionParameters.from_engine(engine),
                   load=airpath.LoadParameters.from_engine(engine),
                   displacement=airpath.displacement(engine),
                   manifold_temperature=intake.manifold_temperature,
                   charge=ChargeModel(model, intake, ChargeSettings.from_engine(engine)))

    def with_realization(self, realization: str) -> "EngineParams":
        """The same parameters with another realization (sharing the cycle-work cache,
        which does not depend on it)."""
        _check_realization(realization)
        if realization == self.realization:
            return self
        other = dataclasses.replace(self, realization=realization)
        other.__dict__["_cache"] = self.__dict__.setdefault("_cache", {})
        return other

    @functools.cached_property
    def mean_inertia(self) -> float:
        """Mean of ``J(theta)`` over a revolution (720 angles), kg m^2: the MVEM's ``J``,
        computed when first read (realization b does not read it; 0.075 ms of a fresh
        variant's :meth:`from_engine`)."""
        theta = np.linspace(0.0, _TWO_PI, 720, endpoint=False)
        return float(np.mean(1.0 / control_affine(self.engine, theta, 0.0).g_tau))

    # ----------------------------------------------------------------- helpers

    def spark_schedule(self, inputs: EngineInputs) -> SparkSchedule:
        """The run's spark advance (:mod:`fpem.engine.commands.spark`); ValueError naming
        ``spark_advance_deg`` for a bad value or one outside the closed part of the cycle."""
        cache = self.__dict__.setdefault("_cache", {})
        key = ("spark", id(inputs.spark_advance_deg), _hashable(inputs.spark_advance_deg))
        if key in cache:
            return cache[key][1]
        value, calibrated = inputs.spark_advance_deg, False
        if value is None and SparkMap.from_engine(self.engine) is None \
                and not self.pressure_model.parameters.spark_given:
            value, calibrated = calibrated_spark_map(self), True
        sched = SparkSchedule.from_input(value, self.engine,
                                         self.pressure_model.parameters.spark_advance_deg)
        if calibrated:
            sched.description = (f"map calibrated on the model (MBT, knock limit; "
                                 f"{self.engine.source} has no [spark] and no "
                                 f"combustion.spark_advance_deg)")
        if not sched.is_constant and not isinstance(sched.function,
                                                    (SparkMap, SparkProfile)):
            # a callable: its values are checked where they are taken
            sched.check = functools.partial(_check_spark_values, self.pressure_model)
        fn = sched.constant if sched.is_constant else None
        rng = None if sched.is_constant else sched.range_deg
        for value in ([fn] if fn is not None else []) + ([list(rng)] if rng else []):
            self.pressure_model._spark(np.asarray(value, dtype=float))   # range check
        cache[key] = (inputs.spark_advance_deg, sched)     # keep the object alive with its id
        return sched

    def _soc(self, inputs: EngineInputs, t, omega, p_man):
        """Spark as ``soc`` (rad after firing TDC), shape broadcast + (N,)."""
        adv = self.spark_schedule(inputs).advance_deg(t, omega, p_man)
        return -np.radians(adv)

    def quasi_steady_rise(self, inputs: EngineInputs, p_man, omega, soc):
        """``Y`` of the charge the state ``(P_man, omega)`` traps at steady state, Pa, (..., N)
        (with the work-equivalent ``eta_hr`` of its wall loss)."""
        ch = self.charge
        air = ch.steady_trapped_air(p_man, omega)
        lam = ch.lam(inputs.air_fuel_ratio)
        p = np.asarray(p_man, dtype=float)[..., None]
        eta = ch.heat_release_efficiency(p, np.asarray(omega, dtype=float)[..., None], soc)
        return ch.pressure_rise(air, lam, eta)

    def load_torque(self, inputs: EngineInputs, t, omega):
        """Load torque at (t, omega), N m."""
        lt = inputs.load_torque
        if lt is None:
            return np.asarray(airpath.load_torque(t, omega, self.load), dtype=float)
        if callable(lt):             # (a callable of one value may return a scalar)
            return np.broadcast_to(np.asarray(lt(t, omega), dtype=float),
                                   np.broadcast_shapes(np.shape(t), np.shape(omega)))
        return np.full(np.broadcast_shapes(np.shape(t), np.shape(omega)), float(lt))

    def crank_side_torque(self, inputs: EngineInputs, t, omega):
        """``-tau_fr(omega) - tau_L(t, omega)``, N m (eq. 4.23c)."""
        return (-airpath.friction_torque(omega, self.friction, self.displacement)
                - self.load_torque(inputs, t, omega))

    def indicated_torques(self, inputs: EngineInputs, p_man, fired, omega, t=0.0):
        """``(tau_i, tau_p)``, N m, cycle means of the quasi-steady charge per the fired
        pattern (realization a, MVEM, the mean-value steady state).

        Parameters
        ----------
        p_man, omega, t : array_like, shape (...)
            Pa, rad/s, s.
        fired : array_like of bool, broadcastable to (..., N)
        """
        p = np.asarray(p_man, dtype=float)
        omega = np.asarray(omega, dtype=float)
        soc = self._soc(inputs, t, omega, p)
        y = self.quasi_steady_rise(inputs, p, omega, soc)
        cf = self._fired_work_coefficients(inputs, soc)
        cm = self.charge.work_coefficients(np.zeros(self.engine.n_cylinders), False)
        n = self.engine.n_cylinders
        if tables.compiled_enabled() and n < 8:
            # the sums below on the compiled kernel (numpy sums fewer than 8 values in order)
            from fpem.engine.cylinder import charge_kernel
            shape = np.broadcast_shapes(p.shape, np.shape(fired)[:-1], y.shape[:-1])
            rows = int(np.prod(shape))
            flat = lambda v, tail: np.ascontiguousarray(
                np.broadcast_to(v, shape + tail)).reshape((rows,) + tail)
            cf_rows = cf.reshape(1, 2, 4, n) if cf.ndim == 3 else flat(cf, (2, 4, n))
            wg, wn = np.empty(rows), np.empty(rows)
            charge_kernel.mean_works(cf_rows, np.ascontiguousarray(cm), flat(p, ()),
                                     flat(y, (n,)), flat(np.asarray(fired, dtype=bool), (n,)),
                                     wg, wn)
            wg, wn = wg.reshape(shape), wn.reshape(shape)
            return wg / FOUR_PI, (wg - wn) / FOUR_PI
        pp = p[..., None]

        def works(c, rise):
            w = c[..., 0, :] + (c[..., 1, :] + c[..., 2, :]) * pp[..., None, :] \
                + c[..., 3, :] * rise[..., None, :]
            return w[..., 0, :], w[..., 1, :]          # gross, net, (..., N)

        gf, nf = works(cf, y)
        gm, nm = works(cm, np.zeros_like(y))
        fired = np.asarray(fired, dtype=bool)
        wg = np.where(fired, gf, gm).sum(axis=-1)
        wn = np.where(fired, nf, nm).sum(axis=-1)
        return wg / FOUR_PI, (wg - wn) / FOUR_PI

    def _fired_work_coefficients(self, inputs: EngineInputs, soc):
        """Work coefficients of fired cycles (:meth:`ChargeModel.work_coefficients`): exact
        for a constant spark, linear between those of a 0.5 deg spark grid for one that
        varies."""
        sched = self.spark_schedule(inputs)
        if sched.is_constant:
            return self.charge.work_coefficients(-np.radians(sched.constant), True)
        return self.charge.work_coefficients(soc, True, exact=False)

    def piston_forces(self, inputs: EngineInputs, theta, p_man, fired, omega, t=0.0):
        """Gas forces of the quasi-steady charge, N, shape (..., N).  Its wall loss is the
        work-equivalent ``eta_hr`` (the first-law loss's shape needs each cycle's own charge:
        the conserved charge of :mod:`fpem.engine.march.cycle_forcing` takes it), so these
        forces do the work of :meth:`indicated_torques` exactly."""
        p = np.asarray(p_man, dtype=float)
        omega = np.asarray(omega, dtype=float)
        soc = self._soc(inputs, t, omega, p)
        y = self.quasi_steady_rise(inputs, p, omega, soc)
        psi = self.pressure_model.cycle_angle(theta)
        pres = self.charge.pressure(psi, p, p[..., None], y, soc, fired)
        return (pres - self.pressure_model.parameters.crankcase_pressure) \
            * self.pressure_model.piston_area

    def air_and_fuel(self, inputs: EngineInputs, t, p_man, omega, m_ff):
        """``(dP_man/dt, dm_ff/dt, m_ao, m_fo)`` at the given states (vectorized)."""
        thr = inputs.throttle_deg(t)
        dp = airpath.manifold_pressure_rate(thr, p_man, omega, self.intake, self.displacement)
        m_ao = airpath.port_mass_flow(p_man, omega, self.intake, self.displacement)
        m_fi = airpath.injected_fuel_for_air(m_ao, self.fuel)
        dm = airpath.fuel_film_rate(m_ff, m_fi, self.fuel)
        m_fo = airpath.fuel_into_cylinders(m_ff, m_fi, self.fuel)
        return dp, dm, m_ao, m_fo


def _hashable(value):
    """A cache key for a spark input (numbers and sequences by value, objects by identity)."""
    if value is None or callable(value):
        return None
    try:
        return tuple(np.atleast_1d(np.asarray(value, dtype=float)).tolist())
    except (TypeError, ValueError):
        return None


def calibrated_spark_map(params: "EngineParams") -> SparkMap:
    """The spark map of :func:`fpem.engine.cylinder.spark_calibration.mbt_spark_map` on the
    engine's own model (MBT less the idle retard, held below the knock limit): the default
    spark of an engine whose file gives neither ``[spark]`` nor
    ``combustion.spark_advance_deg``.  About 1 s the first time; kept in the charge tables'
    store (:mod:`fpem.engine.cylinder.charge_tables`) under the heat table's key, so a
    variant of the mechanism reuses it."""
    from fpem.engine.cylinder import charge_tables
    from fpem.engine.cylinder.spark_calibration import mbt_spark_map

    def build():
        section = mbt_spark_map(params.charge)
        n = len(section["load_points"])
        adv = np.asarray(section["advance_deg"], dtype=float).reshape(-1, n)
        return SparkMap(tuple(section["speed_points"]), tuple(section["load_points"]), adv)
    # the steady cycle the calibration runs reads exactly what the heat table's key holds
    return charge_tables.shared(("calibrated spark map", charge_tables.heat_key(params.charge)),
                                build)


def spark_range(model: CylinderPressureModel) -> tuple[float, float, str]:
    """The advances, deg, that put the spark inside the closed part of the cycle of
    ``model`` (IVC..EVO, open ends), as :class:`fpem.engine.march.kernels.input_calls.
    InputCalls` takes a range: ``(lowest, highest, its words)``."""
    par = model.parameters
    return (float(np.nextafter(-par.evo_deg, np.inf)), float(np.nextafter(-par.ivc_deg,
                                                                         -np.inf)),
            f"the closed part of the cycle (IVC {par.ivc_deg:g} to EVO {par.evo_deg:g} deg "
            f"after firing TDC: advances between {-par.evo_deg:g} and {-par.ivc_deg:g} deg; "
            f"{model.engine.source}: combustion)")


def _check_spark_values(model: CylinderPressureModel, values, t, omega, p_man) -> None:
    """A spark callable's ``values`` (deg) at ``(t, omega, P_man)``: ValueError naming
    ``spark_advance_deg``, the first bad value and where, unless every one is finite and
    puts the spark inside the closed part of the cycle (what ``model`` burns: a constant
    advance is held to the same when the run starts)."""
    adv = np.asarray(values, dtype=float)
    lo, hi, words = spark_range(model)          # the step march's wrapper takes the same
    bad = ~((adv >= lo) & (adv <= hi))          # (NaN too)
    if not np.any(bad):
        return
    k = int(np.flatnonzero(bad.ravel())[0])
    at = [np.broadcast_to(np.asarray(v, dtype=float), adv.shape).ravel()[k]
          for v in (t, omega, p_man)]
    value = adv.ravel()[k]
    where = f"t = {at[0]:.6g} s, omega = {at[1]:.6g} rad/s, P_man = {at[2]:.6g} Pa"
    if not np.isfinite(value):
        raise ValueError(f"spark_advance_deg: the callable returned {value} at {where}")
    raise ValueError(f"spark_advance_deg: the callable returned {value:g} deg at {where}, "
                     f"outside {words}")


def _check_spark_map(engine: Engine, model: CylinderPressureModel) -> None:
    """The ``[spark]`` map's advances must put the spark inside IVC..EVO of ``[combustion]``
    (a rule across two sections): EngineDefinitionError naming ``spark.advance_deg``."""
    from fpem.definition import EngineDefinitionError
    from fpem.engine.commands.spark import SparkMap
    smap = SparkMap.from_engine(engine)
    if smap is None:
        return
    par = model.parameters
    lo, hi = smap.range_deg
    if not (par.ivc_deg < -hi and -lo < par.evo_deg):
        raise EngineDefinitionError(
            engine.source, "spark.advance_deg",
            f"advances {lo:g}..{hi:g} deg put the spark outside the closed part of the cycle "
            f"(IVC {par.ivc_deg:g} to EVO {par.evo_deg:g} deg after firing TDC, [combustion])")
