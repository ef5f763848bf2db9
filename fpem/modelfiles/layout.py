"""Where the bodies, joints and visuals of an engine's model files sit, and how numbers are written.

:func:`body_layout` places the crank, rods and pistons in the assembled pose (every joint at 0
is the closed mechanism at ``theta = 0``); :func:`joint_coordinates` maps the crank angle to
the joint values of the open tree; numbers are rounded to :data:`SIGNIFICANT_DIGITS` digits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fpem.definition import Engine
from fpem.shipped import repository_label

__all__ = [
    "SIGNIFICANT_DIGITS", "ZERO_THRESHOLD", "ModelFileError", "BodyLayout", "body_layout",
    "JointCoordinates", "joint_coordinates", "default_stem", "source_label",
]


#: Significant digits of every number written (relative rounding 5e-13).
SIGNIFICANT_DIGITS = 12


#: Magnitudes below this are written as exactly 0 (removes 1e-17 noise of cos(pi/2)).
ZERO_THRESHOLD = 1e-14


_UNITS = "Units: SI (m, kg, s, N, N m); angles in radians; inertias in kg m^2 about the CoM."


_ROOT_MASS = 1e-6            # kg, the MJCF root body `engine` (welded to the world)


_ROOT_INERTIA = 1e-9         # kg m^2


_DEFAULT_CRANK_MASS = 1.0    # kg, docs/models.md: when the definition gives none


# Colours (r, g, b, a) of the visual geometry.
# Every component is a multiple of 1/64, exact in MuJoCo's float32, so the file shows it as given.
_STEEL = (0.625, 0.640625, 0.6875, 1.0)


_DARK_STEEL = (0.359375, 0.375, 0.421875, 1.0)


_ROD_COLOUR = (0.8125, 0.515625, 0.203125, 1.0)


_PISTON_COLOUR = (0.84375, 0.84375, 0.796875, 1.0)


_LINER_COLOUR = (0.546875, 0.703125, 0.84375, 0.1875)


class ModelFileError(RuntimeError):
    """A model file is missing, stale or cannot be built; the message names the file."""


# --------------------------------------------------------------------------- numbers

def _round(value: float) -> float:
    """``value`` rounded to :data:`SIGNIFICANT_DIGITS` significant digits, tiny values to 0."""
    value = float(value)
    if not math.isfinite(value):
        raise ModelFileError(f"non-finite number {value!r} in a model file")
    if abs(value) < ZERO_THRESHOLD:
        return 0.0
    return float(f"{value:.{SIGNIFICANT_DIGITS}g}")


def _fmt(value: float) -> str:
    """Fixed text of a number: :func:`_round`, then the shortest exact decimal."""
    text = f"{_round(value):.{SIGNIFICANT_DIGITS}g}"
    return "0" if text in ("0", "-0") else text


def _vec(values) -> list[float]:
    return [_round(v) for v in values]


# --------------------------------------------------------------------------- layout

@dataclass(frozen=True)
class BodyLayout:
    """Placement and inertia of one body of the generated models (docs/models.md).

    Attributes
    ----------
    name : str
        Body (MJCF) or link (URDF) name.
    joint : str
        Name of the joint that moves it (``crank``, ``rod_i``, ``piston_i``).
    parent : str
        ``"world"`` for the crankshaft and the pistons, ``"crankshaft"`` for the rods.
    position : tuple of float, shape (3,)
        Joint origin in the parent frame at q = 0, m.
    angle : float
        Rotation of the body frame about z relative to the parent frame at q = 0, rad.
    joint_type : str
        ``"revolute"`` (about the body's z) or ``"prismatic"`` (along the body's x).
    mass : float
        kg.
    com : tuple of float, shape (3,)
        Centre of mass in the body frame, m.
    inertia : tuple of float, shape (3,)
        Principal moments ``(I_xx, I_yy, I_zz)`` about the CoM, body axes, kg m^2.
    """

    name: str
    joint: str
    parent: str
    position: tuple[float, float, float]
    angle: float
    joint_type: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]


@dataclass(frozen=True)
class _Visual:
    """One visual shape in a body frame: ``kind`` is capsule, cylinder or box.

    ``start``/``end`` are the axis end points of a capsule or cylinder (m);
    a box has its centre in ``start``, its half sizes in ``size`` and is turned by ``angle``
    about z.
    """

    name: str
    kind: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float
    size: tuple[float, float, float]
    angle: float
    rgba: tuple[float, float, float, float]


def _axial_positions(engine: Engine) -> list[float]:
    return [c.axial_position if c.axial_position is not None else 0.0 for c in engine.cylinders]


def _piston_height(bore: float) -> float:
    """Height of the drawn piston (and of the solid cylinder giving its inertia), m."""
    return 0.75 * bore


def body_layout(engine: Engine) -> list[BodyLayout]:
    """Every moving body of the generated models: crankshaft, rods, pistons.

    Parameters
    ----------
    engine : Engine
        The validated definition.

    Returns
    -------
    list of BodyLayout
        ``crankshaft``, then ``rod_1 .. rod_N``, then ``piston_1 .. piston_N``; numbers are
        exactly those written into both files (rounded, :func:`_round`).
    """
    from fpem.mechanism.closed_form import kinematics

    kin = kinematics(engine, 0.0)
    rod_angle = np.asarray(kin.rod_angle, float).reshape(-1)
    piston_position = np.asarray(kin.piston_position, float).reshape(-1)
    crank = engine.crankshaft
    radius = crank.radius
    crank_mass = crank.mass if crank.mass is not None else _DEFAULT_CRANK_MASS
    crank_izz = crank.inertia_about_com     # the CoM is on the axis when the mass is not given
    bodies = [BodyLayout(
        name="crankshaft", joint="crank", parent="world", position=(0.0, 0.0, 0.0), angle=0.0,
        joint_type="revolute", mass=_round(crank_mass),
        com=tuple(_vec((*crank.com, 0.0))),
        inertia=tuple(_vec((crank_izz, crank_izz, crank_izz))))]
    heights = _axial_positions(engine)
    for k, cyl in enumerate(engine.cylinders):
        rod = cyl.rod
        pin = (radius * math.cos(cyl.throw), radius * math.sin(cyl.throw), heights[k])
        bodies.append(BodyLayout(
            name=f"rod_{cyl.index}", joint=f"rod_{cyl.index}", parent="crankshaft",
            position=tuple(_vec(pin)),
            angle=_round(cyl.bank + rod_angle[k]), joint_type="revolute",
            mass=_round(rod.mass), com=tuple(_vec((rod.com_from_big_end, 0.0, 0.0))),
            inertia=tuple(_vec((0.05 * rod.inertia, rod.inertia, rod.inertia)))))
    for k, cyl in enumerate(engine.cylinders):
        piston = cyl.piston
        s0, e = piston_position[k], piston.pin_offset
        cb, sb = math.cos(cyl.bank), math.sin(cyl.bank)
        origin = (cb * s0 - sb * e, sb * s0 + cb * e, heights[k])
        bore_radius = piston.bore / 2.0
        height = _piston_height(piston.bore)
        axial = piston.mass * bore_radius ** 2 / 2.0
        transverse = piston.mass * (3.0 * bore_radius ** 2 + height ** 2) / 12.0
        bodies.append(BodyLayout(
            name=f"piston_{cyl.index}", joint=f"piston_{cyl.index}", parent="world",
            position=tuple(_vec(origin)),
            angle=_round(cyl.bank), joint_type="prismatic", mass=_round(piston.mass),
            com=(0.0, 0.0, 0.0), inertia=tuple(_vec((axial, transverse, transverse)))))
    return bodies


@dataclass(frozen=True)
class JointCoordinates:
    """Joint positions and velocities of the generated models at consistent states.

    The q mapping of docs/models.md: every joint at 0 is the assembled pose (``theta = 0``).

    Attributes
    ----------
    crank : ndarray, shape (...)
        ``q_crank = theta``, rad.
    rod : ndarray, shape (..., N)
        ``q_rod_i = phi_i(theta) - phi_i(0) - theta``, rad (the rod relative to the crank).
    piston : ndarray, shape (..., N)
        ``q_piston_i = s_i(theta) - s_i(0)``, m.
    crank_velocity : ndarray, shape (...)
        ``omega``, rad/s.
    rod_velocity : ndarray, shape (..., N)
        ``phi_i' - omega``, rad/s.
    piston_velocity : ndarray, shape (..., N)
        ``s_i'``, m/s.
    """

    crank: np.ndarray
    rod: np.ndarray
    piston: np.ndarray
    crank_velocity: np.ndarray
    rod_velocity: np.ndarray
    piston_velocity: np.ndarray


def joint_coordinates(engine: Engine, theta, omega=0.0) -> JointCoordinates:
    """The joint state of the closed mechanism at crank angle and speed (docs/models.md).

    Parameters
    ----------
    engine : Engine
    theta, omega : array_like, shape (...)
        Crank angle (rad) and speed (rad/s), broadcast together.

    Returns
    -------
    JointCoordinates
    """
    from fpem.mechanism.closed_form import kinematics

    theta, omega = np.broadcast_arrays(np.asarray(theta, float), np.asarray(omega, float))
    now, start = kinematics(engine, theta, omega), kinematics(engine, 0.0)
    return JointCoordinates(
        crank=theta.copy(),
        rod=now.rod_angle - start.rod_angle - theta[..., None],
        piston=now.piston_position - start.piston_position,
        crank_velocity=omega.copy(),
        rod_velocity=now.rod_angular_velocity - omega[..., None],
        piston_velocity=now.piston_velocity)


def _crank_visuals(engine: Engine) -> list[_Visual]:
    """Main journals, crank webs with counterweights and crank pins, in the crank frame."""
    radius = engine.crankshaft.radius
    heights = _axial_positions(engine)
    bores = [c.piston.bore for c in engine.cylinders]
    distinct = sorted(set(heights))
    gaps = [b - a for a, b in zip(distinct, distinct[1:]) if b - a > 1e-9]
    pin_width = 0.32 * min(bores)
    if gaps:
        pin_width = min(pin_width, 0.75 * min(gaps))
    web = max(0.25 * pin_width, 0.06 * radius)
    journal_radius = 0.42 * radius
    pin_radius = 0.36 * radius
    low = min(heights) - pin_width / 2.0 - 2.0 * web
    high = max(heights) + pin_width / 2.0 + 2.0 * web
    visuals = [_Visual("main_journal", "cylinder", (0.0, 0.0, low - 0.6 * pin_width),
                       (0.0, 0.0, high + 0.6 * pin_width), journal_radius, (0, 0, 0), 0.0,
                       _DARK_STEEL)]
    for k, cyl in enumerate(engine.cylinders):
        z = heights[k]
        cx, cy = radius * math.cos(cyl.throw), radius * math.sin(cyl.throw)
        i = cyl.index
        visuals.append(_Visual(f"crank_pin_{i}", "cylinder", (cx, cy, z - pin_width / 2.0 - web),
                               (cx, cy, z + pin_width / 2.0 + web), pin_radius, (0, 0, 0), 0.0,
                               _STEEL))
        for side, sign in (("a", -1.0), ("b", 1.0)):
            zw = z + sign * (pin_width / 2.0 + web / 2.0)
            # web: a box from the axis to the pin, rounded at the pin by a disc, and a round
            # counterweight opposite the pin (slightly thinner: no coplanar faces)
            cos_t, sin_t = math.cos(cyl.throw), math.sin(cyl.throw)
            half_width = 1.25 * pin_radius
            visuals.append(_Visual(
                f"crank_web_{i}{side}", "box", (0.5 * radius * cos_t, 0.5 * radius * sin_t, zw),
                (0, 0, 0), 0.0, (0.5 * radius, half_width, web / 2.0), cyl.throw, _STEEL))
            visuals.append(_Visual(
                f"crank_web_end_{i}{side}", "cylinder", (cx, cy, zw - 0.5 * web),
                (cx, cy, zw + 0.5 * web), half_width, (0, 0, 0), 0.0, _STEEL))
            weight = (-0.35 * radius * cos_t, -0.35 * radius * sin_t)
            visuals.append(_Visual(
                f"counterweight_{i}{side}", "cylinder", (weight[0], weight[1], zw - 0.49 * web),
                (weight[0], weight[1], zw + 0.49 * web), 0.8 * radius, (0, 0, 0), 0.0,
                _DARK_STEEL))
    return visuals


def _rod_visuals(engine: Engine, cylinder_index: int) -> list[_Visual]:
    cyl = engine.cylinders[cylinder_index - 1]
    radius = engine.crankshaft.radius
    length = cyl.rod.length
    shank = 0.2 * radius
    return [
        _Visual(f"rod_{cylinder_index}_shank", "capsule", (0.0, 0.0, 0.0), (length, 0.0, 0.0),
                shank, (0, 0, 0), 0.0, _ROD_COLOUR),
        _Visual(f"rod_{cylinder_index}_big_end", "cylinder", (0.0, 0.0, -0.8 * shank),
                (0.0, 0.0, 0.8 * shank), 0.55 * radius, (0, 0, 0), 0.0, _ROD_COLOUR),
        _Visual(f"rod_{cylinder_index}_small_end", "cylinder", (length, 0.0, -0.8 * shank),
                (length, 0.0, 0.8 * shank), 0.14 * cyl.piston.bore, (0, 0, 0), 0.0,
                _ROD_COLOUR),
    ]


def _piston_visuals(engine: Engine, cylinder_index: int) -> list[_Visual]:
    cyl = engine.cylinders[cylinder_index - 1]
    bore = cyl.piston.bore
    height = _piston_height(bore)
    return [
        _Visual(f"piston_{cylinder_index}_body", "cylinder", (-0.4 * height, 0.0, 0.0),
                (0.6 * height, 0.0, 0.0), bore / 2.0, (0, 0, 0), 0.0, _PISTON_COLOUR),
        _Visual(f"piston_{cylinder_index}_pin", "cylinder", (0.0, 0.0, -0.48 * bore),
                (0.0, 0.0, 0.48 * bore), 0.1 * bore, (0, 0, 0), 0.0, _DARK_STEEL),
    ]


def _liner_visuals(engine: Engine) -> list[_Visual]:
    """Translucent cylinder liners, fixed to the world (MJCF only)."""
    from fpem.mechanism.closed_form import kinematics

    heights = _axial_positions(engine)
    s = np.asarray(kinematics(engine, 0.0).piston_position).reshape(-1)
    out = []
    radius = engine.crankshaft.radius
    for k, cyl in enumerate(engine.cylinders):
        bore = cyl.piston.bore
        height = _piston_height(bore)
        bottom = s[k] - 2.0 * radius - 0.4 * height
        top = s[k] + 0.6 * height + 0.05 * bore
        cb, sb = math.cos(cyl.bank), math.sin(cyl.bank)
        e = cyl.piston.pin_offset
        start = (cb * bottom - sb * e, sb * bottom + cb * e, heights[k])
        end = (cb * top - sb * e, sb * top + cb * e, heights[k])
        out.append(_Visual(f"liner_{cyl.index}", "cylinder", start, end, 0.52 * bore,
                           (0, 0, 0), 0.0, _LINER_COLOUR))
    return out


# --------------------------------------------------------------------------- provenance

def source_label(engine: Engine) -> str:
    """The definition an engine came from, as written into the files.

    The repository-relative POSIX path (``models/engines/thesis_i4.toml``) when the source
    is a shipped engine (from a checkout or an installed package alike) or another file of
    this checkout, else only the file name: never an absolute path.
    """
    source = Path(engine.source)
    label = repository_label(source) if source.is_file() else None
    return label or source.name or engine.source


def default_stem(engine: Engine) -> str:
    """File stem of the generated files: the definition's file stem, else the engine name."""
    source = Path(engine.source)
    if engine.source.endswith(".toml") and source.name:
        return source.stem
    return engine.name.replace("-", "_")


