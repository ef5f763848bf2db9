"""Generated URDF/MJCF model files: current, reproducible, and equal to the definition.

Every check compares a file, read back by the parser that will use it (yourdfpy, Pinocchio,
MuJoCo), with the engine definition and with docs/models.md.  Numbers in the files are
rounded to 12 significant digits (fpem.model_layout.SIGNIFICANT_DIGITS), so lengths and
masses agree to a relative 5e-13; the tolerances below are that rounding with margin.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from hypothesis import given, settings
from hypothesis import strategies as st

import fpem
from fpem.modelfiles import files as model_files, layout as model_layout
from fpem.modelfiles import mjcf as mjcf_writer, urdf as urdf_writer
from fpem.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]
ENGINE_FILES = sorted((ROOT / "models" / "engines").glob("*.toml"))

#: Relative agreement of a written number with the definition: 12 significant digits.
REL = 2e-12
#: Absolute agreement of direction cosines and positions: an angle up to 2 pi rounded to 12
#: digits is off by up to 3e-12 rad (a bank of 180 deg is written as 3.14159265359).
ABS = 5e-12
#: Loop gap at an assembled pose, m: the rounding of ~0.2 m lengths and angles (ABS) times
#: a rod length.
GAP = 5e-12

REGENERATE = "run `python scripts/generate_models.py` and commit models/urdf and models/mjcf"


def _close(actual, expected, rel=REL, absolute=ABS):
    return np.allclose(actual, expected, rtol=rel, atol=absolute)


def _heights(engine):
    return [c.axial_position or 0.0 for c in engine.cylinders]


def _crank_mass(engine):
    return engine.crankshaft.mass if engine.crankshaft.mass is not None else 1.0


def _docs_q(engine, theta):
    """Joint coordinates of docs/models.md at crank angle theta, keyed by joint name."""
    now, start = fpem.kinematics(engine, theta), fpem.kinematics(engine, 0.0)
    q = {"crank": theta}
    for k, c in enumerate(engine.cylinders):
        q[f"rod_{c.index}"] = float(now.rod_angle[k] - start.rod_angle[k] - theta)
        q[f"piston_{c.index}"] = float(now.piston_position[k] - start.piston_position[k])
    return q


def _pinocchio_q(model, values):
    q = pin.neutral(model)
    for name, value in values.items():
        q[model.joints[model.getJointId(name)].idx_q] = value
    return q


def _mujoco_qpos(model, values):
    qpos = model.qpos0.copy()
    for name, value in values.items():
        qpos[model.joint(name).qposadr[0]] = value
    return qpos


# --------------------------------------------------------------------------- current files

def test_committed_files_are_current(engine):
    """The committed files are exactly what the definition generates today."""
    for path, text in ((model_files.urdf_path(engine, check_current=False),
                        urdf_writer.build_urdf_string(engine)),
                       (model_files.mjcf_path(engine, check_current=False),
                        mjcf_writer.build_mjcf_string(engine))):
        assert path.read_bytes() == text.encode("utf-8"), \
            f"{path.relative_to(ROOT)} is stale: {REGENERATE}"


def test_every_engine_has_its_files():
    stems = {p.stem for p in ENGINE_FILES}
    assert stems == {p.stem for p in (ROOT / "models" / "urdf").glob("*.urdf")}
    assert stems == {p.stem for p in (ROOT / "models" / "mjcf").glob("*.xml")}


def test_generation_is_reproducible(i4, tmp_path):
    first = model_files.generate(i4, out_dir=tmp_path / "a")
    second = model_files.generate(i4, out_dir=tmp_path / "b", stem="thesis_i4")
    assert [p.name for p in first] == ["thesis_i4.urdf", "thesis_i4.xml"]
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes()
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == \
        ["thesis_i4.urdf", "thesis_i4.xml"], "temporary files left behind"


def test_files_state_units_and_relative_source(engine):
    stem = Path(engine.source).stem
    for text in (urdf_writer.build_urdf_string(engine), mjcf_writer.build_mjcf_string(engine)):
        assert f"from models/engines/{stem}.toml;" in text
        assert "Units: SI (m, kg, s, N, N m); angles in radians" in text
        assert str(ROOT) not in text and "/work/" not in text
        assert engine.name in text
    assert '<compiler angle="radian"/>' in mjcf_writer.build_mjcf_string(engine)


def test_number_format_is_fixed():
    assert model_layout._fmt(0.051) == "0.051"
    assert model_layout._fmt(math.cos(math.pi / 2)) == "0"
    assert model_layout._fmt(-0.0) == "0"
    assert model_layout._fmt(1.0 / 3.0) == "0.333333333333"
    assert model_layout._fmt(2e-5) == "2e-05"
    with pytest.raises(model_layout.ModelFileError, match="non-finite"):
        model_layout._fmt(float("nan"))


# --------------------------------------------------------------------------- URDF

def test_urdf_read_back_with_yourdfpy(engine):
    urdf = yourdfpy.URDF.load(str(model_files.urdf_path(engine)), build_scene_graph=False,
                              load_meshes=False)
    robot = urdf.robot
    links = {link.name: link for link in robot.links}
    joints = {joint.name: joint for joint in robot.joints}
    assert set(joints) == {"crank"} | {f"{kind}_{c.index}" for c in engine.cylinders
                                       for kind in ("rod", "piston")}
    assert joints["crank"].type == "revolute" and joints["crank"].parent == "world"
    assert _close(joints["crank"].axis, [0, 0, 1])
    crank = links["crankshaft"].inertial
    assert _close(crank.mass, _crank_mass(engine))
    assert _close(crank.origin[:3, 3], [*engine.crankshaft.com, 0])
    assert _close(crank.inertia[2, 2], engine.crankshaft.inertia_about_com
                  if engine.crankshaft.mass is not None else engine.crankshaft.inertia)
    for c in engine.cylinders:
        rod, piston = joints[f"rod_{c.index}"], joints[f"piston_{c.index}"]
        assert (rod.type, rod.parent, rod.child) == ("revolute", "crankshaft", f"rod_{c.index}")
        assert (piston.type, piston.parent) == ("prismatic", "world")
        assert rod.limit.upper >= 1e6 and rod.limit.lower <= -1e6
        assert piston.limit.upper >= 1.0 and piston.limit.lower <= -1.0
        inertial = links[f"rod_{c.index}"].inertial
        assert _close(inertial.mass, c.rod.mass)
        assert _close(inertial.origin[:3, 3], [c.rod.com_from_big_end, 0, 0])
        assert _close(inertial.inertia[2, 2], c.rod.inertia)
        assert _close(links[f"piston_{c.index}"].inertial.mass, c.piston.mass)
        assert links[f"rod_{c.index}"].visuals and links[f"piston_{c.index}"].visuals


def test_urdf_read_back_with_pinocchio(engine):
    model = pin.buildModelFromUrdf(str(model_files.urdf_path(engine)))
    _check_pinocchio_model(engine, model)


def _check_pinocchio_model(engine, model):
    n = engine.n_cylinders
    assert model.nq == model.nv == 1 + 2 * n
    crank = model.getJointId("crank")
    assert model.joints[crank].shortname() == "JointModelRZ"
    inertia = model.inertias[crank]
    assert _close(inertia.mass, _crank_mass(engine))
    assert _close(inertia.lever, [*engine.crankshaft.com, 0])
    assert _close(inertia.inertia[2, 2], engine.crankshaft.inertia_about_com
                  if engine.crankshaft.mass is not None else engine.crankshaft.inertia)
    start = fpem.kinematics(engine, 0.0)
    r = engine.crankshaft.radius
    for k, c in enumerate(engine.cylinders):
        rod = model.getJointId(f"rod_{c.index}")
        piston = model.getJointId(f"piston_{c.index}")
        assert model.parents[rod] == crank and model.parents[piston] == 0
        assert model.joints[rod].shortname() == "JointModelRZ"
        assert model.joints[piston].shortname() == "JointModelPX"
        # rod joint at the crank pin, rod x along the rod at theta = 0
        placement = model.jointPlacements[rod]
        assert _close(placement.translation,
                      [r * math.cos(c.throw), r * math.sin(c.throw), _heights(engine)[k]])
        rod_direction = c.bank + float(start.rod_angle[k])
        assert _close(placement.rotation[:, 0],
                      [math.cos(rod_direction), math.sin(rod_direction), 0])
        assert _close(model.inertias[rod].mass, c.rod.mass)
        assert _close(model.inertias[rod].lever, [c.rod.com_from_big_end, 0, 0])
        assert _close(model.inertias[rod].inertia[2, 2], c.rod.inertia)
        # piston axis along the bank direction, origin at the pin at theta = 0
        placement = model.jointPlacements[piston]
        assert _close(placement.rotation[:, 0], [math.cos(c.bank), math.sin(c.bank), 0])
        pin_world = start.piston_pin_world[k]
        assert _close(placement.translation, [pin_world[0], pin_world[1], _heights(engine)[k]])
        offset = placement.translation[:2] @ [-math.sin(c.bank), math.cos(c.bank)]
        assert _close(offset, c.piston.pin_offset)
        assert _close(model.inertias[piston].mass, c.piston.mass)
        assert _close(model.inertias[piston].lever, [0, 0, 0])


# --------------------------------------------------------------------------- MJCF

def test_mjcf_read_back_with_mujoco(engine):
    model = mujoco.MjModel.from_xml_path(str(model_files.mjcf_path(engine)))
    # [world] gravity, written with the files' 12 significant digits
    np.testing.assert_allclose(model.opt.gravity, engine.gravity, rtol=1e-11, atol=0)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    root = model.body("engine")
    assert root.parentid[0] == 0 and model.body_jntnum[root.id] == 0
    # explicit inertials: the visual geoms add no mass
    crank = model.body("crankshaft")
    assert _close(crank.mass, _crank_mass(engine))
    assert _close(crank.ipos, [*engine.crankshaft.com, 0])
    assert _close(crank.inertia[2], engine.crankshaft.inertia_about_com
                  if engine.crankshaft.mass is not None else engine.crankshaft.inertia)
    total = _crank_mass(engine) + sum(c.rod.mass + c.piston.mass for c in engine.cylinders)
    assert _close(model.body_mass.sum(), total + 1e-6)
    assert model.jnt_type[model.joint("crank").id] == mujoco.mjtJoint.mjJNT_HINGE
    for c in engine.cylinders:
        i = c.index
        rod, piston = model.body(f"rod_{i}"), model.body(f"piston_{i}")
        assert rod.parentid[0] == crank.id and piston.parentid[0] == root.id
        assert _close(rod.mass, c.rod.mass) and _close(piston.mass, c.piston.mass)
        assert _close(rod.ipos, [c.rod.com_from_big_end, 0, 0])
        assert _close(rod.inertia[2], c.rod.inertia)
        assert _close(piston.ipos, [0, 0, 0])
        inertia = np.sort(rod.inertia)
        assert inertia[0] + inertia[1] >= inertia[2]
        assert _close(model.site(f"rod_{i}_small_end").pos, [c.rod.length, 0, 0])
        assert _close(model.site(f"piston_{i}_pin").pos, [0, 0, 0])
        assert model.jnt_type[model.joint(f"rod_{i}").id] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_type[model.joint(f"piston_{i}").id] == mujoco.mjtJoint.mjJNT_SLIDE
        loop = model.equality(f"loop_{i}")
        assert loop.type[0] == mujoco.mjtEq.mjEQ_CONNECT
        assert model.eq_objtype[loop.id] == mujoco.mjtObj.mjOBJ_SITE
        assert model.site(loop.obj1id[0]).name == f"rod_{i}_small_end"
        assert model.site(loop.obj2id[0]).name == f"piston_{i}_pin"
        assert _close(loop.solimp, mjcf_writer.EQUALITY_SOLIMP)
        assert _close(loop.solref, mjcf_writer.EQUALITY_SOLREF)
        motor = model.actuator(f"piston_force_{i}")
        assert model.joint(motor.trnid[0]).name == f"piston_{i}"
        assert motor.gear[0] == -1.0 and motor.gainprm[0] == 1.0 and not motor.ctrllimited[0]
    motor = model.actuator("crank_torque")
    assert model.joint(motor.trnid[0]).name == "crank" and motor.gear[0] == 1.0

    # joint axes in the world: crank and rods about z, pistons along their bank
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for c in engine.cylinders:
        assert _close(data.xaxis[model.joint(f"piston_{c.index}").id],
                      [math.cos(c.bank), math.sin(c.bank), 0])
        assert _close(data.xaxis[model.joint(f"rod_{c.index}").id], [0, 0, 1])


def test_mjcf_read_back_with_pinocchio(engine):
    model, constraints = pin.buildModelAndLegacyConstraintsFromMJCF(
        str(model_files.mjcf_path(engine)))
    _check_pinocchio_model(engine, model)
    assert len(constraints) == engine.n_cylinders


# --------------------------------------------------------------------------- assembled pose

@pytest.mark.parametrize("theta", [0.0, 1.1, -2.6])
def test_loops_close_in_mujoco(engine, theta):
    """q = 0 is the closed mechanism at theta = 0, and docs/models.md's q(theta) stays closed."""
    model = mujoco.MjModel.from_xml_path(str(model_files.mjcf_path(engine)))
    data = mujoco.MjData(model)
    data.qpos[:] = _mujoco_qpos(model, _docs_q(engine, theta))
    if theta == 0.0:
        assert np.all(data.qpos == 0)
    mujoco.mj_kinematics(model, data)
    kin = fpem.kinematics(engine, theta)
    for k, c in enumerate(engine.cylinders):
        rod_end = data.site(f"rod_{c.index}_small_end").xpos
        piston_pin = data.site(f"piston_{c.index}_pin").xpos
        assert np.linalg.norm(rod_end - piston_pin) < GAP
        assert np.allclose(piston_pin[:2], kin.piston_pin_world[k], atol=GAP)
        assert np.allclose(data.xpos[model.body(f"rod_{c.index}").id][:2],
                           kin.crank_pin_world[k], atol=GAP)


