"""Inputs of the engine model: throttle profile, misfire pattern, spark, A/F and load.

The inputs (throttle, spark advance, load torque, misfire pattern) are shared by the three
realizations of :mod:`fpem.engine.params`.  Spark advance is constant per run (scalar or one
value per cylinder).

A misfire (thesis section 4.4.2) is a cycle without burn of one cylinder: intake, polytropic
compression, polytropic expansion, exhaust.  The cycle of cylinder ``b`` with index ``k``
spans its cycle angle ``[-2 pi, 2 pi)`` around its firing TDC at ``theta = phi_b + 4 pi k``
(``phi_b`` from :func:`fpem.mechanism.phasing.firing_angles`), so the firing state is a
function of the crank angle alone.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from fpem.definition import Engine
from fpem.engine.air import airpath
from fpem.mechanism.phasing import FOUR_PI, firing_angles

__all__ = [
    "checked_breakpoints",
    "EngineStallError",
    "ManifoldPressureError",
    "ThrottleProfile",
    "LoadProfile",
    "MisfirePattern",
    "EngineInputs",
    "cycle_index",
    "cycle_coordinate",
]

_TWO_PI = 2.0 * math.pi


class EngineStallError(RuntimeError):
    """The crank speed fell to (nearly) zero: the engine stalled.

    Attributes
    ----------
    time : float
        Time of the first node below the speed limit, s.
    min_speed : float
        The speed limit, rad/s (nan: not given).
    """

    def __init__(self, message: str, time: float = math.nan, min_speed: float = math.nan):
        super().__init__(message)
        self.time = float(time)
        self.min_speed = float(min_speed)


class ManifoldPressureError(RuntimeError):
    """The sweeps of a segment drove the manifold pressure to zero or below.

    The integrator retries the segment like a stall (from a constant-speed guess, then in
    halves down to one cycle) before it raises this.

    Attributes
    ----------
    pressure : float
        The first non-positive value, Pa.
    time : float
        The sweep's time at that node, s.
    """

    def __init__(self, message: str, pressure: float = math.nan, time: float = math.nan):
        super().__init__(message)
        self.pressure = float(pressure)
        self.time = float(time)


def checked_breakpoints(name: str, times, values, values_name: str):
    """The breakpoints of a piecewise-linear input profile, checked.

    Parameters
    ----------
    name : str
        The input, first in every message (``"throttle"``, ``"spark_advance_deg profile"``).
    times, values : array_like
        Breakpoint times, s, and the values there.
    values_name : str
        What the values are called in the messages (``"angles_deg"``).

    Returns
    -------
    times, values : tuple of float

    Raises
    ------
    ValueError
        ``times`` and ``values`` not 1-D of one non-zero length, not finite, or ``times``
        decreasing somewhere.
    """
    t = np.asarray(times, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.ndim != 1 or t.shape != v.shape or t.size == 0:
        raise ValueError(f"{name}: times and {values_name} must be 1-D of the same, non-zero "
                         f"length, got {t.shape} and {v.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise ValueError(f"{name}: times and {values_name} must be finite")
    if np.any(np.diff(t) < 0):
        raise ValueError(f"{name}: times must not decrease")
    return tuple(float(x) for x in t), tuple(float(x) for x in v)


@dataclass(frozen=True)
class ThrottleProfile:
    """Throttle angle as a piecewise-linear function of time, deg.

    Parameters
    ----------
    times : sequence of float
        Breakpoints, s, non-decreasing; before the first and after the last the angle is
        held.
    angles_deg : sequence of float
        Throttle angle at each breakpoint, deg.

    Steps are given as two breakpoints a short ramp apart (a throttle actuator has a finite
    slew rate); :meth:`square_wave`, :meth:`staircase` and :meth:`steps` build such
    profiles.
    """

    times: tuple[float, ...]
    angles_deg: tuple[float, ...]

    def __post_init__(self):
        times, angles = checked_breakpoints("throttle", self.times, self.angles_deg,
                                            "angles_deg")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "angles_deg", angles)

    def __call__(self, t):
        """Throttle angle at time(s) ``t``, deg (array of the shape of ``t``)."""
        return np.interp(t, self.times, self.angles_deg)

    @property
    def range_deg(self) -> tuple[float, float]:
        """Smallest and largest angle of the profile, deg."""
        return min(self.angles_deg), max(self.angles_deg)

    def check_range(self, intake: airpath.IntakeParameters) -> None:
        """Raise ValueError naming ``throttle`` when an angle leaves the intake's range."""
        lo, hi = self.range_deg
        if lo < intake.throttle_min_deg or hi > intake.throttle_max_deg:
            raise ValueError(f"throttle: angles {lo:g}..{hi:g} deg leave the throttle range "
                             f"[{intake.throttle_min_deg:g}, {intake.throttle_max_deg:g}] deg "
                             f"of {intake.source}: intake")

    @classmethod
    def constant(cls, angle_deg: float) -> "ThrottleProfile":
        """A fixed throttle angle, deg."""
        return cls((0.0,), (float(angle_deg),))

    @classmethod
    def steps(cls, times: Sequence[float], angles_deg: Sequence[float],
              ramp: float = 0.05) -> "ThrottleProfile":
        """Angle ``angles_deg[0]`` from t = 0, then a ramp of ``ramp`` seconds to
        ``angles_deg[k]`` starting at ``times[k-1]`` (``len(times) == len(angles_deg) - 1``)."""
        if len(times) != len(angles_deg) - 1:
            raise ValueError("throttle steps: need one switching time fewer than angles")
        if ramp <= 0:
            raise ValueError(f"throttle steps: ramp must be positive, got {ramp}")
        ts, ang = [0.0], [float(angles_deg[0])]
        for t_k, a_k in zip(times, angles_deg[1:]):
            if t_k < ts[-1]:
                raise ValueError("throttle steps: switching times must increase and be at "
                                 "least one ramp apart")
            ts += [float(t_k), float(t_k) + ramp]
            ang += [ang[-1], float(a_k)]
        return cls(tuple(ts), tuple(ang))

    @classmethod
    def square_wave(cls, low_deg: float, high_deg: float, period: float, t_end: float,
                    ramp: float = 0.05, start_high: bool = False) -> "ThrottleProfile":
        """A square wave between two angles, half a ``period`` at each, up to ``t_end``."""
        if period <= 2 * ramp:
            raise ValueError(f"throttle square wave: period {period} s must exceed two ramps")
        n = int(math.ceil(t_end / (0.5 * period)))
        levels = [high_deg if (k % 2 == 0) == start_high else low_deg for k in range(n + 1)]
        return cls.steps([0.5 * period * k for k in range(1, n + 1)], levels, ramp)

    @classmethod
    def staircase(cls, levels_deg: Sequence[float], dwell: float,
                  ramp: float = 0.05) -> "ThrottleProfile":
        """Hold each level for ``dwell`` seconds, in the given order."""
        return cls.steps([dwell * k for k in range(1, len(levels_deg))], levels_deg, ramp)


