"""Gravity (``[world] gravity``) and a crank unbalance in any direction
(``[crankshaft] com_offset``) in every layer of the mechanism: the closed form and its
compiled kernels, the one-state paths, the control-affine split, the symbolic derivation
(the thesis's procedure with the weights as efforts) and both references (Pinocchio on the
URDF, MuJoCo's exact path on the MJCF, each with its own model's gravity).

Tolerances: the references' floor is ~1e-15 relative; the generated files round every number
to 12 significant digits, which moves the answers by up to ~1e-11 relative
(tests/reference_sims/test_pinocchio.py), so 1e-9 of the largest value is the gate as there.
The compiled and the numpy path evaluate the same expressions (libm's and the kernels' sine
within 1 ulp): 1e-13 relative leaves room for that ulp through a handful of operations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import fpem
from fpem.definition import EngineDefinitionError
from fpem.mechanism import tables
from fpem.mechanism.closed_form import potential_energy
from fpem.mechanism.forcelaw import ConstantInputs
from fpem.mechanism.simulation import simulate_mechanism
from fpem.mechanism.symbolic.numeric import derive
from reference_sims.mujoco_engine import MujocoEngine
from reference_sims.pinocchio_engine import PinocchioEngine

from shipped_paths import ENGINE_FILES

REL_TOL = 1e-9          # the references' gate (module docstring)
PATH_TOL = 1e-13        # compiled against numpy path (module docstring)
G_N = 9.80665
REACTIONS = ("piston_pin", "crank_pin", "side_thrust", "rod_tension", "rod_axial_force",
             "main_bearing")


def with_gravity(engine, gravity=(-3.0, -G_N, 1.0), offset=(0.004, -0.007), mass=8.0):
    """``engine`` with gravity, a crank mass and a crank centre of mass off cylinder 1's pin."""
    d = engine.to_dict()
    d.pop("assumptions", None)
    d["world"] = {"gravity": list(gravity)}
    c = d["crankshaft"]
    c.setdefault("mass", mass)
    c.pop("com_radius", None)
    c["com_offset"] = list(offset)
    c["inertia"] = max(c["inertia"], 2.0 * c["mass"] * (offset[0] ** 2 + offset[1] ** 2))
    return fpem.engine_from_dict(d)


def states(engine, n=24, seed=3):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-2 * np.pi, 2 * np.pi, n), rng.uniform(-400.0, 400.0, n),
            rng.uniform(-200.0, 200.0, n), rng.uniform(-2e4, 2e4, (n, engine.n_cylinders)))


def rel(got, want):
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert got.shape == want.shape and np.all(np.isfinite(got))
    return float(np.abs(got - want).max() / max(np.abs(want).max(), 1e-300))


SHIPPED = [fpem.load_engine(p) for p in ENGINE_FILES]


@pytest.mark.parametrize("base", SHIPPED, ids=[e.name for e in SHIPPED])
def test_gravity_and_unbalance_agree_with_both_references(base):
    """Every shipped engine with gravity and an unbalanced crank: acceleration and every
    reaction against Pinocchio and MuJoCo's exact path, and the compiled, numpy and
    one-state paths and the control-affine split against each other."""
    eng = with_gravity(base)
    th, om, tq, F = states(eng)
    a = fpem.crank_acceleration(eng, th, om, tq, F)
    r = fpem.joint_reactions(eng, th, om, tq, F)
    with tables.numpy_path():
        assert rel(fpem.crank_acceleration(eng, th, om, tq, F), a) < PATH_TOL
        rn = fpem.joint_reactions(eng, th, om, tq, F)
        one = [fpem.crank_acceleration(eng, float(t), float(w), float(q), list(f))
               for t, w, q, f in zip(th, om, tq, F)]
        assert rel(one, a) < PATH_TOL
    one = [fpem.crank_acceleration(eng, float(t), float(w), float(q), list(f))
           for t, w, q, f in zip(th, om, tq, F)]
    assert rel(one, a) < PATH_TOL
    ca = fpem.control_affine(eng, th, om)
    assert rel(ca.f + ca.g_tau * tq + (ca.g_b * F).sum(-1), a) < PATH_TOL
    for key in REACTIONS:
        assert rel(getattr(rn, key), getattr(r, key)) < PATH_TOL, key
    for ref in (PinocchioEngine(eng), MujocoEngine(eng, path="exact")):
        assert rel(ref.crank_acceleration(th, om, tq, F), a) < REL_TOL, ref.name
        rr = ref.joint_reactions(th, om, tq, F)
        for key in REACTIONS:
            assert rel(getattr(r, key), getattr(rr, key)) < REL_TOL, (ref.name, key)