@pytest.mark.parametrize("source", ["urdf", "mjcf"])
@pytest.mark.parametrize("theta", [0.0, 1.1, -2.6])
def test_loops_close_in_pinocchio(engine, source, theta):
    if source == "urdf":
        model = pin.buildModelFromUrdf(str(model_files.urdf_path(engine)))
    else:
        model, _ = pin.buildModelAndLegacyConstraintsFromMJCF(str(model_files.mjcf_path(engine)))
    data = model.createData()
    pin.forwardKinematics(model, data, _pinocchio_q(model, _docs_q(engine, theta)))
    kin = fpem.kinematics(engine, theta)
    for k, c in enumerate(engine.cylinders):
        rod_end = data.oMi[model.getJointId(f"rod_{c.index}")].act(np.array([c.rod.length, 0, 0]))
        piston_pin = data.oMi[model.getJointId(f"piston_{c.index}")].translation
        assert np.linalg.norm(rod_end - piston_pin) < GAP
        assert np.allclose(piston_pin[:2], kin.piston_pin_world[k], atol=GAP)


def test_joint_coordinates_follow_docs_models(engine):
    """fpem.model_layout.joint_coordinates (the mapping the references and the renderer use)
    puts MuJoCo's model of the file where the geometry says, independently of fpem's
    kinematics: crank pin at r (cos, sin)(theta + throw), piston pin on its cylinder axis
    (offset e) at the convention's s = r cos a + sqrt(l^2 - (e - r sin a)^2), rod end on the
    pin; and with the mapped velocities the rod end and the pin move together, along the
    axis.  It broadcasts, and its velocities are omega dq/dtheta."""
    theta = np.array([[0.0, 1.1], [-2.6, 4.0]])
    omega = 250.0
    joints = model_layout.joint_coordinates(engine, theta, omega)
    n = engine.n_cylinders
    assert joints.crank.shape == joints.crank_velocity.shape == (2, 2)
    assert joints.rod.shape == joints.piston.shape == joints.rod_velocity.shape == (2, 2, n)
    model = mujoco.MjModel.from_xml_path(str(model_files.mjcf_path(engine)))
    data = mujoco.MjData(model)
    r = engine.crankshaft.radius
    vel = np.zeros(6)
    for index in np.ndindex(theta.shape):
        th = float(theta[index])
        for k, c in enumerate(engine.cylinders):
            for name, value, rate in (
                    ("crank", joints.crank[index], joints.crank_velocity[index]),
                    (f"rod_{c.index}", joints.rod[index][k], joints.rod_velocity[index][k]),
                    (f"piston_{c.index}", joints.piston[index][k],
                     joints.piston_velocity[index][k])):
                data.qpos[model.joint(name).qposadr[0]] = value
                data.qvel[model.joint(name).dofadr[0]] = rate
        mujoco.mj_forward(model, data)
        for c in engine.cylinders:
            a = th + c.throw - c.bank
            e, length = c.piston.pin_offset, c.rod.length
            axis = np.array([math.cos(c.bank), math.sin(c.bank)])
            normal = np.array([-axis[1], axis[0]])
            pin_site = data.site(f"piston_{c.index}_pin")
            end_site = data.site(f"rod_{c.index}_small_end")
            s = r * math.cos(a) + math.sqrt(length ** 2 - (e - r * math.sin(a)) ** 2)
            assert pin_site.xpos[:2] @ axis == pytest.approx(s, abs=GAP)
            assert pin_site.xpos[:2] @ normal == pytest.approx(e, abs=GAP)
            np.testing.assert_allclose(data.xpos[model.body(f"rod_{c.index}").id][:2],
                                       r * np.array([math.cos(th + c.throw),
                                                     math.sin(th + c.throw)]), atol=GAP)
            assert np.linalg.norm(end_site.xpos - pin_site.xpos) < GAP
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, pin_site.id, vel, 0)
            v_pin = vel[3:5].copy()
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, end_site.id, vel, 0)
            # point speeds ~ r omega = 13 m/s; the file's 12-digit rounding leaves ~1e-11
            np.testing.assert_allclose(vel[3:5], v_pin, rtol=0, atol=1e-9)
            assert abs(v_pin @ normal) < 1e-9
    assert np.all(model_layout.joint_coordinates(engine, 0.0).rod == 0.0)
    assert np.all(model_layout.joint_coordinates(engine, 0.0).piston == 0.0)
    # central difference, step 1e-6 rad: truncation ~1e-12, round-off ~1e-10 of q
    h = 1e-6
    up = model_layout.joint_coordinates(engine, theta + h)
    down = model_layout.joint_coordinates(engine, theta - h)
    assert np.all(joints.crank_velocity == omega)
    np.testing.assert_allclose(joints.rod_velocity, omega * (up.rod - down.rod) / (2 * h),
                               rtol=0, atol=1e-7 * omega)
    np.testing.assert_allclose(joints.piston_velocity,
                               omega * (up.piston - down.piston) / (2 * h),
                               rtol=0, atol=1e-8 * omega)


