"""Spark advance as an input of the engine model: a constant, a time profile or a map.

The thesis logs spark advance over OBD (Appendix A) as an input like the throttle.  The
engine model takes it per cylinder and cycle: the advance of a cycle is evaluated when
that cylinder's inlet valve closes (time ``t``, crank speed ``omega`` and manifold pressure
``P_man`` at IVC) and held for the cycle, as an engine controller schedules it from the
last measured speed and load.

Three forms (all in degrees before the cylinder's firing TDC):

* a constant, one value or one per cylinder (:class:`SparkSchedule.constant`);
* a profile, piecewise linear in time (:class:`SparkProfile`, like the throttle);
* a map over speed and load, bilinear between its points and held beyond them
  (:class:`SparkMap`), from the engine file's ``[spark]`` section or built in code.  Load is
  the manifold pressure (the speed-density load signal of a port-injected engine).

``[spark]`` keys: ``speed_points`` (rad/s, increasing), ``load_points`` (Pa of manifold
pressure, increasing) and ``advance_deg``: ``len(speed_points) * len(load_points)``
advances, row by row (one row per speed, one entry per load point).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from fpem.definition import Engine, EngineDefinitionError, Key, register_section
from fpem.engine.commands.inputs import checked_breakpoints
from fpem.mechanism.tables import per_engine

__all__ = ["SPARK_KEYS", "SparkProfile", "SparkMap", "SparkSchedule"]


#: Keys of the ``[spark]`` section (module docstring).
SPARK_KEYS: dict[str, Key] = {
    "speed_points": Key("float_list", required=True, nonnegative=True, bounds=(0.0, 1e4),
                        doc="rad/s, strictly increasing speeds of the spark map"),
    "load_points": Key("float_list", required=True, positive=True, bounds=(1.0, 1e7),
                       doc="Pa, strictly increasing manifold pressures of the spark map"),
    "advance_deg": Key("float_list", required=True, bounds=(-360.0, 360.0),
                       doc="deg before firing TDC, one row of len(load_points) values per "
                           "speed point, rows in the order of speed_points"),
}


def _validate_spark(source: str, v) -> None:
    def fail(key, problem):
        raise EngineDefinitionError(source, f"spark.{key}", problem)
    speeds, loads, adv = v["speed_points"], v["load_points"], v["advance_deg"]
    for key, pts in (("speed_points", speeds), ("load_points", loads)):
        if len(pts) < 2:
            fail(key, f"needs at least 2 points, got {len(pts)}")
        if np.any(np.diff(pts) <= 0.0):
            fail(key, f"must increase strictly, got {list(pts)}")
    if len(adv) != len(speeds) * len(loads):
        fail("advance_deg", f"needs len(speed_points) x len(load_points) = {len(speeds)} x "
                            f"{len(loads)} = {len(speeds) * len(loads)} values (one row per "
                            f"speed), got {len(adv)}")


register_section("spark", SPARK_KEYS, _validate_spark)


@dataclass(frozen=True)
class SparkProfile:
    """Spark advance as a piecewise-linear function of time, deg before firing TDC.

    Parameters
    ----------
    times : sequence of float
        Breakpoints, s, non-decreasing; the advance is held before the first and after the
        last.
    advance_deg : sequence of float
        Advance at each breakpoint, deg.
    """

    times: tuple[float, ...]
    advance_deg: tuple[float, ...]

    def __post_init__(self):
        times, advance = checked_breakpoints("spark_advance_deg profile", self.times,
                                             self.advance_deg, "advance_deg")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "advance_deg", advance)

    def __call__(self, t, omega=None, manifold_pressure=None):
        """Advance at time(s) ``t``, deg (speed and load are not used)."""
        return np.interp(t, self.times, self.advance_deg)

    @property
    def range_deg(self) -> tuple[float, float]:
        return min(self.advance_deg), max(self.advance_deg)


@dataclass(frozen=True)
class SparkMap:
    """Spark advance over speed and manifold pressure, bilinear, held beyond the points.

    Parameters
    ----------
    speed_points : sequence of float, shape (S,)
        rad/s, strictly increasing.
    load_points : sequence of float, shape (L,)
        Manifold pressure, Pa, strictly increasing.
    advance_deg : array_like, shape (S, L)
        deg before firing TDC.
    """

    speed_points: tuple[float, ...]
    load_points: tuple[float, ...]
    advance_deg: tuple[tuple[float, ...], ...]

    def __post_init__(self):
        s = np.asarray(self.speed_points, dtype=float)
        ld = np.asarray(self.load_points, dtype=float)
        a = np.asarray(self.advance_deg, dtype=float)
        if s.ndim != 1 or ld.ndim != 1 or s.size < 2 or ld.size < 2:
            raise ValueError("spark map: speed_points and load_points need >= 2 values each")
        if np.any(np.diff(s) <= 0) or np.any(np.diff(ld) <= 0):
            raise ValueError("spark map: speed_points and load_points must increase strictly")
        if a.shape != (s.size, ld.size) or not np.all(np.isfinite(a)):
            raise ValueError(f"spark map: advance_deg must be finite of shape ({s.size}, "
                             f"{ld.size}), got {a.shape}")
        object.__setattr__(self, "speed_points", tuple(s.tolist()))
        object.__setattr__(self, "load_points", tuple(ld.tolist()))
        object.__setattr__(self, "advance_deg", tuple(tuple(r) for r in a.tolist()))
        object.__setattr__(self, "_arrays", (s, ld, a))

    @classmethod
    def from_engine(cls, engine: Engine) -> "SparkMap | None":
        """The engine's ``[spark]`` map, or None when the file has no such section (one
        object per engine, kept on it: the map is immutable, and a run reads it three
        times)."""
        return _engine_spark_map(engine)

    def __call__(self, t, omega, manifold_pressure):
        """Advance at speed ``omega`` (rad/s) and ``manifold_pressure`` (Pa), deg; arrays
        broadcast (``t`` is not used)."""
        s, ld, a = self._arrays
        w = np.clip(np.asarray(omega, dtype=float), s[0], s[-1])
        p = np.clip(np.asarray(manifold_pressure, dtype=float), ld[0], ld[-1])
        w, p = np.broadcast_arrays(w, p)
        i = np.clip(np.searchsorted(s, w, side="right") - 1, 0, s.size - 2)
        j = np.clip(np.searchsorted(ld, p, side="right") - 1, 0, ld.size - 2)
        u = (w - s[i]) / (s[i + 1] - s[i])
        v = (p - ld[j]) / (ld[j + 1] - ld[j])
        return ((1 - u) * (1 - v) * a[i, j] + u * (1 - v) * a[i + 1, j]
                + (1 - u) * v * a[i, j + 1] + u * v * a[i + 1, j + 1])

    @property
    def range_deg(self) -> tuple[float, float]:
        a = self._arrays[2]
        return float(a.min()), float(a.max())


@per_engine
def _engine_spark_map(engine: Engine) -> "SparkMap | None":
    """:meth:`SparkMap.from_engine`, read once per engine (kept on it)."""
    v = engine.section("spark")
    if not v:
        return None
    s, ld = list(v["speed_points"]), list(v["load_points"])
    a = np.asarray(v["advance_deg"], dtype=float).reshape(len(s), len(ld))
    return SparkMap(tuple(s), tuple(ld), a)


class SparkSchedule:
    """The spark advance of a run, deg before firing TDC, per cylinder and cycle.

    Build with :meth:`from_input` from what :class:`fpem.engine.model.EngineInputs` holds:

    * ``None``: the engine's ``[spark]`` map when the file has one, else the constant
      ``combustion.spark_advance_deg``;
    * a number, or one number per cylinder: constant;
    * a :class:`SparkProfile` or :class:`SparkMap`;
    * a callable ``f(t, omega, manifold_pressure) -> deg`` (vectorized).

    Attributes
    ----------
    constant : ndarray, shape (N,) or None
        The advance per cylinder when it does not vary (the fast path of the integrator).
    """

    #: for a callable: ``check(values, t, omega, manifold_pressure)``, a ValueError for
    #: values the engine cannot burn (set by :meth:`fpem.engine.params.EngineParams.
    #: spark_schedule`: finite, inside the closed part of the cycle), or None
    check = None

    def __init__(self, function, constant, n_cylinders: int, description: str):
        self._function = function
        self.constant = constant
        self.n_cylinders = n_cylinders
        self.description = description

    def _call(self, t, omega, manifold_pressure, shape) -> np.ndarray:
        """The function's advances at the events, shape ``shape``, checked (:attr:`check`)."""
        val = np.broadcast_to(np.asarray(self._function(t, omega, manifold_pressure),
                                         dtype=float), shape)
        if self.check is not None:
            self.check(val, t, omega, manifold_pressure)
        return val

    @classmethod
    def from_input(cls, value: Any, engine: Engine, default_deg: float) -> "SparkSchedule":
        """Interpret an ``EngineInputs.spark_advance_deg`` (class docstring).

        Raises
        ------
        ValueError
            Naming ``spark_advance_deg`` for a wrong number of per-cylinder values or a
            value of another type.
        """
        n = engine.n_cylinders
        if value is None:
            smap = SparkMap.from_engine(engine)
            if smap is None:
                return cls(None, np.full(n, float(default_deg)), n,
                           f"constant {default_deg:g} deg (combustion.spark_advance_deg)")
            return cls(smap, None, n, f"map of {engine.source}: spark")
        if isinstance(value, (SparkProfile, SparkMap)):
            return cls(value, None, n, type(value).__name__)
        if callable(value):
            return cls(value, None, n, "callable")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"spark_advance_deg: a number, one per cylinder, a SparkProfile, "
                             f"a SparkMap or a callable, got {value!r}") from None
        if arr.ndim > 1 or (arr.ndim == 1 and arr.size != n):
            raise ValueError(f"spark_advance_deg: one value or one per cylinder ({n}), got "
                             f"shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"spark_advance_deg: must be finite, got {value!r}")
        return cls(None, np.broadcast_to(arr, (n,)).astype(float), n,
                   f"constant {np.array2string(arr, precision=3)} deg")

    @property
    def is_constant(self) -> bool:
        return self.constant is not None

    @property
    def function(self):
        """What gives the advance when it is not constant: a :class:`SparkMap`, a
        :class:`SparkProfile`, a callable, or None (constant)."""
        return self._function

    @property
    def range_deg(self) -> tuple[float, float] | None:
        """The least and the largest advance the schedule can give, deg; None for a
        callable (its values are not known before it is called)."""
        if self.constant is not None:
            return float(np.min(self.constant)), float(np.max(self.constant))
        return getattr(self._function, "range_deg", None)

    def advance_deg(self, t, omega, manifold_pressure) -> np.ndarray:
        """Advance for events at ``(t, omega, P_man)``, deg, shape ``np.shape(t) + (N,)``."""
        shape = np.broadcast_shapes(np.shape(t), np.shape(omega), np.shape(manifold_pressure))
        if self.constant is not None:
            return np.broadcast_to(self.constant, shape + (self.n_cylinders,))
        val = self._call(t, omega, manifold_pressure, shape)
        return np.repeat(val[..., None], self.n_cylinders, axis=-1)

    def events(self, t, omega, manifold_pressure, cylinder) -> np.ndarray:
        """Advance of single events, deg, shape of ``t``: ``cylinder`` (0-based, int array)
        picks the column."""
        t = np.asarray(t, dtype=float)
        if self.constant is not None:
            return self.constant[np.asarray(cylinder, dtype=int)] + 0.0 * t
        return self._call(t, omega, manifold_pressure, t.shape).astype(float)
