"""The MJCF writer: an engine's model for MuJoCo with its loop-closing equalities, as a string.

Built through MuJoCo's model editor (``mujoco.MjSpec``) and written with
``<compiler angle="radian"/>``; the equality ``solref``/``solimp`` and the time step are set here.
"""

from __future__ import annotations

import ctypes
import math
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from fpem.definition import Engine
from fpem.modelfiles.layout import (
    BodyLayout, ModelFileError, SIGNIFICANT_DIGITS, _ROOT_INERTIA, _ROOT_MASS, _Visual,
    _crank_visuals, _header_lines, _liner_visuals, _piston_visuals, _rod_visuals, _round,
    _segment_origin, _vec, body_layout, source_label,
)

__all__ = [
    "EQUALITY_SOLIMP", "EQUALITY_SOLREF", "TIMESTEP", "build_mjcf_string",
]


#: MJCF equality ``solimp``: the stiffest legitimate impedance (docs/validation.md; MuJoCo
#: clamps higher values).
EQUALITY_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)


#: MJCF option ``timestep``, s: the step at which RK4 was measured accurate (docs/validation.md).
TIMESTEP = 1e-5


#: MJCF equality ``solref`` (time constant s, damping ratio): critically damped with the
#: shortest time constant MuJoCo accepts as stable, ``2 * timestep``.  At consistent states
#: solref does not change the result (the floor is set by solimp); during integration it is
#: the Baumgarte-like drift correction of the loop gap, so the fastest stable one is best.
#: A simulation with a larger timestep gets it raised to ``2 * timestep`` by MuJoCo itself.
EQUALITY_SOLREF = (2.0 * TIMESTEP, 1.0)


# --------------------------------------------------------------------------- MJCF

def _mujoco_library():
    """The loaded libmujoco shared library (for its XML-writer precision)."""
    import mujoco

    folder = Path(mujoco.__file__).resolve().parent
    candidates = sorted(folder.glob("libmujoco.so*")) + sorted(folder.glob("libmujoco*.dylib")) \
        + sorted(folder.glob("mujoco*.dll"))
    for candidate in candidates:
        try:
            library = ctypes.CDLL(str(candidate))
            library._mjPRIVATE__set_xml_precision
            library._mjPRIVATE__get_xml_precision
            return library
        except (OSError, AttributeError):
            continue
    raise ModelFileError(
        f"cannot set the XML precision of MuJoCo {mujoco.__version__} (looked for "
        f"_mjPRIVATE__set_xml_precision in {folder}); MjSpec.to_xml writes only 6 significant "
        "digits, which would spoil the model geometry")


@contextmanager
def _xml_precision(digits: int):
    """Let ``MjSpec.to_xml`` write ``digits`` significant digits (it writes 6 by default)."""
    library = _mujoco_library()
    library._mjPRIVATE__get_xml_precision.restype = ctypes.c_int
    previous = library._mjPRIVATE__get_xml_precision()
    library._mjPRIVATE__set_xml_precision(ctypes.c_int(digits))
    try:
        yield
    finally:
        library._mjPRIVATE__set_xml_precision(ctypes.c_int(previous))


def _quat_z(angle: float) -> list[float]:
    return _vec((math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)))


def _mjcf_geom(body, visual: _Visual) -> None:
    import mujoco

    common = dict(name=visual.name, rgba=list(visual.rgba), contype=0, conaffinity=0,
                  group=1 if visual.name.startswith("liner") else 0)
    if visual.kind == "box":
        geom = body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=_vec(visual.size),
                             pos=_vec(visual.start), quat=_quat_z(visual.angle), **common)
    else:
        kind = mujoco.mjtGeom.mjGEOM_CAPSULE if visual.kind == "capsule" \
            else mujoco.mjtGeom.mjGEOM_CYLINDER
        origin = _segment_origin(visual.start, visual.end)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, origin[:3, :3].reshape(-1))
        half_length = float(np.linalg.norm(np.subtract(visual.end, visual.start))) / 2.0
        geom = body.add_geom(type=kind, size=_vec((visual.radius, half_length, 0.0)),
                             pos=_vec(origin[:3, 3]), quat=_vec(quat), **common)
    geom.mass = 0.0
    geom.density = 0.0


def _set_inertial(body, mass, com, inertia) -> None:
    body.explicitinertial = True
    body.mass = _round(mass)
    body.ipos = _vec(com)
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.inertia = _vec(inertia)