@pytest.mark.parametrize("source", ["urdf", "mjcf"])
def test_files_reproduce_the_reduced_dynamics(engine, source):
    """Pinocchio on the files gives fpem's crank acceleration (masses, lengths, signs).

    Pinocchio's closed-loop dynamics agree with the exact reduced model to ~1e-15 with exact
    geometry (tests/reference_sims/test_pinocchio.py); the files' 12-digit rounding bounds the agreement here at a
    few 1e-12 (v6_60 is worst, 4e-12), so 1e-10 leaves a margin of 25.
    """
    if source == "urdf":
        model = pin.buildModelFromUrdf(str(model_files.urdf_path(engine)))
    else:
        model, _ = pin.buildModelAndLegacyConstraintsFromMJCF(str(model_files.mjcf_path(engine)))
    model.gravity.setZero()
    model.gravity.linear = np.array(engine.gravity, dtype=float)   # [world] gravity
    data = model.createData()
    theta, omega, torque = 0.7, 150.0, 12.0
    forces = np.linspace(1000.0, 3000.0, engine.n_cylinders)
    kin = fpem.kinematics(engine, theta, omega)
    q = _pinocchio_q(model, _docs_q(engine, theta))
    v = np.zeros(model.nv)
    tau = np.zeros(model.nv)
    index = lambda name: model.joints[model.getJointId(name)].idx_v  # noqa: E731
    v[index("crank")], tau[index("crank")] = omega, torque
    for k, c in enumerate(engine.cylinders):
        v[index(f"rod_{c.index}")] = kin.rod_angular_velocity[k] - omega
        v[index(f"piston_{c.index}")] = kin.piston_velocity[k]
        tau[index(f"piston_{c.index}")] = -forces[k]
    constraints = [pin.RigidConstraintModel(
        pin.ContactType.CONTACT_3D, model, model.getJointId(f"rod_{c.index}"),
        pin.SE3(np.eye(3), np.array([c.rod.length, 0.0, 0.0])),
        model.getJointId(f"piston_{c.index}"), pin.SE3.Identity(),
        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED) for c in engine.cylinders]
    constraint_data = [cm.createData() for cm in constraints]
    pin.initConstraintDynamics(model, data, constraints, constraint_data)
    acceleration = pin.constraintDynamics(model, data, q, v, tau, constraints, constraint_data,
                                          pin.ProximalSettings(1e-13, 1e-13, 1e-10, 3))
    expected = float(fpem.crank_acceleration(engine, theta, omega, torque, forces))
    assert abs(acceleration[index("crank")] - expected) <= 1e-10 * abs(expected)