def _header_lines(engine: Engine, kind: str) -> list[str]:
    text = [
        f"{kind} of engine '{engine.name}': {engine.title}",
        f"Generated by fpem.modelfiles from {source_label(engine)}; do not edit, regenerate "
        "with scripts/generate_models.py or 'fpem generate FILE'.",
        _UNITS,
        "Frames, names and joint coordinates: docs/models.md. q = 0 is the assembled "
        "mechanism at crank angle theta = 0.",
    ]
    return [line.replace("--", "- -") for line in text]


# --------------------------------------------------------------------------- URDF

def _rotation_z(angle: float, position=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    matrix = np.eye(4)
    matrix[:2, :2] = [[c, -s], [s, c]]
    matrix[:3, 3] = position
    return matrix


def _segment_origin(start, end) -> np.ndarray:
    """Homogeneous transform putting a z-aligned shape between ``start`` and ``end``."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    axis /= np.linalg.norm(axis)
    matrix = np.eye(4)
    matrix[:3, 3] = (start + end) / 2.0
    z = np.array([0.0, 0.0, 1.0])
    if np.allclose(axis, z):
        return matrix
    if np.allclose(axis, -z):
        matrix[:3, :3] = np.diag([1.0, -1.0, -1.0])
        return matrix
    v = np.cross(z, axis)
    s, c = np.linalg.norm(v), float(np.dot(z, axis))
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    matrix[:3, :3] = np.eye(3) + vx + vx @ vx * ((1.0 - c) / s ** 2)
    return matrix