@pytest.mark.parametrize("name", ["thesis_lumped", "single_offset"])
def test_symbolic_derivation_with_gravity(name):
    """The thesis's own procedure, weights as efforts on the centre-of-mass coordinates,
    against the closed form (acceleration and every reaction it gives)."""
    base = next(e for e in SHIPPED if e.source.endswith(f"{name}.toml"))
    eng = with_gravity(base)
    num = derive(eng).numeric()
    th, om, tq, F = states(eng, n=12)
    assert rel(num.crank_acceleration(th, om, tq, F),
               fpem.crank_acceleration(eng, th, om, tq, F)) < 1e-12   # sympy's own order: ~1e-15
    r = fpem.joint_reactions(eng, th, om, tq, F)
    for key, value in num.joint_reactions(th, om, tq, F).items():
        assert rel(getattr(r, key), value) < 1e-12, key


def test_gravity_changes_the_answer_and_only_in_the_plane():
    """Gravity along the crank axis changes nothing; in the plane it does (so the checks
    above can fail), and a crank offset across the pin moves the gravity torque."""
    base = SHIPPED[0]
    th, om, tq, F = states(base)
    a0 = fpem.crank_acceleration(base, th, om, tq, F)
    axial = with_gravity(base, gravity=(0.0, 0.0, -G_N), offset=(0.0, 0.0))
    assert not axial.has_gravity
    assert rel(fpem.crank_acceleration(axial, th, om, tq, F), a0) == 0.0
    on = with_gravity(base)
    assert rel(fpem.crank_acceleration(on, th, om, tq, F), a0) > 1e-6
    across = with_gravity(base, offset=(0.004, 0.007))
    assert rel(fpem.crank_acceleration(across, th, om, tq, F),
               fpem.crank_acceleration(on, th, om, tq, F)) > 1e-7


def test_energy_with_gravity_is_conserved_with_no_input():
    """Kinetic plus potential energy stays constant with no torque and no piston force
    (the potential energy is independent of the dynamics: a wrong gravity torque or a wrong
    potential shows as drift).  rtol 1e-11 over one second: the drift is the integrator's,
    ~1e-10 of E; the potential energy swings by ~2 % of E, so a missing or wrong V is far
    above the bound."""
    eng = with_gravity(next(e for e in SHIPPED if e.source.endswith("thesis_lumped.toml")))
    tr = simulate_mechanism(eng, ConstantInputs(eng.n_cylinders), 0.0, 30.0, 1.0,
                            rtol=1e-11, atol=1e-11, method="DOP853")
    e = np.asarray(tr.energy)
    v = potential_energy(eng, tr.theta)
    assert np.ptp(v) > 1e-2 * abs(e[0])           # gravity matters at this speed
    assert np.abs(e - e[0]).max() < 1e-8 * abs(e[0])


def test_potential_is_minus_the_integral_of_the_gravity_torque():
    """-dV/dtheta equals the gravity part of the generalized force (centred differences,
    h = 1e-5: error ~h^2 |V'''| ~1e-10 of max |dV|)."""
    eng = with_gravity(SHIPPED[0])
    th = np.linspace(0.0, 2 * np.pi, 41)
    h = 1e-5
    dv = -(potential_energy(eng, th + h) - potential_energy(eng, th - h)) / (2 * h)
    ca = fpem.control_affine(eng, th, 0.0)
    q = ca.f / ca.g_tau                               # generalized gravity force at omega = 0
    assert rel(dv, q) < 1e-8