@st.composite
def _random_engines(draw):
    """Valid engines beyond the shipped ones: any throws, banks, offsets, spacing, rods."""
    radius = draw(st.floats(0.01, 0.08))
    n = draw(st.integers(1, 3))
    angle = st.floats(-360.0, 360.0)
    cylinders = [{"throw_deg": 0.0, "bank_deg": 0.0}] + \
        [{"throw_deg": draw(angle), "bank_deg": draw(angle)} for _ in range(n - 1)]
    if draw(st.booleans()):
        for k, c in enumerate(cylinders):
            c["axial_position"] = 0.03 * k
    offset = draw(st.floats(-0.3, 0.3)) * radius
    length = draw(st.floats(1.5, 4.0)) * (radius + abs(offset))
    crank = {"radius": radius, "inertia": draw(st.floats(0.01, 0.5))}
    if draw(st.booleans()):
        crank.update(mass=draw(st.floats(1.0, 20.0)), com_radius=draw(st.floats(0.0, 0.5))
                     * radius)
        crank["inertia"] += crank["mass"] * crank["com_radius"] ** 2
    return fpem.engine_from_dict({
        "schema": 1, "name": "random", "title": "random", "crankshaft": crank,
        "rod": {"length": length, "mass": draw(st.floats(0.1, 2.0)),
                "com_from_big_end": draw(st.floats(0.0, 1.0)) * length},
        "piston": {"mass": draw(st.floats(0.1, 2.0)), "bore": draw(st.floats(0.03, 0.13)),
                   "pin_offset": offset},
        "cylinder": cylinders})


