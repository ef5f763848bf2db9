"""Engine definitions: the TOML format of docs/conventions.md, loaded into frozen dataclasses.

An engine file is read once, validated against :data:`SCHEMA`, and turned into an
:class:`Engine`.  Every error is an :class:`EngineDefinitionError` whose message names
the file and the dotted key (``cylinder[2].rod.length``) and, for a misspelt key, the
nearest valid one.

Sections later issues add (``[combustion]``, ``[intake]``, ...) register their keys in
:data:`SCHEMA` through :func:`register_section`; they are validated the same way and
kept on :attr:`Engine.sections` as plain frozen mappings for the subsystem that owns them.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from collections.abc import Mapping
from typing import Any

import numpy as np

from fpem.schema import (  # the schema's public names are part of this module's API too
    _CORE_ENGINE_CHECKS,
    _CORE_SECTIONS,
    _CYLINDER_KEYS,
    _ENGINE_CHECKS,
    _NAME_RE,
    _PISTON_KEYS,
    _ROD_KEYS,
    _SECTION_VALIDATORS,
    MAGNITUDE_LIMIT,
    SCHEMA,
    SCHEMA_VERSION,
    EngineDefinitionError,
    Key,
    _key_exists,
    _Validator,
    float_key,
    register_engine_check,
    register_section,
)

__all__ = [
    "EngineDefinitionError",
    "Crankshaft",
    "Rod",
    "Piston",
    "Cylinder",
    "Engine",
    "load_engine",
    "engine_from_dict",
    "register_section",
    "register_engine_check",
    "SCHEMA",
    "Key",
    "float_key",
    "MAGNITUDE_LIMIT",
]

# --------------------------------------------------------------------------- dataclasses

@dataclass(frozen=True)
class Crankshaft:
    """The crankshaft with everything that turns with it.

    Attributes
    ----------
    radius : float
        Crank throw, m (thesis ``l_c`` in chapter 4, ``l_1`` in chapter 3).
    inertia : float
        Moment of inertia about the crank axis, kg m^2 (includes ``mass*com_radius**2``).
    mass : float or None
        Mass, kg; only needed for model files and bearing forces.
    com_radius : float
        Distance of the centre of mass from the axis along cylinder 1's crank pin, m
        (chapter 3, eq. 3.4: ``radius/2``); the shorthand of ``com_offset = (com_radius, 0)``.
    com_offset : tuple of float or None
        The centre of mass in the crank frame (the engine frame at ``theta = 0``), m, when
        the file gives it; None when it gives ``com_radius`` (or neither).  :attr:`com` is
        the centre of mass either way.
    """

    radius: float
    inertia: float
    mass: float | None = None
    com_radius: float = 0.0
    com_offset: tuple[float, float] | None = None

    @property
    def com(self) -> tuple[float, float]:
        """The centre of mass ``(x, y)`` in the crank frame, m: ``com_offset``, or
        ``(com_radius, 0)``."""
        if self.com_offset is not None:
            return (float(self.com_offset[0]), float(self.com_offset[1]))
        return (float(self.com_radius), 0.0)

    @property
    def com_distance(self) -> float:
        """Distance of the centre of mass from the axis, m."""
        return math.hypot(*self.com)

    @property
    def mass_moment(self) -> tuple[float, float]:
        """``mass * com`` in the crank frame, kg m (0 without a mass)."""
        m = self.mass or 0.0
        x, y = self.com
        return (m * x, m * y)

    @property
    def inertia_about_com(self) -> float:
        """Moment of inertia about the centre of mass, kg m^2 (thesis ``J_1`` of eq. 3.3b)."""
        return self.inertia - (self.mass or 0.0) * self.com_distance ** 2


@dataclass(frozen=True)
class Rod:
    """Connecting rod.

    Attributes
    ----------
    length : float
        Big-end to small-end centres, m (thesis ``l_2``; ``l_i`` in chapter 4).
    mass : float
        kg (thesis ``m_2``; ``m_i``).
    com_from_big_end : float
        Distance of the centre of mass from the big end, m (default ``length / 2``).
    inertia : float
        Moment of inertia about the centre of mass, about z, kg m^2 (thesis ``J_2``; ``J_i``;
        default ``mass * length^2 / 12``).
    derived : frozenset of str
        Which of ``com_from_big_end`` and ``inertia`` the file did not give (so they are
        the defaults above); :meth:`Engine.to_dict` leaves them out, so that a changed
        length or mass derives them again.  Not part of equality.
    """

    length: float
    mass: float
    com_from_big_end: float
    inertia: float
    derived: frozenset = field(default=frozenset(), compare=False)

    def given(self) -> dict[str, float]:
        """The values the file gave (the derived ones left out)."""
        return {k: getattr(self, k) for k in _ROD_FIELDS if k not in self.derived}


#: the numbers of a rod, in file order; _ROD_DERIVED: those with a default from the others
_ROD_FIELDS = ("length", "mass", "com_from_big_end", "inertia")
_ROD_DERIVED = ("com_from_big_end", "inertia")


@dataclass(frozen=True)
class Piston:
    """Piston with pin and rings.

    Attributes
    ----------
    mass : float
        kg (thesis ``m_3``; ``m_si``).
    bore : float
        Cylinder bore, m.
    pin_offset : float
        Offset ``e`` of the piston axis from the crank axis along +y of the cylinder frame, m.
    """

    mass: float
    bore: float
    pin_offset: float = 0.0

    @property
    def area(self) -> float:
        """Piston crown area ``A_p = pi bore^2 / 4``, m^2."""
        return math.pi * self.bore ** 2 / 4.0


@dataclass(frozen=True)
class Cylinder:
    """One cylinder: where its crank pin and axis are, and its rod and piston.

    Attributes
    ----------
    index : int
        1-based cylinder number.
    throw_deg : float
        Angle of its crank pin relative to cylinder 1's, deg.
    bank_deg : float
        Direction of its axis in the x-y plane, deg.
    axial_position : float or None
        Position along the crank axis z, m (model files only).
    rod, piston : Rod, Piston
    """

    index: int
    throw_deg: float
    bank_deg: float
    axial_position: float | None
    rod: Rod
    piston: Piston

    @property
    def throw(self) -> float:
        """Crank-pin angle relative to cylinder 1's, rad."""
        return math.radians(self.throw_deg)

    @property
    def bank(self) -> float:
        """Direction of the cylinder axis, rad."""
        return math.radians(self.bank_deg)

    @property
    def pin_phase(self) -> float:
        """``throw - bank``: the crank-pin angle from this cylinder's axis is ``theta + pin_phase``."""
        return self.throw - self.bank


