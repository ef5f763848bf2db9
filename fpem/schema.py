"""The engine-file schema: its keys with their types and physical ranges, the error every
bad file raises, the registry through which engine sections add their keys, and the
checker that reads a mapping against the schema.

:mod:`fpem.definition` builds :class:`fpem.definition.Engine` from what this module has
checked and re-exports the public names (``EngineDefinitionError``, ``Key``, ...).
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from collections.abc import Mapping
from typing import Any, Callable

__all__ = ["SCHEMA_VERSION", "SCHEMA", "EngineDefinitionError", "Key", "float_key",
           "MAGNITUDE_LIMIT", "register_section", "register_engine_check", "key_unit"]

SCHEMA_VERSION = 1
_NAME_RE = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*$")


class EngineDefinitionError(ValueError):
    """Invalid engine definition.  ``str(err)`` is ``"<file>: <key>: <problem>"``."""

    def __init__(self, source: str, key: str, problem: str):
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}" if key else f"{source}: {problem}")


# --------------------------------------------------------------------------- schema

@dataclass(frozen=True)
class Key:
    """One key of the format: its kind, whether it is required and its constraint."""

    kind: str                     # "float", "int", "str", "bool", "int_list", "float_list", "str_map"
    required: bool = False
    default: Any = None
    positive: bool = False        # strictly > 0
    nonnegative: bool = False     # >= 0
    doc: str = ""
    check: Callable[[Any], str | None] | None = None   # returns a problem or None
    bounds: tuple[float, float] | None = None   # physical range (inclusive); None: MAGNITUDE_LIMIT


def float_key(doc: str, default: Any = None, **kw) -> Key:
    """A number key of the format (``Key("float", ...)``), for sections to register."""
    return Key("float", default=default, doc=doc, **kw)


_f = float_key

#: Largest magnitude of any number key without its own :attr:`Key.bounds` (sections'
#: coefficients, pressures, ...), and the reciprocal the smallest value of such a key that
#: must be positive.  The largest value an engine file needs in SI units is a fuel heating
#: value, ~4.4e7 J/kg, the smallest positive one a fuel-film time constant or an air flow of
#: order 1e-3; 1e12 leaves five orders of magnitude either way and keeps every product and
#: quotient of two such numbers far from floating-point overflow.
MAGNITUDE_LIMIT = 1e12

# Physical ranges of the mechanism's values: from a model-aircraft engine (bore ~1 cm,
# parts of a few grams) to the largest marine two-stroke diesels (bore 0.96 m, stroke 2.5 m,
# piston and rod of several tonnes, crankshaft of ~300 t), each with an order of magnitude
# or more to spare.  Outside them the numbers are typing errors, and some (1e308) overflow.
_LENGTH = (1e-4, 10.0)            # m: crank radius, rod length, bore
_MASS = (1e-6, 1e6)               # kg
_INERTIA = (1e-15, 1e8)           # kg m^2
# a rod inertia may be as good as zero: the thesis's Appendices B and C leave it out, and the
# tests that reproduce them set 1e-30 (it only adds to the mass matrix, so it cannot overflow)
_ROD_INERTIA = (1e-30, 1e8)
_OFFSET = (-5.0, 5.0)             # m: pin offset, centre-of-mass distances may be 0
_ANGLE = (-360.0, 360.0)          # deg

_ROD_KEYS = {
    "length": _f("m, big-end to small-end centres (thesis l_2, l_i)", positive=True,
                 bounds=(1e-4, 50.0)),
    "mass": _f("kg (thesis m_2, m_i)", positive=True, bounds=_MASS),
    "com_from_big_end": _f("m, CoM distance from the big end; default length/2", nonnegative=True,
                           bounds=(0.0, 50.0)),
    "inertia": _f("kg m^2 about the CoM, about z; default mass*length^2/12 (thesis J_2, J_i)",
                  positive=True, bounds=_ROD_INERTIA),
}
_PISTON_KEYS = {
    "mass": _f("kg, piston with pin and rings (thesis m_3, m_si)", positive=True, bounds=_MASS),
    "bore": _f("m", positive=True, bounds=_LENGTH),
    "pin_offset": _f("m, piston axis offset along +y of the cylinder frame", default=0.0,
                     bounds=_OFFSET),
}

#: The format: section name -> key name -> :class:`Key`.  ``None`` marks the top level.
SCHEMA: dict[str | None, dict[str, Key]] = {
    None: {
        "schema": Key("int", required=True, doc="format version, 1"),
        "name": Key("str", required=True, doc="identifier: lower case, digits, '-'"),
        "title": Key("str", required=True, doc="human-readable title"),
        "firing_order": Key("int_list", doc="permutation of 1..N"),
    },
    "crankshaft": {
        "radius": _f("m, crank throw (thesis l_c, l_1)", required=True, positive=True,
                     bounds=_LENGTH),
        "inertia": _f("kg m^2 about the crank axis: crank, flywheel, all that turns with it",
                      required=True, positive=True, bounds=_INERTIA),
        "mass": _f("kg, optional (model files, lumped chapter-3 model)", positive=True,
                   bounds=_MASS),
        "com_radius": _f("m, CoM distance from the axis (chapter 3: radius/2)",
                         default=0.0, nonnegative=True, bounds=(0.0, 5.0)),
        "com_offset": Key("float_list", doc="m, [x, y]: CoM in the crank frame (the engine "
                          "frame at theta = 0); [com_radius, 0] is the same; not both",
                          bounds=_OFFSET, check=lambda v: None if len(v) == 2 else
                          f"must have 2 components [x, y], got {len(v)}"),
    },
    "world": {
        "gravity": Key("float_list", default=[0.0, 0.0, 0.0],
                       doc="m/s^2, [gx, gy, gz] in the engine frame; default none (the thesis)",
                       bounds=(-1000.0, 1000.0), check=lambda v: None if len(v) == 3 else
                       f"must have 3 components [gx, gy, gz], got {len(v)}"),
    },
    "rod": dict(_ROD_KEYS),
    "piston": dict(_PISTON_KEYS),
    "assumptions": {},   # free dotted keys -> reason strings, checked separately
}
_CYLINDER_KEYS = {
    "throw_deg": _f("deg, crank-pin angle relative to cylinder 1's", required=True,
                    bounds=_ANGLE),
    "bank_deg": _f("deg, direction of the cylinder axis in the x-y plane", default=0.0,
                   bounds=_ANGLE),
    "axial_position": _f("m along z (model files only)", default=None, bounds=(-100.0, 100.0)),
}
_CORE_SECTIONS = {"crankshaft", "rod", "piston", "cylinder", "assumptions", "world"}
_SECTION_VALIDATORS: dict[str, Callable[[str, Mapping[str, Any]], None]] = {}
_ENGINE_CHECKS: dict[str, Callable[["Engine"], None]] = {}
_CORE_ENGINE_CHECKS: list[Callable[["Engine"], None]] = []


def register_engine_check(check: Callable[["Engine"], None]) -> None:
    """Run ``check(engine)`` on every built :class:`Engine`; it may raise
    :class:`EngineDefinitionError` for a rule that needs the layer that registers it (the
    mechanism's phasing checks that a ``firing_order`` fits the cylinder layout)."""
    if check not in _CORE_ENGINE_CHECKS:
        _CORE_ENGINE_CHECKS.append(check)


def register_section(name: str, keys: Mapping[str, Key],
                     validator: Callable[[str, Mapping[str, Any]], None] | None = None,
                     engine_check: Callable[["Engine"], None] | None = None) -> None:
    """Add an optional top-level section (``[combustion]``, ...) to the format.

    ``validator(source, values)`` may raise :class:`EngineDefinitionError` for rules
    that involve several keys; single-key rules belong in the :class:`Key`.
    ``engine_check(engine)``, run on the built :class:`Engine` of a file that has the
    section, may raise it for rules that involve the rest of the engine (the firing order
    against the cylinder layout, for ``[combustion]``).
    """
    SCHEMA[name] = dict(keys)
    if validator is not None:
        _SECTION_VALIDATORS[name] = validator
    if engine_check is not None:
        _ENGINE_CHECKS[name] = engine_check




_INDEXED_PART = re.compile(r"([A-Za-z_0-9]+)\[(\d+)\]")


def _key_exists(mapping: Mapping[str, Any], dotted: str) -> bool:
    node: Any = mapping
    for part in dotted.split("."):
        m = _INDEXED_PART.fullmatch(part) if "[" in part else None
        if m:
            name, idx = m.group(1), int(m.group(2))
            if not isinstance(node, Mapping) or not isinstance(node.get(name), list):
                return False
            lst = node[name]
            if not 1 <= idx <= len(lst):
                return False
            node = lst[idx - 1]
        else:
            if not isinstance(node, Mapping) or part not in node:
                return False
            node = node[part]
    return True


class _Validator:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, problem: str):
        raise EngineDefinitionError(self.source, key, problem)

    def sub(self, mapping, name, parent="", optional=False):
        full = f"{parent}.{name}" if parent else name
        value = mapping.get(name, {} if optional else None)
        if value is None:
            self.fail(full, "missing required section")
        if not isinstance(value, Mapping):
            self.fail(full, f"must be a table, got {_type_name(value)}")
        return value

    def table(self, mapping: Mapping[str, Any], prefix: str, keys: Mapping[str, Key],
              extra_sections=frozenset(), fill_defaults: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {}
        allowed = set(keys) | set(extra_sections)
        for name in mapping:
            if name not in allowed:
                near = difflib.get_close_matches(name, sorted(allowed), n=1, cutoff=0.6)
                hint = f" (did you mean '{near[0]}'?)" if near else \
                    f" (valid keys: {', '.join(sorted(allowed))})"
                self.fail(_join(prefix, name), f"unknown key{hint}")
        for name, spec in keys.items():
            full = _join(prefix, name)
            if name not in mapping:
                if spec.required:
                    self.fail(full, "missing required key")
                if fill_defaults:
                    out[name] = spec.default
                continue
            out[name] = self.value(mapping[name], full, spec)
        return out

    def value(self, raw: Any, full: str, spec: Key) -> Any:
        kind = spec.kind
        if kind in ("float", "int"):
            ok = isinstance(raw, (int, float)) and not isinstance(raw, bool)
            if kind == "int":
                ok = isinstance(raw, int) and not isinstance(raw, bool)
            if not ok:
                want = "an integer" if kind == "int" else "a number"
                self.fail(full, f"must be {want}, got {_type_name(raw)} {raw!r}")
            if isinstance(raw, int) and abs(raw) > MAGNITUDE_LIMIT:   # float(10**400) overflows
                self.fail(full, f"an integer of {len(str(abs(raw)))} digits is outside the "
                                f"physical range |value| <= {MAGNITUDE_LIMIT:g}")
            val = float(raw) if kind == "float" else raw
            self.finite(val, full)
            self.sign(val, full, spec)
            if kind == "float":
                self.in_range(val, full, spec)
        elif kind == "str":
            if not isinstance(raw, str):
                self.fail(full, f"must be a string, got {_type_name(raw)}")
            val = raw
        elif kind == "bool":
            if not isinstance(raw, bool):
                self.fail(full, f"must be true or false, got {_type_name(raw)}")
            val = raw
        elif kind in ("int_list", "float_list"):
            if not isinstance(raw, list):
                self.fail(full, f"must be an array, got {_type_name(raw)}")
            val = []
            for j, item in enumerate(raw):
                ik = "int" if kind == "int_list" else "float"
                val.append(self.value(item, f"{full}[{j + 1}]",
                                      Key(ik, positive=spec.positive, nonnegative=spec.nonnegative,
                                          bounds=spec.bounds)))
        elif kind == "str_map":
            if not isinstance(raw, Mapping):
                self.fail(full, f"must be a table, got {_type_name(raw)}")
            val = dict(raw)
        else:  # pragma: no cover - schema error
            raise AssertionError(kind)
        if spec.check is not None:
            problem = spec.check(val)
            if problem:
                self.fail(full, problem)
        return val

    def finite(self, val, full):
        if isinstance(val, float) and not math.isfinite(val):
            self.fail(full, f"must be finite, got {val}")

    def in_range(self, val, full, spec):
        if spec.bounds is None:
            if abs(val) > MAGNITUDE_LIMIT:
                self.fail(full, f"{val:g} is outside the physical range |value| <= "
                                f"{MAGNITUDE_LIMIT:g}")
            if spec.positive and val < 1.0 / MAGNITUDE_LIMIT:    # 5e-324 K would overflow
                self.fail(full, f"{val:g} is outside the physical range "
                                f"[{1.0 / MAGNITUDE_LIMIT:g}, {MAGNITUDE_LIMIT:g}]")
            return
        lo, hi = spec.bounds
        if not lo <= val <= hi:
            m = re.match(r"(kg m\^2|kg|m|deg)\b", spec.doc)
            unit = f" {m.group(1)}" if m else ""
            self.fail(full, f"{val:g}{unit} is outside the physical range "
                            f"[{lo:g}, {hi:g}]{unit}")

    def sign(self, val, full, spec):
        if spec.positive and not val > 0:
            self.fail(full, f"must be positive, got {val:g}")
        if spec.nonnegative and not val >= 0:
            self.fail(full, f"must not be negative, got {val:g}")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


_UNIT_SYMBOLS = {"m", "mm", "kg", "s", "K", "Pa", "J", "W", "N", "rad", "deg", "rpm", "V", "A",
                 "ohm"}


def key_unit(dotted: str) -> str:
    """The unit of an engine-file key (``"rod.length"`` -> ``"m"``), read from the leading
    unit words of its documentation (``""`` for a dimensionless or unknown key)."""
    section, _, name = dotted.partition(".")
    spec = (SCHEMA.get(section) or {}).get(name)
    doc = getattr(spec, "doc", "") or ""
    words = []
    for token in doc.split():
        core = token.rstrip(",;")
        parts = [x for x in re.split(r"[/()^0-9*.\-]+", core) if x]
        if not parts or any(x not in _UNIT_SYMBOLS for x in parts):
            break
        words.append(core)
        if token != core:                   # the unit ends at a comma
            break
    unit = " ".join(words)
    return unit if unit.count("(") == unit.count(")") else ""