@settings(max_examples=15, deadline=None)
@given(engine=_random_engines(), theta=st.floats(-7.0, 7.0))
def test_random_engines_assemble(engine, theta):
    """Any valid definition gives files whose loops close along docs/models.md's q(theta)."""
    values = _docs_q(engine, theta)
    kin = fpem.kinematics(engine, theta)
    model = mujoco.MjModel.from_xml_string(mjcf_writer.build_mjcf_string(engine))
    data = mujoco.MjData(model)
    data.qpos[:] = _mujoco_qpos(model, values)
    mujoco.mj_kinematics(model, data)
    robot = pin.buildModelFromXML(urdf_writer.build_urdf_string(engine))
    robot_data = robot.createData()
    pin.forwardKinematics(robot, robot_data, _pinocchio_q(robot, values))
    for k, c in enumerate(engine.cylinders):
        gap = data.site(f"rod_{c.index}_small_end").xpos - data.site(f"piston_{c.index}_pin").xpos
        assert np.linalg.norm(gap) < GAP
        assert np.allclose(data.site(f"piston_{c.index}_pin").xpos[:2], kin.piston_pin_world[k],
                           atol=GAP)
        rod_end = robot_data.oMi[robot.getJointId(f"rod_{c.index}")].act(
            np.array([c.rod.length, 0.0, 0.0]))
        piston_pin = robot_data.oMi[robot.getJointId(f"piston_{c.index}")].translation
        assert np.linalg.norm(rod_end - piston_pin) < GAP


