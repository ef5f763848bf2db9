"""Pinocchio reference (reference_sims.pinocchio_engine) against the closed-form FPEM.

Pinocchio is an independent rigid-body solver working on the generated model files; at
consistent states its constrained dynamics must agree with the reduced model to round-off.
Tolerances: the floor is ~1e-15 relative (docs/validation.md); the generated files round every
number to 12 significant digits (fpem.modelfiles), which moves the answers by up to ~1e-11
relative; the issue's gate is 1e-9 of the largest value, well above both floors.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import fpem
from fpem.mechanism.forcelaw import CallableLaw, ConstantInputs
from reference_sims.base import ReferenceError
from reference_sims.pinocchio_engine import PinocchioEngine

from shipped_paths import ENGINE_FILES, ROOT

SOURCES = ("urdf", "mjcf")
#: the issue's gate for accelerations and reactions, relative to the largest value
REL_TOL = 1e-9
N_STATES = 200

_cache: dict = {}


def reference(engine, source):
    """One PinocchioEngine per (engine, source) for the whole module (building costs ms)."""
    key = (engine.source, source)
    if key not in _cache:
        _cache[key] = PinocchioEngine(engine, source)
    return _cache[key]


def random_states(engine, seed=0, n=N_STATES):
    """Crank angles over the full turn with both dead centres of every cylinder, speeds in
    +-400 rad/s, torques in +-500 N m, piston forces in +-20 kN."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-2 * np.pi, 2 * np.pi, n)
    # dead centres: a_i = theta + throw - bank = 0 or pi for every cylinder
    dead = np.concatenate([-engine.arrays.pin_phase, np.pi - engine.arrays.pin_phase, [0.0]])
    theta[:dead.size] = dead
    omega = rng.uniform(-400.0, 400.0, n)
    omega[:3] = [0.0, 400.0, -400.0]
    torque = rng.uniform(-500.0, 500.0, n)
    forces = rng.uniform(-2.0e4, 2.0e4, (n, engine.n_cylinders))
    forces[n // 2:] = np.abs(forces[n // 2:])     # half with pure combustion-like pushes
    return theta, omega, torque, forces


def rel_err(got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape
    assert np.all(np.isfinite(got))
    return np.abs(got - want).max() / np.abs(want).max()


@pytest.mark.parametrize("source", SOURCES)
def test_crank_acceleration_matches_fpem(engine, source):
    ref = reference(engine, source)
    assert ref.name == f"pinocchio-{source}"
    th, om, tq, fo = random_states(engine)
    got = ref.crank_acceleration(th, om, tq, fo)
    want = fpem.crank_acceleration(engine, th, om, tq, fo)
    assert rel_err(got, want) <= REL_TOL


@pytest.mark.parametrize("source", SOURCES)
def test_joint_reactions_match_fpem(engine, source):
    ref = reference(engine, source)
    th, om, tq, fo = random_states(engine, seed=1)
    got = ref.joint_reactions(th, om, tq, fo)
    want = fpem.joint_reactions(engine, th, om, tq, fo)
    for name in ("piston_pin", "crank_pin", "side_thrust", "rod_tension", "main_bearing",
                 "rod_axial_force"):
        err = rel_err(getattr(got, name), getattr(want, name))
        assert err <= REL_TOL, f"{name}: relative error {err:.3e}"


@pytest.mark.parametrize("source", SOURCES)
def test_rod_axial_force_sign_at_tdc(i4, source):
    """Tension > 0 in Pinocchio too: at cylinder 1's TDC at 3000 rpm rod 1 is in tension
    with no gas force and in compression under 20 kN (the values
    tests/mechanism/test_closed_form.py pins by hand)."""
    ref = reference(i4, source)
    forces = np.array([[0.0, 0.0, 0.0, 0.0], [2.0e4, 0.0, 0.0, 0.0]])
    got = ref.joint_reactions(0.0, 100.0 * np.pi, 0.0, forces).rod_axial_force[:, 0]
    want = fpem.joint_reactions(i4, 0.0, 100.0 * np.pi, 0.0, forces).rod_axial_force[:, 0]
    assert got[0] > 3000.0 and got[1] < -16000.0
    assert rel_err(got, want) <= REL_TOL


def test_broadcasting_and_scalars(i4):
    ref = reference(i4, "urdf")
    theta = np.linspace(0, 2 * np.pi, 6).reshape(2, 3)
    forces = np.array([1e3, -2e3, 5e3, 0.0])
    got = ref.crank_acceleration(theta, 300.0, 20.0, forces)
    assert got.shape == (2, 3)
    np.testing.assert_allclose(got, fpem.crank_acceleration(i4, theta, 300.0, 20.0, forces),
                               rtol=0, atol=REL_TOL * np.abs(got).max())
    scalar = ref.crank_acceleration(0.4, 100.0, 0.0, forces)
    assert np.ndim(scalar) == 0
    r = ref.joint_reactions(theta, 300.0, 20.0, forces)
    assert r.piston_pin.shape == (2, 3, 4, 2)
    assert r.side_thrust.shape == (2, 3, 4)
    assert r.main_bearing.shape == (2, 3, 2)
    with pytest.raises(ValueError):
        ref.crank_acceleration(0.0, 0.0, 0.0, np.zeros(3))


def test_inputs_have_the_conventional_signs(lumped):
    """A torque > 0 accelerates the crank; a piston force > 0 (toward the crank) at 90 deg
    after TDC (s' < 0) accelerates it too."""
    ref = reference(lumped, "urdf")
    assert ref.crank_acceleration(0.3, 0.0, 10.0, [0.0]) > 0
    assert ref.crank_acceleration(np.pi / 2, 0.0, 0.0, [1e4]) > 0


@pytest.mark.parametrize("bad", ["theta", "torque", "force"])
def test_nan_input_raises(lumped, bad):
    ref = reference(lumped, "urdf")
    args = {"theta": 0.1, "torque": 0.0, "force": [0.0]}
    args[bad] = np.nan if bad != "force" else [np.nan]
    with pytest.raises(ReferenceError):
        ref.crank_acceleration(args["theta"], 100.0, args["torque"], args["force"])
    with pytest.raises(ReferenceError):
        ref.joint_reactions(args["theta"], 100.0, args["torque"], args["force"])


def test_nan_from_the_law_raises(lumped):
    ref = reference(lumped, "urdf")
    law = CallableLaw(forces=lambda t, th, om: [np.nan if t > 2e-5 else 0.0],
                      torque=lambda t, th, om: 0.0)
    with pytest.raises(ReferenceError):
        ref.simulate(law, 0.0, 100.0, 1e-4)


def test_model_file_that_breaks_the_q_mapping_raises(lumped, tmp_path):
    """A file whose assembled pose is not the mechanism at theta = 0 must be refused."""
    text = reference(lumped, "urdf").model_source.text
    marker = '<joint name="piston_1" type="prismatic">'
    assert marker in text
    head, tail = text.split(marker)
    # move the piston joint origin 1 mm along its axis
    start = tail.index('<origin xyz="') + len('<origin xyz="')
    end = tail.index('"', start)
    xyz = [float(x) for x in tail[start:end].split()]
    xyz[0] += 1e-3
    bad = head + marker + tail[:start] + " ".join(repr(x) for x in xyz) + tail[end:]
    path = tmp_path / "bad.urdf"
    path.write_text(bad)
    with pytest.raises(ReferenceError, match="does not close the loops"):
        PinocchioEngine(lumped, "urdf", model_path=path)


def test_missing_file_raises(lumped, tmp_path):
    with pytest.raises(ReferenceError):
        PinocchioEngine(lumped, "urdf", model_path=tmp_path / "none.urdf")
    with pytest.raises(ValueError):
        PinocchioEngine(lumped, "sdf")


def tight_fpem(engine, law, theta0, omega0, t_eval):
    """The reduced model integrated with DOP853 at rtol = atol = 1e-12 (issue 3)."""
    def rhs(t, x):
        th, om = x
        return [om, float(fpem.crank_acceleration(engine, th, om, law.crank_torque(t, th, om),
                                                  law.piston_forces(t, th, om)))]
    sol = solve_ivp(rhs, (0.0, t_eval[-1]), [theta0, omega0], method="DOP853",
                    t_eval=t_eval, rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y


def test_constant_inputs_built_once_give_the_staged_run():
    """A state-independent law's generalized forces are built once; the same law evaluated
    at every RK stage gives the same run to the last bit."""
    ref = PinocchioEngine(fpem.load_engine(ROOT / "models" / "engines" / "thesis_i4.toml"), source="urdf")
    law = ConstantInputs(4, torque=3.0, forces=(100.0, -50.0, 20.0, 0.0))
    staged = CallableLaw(lambda t, th, om: np.array(law.forces), lambda t, th, om: law.torque)
    fast = ref.simulate(law, 0.3, 200.0, 30 * 1e-5, dt=1e-5, record_every=4)
    slow = ref.simulate(staged, 0.3, 200.0, 30 * 1e-5, dt=1e-5, record_every=4)
    for key in ("time", "theta", "omega", "loop_gap", "energy"):
        np.testing.assert_array_equal(getattr(fast, key), getattr(slow, key))


@pytest.mark.parametrize("stem,source", [("thesis_lumped", "urdf"), ("thesis_i4", "mjcf")])
def test_free_spin_conserves_energy_and_matches_fpem(stem, source):
    """0.05 s at 3000 rpm, no input: RK4 at dt = 1e-5 has a local error ~(omega dt)^5 ~ 1e-12
    rad per step; over 5000 steps the crank angle stays within 1e-9 rad of the tight FPEM
    integration (measured ~3e-13), kinetic energy within 1e-9 relative (measured ~2e-13), loop
    gap within 1e-11 m (measured ~2e-13 m with the Baumgarte correction)."""
    engine = fpem.load_engine([p for p in ENGINE_FILES if p.stem == stem][0])
    ref = reference(engine, source)
    omega0 = 3000.0 * 2 * np.pi / 60
    law = ConstantInputs(engine.n_cylinders)
    traj = ref.simulate(law, 0.3, omega0, 0.05, dt=1e-5, record_every=50)
    assert traj.time.shape == traj.theta.shape == traj.energy.shape == (101,)
    assert traj.time[-1] == pytest.approx(0.05)
    theta, omega = tight_fpem(engine, law, 0.3, omega0, traj.time)
    assert np.abs(traj.theta - theta).max() <= 1e-9
    # the free spin oscillates at 2 omega0: an angle error of 1e-9 rad is a speed error of
    # about 1e-9 * 2 omega0 rad/s
    assert np.abs(traj.omega - omega).max() <= 1e-9 * 2 * omega0
    energy = fpem.kinetic_energy(engine, theta, omega)
    assert np.abs(traj.energy - traj.energy[0]).max() <= 1e-9 * traj.energy[0]
    assert np.abs(traj.energy - energy).max() <= 1e-9 * energy.max()
    assert traj.loop_gap.max() <= 1e-11
    assert traj.info["dt"] == 1e-5 and traj.info["wall_time_s"] > 0


def test_state_dependent_law_is_evaluated_at_every_stage(i4):
    """A smooth law of (t, theta, omega): evaluating it once per step instead of at every RK
    stage would make RK4 first order (error ~1e-4 rad here); per stage it stays within
    1e-9 rad of the tight FPEM integration over 0.02 s (measured ~1e-12 rad)."""
    ref = reference(i4, "urdf")
    phase = i4.arrays.pin_phase
    law = CallableLaw(
        forces=lambda t, th, om: 8e3 * np.cos(th + phase) ** 2 + 2e3 * np.sin(300.0 * t),
        torque=lambda t, th, om: -0.05 * om + 40.0)
    traj = ref.simulate(law, 1.0, 200.0, 0.02, dt=1e-5, record_every=100)
    theta, omega = tight_fpem(i4, law, 1.0, 200.0, traj.time)
    assert np.abs(traj.theta - theta).max() <= 1e-9
    assert np.abs(traj.omega - omega).max() <= 1e-9 * 2 * 200.0
    assert traj.loop_gap.max() <= 1e-11


@pytest.mark.parametrize("source", SOURCES)
def test_an_engine_from_a_dict_needs_no_file(source):
    """An engine built with engine_from_dict has no file anywhere: the model is generated in
    memory, and the dynamics are the reduced model's at the round-off floor."""
    data = fpem.load_engine([p for p in ENGINE_FILES if p.stem == "inline3"][0]).to_dict()
    data["name"] = "dict-three"
    data["crankshaft"]["radius"] = 0.041
    engine = fpem.engine_from_dict(data)
    ref = PinocchioEngine(engine, source)
    assert ref.model_path is None and "generated in memory" in ref.model_source.label
    th, om, tq, fo = random_states(engine, seed=9, n=40)
    assert rel_err(ref.crank_acceleration(th, om, tq, fo),
                   fpem.crank_acceleration(engine, th, om, tq, fo)) <= REL_TOL


@pytest.mark.parametrize("source", SOURCES)
def test_a_file_of_another_engine_is_refused(i4, source):
    """model_path is checked against the definition: the committed file of thesis_i4 passes
    for thesis_i4 and is refused, naming the body and both values, for a heavier rod."""
    path = ROOT / "models" / ("urdf/thesis_i4.urdf" if source == "urdf" else "mjcf/thesis_i4.xml")
    assert PinocchioEngine(i4, source, model_path=path).model_path == path
    heavier = i4.with_changes(rod={"inertia": i4.cylinders[0].rod.inertia * 1.001})
    with pytest.raises(ReferenceError, match="body rod_1 has inertia about z"):
        PinocchioEngine(heavier, source, model_path=path)


@pytest.mark.parametrize("source", SOURCES)
def test_modified_geometry_from_freshly_generated_files(source, tmp_path):
    """An engine outside the shipped set (offset pin, CoM off the rod centre, longer rod,
    unbalanced crank), generated into a temporary folder: still the round-off floor."""
    from fpem.modelfiles import files as modelfiles
    base = fpem.load_engine([p for p in ENGINE_FILES if p.stem == "inline3"][0])
    engine = base.with_changes(rod={"length": 0.162, "com_from_big_end": 0.05},
                               piston={"pin_offset": -0.002},
                               crankshaft={"com_radius": 0.006})
    urdf, mjcf = modelfiles.generate(engine, out_dir=tmp_path)
    ref = PinocchioEngine(engine, source, model_path=urdf if source == "urdf" else mjcf)
    th, om, tq, fo = random_states(engine, seed=3, n=60)
    assert rel_err(ref.crank_acceleration(th, om, tq, fo),
                   fpem.crank_acceleration(engine, th, om, tq, fo)) <= REL_TOL
    got = ref.joint_reactions(th, om, tq, fo)
    want = fpem.joint_reactions(engine, th, om, tq, fo)
    for name in ("piston_pin", "crank_pin", "side_thrust", "rod_tension", "main_bearing"):
        assert rel_err(getattr(got, name), getattr(want, name)) <= REL_TOL, name


def test_continuous_joints_in_the_urdf(i4, tmp_path):
    """URDF ``continuous`` joints become (cos, sin) joints with nq = 2 in Pinocchio
    (Pinocchio's URDF parser); states, dynamics and the unwrapped crank angle must not care."""
    text = reference(i4, "urdf").model_source.text
    assert text.count('type="revolute"') == 1 + i4.n_cylinders
    path = tmp_path / "continuous.urdf"
    path.write_text(text.replace('type="revolute"', 'type="continuous"'))
    ref = PinocchioEngine(i4, "urdf", model_path=path)
    assert ref.model.nq == 1 + 3 * i4.n_cylinders + 1        # 5 angles as (cos, sin) pairs
    th, om, tq, fo = random_states(i4, seed=5, n=40)
    assert rel_err(ref.crank_acceleration(th, om, tq, fo),
                   fpem.crank_acceleration(i4, th, om, tq, fo)) <= REL_TOL
    omega0 = 3000.0 * 2 * np.pi / 60
    law = ConstantInputs(i4.n_cylinders)
    traj = ref.simulate(law, 3.0, omega0, 0.025, dt=1e-5, record_every=100)
    assert traj.theta[-1] > 3.0 + 2 * np.pi                   # more than a turn, unwrapped
    theta, _ = tight_fpem(i4, law, 3.0, omega0, traj.time)
    assert np.abs(traj.theta - theta).max() <= 1e-9


try:
    from hypothesis import given, settings, strategies as st
except ImportError as err:   # a missing dependency must fail, never skip
    raise ImportError("hypothesis is required by tests/test_reference_pinocchio.py") from err


@settings(max_examples=5, deadline=None, derandomize=True)
@given(radius=st.floats(0.02, 0.06), ratio=st.floats(2.6, 4.5), com=st.floats(0.2, 0.8),
       offset=st.floats(-0.004, 0.004), throw2=st.floats(0.0, 360.0),
       bank2=st.floats(-90.0, 90.0), crank_com=st.floats(0.0, 0.01))
def test_random_two_cylinder_layouts(radius, ratio, com, offset, throw2, bank2, crank_com):
    """Random valid two-cylinder geometries, files generated by fpem.modelfiles into a
    temporary folder, URDF and MJCF: the same round-off floor as the shipped engines."""
    import tempfile
    from fpem.modelfiles import files as modelfiles
    length = ratio * radius
    engine = fpem.engine_from_dict({
        "schema": 1, "name": "random-twin", "title": "hypothesis layout",
        "crankshaft": {"radius": radius, "inertia": 0.05, "mass": 5.0, "com_radius": crank_com},
        "rod": {"length": length, "mass": 0.5, "com_from_big_end": com * length,
                "inertia": 0.5 * length ** 2 / 14.0},
        "piston": {"mass": 0.4, "bore": 0.08, "pin_offset": offset},
        "cylinder": [{"throw_deg": 0.0, "axial_position": 0.0},
                     {"throw_deg": throw2, "bank_deg": bank2, "axial_position": 0.05}],
    })
    th, om, tq, fo = random_states(engine, seed=7, n=20)
    want = fpem.joint_reactions(engine, th, om, tq, fo)
    with tempfile.TemporaryDirectory() as tmp:
        urdf, mjcf = modelfiles.generate(engine, out_dir=tmp)
        for path, source in ((urdf, "urdf"), (mjcf, "mjcf")):
            ref = PinocchioEngine(engine, source, model_path=path)
            assert rel_err(ref.crank_acceleration(th, om, tq, fo),
                           fpem.crank_acceleration(engine, th, om, tq, fo)) <= REL_TOL
            got = ref.joint_reactions(th, om, tq, fo)
            for name in ("piston_pin", "crank_pin", "side_thrust", "rod_tension",
                         "main_bearing"):
                assert rel_err(getattr(got, name), getattr(want, name)) <= REL_TOL, name


@pytest.mark.parametrize("source", ["urdf", "mjcf"])
@pytest.mark.parametrize("stem", ["thesis_i4", "single_offset", "v6_60"])
def test_piston_position_from_the_model_file(stem, source):
    """Pinocchio's forward kinematics of the file place each piston pin where the
    convention's closed form (written out here, not fpem's code) puts it."""
    engine = fpem.load_engine(next(p for p in ENGINE_FILES if p.stem == stem))
    ref = PinocchioEngine(engine, source=source)
    theta = np.linspace(-1.0, 7.0, 41).reshape(41, 1)
    r = engine.crankshaft.radius
    a = theta + np.radians([c.throw_deg - c.bank_deg for c in engine.cylinders])
    e = np.array([c.piston.pin_offset for c in engine.cylinders])
    length = np.array([c.rod.length for c in engine.cylinders])
    expected = r * np.cos(a) + np.sqrt(length ** 2 - (e - r * np.sin(a)) ** 2)
    got = ref.piston_position(theta)
    assert got.shape == (41, 1, engine.n_cylinders)
    np.testing.assert_allclose(got[:, 0], expected, rtol=0, atol=1e-11)
