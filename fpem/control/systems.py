"""The engine model as a python-control ``NonlinearIOSystem`` (``control.nlsys``).

:func:`engine_system` wraps the one right-hand side of the engine model,
:func:`fpem.engine.rhs`, with state ``x = [P_man, theta, omega, m_ff]`` (layout in
:mod:`fpem.engine.model`) and the named signals

======================  =====  ======================================================
input                   unit   enters as
======================  =====  ======================================================
``throttle_deg``        deg    throttle angle alpha of the air path (eq. 3.21)
``spark_advance_deg``   deg    spark advance before firing TDC, all cylinders
``load_torque``         N m    load torque tau_L on the crank (> 0 brakes); replaces
                               the engine's ``[load]`` section
======================  =====  ======================================================

and outputs ``crank_speed`` (rad/s), ``manifold_pressure`` (Pa), ``crank_angle`` (rad).

How spark enters.  The update function builds :class:`fpem.engine.EngineInputs` from ``u``
at every call, so every input acts at the instant the solver evaluates it.  In realization
``"b"`` the cylinder pressure is evaluated at the current crank angle with the current
spark (the Wiebe burn starts at ``-spark`` deg after firing TDC): a change of spark acts on
the next burn, and on a burn in progress.  In realizations ``"a"`` and ``"mvem"`` spark
acts through the cycle-mean indicated work of the pressure model, which is costly to compute
(six cycle integrals per spark value); it is computed on a lattice of spark values
(``spark_step_deg``, default 0.5 deg; at most one entry per lattice node is cached) and
interpolated between the nodes by cubic Lagrange polynomials (exact at the nodes, so a
constant spark on a node is the engine model's own value).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from fpem.definition import Engine, load_engine
from fpem.engine.march.equations import STATE_NAMES, rhs
from fpem.engine.commands.inputs import EngineInputs, MisfirePattern
from fpem.engine.params import REALIZATIONS, EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed

__all__ = ["INPUT_NAMES", "OUTPUT_NAMES", "engine_system", "operating_point", "engine_params",
           "engine_spark", "SparkLatticeParams", "OperatingPoint"]

#: Input signals of :func:`engine_system`, in order.
INPUT_NAMES = ("throttle_deg", "spark_advance_deg", "load_torque")
#: Output signals of :func:`engine_system`, in order.
OUTPUT_NAMES = ("crank_speed", "manifold_pressure", "crank_angle")


@dataclasses.dataclass(frozen=True, eq=False)
class SparkLatticeParams(EngineParams):
    """:class:`EngineParams` whose cycle-work coefficients (realizations a and MVEM) are
    interpolated in spark advance between lattice nodes ``k * spark_step_deg``.

    The coefficients of a node come from :meth:`fpem.engine.cylinder.charge.ChargeModel.work_coefficients`
    (cached there, one entry per node); between nodes they are interpolated by the cubic
    Lagrange polynomial through the four nearest nodes.  Only a scalar spark (one value for
    all cylinders) is interpolated; a per-cylinder spark or a schedule goes to
    :class:`EngineParams`.
    """

    spark_step_deg: float = 0.5

    @classmethod
    def wrap(cls, params: EngineParams, spark_step_deg: float = 0.5) -> "SparkLatticeParams":
        """The same parameters (and cycle-work cache) with spark interpolation."""
        if not (spark_step_deg > 0 and math.isfinite(spark_step_deg)):
            raise ValueError(f"spark_step_deg: must be positive, got {spark_step_deg}")
        values = {f.name: getattr(params, f.name) for f in dataclasses.fields(EngineParams)}
        out = cls(**values, spark_step_deg=float(spark_step_deg))
        out.__dict__["_cache"] = params.__dict__.setdefault("_cache", {})
        return out

    def _fired_work_coefficients(self, inputs: EngineInputs, soc):
        sa = inputs.spark_advance_deg
        if sa is None or np.ndim(sa) != 0:
            return EngineParams._fired_work_coefficients(self, inputs, soc)
        x = float(sa) / self.spark_step_deg
        k = math.floor(x)
        f = x - k
        n = self.engine.n_cylinders
        node = lambda j: self.charge.work_coefficients(
            np.full(n, -math.radians(j * self.spark_step_deg)), True)
        if f == 0.0:
            return node(k)
        # cubic Lagrange weights at nodes k-1, k, k+1, k+2 (unit spacing, 0 <= f < 1)
        w = ((-f * (f - 1) * (f - 2)) / 6, ((f + 1) * (f - 1) * (f - 2)) / 2,
             (-(f + 1) * f * (f - 2)) / 2, ((f + 1) * f * (f - 1)) / 6)
        return sum(wj * node(k + j) for wj, j in zip(w, (-1, 0, 1, 2)))


def engine_params(engine, realization: str = "b", spark_step_deg: float = 0.5) -> EngineParams:
    """:class:`EngineParams` for an engine (path, :class:`Engine` or parameters), with the
    spark lattice of the module docstring for realizations a and MVEM."""
    if isinstance(engine, (str, Path)):
        engine = load_engine(engine)
    if isinstance(engine, EngineParams):
        params = engine.with_realization(realization)
    else:
        params = EngineParams.from_engine(engine, realization)
    if realization != "b" and not isinstance(params, SparkLatticeParams):
        params = SparkLatticeParams.wrap(params, spark_step_deg)
    return params


def engine_system(engine, realization: str = "b", *, misfire: MisfirePattern | None = None,
                  air_fuel_ratio: float | None = None, spark_step_deg: float = 0.5,
                  name: str = "engine"):
    """The engine model as a ``control.NonlinearIOSystem``.

    Parameters
    ----------
    engine : Engine, EngineParams or path
        An engine with ``[combustion]``, ``[intake]``, ``[friction]`` sections.
    realization : {"b", "a", "mvem"}
        Torque production (:mod:`fpem.engine.model`): ``"b"`` piston forces from the
        cylinder-pressure model (the FPEM), ``"a"`` cycle-mean torques on the mechanism,
        ``"mvem"`` the mean-value model.
    misfire : MisfirePattern, optional
        Misfiring cylinders (by cycle, as a function of the crank angle); default none.
    air_fuel_ratio : float, optional
        A/F of the burnt charge; default the ``[combustion]`` section's.
    spark_step_deg : float
        Spark lattice of the cycle-work interpolation (realizations a and MVEM), deg.
    name : str
        System name (for ``control.interconnect``).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs :data:`INPUT_NAMES`, states ``fpem.engine.STATE_NAMES``
        (``manifold_pressure, crank_angle, speed, fuel_film``), outputs
        :data:`OUTPUT_NAMES`.  The engine parameters are its attribute ``engine_params``.

    Raises
    ------
    ValueError
        Unknown realization; during a simulation, an input out of range (throttle outside
        the intake's range, spark outside IVC..EVO), naming the input.
    """
    import control

    if realization not in REALIZATIONS:
        raise ValueError(f"realization: {realization!r} is not one of {', '.join(REALIZATIONS)}")
    params = engine_params(engine, realization, spark_step_deg)
    pattern = MisfirePattern() if misfire is None else misfire
    pattern.check(params.engine)

    def update(t, x, u, _params=None):
        inputs = EngineInputs(throttle=float(u[0]), spark_advance_deg=float(u[1]),
                              load_torque=float(u[2]), air_fuel_ratio=air_fuel_ratio,
                              misfire=pattern)
        return rhs(t, x, inputs, params)

    def output(t, x, u, _params=None):
        return np.array([x[2], x[0], x[1]])

    sys = control.nlsys(update, output, inputs=list(INPUT_NAMES),
                        outputs=list(OUTPUT_NAMES), states=list(STATE_NAMES), name=name)
    sys.engine_params = params
    return sys


@dataclasses.dataclass(frozen=True)
class OperatingPoint:
    """A mean-value operating point of the engine.

    Attributes
    ----------
    state : ndarray, shape (4,)
        ``[P_man (Pa), theta (rad), omega (rad/s), m_ff (kg)]``, theta = 0.
    inputs : ndarray, shape (3,)
        ``[throttle_deg, spark_advance_deg, load_torque]``.
    spark_source : str
        Where the spark came from: the engine's ``[spark]`` map at this point, its constant
        ``combustion.spark_advance_deg``, or the caller.
    """

    state: np.ndarray
    inputs: np.ndarray
    spark_source: str = "given"

    @property
    def speed(self) -> float:
        return float(self.state[2])

    @property
    def throttle_deg(self) -> float:
        return float(self.inputs[0])


def engine_spark(params: EngineParams, speed: float, manifold_pressure: float
                 ) -> tuple[float, str]:
    """The engine's own spark advance at ``(speed, manifold_pressure)``, deg, and where it
    came from: the ``[spark]`` map evaluated there when the file has one, else the
    constant ``combustion.spark_advance_deg`` (one value for all cylinders).

    Raises
    ------
    ValueError
        The engine's spark differs between cylinders (the control interfaces take one
        spark for all of them: give ``spark_advance_deg``).
    """
    sched = params.spark_schedule(EngineInputs(throttle=0.0))
    adv = np.asarray(sched.advance_deg(0.0, float(speed), float(manifold_pressure)), float)
    if np.ptp(adv) != 0.0:
        raise ValueError(f"spark_advance_deg: the engine's spark differs between cylinders "
                         f"({sched.description}); the linear models take one value for all "
                         f"of them: give spark_advance_deg")
    value = float(adv[0])
    where = (f"{sched.description} at {speed:.4g} rad/s and {manifold_pressure / 1e3:.4g} kPa"
             if not sched.is_constant else sched.description)
    return value, f"{value:.4g} deg: {where}"


def operating_point(engine, speed: float, load: float = 0.0,
                    spark_advance_deg: float | None = None) -> OperatingPoint:
    """The mean-value (MVEM) equilibrium at ``speed`` (rad/s) under a load torque ``load``
    (N m): the throttle of :func:`fpem.engine.throttle_for_speed` and the state of
    :func:`fpem.engine.steady_state`.

    ``spark_advance_deg`` None (the default) takes the engine's own spark, as ``fpem
    steady`` and the scenarios do: its ``[spark]`` map at the equilibrium's speed and
    manifold pressure (:func:`engine_spark`), else ``combustion.spark_advance_deg``.  The
    point is then the equilibrium at that spark held constant, which is the map's own
    equilibrium (``OperatingPoint.spark_source`` says which spark was used).

    Raises
    ------
    ValueError
        No throttle in the intake's range gives that speed at that load.
    """
    params = engine_params(engine, "b")
    source = "given"
    if spark_advance_deg is None:
        mapped = EngineInputs(throttle=0.0, load_torque=float(load))
        thr = throttle_for_speed(params, mapped, float(speed))
        ss = steady_state(params, dataclasses.replace(mapped, throttle=thr), thr)
        spark, source = engine_spark(params, ss.speed, ss.manifold_pressure)
    else:
        spark = float(spark_advance_deg)
    base = EngineInputs(throttle=0.0, spark_advance_deg=spark, load_torque=float(load))
    thr = throttle_for_speed(params, base, float(speed))
    ss = steady_state(params, dataclasses.replace(base, throttle=thr), thr)
    return OperatingPoint(state=ss.state(0.0), inputs=np.array([thr, spark, float(load)]),
                          spark_source=source)