@dataclass(frozen=True)
class CylinderArrays:
    """Per-cylinder parameters as read-only arrays of shape ``(n_cylinders,)`` (vectorized math)."""

    radius: float
    rod_length: np.ndarray
    rod_mass: np.ndarray
    rod_com: np.ndarray          # com_from_big_end / length (dimensionless k)
    rod_inertia: np.ndarray
    piston_mass: np.ndarray
    pin_offset: np.ndarray
    bore: np.ndarray
    piston_area: np.ndarray
    pin_phase: np.ndarray        # throw - bank, rad
    cos_phase: np.ndarray
    sin_phase: np.ndarray
    bank: np.ndarray
    cos_bank: np.ndarray
    sin_bank: np.ndarray
    throw: np.ndarray


@dataclass(frozen=True)
class Engine:
    """A validated engine definition (docs/conventions.md, ``schema = 1``).

    Attributes
    ----------
    name, title : str
    crankshaft : Crankshaft
    cylinders : tuple of Cylinder
        Cylinder 1 first.
    firing_order : tuple of int or None
        A permutation of ``1..n_cylinders``.
    assumptions : mapping of str to str
        Dotted key -> reason, for every value the source does not give.
    sections : mapping of str to mapping
        Validated optional sections (``combustion``, ``intake``, ...), defaults filled in.
    source : str
        File the definition came from (or ``"<dict>"``).
    gravity : tuple of float
        ``[world] gravity``, m/s^2, ``(gx, gy, gz)`` in the engine frame (docs/conventions.md);
        ``(0, 0, 0)``, the thesis's model, when the file has no ``[world]``.
    """

    name: str
    title: str
    crankshaft: Crankshaft
    cylinders: tuple[Cylinder, ...]
    firing_order: tuple[int, ...] | None = None
    assumptions: Mapping[str, str] = field(default_factory=dict, hash=False)
    sections: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, hash=False)
    source: str = "<dict>"
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def n_cylinders(self) -> int:
        return len(self.cylinders)

    @property
    def has_gravity(self) -> bool:
        """Whether gravity has a component in the plane of the mechanism (x-y)."""
        return self.gravity[0] != 0.0 or self.gravity[1] != 0.0

    @cached_property
    def arrays(self) -> CylinderArrays:
        """Per-cylinder parameters as arrays, for the vectorized mechanism."""
        def arr(values):
            a = np.array(values, dtype=float)
            a.setflags(write=False)
            return a
        cyl = self.cylinders
        phase = arr([c.pin_phase for c in cyl])
        bank = arr([c.bank for c in cyl])
        return CylinderArrays(
            radius=self.crankshaft.radius,
            rod_length=arr([c.rod.length for c in cyl]),
            rod_mass=arr([c.rod.mass for c in cyl]),
            rod_com=arr([c.rod.com_from_big_end / c.rod.length for c in cyl]),
            rod_inertia=arr([c.rod.inertia for c in cyl]),
            piston_mass=arr([c.piston.mass for c in cyl]),
            pin_offset=arr([c.piston.pin_offset for c in cyl]),
            bore=arr([c.piston.bore for c in cyl]),
            piston_area=arr([c.piston.area for c in cyl]),
            pin_phase=phase, cos_phase=arr(np.cos(phase)), sin_phase=arr(np.sin(phase)),
            bank=bank, cos_bank=arr(np.cos(bank)), sin_bank=arr(np.sin(bank)),
            throw=arr([c.throw for c in cyl]),
        )

    def __reduce__(self):
        """Pickling (worker processes of :func:`fpem.engine.simulate_batch`): the read-only
        mapping views travel as plain dicts and are frozen again."""
        state = {f.name: getattr(self, f.name) for f in fields(self)}
        state["assumptions"] = dict(self.assumptions)
        state["sections"] = {k: _thaw(v) for k, v in self.sections.items()}
        return (_unpickle_engine, (state,))

    def section(self, name: str) -> Mapping[str, Any]:
        """The validated optional section ``name`` (``{}`` when the file has none)."""
        return self.sections.get(name, MappingProxyType({}))

    def with_changes(self, **changes) -> "Engine":
        """A copy with crankshaft, rod or piston values changed, validated again.

        ``engine.with_changes(rod={"length": 0.16}, crankshaft={"radius": 0.045})``
        changes the defaults and every cylinder's value of those keys alike; a cylinder's
        own values of other keys stay, and values the file did not give are derived again
        (a rod's ``com_from_big_end`` and ``inertia``, :meth:`to_dict`).
        """
        data = self.to_dict()
        for section, values in changes.items():
            if section in ("rod", "piston"):
                data[section].update(values)
                for c in data["cylinder"]:
                    own = c.get(section, {})
                    for key in values:
                        own.pop(key, None)
                    if not own:
                        c.pop(section, None)
            elif isinstance(values, Mapping):
                if section == "crankshaft":      # one of the two ways to give the CoM
                    for key, other in (("com_radius", "com_offset"),
                                       ("com_offset", "com_radius")):
                        if key in values:
                            data["crankshaft"].pop(other, None)
                            data.get("assumptions", {}).pop(f"crankshaft.{other}", None)
                data.setdefault(section, {}).update(values)
            else:
                data[section] = values
        return engine_from_dict(data, source=f"{self.source} (modified)")

    def to_dict(self, derived: bool = False) -> dict[str, Any]:
        """The definition as a mapping of the file format.

        Parameters
        ----------
        derived : bool
            False (default): what the file gave.  A rod's ``com_from_big_end`` and
            ``inertia`` that the file left to their defaults are left out, so a changed
            ``rod.length`` or ``rod.mass`` derives them again; ``[rod]`` and ``[piston]``
            hold the values every cylinder shares and each ``[[cylinder]]`` only its own
            (its overrides).  True: every value, derived ones too, and every cylinder's
            rod and piston in full (for listing or perturbing every number).
        """
        cyl = self.cylinders
        if derived:
            rods = [{k: getattr(c.rod, k) for k in _ROD_FIELDS} for c in cyl]
        else:
            rods = [c.rod.given() for c in cyl]
        pistons = [dict(vars(c.piston)) for c in cyl]
        rod, rod_own = _shared(rods, explicit=derived)
        piston, piston_own = _shared(pistons, explicit=derived)
        out: dict[str, Any] = {
            "schema": SCHEMA_VERSION, "name": self.name, "title": self.title,
            "crankshaft": _crank_dict(self.crankshaft),
            "rod": rod, "piston": piston, "cylinder": [],
        }
        for c, r, p in zip(cyl, rod_own, piston_own):
            entry: dict[str, Any] = {"throw_deg": c.throw_deg, "bank_deg": c.bank_deg}
            if r:
                entry["rod"] = r
            if p:
                entry["piston"] = p
            if c.axial_position is not None:
                entry["axial_position"] = c.axial_position
            out["cylinder"].append(entry)
        if self.firing_order is not None:
            out["firing_order"] = list(self.firing_order)
        if self.gravity != (0.0, 0.0, 0.0):
            out["world"] = {"gravity": list(self.gravity)}
        if self.assumptions:
            out["assumptions"] = dict(self.assumptions)
        for name, values in self.sections.items():
            # keys left at a None default were absent from the file: leave them out again
            out[name] = {k: _thaw(v) for k, v in values.items() if v is not None}
        return out