@dataclass(frozen=True)
class LoadProfile:
    """Load torque as a piecewise-linear function of time, N m (> 0 brakes), held before the
    first and after the last breakpoint; a form of ``EngineInputs.load_torque`` that the
    compiled sweeps evaluate (:mod:`fpem.engine.march.segment_sweep`), e.g. a logged load.

    Parameters
    ----------
    times : sequence of float
        s, non-decreasing.
    torques : sequence of float
        N m at each breakpoint.
    """

    times: tuple[float, ...]
    torques: tuple[float, ...]

    def __post_init__(self):
        t, v = checked_breakpoints("load_torque", self.times, self.torques, "torques")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "torques", v)

    def __call__(self, t, omega):
        """Load at time(s) ``t`` (broadcast with ``omega``, which it does not use), N m."""
        return np.interp(t, self.times, self.torques) + 0.0 * np.asarray(omega)


@dataclass(frozen=True)
class MisfirePattern:
    """Which cylinder misfires in which of its cycles.

    Parameters
    ----------
    persistent : tuple of int
        Cylinders (1-based) that never burn.
    events : tuple of (int, int)
        ``(cylinder, cycle)`` pairs: that cylinder does not burn in that cycle.  Cycle ``k``
        of cylinder ``b`` spans its cycle angle [-360, 360) deg around its firing TDC at
        ``theta = phi_b + 4 pi k`` (module docstring).
    """

    persistent: tuple[int, ...] = ()
    events: tuple[tuple[int, int], ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "persistent", tuple(int(c) for c in self.persistent))
        object.__setattr__(self, "events", tuple((int(c), int(k)) for c, k in self.events))

    @classmethod
    def none(cls) -> "MisfirePattern":
        """Every cylinder fires in every cycle."""
        return cls()

    @classmethod
    def persistent_in(cls, cylinder: int) -> "MisfirePattern":
        """One cylinder misfires in every cycle."""
        return cls(persistent=(cylinder,))

    @classmethod
    def single(cls, cylinder: int, cycle: int) -> "MisfirePattern":
        """A single intermittent misfire of ``cylinder`` in ``cycle``."""
        return cls(events=((cylinder, cycle),))

    @classmethod
    def consecutive(cls, cylinder: int, first_cycle: int, count: int = 2) -> "MisfirePattern":
        """``count`` consecutive misfires of ``cylinder`` from ``first_cycle`` on."""
        return cls(events=tuple((cylinder, first_cycle + i) for i in range(count)))

    @property
    def is_healthy(self) -> bool:
        return not self.persistent and not self.events

    def check(self, engine: Engine) -> None:
        """Raise ValueError naming ``misfire`` for a cylinder the engine does not have."""
        n = engine.n_cylinders
        for c in list(self.persistent) + [c for c, _ in self.events]:
            if not 1 <= c <= n:
                raise ValueError(f"misfire: cylinder {c} does not exist (the engine has "
                                 f"cylinders 1..{n})")

    def fired(self, engine: Engine, theta) -> np.ndarray:
        """Burn state of each cylinder at crank angle(s) ``theta``, bool, shape (..., N)."""
        k = cycle_index(engine, theta)
        out = np.ones(k.shape, dtype=bool)
        for c in self.persistent:
            out[..., c - 1] = False
        for c, cyc in self.events:
            out[..., c - 1] &= k[..., c - 1] != cyc
        return out


