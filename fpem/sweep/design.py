"""Designs of a sweep: parameter ranges over dotted engine keys, grids and random samples.

A parameter is a dotted key of the engine definition, ``section.key`` (``rod.length``,
``crankshaft.inertia``, ``combustion.compression_ratio``, ...), given on the command line as
``KEY=START:STOP:N``.  A grid design is the Cartesian product of ``N`` evenly spaced values
per parameter (``numpy.linspace(START, STOP, N)``; first parameter slowest); a random
design draws ``--random M`` points uniformly in the box ``[START, STOP]`` of every
parameter from ``numpy.random.default_rng(seed)`` (``N`` may then be left out).

``rod.*`` and ``piston.*`` change the defaults and every cylinder's value alike.  Values the
definition derives from others (a rod's ``com_from_big_end`` and ``inertia`` default to
``length / 2`` and ``mass length^2 / 12``) keep the base engine's numbers unless swept too.
"""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from fpem.definition import Engine, EngineDefinitionError, engine_from_dict
from fpem.errors import UsageError

__all__ = ["ParamRange", "Design", "parse_param", "apply_variant", "check_keys", "design_size"]


@dataclass(frozen=True)
class ParamRange:
    """One swept parameter: dotted key, bounds and (grid) number of values."""

    key: str
    start: float
    stop: float
    count: int | None = None

    def values(self) -> np.ndarray:
        """The grid values, ``linspace(start, stop, count)``."""
        return np.linspace(self.start, self.stop, self.count)


def parse_param(text: str, need_count: bool = True) -> ParamRange:
    """``KEY=START:STOP:N`` (``KEY=START:STOP`` when ``need_count`` is False) -> ParamRange.

    Raises UsageError with the offending text.
    """
    key, sep, spec = text.partition("=")
    key = key.strip()
    parts = spec.split(":")
    if not sep or len(parts) not in ((3,) if need_count else (2, 3)):
        form = "KEY=START:STOP:N" if need_count else "KEY=START:STOP[:N]"
        raise UsageError(f"--param {text!r}: expected {form}")
    if key.count(".") != 1 or not all(key.split(".")):
        raise UsageError(f"--param {text!r}: KEY must be a dotted engine key 'section.key'")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise UsageError(f"--param {text!r}: START and STOP must be numbers") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise UsageError(f"--param {text!r}: START and STOP must be finite")
    count = None
    if len(parts) == 3:
        try:
            count = int(parts[2])
        except ValueError:
            raise UsageError(f"--param {text!r}: N must be a whole number") from None
        if count < 1:
            raise UsageError(f"--param {text!r}: N must be at least 1")
    return ParamRange(key, start, stop, count)


@dataclass(frozen=True)
class Design:
    """The variants of a sweep: ``points[i]`` maps each key to variant ``i``'s value."""

    params: tuple[ParamRange, ...]
    points: tuple[dict[str, float], ...]
    kind: str                     # "grid" or "random"
    seed: int | None = None

    @classmethod
    def grid(cls, params) -> "Design":
        params = tuple(params)
        _no_duplicates(params)
        axes = [p.values().tolist() for p in params]
        points = tuple(dict(zip((p.key for p in params), combo))
                       for combo in itertools.product(*axes))
        return cls(params, points, "grid")

    @classmethod
    def random(cls, params, count: int, seed: int = 0) -> "Design":
        params = tuple(params)
        _no_duplicates(params)
        if count < 1:
            raise UsageError(f"--random {count}: must be at least 1")
        rng = np.random.default_rng(seed)
        cols = [rng.uniform(p.start, p.stop, count) if p.stop != p.start
                else np.full(count, p.start) for p in params]
        points = tuple({p.key: float(c[i]) for p, c in zip(params, cols)}
                       for i in range(count))
        return cls(params, points, "random", seed)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.params)

    def __len__(self) -> int:
        return len(self.points)


def design_size(params, random_count: int | None = None) -> int:
    """Number of variants of the design, without making it: ``random_count`` for a random
    design, else the product of the ranges' counts (an exact Python integer)."""
    if random_count is not None:
        return int(random_count)
    return math.prod(int(p.count) for p in params)


def _no_duplicates(params) -> None:
    keys = [p.key for p in params]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise UsageError(f"--param: {', '.join(dup)} given more than once")


def apply_variant(base: Mapping[str, Any], values: Mapping[str, float],
                  source: str = "<sweep variant>") -> Engine:
    """The engine of ``base`` (the definition's dict form, :meth:`Engine.to_dict`) with the
    dotted keys of ``values`` set; validated (EngineDefinitionError naming the key)."""
    data = copy.deepcopy(dict(base))
    for dotted, value in values.items():
        section, key = dotted.split(".")
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise EngineDefinitionError(source, dotted, f"{section!r} is not a table")
        table[key] = value
        if section in ("rod", "piston"):
            for cyl in data.get("cylinder", []):
                cyl.setdefault(section, {})[key] = value
    return engine_from_dict(data, source=source)


def check_keys(engine: Engine, design: Design) -> None:
    """Every key names a number of the definition: UsageError otherwise (before any run).

    Each key is set to the base engine's own value (or the range's start when the base
    has none) and the definition validated.
    """
    base = engine.to_dict()
    for p in design.params:
        section, key = p.key.split(".")
        table = base.get(section)
        current = table.get(key) if isinstance(table, dict) else None
        if current is not None and (isinstance(current, bool)
                                    or not isinstance(current, (int, float))):
            raise UsageError(f"--param {p.key}: not a number in {engine.source} "
                             f"({current!r})")
        probe = current if current is not None else p.start
        try:
            apply_variant(base, {p.key: probe}, source=str(engine.source))
        except EngineDefinitionError as exc:
            raise UsageError(f"--param {p.key}: {exc}") from None