def _crank_dict(crank: Crankshaft) -> dict[str, Any]:
    """``[crankshaft]`` as the file gives it: ``com_offset`` or ``com_radius``, not both."""
    out = {k: v for k, v in vars(crank).items() if v is not None}
    if crank.com_offset is not None:
        out.pop("com_radius", None)
        out["com_offset"] = list(crank.com_offset)
    return out


def _shared(tables: list[dict], explicit: bool) -> tuple[dict, list[dict]]:
    """``([rod]-style default table, per-cylinder tables)`` of the cylinders' ``tables``.

    The default holds the keys every cylinder has, at cylinder 1's value; a cylinder's own
    table the keys the default lacks and the values that differ from it (all of its keys
    when ``explicit``).
    """
    first = tables[0]
    shared = {k: v for k, v in first.items() if all(k in t for t in tables)}
    if explicit:
        return shared, [dict(t) for t in tables]
    return shared, [{k: v for k, v in t.items() if k not in shared or shared[k] != v}
                    for t in tables]


#: the leaves of an engine's sections, returned as they are by :func:`_thaw` and
#: :func:`_freeze` before the (slower) Mapping check: ``with_changes`` thaws and freezes
#: every value of the engine (0.68-0.74 -> 0.49 ms a variant of thesis_i4, together with
#: fpem.schema's split of the assumptions' keys)
_LEAVES = (float, int, str, bool)