def cycle_index(engine: Engine, theta) -> np.ndarray:
    """Index ``k`` of each cylinder's current cycle at crank angle ``theta``, int, (..., N).

    Cycle ``k`` of cylinder ``b`` is ``phi_b + 4 pi k - 2 pi <= theta < phi_b + 4 pi k + 2 pi``.
    """
    theta = np.asarray(theta, dtype=float)[..., None]
    return np.floor(cycle_coordinate(theta, firing_angles(engine))).astype(int)


def cycle_coordinate(theta, phi):
    """``(theta - phi + 2 pi) / (4 pi)``, nudged by 1e-12 so that a cycle's first angle
    counts to it: its floor is the cycle index (also for plain floats)."""
    return (theta - phi + _TWO_PI) / FOUR_PI + 1e-12


def _is_number(value) -> bool:
    """A real number (a numpy scalar or 0-d array too), not a bool or a string."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, np.ndarray):
        return value.ndim == 0 and np.issubdtype(value.dtype, np.number)
    return isinstance(value, numbers.Real)


def _called(name: str, fn, args: tuple, what: str, remedy: str):
    """``fn(*args)``, or a ValueError naming the input ``name``, what it was called with,
    the error and the ``remedy``."""
    try:
        return fn(*args)
    except Exception as exc:
        raise ValueError(f"{name}: called with {what} at t = 0, the function raised "
                         f"{type(exc).__name__}: {exc}. {remedy}") from exc


@dataclass(frozen=True)
class EngineInputs:
    """Inputs of the engine model.

    Attributes
    ----------
    throttle : ThrottleProfile or callable or float
        Throttle angle, deg, as a function of time, or a constant.  A callable (here and
        below) is called with arrays (the start, the range checks, the numpy sweeps) and,
        on the step march, with single floats (:mod:`fpem.engine.march.kernels.
        input_calls`): write it with numpy operations.
    spark_advance_deg : float, sequence of float, SparkProfile, SparkMap or callable, optional
        deg before firing TDC: a constant (one value or one per cylinder), a profile in
        time, a map over speed and manifold pressure, or ``f(t, omega, P_man)``
        (:mod:`fpem.engine.commands.spark`); default the engine's ``[spark]`` map, else
        ``combustion.spark_advance_deg``.  Each cycle takes the value at its IVC.  Every
        value must be finite and put the spark inside the closed part of the cycle (IVC to
        EVO): a constant's when the run starts, a callable's where it is called
        (ValueError naming the value and ``t, omega, P_man``).
    air_fuel_ratio : float, optional
        A/F of the burnt charge; default the ``[combustion]`` section's.
    load_torque : callable or float, optional
        ``tau_L(t, omega)`` in N m (> 0 brakes; vectorized), or a constant; default the
        engine's ``[load]`` section.
    misfire : MisfirePattern
    """

    throttle: Any
    spark_advance_deg: Any = None
    air_fuel_ratio: float | None = None
    load_torque: Any = None
    misfire: MisfirePattern = field(default_factory=MisfirePattern)

    def __post_init__(self):
        """TypeError naming the input given as something it cannot be (``throttle="15"``
        failed inside the run with numpy's "could not convert string to float")."""
        if not (callable(self.throttle) or _is_number(self.throttle)):
            raise TypeError(f"throttle: a number (deg), a ThrottleProfile or a function of "
                            f"time, got {self.throttle!r}")
        lt = self.load_torque
        if lt is not None and not (callable(lt) or _is_number(lt)):
            raise TypeError(f"load_torque: a number (N m), a LoadProfile or a function "
                            f"tau_L(t, omega), got {lt!r}")
        afr = self.air_fuel_ratio
        if afr is not None and not (_is_number(afr) and float(afr) > 0):
            raise ValueError(f"air_fuel_ratio: a positive number, got {afr!r}")
        if not isinstance(self.misfire, MisfirePattern):
            raise TypeError(f"misfire: a MisfirePattern (MisfirePattern.single, ...), got "
                            f"{self.misfire!r}")

    def check_callables(self) -> None:
        """Call each input given as a Python function with arrays at ``t = 0`` (the start
        and the checks call it with arrays, the step march with single values); ValueError
        naming the input when it cannot take them (a function written for one value, ``10.0
        if t < 1.0 else 20.0``, fails on an array; ``np.where(t < 1.0, 10.0, 20.0)`` takes
        both) or returns a shape that does not broadcast to them; then with single values,
        for which it must return a single value (not ``[value]``)."""
        t = np.zeros(2)
        w, p = np.full(2, 100.0), np.full(2, 5e4)
        spark = self.spark_advance_deg
        for name, fn, args in (
                ("throttle", self.throttle, (t,)),
                ("load_torque", self.load_torque, (t, w)),
                ("spark_advance_deg", None if hasattr(spark, "range_deg") else spark,
                 (t, w, p))):
            if not callable(fn) or isinstance(fn, (ThrottleProfile, LoadProfile)):
                continue
            shown = ", ".join(("t", "omega", "P_man")[:len(args)])
            out = _called(name, lambda *a: np.asarray(fn(*a), dtype=float), args,
                          f"arrays ({shown})", (
                "Inputs given as functions are called with arrays (the start, the checks) "
                "and with single values (the step march): a function written for one value "
                "('10.0 if t < 1.0 else 20.0') fails on arrays; write it with numpy "
                "operations (np.where(t < 1.0, 10.0, 20.0))"))
            if out.ndim and out.shape != t.shape and out.size != 1:
                raise ValueError(f"{name}: the function returned shape {out.shape} for "
                                 f"arrays ({shown}) of shape {t.shape}: it must return one "
                                 f"value per time (a scalar or the arguments' shape)")
            single = _called(name, lambda *a: np.shape(fn(*a)),
                             tuple(float(a[0]) for a in args), f"single values ({shown})", (
                "The step march calls inputs given as functions with single values "
                "(floats), the start and the checks with arrays: write it for both "
                "(np.where, np.interp)"))
            if single != ():
                raise ValueError(f"{name}: the function returned shape {single} for single "
                                 f"values ({shown}) at t = 0: it must return a single value "
                                 f"for them (the step march calls it with single values), "
                                 f"e.g. np.where(...) or a float, not a list or [value]")

    def throttle_deg(self, t):
        """Throttle angle at time(s) ``t``, deg."""
        thr = self.throttle
        if callable(thr):            # (a callable of one value may return a scalar)
            return np.broadcast_to(np.asarray(thr(t), dtype=float), np.shape(t))
        return np.full(np.shape(t), float(thr))