def test_definition_rules():
    base = SHIPPED[0].to_dict()
    base.pop("assumptions", None)
    d = dict(base, crankshaft=dict(base["crankshaft"], com_radius=0.01, com_offset=[0.01, 0.0],
                                   mass=5.0))
    with pytest.raises(EngineDefinitionError, match="com_offset or com_radius, not both"):
        fpem.engine_from_dict(d)
    d = dict(base, world={"gravity": [0.0, -G_N, 0.0]})
    d["crankshaft"] = {k: v for k, v in base["crankshaft"].items() if k != "mass"}
    with pytest.raises(EngineDefinitionError, match="crankshaft.mass: required with"):
        fpem.engine_from_dict(d)
    with pytest.raises(EngineDefinitionError, match="world.gravity: must have 3"):
        fpem.engine_from_dict(dict(base, world={"gravity": [0.0, 1.0]}))
    eng = with_gravity(SHIPPED[0])
    assert fpem.engine_from_dict(eng.to_dict()) == eng
    radius = fpem.engine_from_dict(dict(base, crankshaft=dict(base["crankshaft"], mass=5.0,
                                                              com_radius=0.01)))
    crank = {k: v for k, v in base["crankshaft"].items() if k != "com_radius"}
    offset = fpem.engine_from_dict(dict(base, crankshaft=dict(crank, mass=5.0,
                                                              com_offset=[0.01, 0.0])))
    th, om, tq, F = states(radius)
    # the shorthand is the same crank: the same numbers from the same code
    assert np.array_equal(fpem.crank_acceleration(radius, th, om, tq, F),
                          fpem.crank_acceleration(offset, th, om, tq, F))


@st.composite
def layouts(draw):
    n = draw(st.integers(1, 4))
    radius = draw(st.floats(0.02, 0.08))
    cyl = []
    for i in range(n):
        cyl.append({"throw_deg": 0.0 if i == 0 else draw(st.floats(-180.0, 180.0)),
                    "bank_deg": 0.0 if i == 0 else draw(st.floats(-90.0, 90.0)),
                    "rod": {"length": draw(st.floats(2.5, 4.5)) * radius,
                            "mass": draw(st.floats(0.2, 2.0)),
                            "com_from_big_end": draw(st.floats(0.1, 0.9)) * 2.5 * radius},
                    "piston": {"mass": draw(st.floats(0.2, 2.0)), "bore": 0.08,
                               "pin_offset": draw(st.floats(-0.3, 0.3)) * radius}})
    mass = draw(st.floats(1.0, 20.0))
    # a crank CoM offset of a few nanometres is drawn as none: MuJoCo's model loses it
    # (hypothesis found 7.45e-9 m on a 1 kg crank: the main bearing 4.6e-8 off, the offset's
    # centripetal force, while Pinocchio agrees at 4e-16); offsets from 1e-4 radius on
    cx, cy = ((0.0 if abs(v) < 1e-4 else v) * radius
              for v in (draw(st.floats(-1.0, 1.0)), draw(st.floats(-1.0, 1.0))))
    angle = draw(st.floats(0.0, 2 * math.pi))
    return fpem.engine_from_dict({
        "schema": 1, "name": "random", "title": "random layout",
        "crankshaft": {"radius": radius, "inertia": mass * (cx * cx + cy * cy) + 0.05,
                       "mass": mass, "com_offset": [cx, cy]},
        "rod": {"length": 3.0 * radius, "mass": 1.0}, "piston": {"mass": 1.0, "bore": 0.08},
        "cylinder": cyl,
        "world": {"gravity": [G_N * math.cos(angle), G_N * math.sin(angle), 0.5]}})


@settings(max_examples=15, deadline=None)
@given(engine=layouts(), seed=st.integers(0, 1000))
def test_random_layouts_with_gravity_against_pinocchio_and_mujoco(engine, seed):
    th, om, tq, F = states(engine, n=8, seed=seed)
    a = fpem.crank_acceleration(engine, th, om, tq, F)
    r = fpem.joint_reactions(engine, th, om, tq, F)
    for ref in (PinocchioEngine(engine), MujocoEngine(engine, path="exact")):
        assert rel(ref.crank_acceleration(th, om, tq, F), a) < REL_TOL, ref.name
        rr = ref.joint_reactions(th, om, tq, F)
        for key in ("side_thrust", "main_bearing", "crank_pin"):
            assert rel(getattr(r, key), getattr(rr, key)) < REL_TOL, (ref.name, key)