def _mjcf_body(parent, body: BodyLayout):
    """Add ``body`` under ``parent`` with its inertia and joint (hinge about z or slide
    along x)."""
    import mujoco

    child = parent.add_body(name=body.name, pos=list(body.position), quat=_quat_z(body.angle))
    _set_inertial(child, body.mass, body.com, body.inertia)
    if body.joint_type == "revolute":
        child.add_joint(name=body.joint, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0])
    else:
        child.add_joint(name=body.joint, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0])
    return child


def _mjcf_spec(engine: Engine):
    """The ``mujoco.MjSpec`` of an engine (docs/models.md)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = engine.name
    spec.compiler.degree = False
    spec.option.gravity = [float(g) for g in engine.gravity]   # [world] gravity, engine frame
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.disableflags = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    spec.visual.headlight.ambient = [0.375, 0.375, 0.375]
    spec.visual.headlight.diffuse = [0.6875, 0.6875, 0.6875]
    spec.stat.extent = _round(2.0 * max(c.rod.length + 2 * engine.crankshaft.radius
                                        for c in engine.cylinders))

    layout = {b.name: b for b in body_layout(engine)}
    root = spec.worldbody.add_body(name="engine")
    _set_inertial(root, _ROOT_MASS, (0.0, 0.0, 0.0), (_ROOT_INERTIA,) * 3)
    for visual in _liner_visuals(engine):
        _mjcf_geom(root, visual)

    crank = _mjcf_body(root, layout["crankshaft"])
    for visual in _crank_visuals(engine):
        _mjcf_geom(crank, visual)

    for cyl in engine.cylinders:
        i = cyl.index
        rod = _mjcf_body(crank, layout[f"rod_{i}"])
        rod.add_site(name=f"rod_{i}_small_end", pos=_vec((cyl.rod.length, 0.0, 0.0)),
                     size=[_round(0.05 * cyl.piston.bore), 0.0, 0.0], group=3)
        for visual in _rod_visuals(engine, i):
            _mjcf_geom(rod, visual)

    for cyl in engine.cylinders:
        i = cyl.index
        piston = _mjcf_body(root, layout[f"piston_{i}"])
        piston.add_site(name=f"piston_{i}_pin", pos=[0.0, 0.0, 0.0],
                        size=[_round(0.05 * cyl.piston.bore), 0.0, 0.0], group=3)
        for visual in _piston_visuals(engine, i):
            _mjcf_geom(piston, visual)

    for cyl in engine.cylinders:
        i = cyl.index
        spec.add_equality(name=f"loop_{i}", type=mujoco.mjtEq.mjEQ_CONNECT,
                          objtype=mujoco.mjtObj.mjOBJ_SITE, name1=f"rod_{i}_small_end",
                          name2=f"piston_{i}_pin", solimp=list(EQUALITY_SOLIMP),
                          solref=list(EQUALITY_SOLREF))

    crank_motor = spec.add_actuator(name="crank_torque", target="crank",
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)
    crank_motor.set_to_motor()
    crank_motor.gear = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    for cyl in engine.cylinders:
        motor = spec.add_actuator(name=f"piston_force_{cyl.index}", target=f"piston_{cyl.index}",
                                  trntype=mujoco.mjtTrn.mjTRN_JOINT)
        motor.set_to_motor()
        motor.gear = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    return spec


def build_mjcf_string(engine: Engine) -> str:
    """The MJCF text of an engine (docs/models.md), built with ``mujoco.MjSpec``.

    The spec is compiled first (a model MuJoCo rejects raises :class:`ModelFileError`),
    then written by ``MjSpec.to_xml`` with :data:`SIGNIFICANT_DIGITS` digits.

    Parameters
    ----------
    engine : Engine

    Returns
    -------
    str
        XML with a header comment naming the engine, its definition file and the units.
    """
    spec = _mjcf_spec(engine)
    try:
        spec.compile()
    except ValueError as exc:
        raise ModelFileError(f"MuJoCo rejects the model of {source_label(engine)}: {exc}") \
            from exc
    with _xml_precision(SIGNIFICANT_DIGITS):
        text = spec.to_xml()
    header = "".join(f"<!-- {line} -->\n" for line in _header_lines(engine, "MJCF"))
    return header + text