def _thaw(value):
    if type(value) in _LEAVES:
        return value
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


def _unpickle_engine(state: dict) -> "Engine":
    """The :class:`Engine` of :meth:`Engine.__reduce__`."""
    return Engine(**dict(state, assumptions=MappingProxyType(dict(state["assumptions"])),
                         sections=MappingProxyType({k: _freeze(v) for k, v in
                                                    state["sections"].items()})))


def _freeze(value):
    if type(value) in _LEAVES:
        return value
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


# --------------------------------------------------------------------------- loading

def load_engine(path: str | Path) -> Engine:
    """Read and validate an engine definition file.

    Parameters
    ----------
    path : str or Path
        A TOML file in the format of docs/conventions.md.

    Raises
    ------
    EngineDefinitionError
        For a missing file, a TOML syntax error or any validation rule; the message names
        the file and the key.
    """
    p = Path(path)
    source = str(path)
    if p.is_dir():
        raise EngineDefinitionError(source, "", "is a folder, not an engine file (give a .toml "
                                                "file such as models/engines/thesis_i4.toml)")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise EngineDefinitionError(source, "", "no such file") from None
    except OSError as exc:
        raise EngineDefinitionError(source, "", f"cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise EngineDefinitionError(source, "", f"TOML syntax error: {exc}") from None
    return engine_from_dict(data, source=source)


def engine_from_dict(mapping: Mapping[str, Any], source: str = "<dict>") -> Engine:
    """Validate a mapping in the schema of the TOML file and build an :class:`Engine`."""
    if not isinstance(mapping, Mapping):
        raise EngineDefinitionError(source, "", f"expected a table, got {type(mapping).__name__}")
    v = _Validator(source)
    top = v.table(mapping, "", SCHEMA[None],
                  extra_sections=set(SCHEMA) - {None} | {"cylinder"})
    if top["schema"] != SCHEMA_VERSION:
        v.fail("schema", f"unsupported schema version {top['schema']!r}; this fpem reads "
                         f"schema = {SCHEMA_VERSION}")
    if not _NAME_RE.match(top["name"]):
        v.fail("name", f"{top['name']!r} is not an identifier (lower case, digits, '-')")

    for section in ("crankshaft", "rod", "piston"):
        if section not in mapping:
            v.fail(section, "missing required section")
    crank = _crankshaft(v, mapping)
    cylinders = _cylinders(v, mapping, crank)
    firing = _firing_order(v, top, len(cylinders))
    assumptions = _assumptions(v, mapping)
    sections = _engine_sections(v, mapping, source)
    gravity = _world(v, mapping)
    engine = Engine(name=top["name"], title=top["title"], crankshaft=crank,
                    cylinders=tuple(cylinders), firing_order=firing,
                    assumptions=MappingProxyType(dict(assumptions)),
                    sections=MappingProxyType(sections), source=source, gravity=gravity)
    if engine.has_gravity and crank.mass is None:
        v.fail("crankshaft.mass", "required with [world] gravity (the crank's weight loads "
                                  "the main bearing)")
    for check in _CORE_ENGINE_CHECKS:
        check(engine)
    for name in sections:     # rules of a section that involve the rest of the engine
        if name in _ENGINE_CHECKS:
            _ENGINE_CHECKS[name](engine)
    return engine


def _world(v: _Validator, mapping: Mapping[str, Any]) -> tuple[float, float, float]:
    """``[world] gravity`` (default no gravity)."""
    if "world" not in mapping:
        return (0.0, 0.0, 0.0)
    vals = v.table(v.sub(mapping, "world"), "world", SCHEMA["world"])
    return tuple(float(x) for x in vals["gravity"])


def _crankshaft(v: _Validator, mapping: Mapping[str, Any]) -> Crankshaft:
    """The ``[crankshaft]`` table, with its mass required when its centre of mass is off axis."""
    raw = v.sub(mapping, "crankshaft")
    crank_vals = v.table(raw, "crankshaft", SCHEMA["crankshaft"])
    if "com_offset" in raw and "com_radius" in raw:
        v.fail("crankshaft.com_offset", "give com_offset or com_radius, not both "
                                        "(com_radius = r is com_offset = [r, 0])")
    if crank_vals.get("com_offset") is not None:
        crank_vals["com_offset"] = tuple(crank_vals["com_offset"])
    crank = Crankshaft(**crank_vals)
    key = "com_offset" if crank.com_offset is not None else "com_radius"
    if crank.com_distance > 0 and crank.mass is None:
        v.fail("crankshaft.mass", f"required when crankshaft.{key} puts the centre of mass "
                                  "off the axis")
    if crank.mass is not None and crank.inertia < crank.mass * crank.com_distance ** 2:
        v.fail("crankshaft.inertia",
               f"{crank.inertia:g} kg m^2 is below mass * "
               f"{'com_radius^2' if key == 'com_radius' else '|com_offset|^2'} = "
               f"{crank.mass * crank.com_distance ** 2:g} kg m^2 (inertia is about the crank axis)")
    return crank


def _cylinders(v: _Validator, mapping: Mapping[str, Any], crank: Crankshaft) -> list[Cylinder]:
    """The ``[[cylinder]]`` tables, each with the ``[rod]`` / ``[piston]`` defaults filled in."""
    rod_default = v.table(v.sub(mapping, "rod"), "rod", _ROD_KEYS, fill_defaults=False)
    piston_default = v.table(v.sub(mapping, "piston"), "piston", _PISTON_KEYS, fill_defaults=False)

    cyl_list = mapping.get("cylinder")
    if cyl_list is None:
        v.fail("cylinder", "missing: at least one [[cylinder]] table is required")
    if not isinstance(cyl_list, list) or not all(isinstance(c, Mapping) for c in cyl_list):
        v.fail("cylinder", "must be an array of tables ([[cylinder]])")
    if not cyl_list:
        v.fail("cylinder", "at least one [[cylinder]] table is required")

    cylinders = [_cylinder(v, i, c, crank, rod_default, piston_default)
                 for i, c in enumerate(cyl_list, start=1)]
    if cylinders[0].throw_deg != 0.0:
        v.fail("cylinder[1].throw_deg", "cylinder 1 is the reference: its throw_deg must be 0")
    if cylinders[0].bank_deg != 0.0:
        v.fail("cylinder[1].bank_deg",
               "cylinder 1 defines the world x axis: its bank_deg must be 0 "
               "(theta = 0 puts its crank pin on its axis); give the other banks relative to it")
    return cylinders


def _cylinder(v: _Validator, i: int, c: Mapping[str, Any], crank: Crankshaft,
              rod_default: dict, piston_default: dict) -> Cylinder:
    """Cylinder ``i`` (1-based) from its table ``c`` and the file's rod and piston defaults."""
    ck = f"cylinder[{i}]"
    cv = v.table(c, ck, _CYLINDER_KEYS, extra_sections={"rod", "piston"})
    rod_vals = dict(rod_default)
    rod_vals.update(v.table(v.sub(c, "rod", ck, optional=True), f"{ck}.rod", _ROD_KEYS,
                            fill_defaults=False))
    pis_vals = dict(piston_default)
    pis_vals.update(v.table(v.sub(c, "piston", ck, optional=True), f"{ck}.piston",
                            _PISTON_KEYS, fill_defaults=False))
    for key in ("length", "mass"):
        if key not in rod_vals:
            v.fail(f"rod.{key}", f"missing required key (needed by {ck})")
    for key in ("mass", "bore"):
        if key not in pis_vals:
            v.fail(f"piston.{key}", f"missing required key (needed by {ck})")
    where_rod = f"{ck}.rod" if "rod" in c else "rod"
    length = rod_vals["length"]
    offset = pis_vals.get("pin_offset", 0.0)
    if length <= crank.radius + abs(offset):
        v.fail(f"{where_rod}.length",
               f"rod of {length:g} m cannot reach: it must be longer than "
               f"crankshaft.radius + |pin_offset| = {crank.radius + abs(offset):g} m")
    com = rod_vals.get("com_from_big_end", length / 2.0)
    if com > length:
        v.fail(f"{where_rod}.com_from_big_end",
               f"{com:g} m lies beyond the rod (length {length:g} m)")
    rod = Rod(length=length, mass=rod_vals["mass"], com_from_big_end=com,
              inertia=rod_vals.get("inertia", rod_vals["mass"] * length ** 2 / 12.0),
              derived=frozenset(k for k in _ROD_DERIVED if k not in rod_vals))
    piston = Piston(mass=pis_vals["mass"], bore=pis_vals["bore"],
                    pin_offset=pis_vals.get("pin_offset", 0.0))
    return Cylinder(index=i, throw_deg=cv["throw_deg"], bank_deg=cv["bank_deg"],
                    axial_position=cv["axial_position"], rod=rod, piston=piston)


def _firing_order(v: _Validator, top: Mapping[str, Any], n: int) -> tuple[int, ...] | None:
    """``firing_order``, a permutation of the cylinders 1..n, or None when not given."""
    firing = top.get("firing_order")
    if firing is not None:
        if sorted(firing) != list(range(1, n + 1)):
            v.fail("firing_order", f"{list(firing)} is not a permutation of the cylinders 1..{n}")
        firing = tuple(firing)
    return firing


def _assumptions(v: _Validator, mapping: Mapping[str, Any]) -> Mapping[str, str]:
    """``[assumptions]``: dotted keys of values in the file, each with a non-empty reason."""
    assumptions = mapping.get("assumptions", {})
    if not isinstance(assumptions, Mapping):
        v.fail("assumptions", "must be a table of dotted key = \"reason\"")
    for key, reason in assumptions.items():
        if not isinstance(reason, str) or not reason.strip():
            v.fail(f"assumptions.{key}", "the reason must be a non-empty string")
        if not _key_exists(mapping, key):
            v.fail(f"assumptions.{key}", "names a value that is not in the file")
    return assumptions


def _engine_sections(v: _Validator, mapping: Mapping[str, Any], source: str) -> dict:
    """The registered optional sections present in the file, validated and frozen."""
    sections = {}
    for name, keys in SCHEMA.items():
        if name is None or name in _CORE_SECTIONS or name not in mapping:
            continue
        vals = v.table(v.sub(mapping, name), name, keys)
        if name in _SECTION_VALIDATORS:
            _SECTION_VALIDATORS[name](source, vals)
        sections[name] = _freeze(vals)
    return sections