def test_mujoco_terms_reproduce_the_reduced_dynamics(engine):
    """MuJoCo's own mass matrix, bias forces, site Jacobians and actuators (gear signs) give
    fpem's crank acceleration when the loops are closed exactly (KKT), free of constraint
    softness.  docs/validation.md gives a floor of 3e-15 for this path with exact geometry; the 12-digit
    rounding of the files bounds it at a few 1e-12, so 1e-10 as above."""
    model = mujoco.MjModel.from_xml_path(str(model_files.mjcf_path(engine)))
    data = mujoco.MjData(model)
    theta, omega, torque = -1.9, 220.0, -30.0
    forces = np.linspace(2500.0, -400.0, engine.n_cylinders)
    kin = fpem.kinematics(engine, theta, omega)
    data.qpos[:] = _mujoco_qpos(model, _docs_q(engine, theta))
    velocity = {"crank": omega}
    for k, c in enumerate(engine.cylinders):
        velocity[f"rod_{c.index}"] = kin.rod_angular_velocity[k] - omega
        velocity[f"piston_{c.index}"] = kin.piston_velocity[k]
        data.ctrl[model.actuator(f"piston_force_{c.index}").id] = forces[k]
    for name, value in velocity.items():
        data.qvel[model.joint(name).dofadr[0]] = value
    data.ctrl[model.actuator("crank_torque").id] = torque
    mujoco.mj_forward(model, data)
    nv = model.nv
    mass_matrix = np.zeros((nv, nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    rows, rates = [], []
    for c in engine.cylinders:
        jacobian, jacobian_rate = np.zeros((3, nv)), np.zeros((3, nv))
        for sign, site_name in ((1.0, f"rod_{c.index}_small_end"), (-1.0, f"piston_{c.index}_pin")):
            site = model.site(site_name)
            jp, jd = np.zeros((3, nv)), np.zeros((3, nv))
            mujoco.mj_jacSite(model, data, jp, None, site.id)
            mujoco.mj_jacDot(model, data, jd, None, data.site_xpos[site.id], site.bodyid[0])
            jacobian += sign * jp
            jacobian_rate += sign * jd
        rows.append(jacobian[:2])          # the loops are planar: z rows vanish
        rates.append(jacobian_rate[:2] @ data.qvel)
    jacobian, rate = np.vstack(rows), np.concatenate(rates)
    m = jacobian.shape[0]
    kkt = np.block([[mass_matrix, jacobian.T], [jacobian, np.zeros((m, m))]])
    rhs = np.concatenate([data.qfrc_actuator - data.qfrc_bias, -rate])
    acceleration = np.linalg.solve(kkt, rhs)[:nv]
    expected = float(fpem.crank_acceleration(engine, theta, omega, torque, forces))
    crank = model.joint("crank").dofadr[0]
    assert abs(acceleration[crank] - expected) <= 1e-10 * abs(expected)


# --------------------------------------------------------------------------- paths and CLI

def test_committed_paths(i4):
    assert model_files.urdf_path(i4) == ROOT / "models" / "urdf" / "thesis_i4.urdf"
    assert model_files.mjcf_path(i4) == ROOT / "models" / "mjcf" / "thesis_i4.xml"


def test_paths_refuse_a_modified_engine(i4):
    modified = i4.with_changes(rod={"length": 0.16})
    with pytest.raises(model_layout.ModelFileError, match="thesis_i4.urdf: stale"):
        model_files.urdf_path(modified)
    with pytest.raises(model_layout.ModelFileError, match="thesis_i4.xml: stale"):
        model_files.mjcf_path(modified)


def test_paths_name_the_missing_file(i4):
    data = i4.to_dict()
    data["name"] = "not-shipped"
    engine = fpem.engine_from_dict(data)
    with pytest.raises(model_layout.ModelFileError, match=r"models/urdf/not_shipped\.urdf"):
        model_files.urdf_path(engine)
    with pytest.raises(model_layout.ModelFileError, match=r"models/mjcf/not_shipped\.xml"):
        model_files.mjcf_path(engine)


def test_generate_refuses_a_file_as_folder(i4, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(model_layout.ModelFileError, match="not a folder"):
        model_files.generate(i4, out_dir=blocker)
    with pytest.raises(model_layout.ModelFileError, match="stem"):
        model_files.generate(i4, out_dir=tmp_path, stem="a/b")


def test_cli_generate(tmp_path, capsys):
    source = ROOT / "models" / "engines" / "single_offset.toml"
    assert cli_main(["generate", str(source), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    for name in ("single_offset.urdf", "single_offset.xml"):
        written = tmp_path / "out" / name
        assert f"wrote {written}" in printed
        committed = ROOT / "models" / ("urdf" if name.endswith("urdf") else "mjcf") / name
        assert written.read_bytes() == committed.read_bytes()


def test_cli_generate_bad_file(tmp_path, capsys):
    missing = tmp_path / "no_such_engine.toml"
    assert cli_main(["generate", str(missing), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no_such_engine.toml" in err and "no such file" in err
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- rendering

def test_render_png(i4, tmp_path):
    from fpem.modelfiles.render import render_png

    path = render_png(i4, tmp_path / "i4.png", width=160, height=120)
    content = path.read_bytes()
    assert content[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", content[16:24])
    assert (width, height) == (160, 120)
    from matplotlib import image as mpimage
    pixels = mpimage.imread(path)[..., :3]
    background = pixels[0, 0]
    covered = np.mean(np.any(np.abs(pixels - background) > 0.08, axis=-1))
    assert 0.05 < covered < 0.9, f"the engine covers {covered:.0%} of the picture"
    with pytest.raises(ValueError, match="positive"):
        render_png(i4, tmp_path / "bad.png", width=0)
