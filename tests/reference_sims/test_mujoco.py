"""MuJoCo reference (reference_sims.mujoco_engine) against the closed-form FPEM.

Tolerances, each in units of the largest reference value over the compared states:

- exact path (hard KKT system from MuJoCo's own terms): 1e-10 of max|theta''| and 1e-9 of
  the largest loop force.  Its floor is the 12-significant-digit rounding of the model
  files (docs/models.md: about 4e-12 relative at worst, v6_60); the 1e-10 leaves 25x.
- soft path (MuJoCo's own constrained dynamics): 3e-4 of max|theta''| (the issue's target;
  docs/validation.md: a measured floor of about 1.1e-4 at the stiffest solimp 0.9999).  Why
  the reactions get the same relative tolerance: MuJoCo regularises each constraint row by
  R = (1 - d)/d * A_ii with the impedance d = 0.9999, so each loop force falls short of
  the rigid one by a fraction of order 1 - d = 1e-4 of the force the loop carries, and
  every other reaction (Newton on the rod, piston, crankshaft) inherits errors of that
  order of the largest loop force F_max.  Per-cylinder reactions: 3e-4 F_max; the main
  bearing sums N crank-pin forces, each with its own error: N * 3e-4 F_max.
- time simulation: the soft acceleration error |d theta''| <= 3e-4 A (A = max|theta''| on
  the tight FPEM trajectory) integrates, in the worst (coherent) case, to
  |d omega| <= 3e-4 A t and |d theta| <= 3e-4 A t^2 / 2; RK4 at dt = 1e-5 adds far less
  (1e-9 rad allowed; the FPEM's own RK4 reaches ~3e-10 rad over 1 s, docs/validation.md).
  Runs last 0.01 s from 0.5 rad before a firing TDC (through the peak of the gas force).
  Writing ctrl once per step instead of at every RK stage errs by 1.7e-4 rad and
  2.9e-2 rad/s there (measured, thesis_i4), above the bounds 6.2e-5 rad and 1.2e-2 rad/s:
  the test sees the difference.
"""

from __future__ import annotations

import functools
from pathlib import Path

import mujoco
import numpy as np
import pytest

import fpem
from fpem.interfaces import is_state_independent
from fpem.mechanism.forcelaw import CallableLaw, ConstantInputs, SyntheticGasForce
from fpem.mechanism.phasing import firing_angles, tdc_angles
from fpem.mechanism.simulation import simulate_mechanism
from reference_sims.base import ReferenceError, ReferenceReactions
from reference_sims.mujoco_engine import STATE_GAP_TOL, MujocoEngine
from shipped_paths import ROOT

ENGINES = sorted((Path(__file__).resolve().parents[2] / "models" / "engines").glob("*.toml"))
N_STATES = 200
EXACT_ACC_TOL = 1e-10      # x max|theta''|: model-file rounding floor ~4e-12
EXACT_FORCE_TOL = 1e-9     # x F_max
SOFT_TOL = 3e-4            # x max|theta''| and x F_max: MuJoCo soft floor ~1.1e-4


@functools.lru_cache(maxsize=None)
def _engine(stem: str) -> fpem.Engine:
    return fpem.load_engine(next(p for p in ENGINES if p.stem == stem))


@functools.lru_cache(maxsize=None)
def _reference(stem: str, path: str) -> MujocoEngine:
    return MujocoEngine(_engine(stem), path=path)


def _states(engine: fpem.Engine, n: int = N_STATES, seed: int = 0):
    """Random states over the full turn plus every cylinder's exact dead centres."""
    rng = np.random.default_rng(seed)
    a = engine.arrays
    tdc = tdc_angles(engine)
    bdc = np.pi + np.arcsin(a.pin_offset / (a.rod_length - a.radius)) - a.pin_phase
    special = np.concatenate([[0.0, np.pi, 2 * np.pi, -np.pi], tdc, bdc])
    theta = np.concatenate([special, rng.uniform(0.0, 2 * np.pi, n - special.size)])
    omega = rng.uniform(-400.0, 400.0, n)
    torque = rng.uniform(-500.0, 500.0, n)
    forces = rng.uniform(-5e3, 20e3, (n, engine.n_cylinders))
    return theta, omega, torque, forces


def _loop_force_max(r: fpem.JointReactions) -> float:
    return float(np.abs(r.piston_pin).max())


stems = pytest.mark.parametrize("stem", [p.stem for p in ENGINES])


# --------------------------------------------------------------------------- model and states

@stems
def test_names_and_equality_settings_kept(stem):
    ref = _reference(stem, "soft")
    assert ref.name == "mujoco-soft" and _reference(stem, "exact").name == "mujoco-exact"
    assert ref.model_path is None and "generated in memory" in ref.model_source.label
    m = ref.model
    # the file's settings, not overridden (docs/models.md: solref 2e-5 1, solimp 0.9999 ...)
    assert np.allclose(m.eq_solimp[:, :2], 0.9999, rtol=0, atol=1e-12)
    assert np.allclose(m.eq_solref, [2e-5, 1.0], rtol=1e-12, atol=0)


@stems
def test_consistent_states_close_the_loops(stem):
    """Loop residual (positions and velocities of both sites of each connect) first."""
    engine = _engine(stem)
    ref = _reference(stem, "soft")
    theta, omega, _, _ = _states(engine)
    qpos, qvel = ref.state(theta, omega)
    assert qpos.shape == (theta.size, ref.model.nq) and qvel.shape == (theta.size, ref.model.nv)
    r = engine.crankshaft.radius
    for k in range(theta.size):
        gap, vgap = ref.loop_gaps(qpos[k], qvel[k])
        assert gap.shape == vgap.shape == (engine.n_cylinders,)
        assert gap.max() <= STATE_GAP_TOL * r
        # relative velocity of the two pins: rounding of the file, << r |omega|
        assert vgap.max() <= 1e-9 * r * max(abs(omega[k]), 1.0)
    # and the residual is not trivially zero: a wrong piston coordinate opens the loop
    q_bad = qpos[7].copy()
    q_bad[ref._pis_qpos[0]] += 1e-6
    assert ref.loop_gaps(q_bad)[0][0] == pytest.approx(1e-6, rel=1e-6)


@pytest.mark.parametrize("path", ["soft", "exact"])
def test_state_off_the_velocity_constraint_raises(path, monkeypatch):
    """The pointwise paths check J qvel = 0, not only the position gap: a rod speed off by
    1e-3 rad/s (the loop ends then move apart at ~1e-4 m/s) must raise, while the same
    state with the mapped velocities passes."""
    ref = _reference("thesis_i4", path)
    theta, omega, torque, forces = np.array([0.3]), np.array([200.0]), 0.0, np.zeros((1, 4))
    ref.crank_acceleration(theta, omega, torque, forces)          # consistent: no error
    good = ref.state

    def bad_state(th, om):
        qpos, qvel = good(th, om)
        qvel[:, ref._rod_dof[1]] += 1e-3
        return qpos, qvel
    monkeypatch.setattr(ref, "state", bad_state)
    with pytest.raises(ReferenceError, match="velocity constraint"):
        ref.crank_acceleration(theta, omega, torque, forces)
    with pytest.raises(ReferenceError, match="velocity constraint"):
        ref.joint_reactions(theta, omega, torque, forces)


# --------------------------------------------------------------------------- crank acceleration

@stems
@pytest.mark.parametrize("path, tol", [("exact", EXACT_ACC_TOL), ("soft", SOFT_TOL)])
def test_crank_acceleration_matches_fpem(stem, path, tol):
    engine = _engine(stem)
    theta, omega, torque, forces = _states(engine)
    expected = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    got = _reference(stem, path).crank_acceleration(theta, omega, torque, forces)
    assert got.shape == expected.shape
    scale = np.abs(expected).max()
    assert np.abs(got - expected).max() <= tol * scale


@stems
def test_soft_path_is_soft(stem):
    """The soft path is MuJoCo's own qacc, not the KKT solution in disguise: it shows
    MuJoCo's floor (1 - d = 1e-4 of the constraint-borne part), orders above the exact one."""
    engine = _engine(stem)
    theta, omega, torque, forces = _states(engine, n=40, seed=3)
    expected = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    soft = _reference(stem, "soft").crank_acceleration(theta, omega, torque, forces)
    assert np.abs(soft - expected).max() > 1e-7 * np.abs(expected).max()


def test_broadcasting_like_fpem():
    engine = _engine("thesis_i4")
    ref = _reference("thesis_i4", "exact")
    theta = np.linspace(0.0, 6.0, 3)[:, None]
    omega = np.array([-200.0, 0.0, 150.0, 400.0])
    forces = np.array([1e4, -2e3, 5e3, 0.0])
    got = ref.crank_acceleration(theta, omega, 30.0, forces)
    expected = fpem.crank_acceleration(engine, theta, omega, 30.0, forces)
    assert got.shape == expected.shape == (3, 4)
    assert np.abs(got - expected).max() <= EXACT_ACC_TOL * np.abs(expected).max()
    r = ref.joint_reactions(theta, omega, 30.0, forces)
    assert r.piston_pin.shape == (3, 4, 4, 2) and r.crank_pin.shape == (3, 4, 4, 2)
    assert r.side_thrust.shape == r.rod_tension.shape == (3, 4, 4)
    assert r.main_bearing.shape == (3, 4, 2)
    scalar = ref.crank_acceleration(0.3, 100.0, 0.0, forces)
    assert np.shape(scalar) == ()
    with pytest.raises(ValueError, match="trailing axis"):
        ref.crank_acceleration(0.3, 100.0, 0.0, forces[:3])


def _random_engine(rng: np.random.Generator, n: int) -> fpem.Engine:
    """A random valid layout: banks, throws, pin offsets, rod CoMs and an unbalanced crank."""
    radius = rng.uniform(0.02, 0.06)
    cylinders = []
    for i in range(n):
        length = radius * rng.uniform(2.6, 4.0)
        cylinders.append({
            "throw_deg": float(rng.uniform(0, 360)) if i else 0.0,   # cylinder 1: reference
            "bank_deg": float(rng.uniform(-90, 90)) if i else 0.0,
            "axial_position": float(rng.uniform(-0.1, 0.1)),
            "rod": {"length": length, "mass": rng.uniform(0.2, 0.9),
                    "com_from_big_end": length * rng.uniform(0.2, 0.6),
                    "inertia": rng.uniform(2e-4, 3e-3)},
            "piston": {"mass": rng.uniform(0.2, 0.7), "bore": rng.uniform(0.06, 0.1),
                       "pin_offset": rng.uniform(-0.3, 0.3) * (length - radius) * 0.05},
        })
    mass = rng.uniform(2.0, 15.0)
    com = rng.uniform(0.0, 0.5) * radius
    return fpem.engine_from_dict({
        "schema": 1, "name": "random-engine", "title": "random layout (test)",
        "crankshaft": {"radius": radius, "mass": mass, "com_radius": com,
                       "inertia": mass * com ** 2 + rng.uniform(0.01, 0.2)},
        "rod": {"length": 4 * radius, "mass": 0.5},
        "piston": {"mass": 0.4, "bore": 0.08},
        "cylinder": cylinders,
    })


@pytest.mark.parametrize("seed, n", [(11, 1), (12, 2), (13, 3), (14, 5)])
def test_exact_path_on_random_geometry(tmp_path, seed, n):
    """Freshly generated files of random layouts (fpem.modelfiles.generate): the exact path
    reproduces the reduced dynamics and its reactions at the file-rounding floor."""
    from fpem.modelfiles.files import generate
    rng = np.random.default_rng(seed)
    engine = _random_engine(rng, n)
    mjcf = [p for p in generate(engine, out_dir=tmp_path, stem="random") if p.suffix == ".xml"]
    ref = MujocoEngine(engine, path="exact", model_path=mjcf[0])
    theta, omega, torque, forces = _states(engine, n=60, seed=seed)
    expected = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    got = ref.crank_acceleration(theta, omega, torque, forces)
    assert np.abs(got - expected).max() <= EXACT_ACC_TOL * np.abs(expected).max()
    r_exp = fpem.joint_reactions(engine, theta, omega, torque, forces)
    errors = _reaction_errors(ref.joint_reactions(theta, omega, torque, forces), r_exp)
    f_max = _loop_force_max(r_exp)
    assert max(errors.values()) <= EXACT_FORCE_TOL * f_max, errors


# --------------------------------------------------------------------------- reactions

def _reaction_errors(got: ReferenceReactions, expected: fpem.JointReactions):
    return {
        "piston_pin": np.abs(got.piston_pin - expected.piston_pin).max(),
        "crank_pin": np.abs(got.crank_pin - expected.crank_pin).max(),
        "side_thrust": np.abs(got.side_thrust - expected.side_thrust).max(),
        "rod_tension": np.abs(got.rod_tension - expected.rod_tension).max(),
        "main_bearing": np.abs(got.main_bearing - expected.main_bearing).max(),
        "rod_axial_force": np.abs(got.rod_axial_force - expected.rod_axial_force).max(),
    }


@stems
@pytest.mark.parametrize("path", ["exact", "soft"])
def test_joint_reactions_match_fpem(stem, path):
    engine = _engine(stem)
    theta, omega, torque, forces = _states(engine, seed=1)
    expected = fpem.joint_reactions(engine, theta, omega, torque, forces)
    got = _reference(stem, path).joint_reactions(theta, omega, torque, forces)
    f_max = _loop_force_max(expected)
    errors = _reaction_errors(got, expected)
    n = engine.n_cylinders
    if path == "exact":
        tol = {k: EXACT_FORCE_TOL * f_max for k in errors}
    else:
        tol = {k: SOFT_TOL * f_max for k in errors}
        tol["main_bearing"] = n * SOFT_TOL * f_max
    bad = {k: f"{errors[k] / f_max:.3e} F_max > {tol[k] / f_max:.1e}" for k in errors
           if not errors[k] <= tol[k]}
    assert not bad, bad


@pytest.mark.parametrize("stem", ["single_offset", "v6_60"])
def test_reactions_agree_with_mujoco_rne(stem):
    """The Newton-equation reactions equal MuJoCo's own ``mj_rnePostConstraint``:
    ``cfrc_int`` of a rod is the force of the crank on it, of the crankshaft the main
    bearing force (its subtree: crank and rods), of a piston the joint force whose
    transverse part is the side thrust.  Same accelerations, so rounding only."""
    engine = _engine(stem)
    ref = _reference(stem, "soft")
    theta, omega, torque, forces = _states(engine, n=20, seed=5)
    got = ref.joint_reactions(theta, omega, torque, forces)
    qpos, qvel = ref.state(theta, omega)
    m = ref.model
    d = mujoco.MjData(m)
    a = engine.arrays
    cb, sb = np.asarray(a.cos_bank), np.asarray(a.sin_bank)
    f_max = np.abs(got.piston_pin).max()
    for k in range(theta.size):
        d.qpos[:] = qpos[k]
        d.qvel[:] = qvel[k]
        d.ctrl[ref._act_tau] = torque[k]
        d.ctrl[ref._act_f] = forces[k]
        mujoco.mj_forward(m, d)
        mujoco.mj_rnePostConstraint(m, d)
        rod = d.cfrc_int[ref._rod_body, 3:5]
        crank_pin = np.stack([cb * rod[:, 0] + sb * rod[:, 1],
                              -sb * rod[:, 0] + cb * rod[:, 1]], axis=-1)
        assert np.abs(crank_pin - got.crank_pin[k]).max() <= 1e-9 * f_max
        assert np.abs(d.cfrc_int[ref._crank_body, 3:5] - got.main_bearing[k]).max() \
            <= 1e-9 * f_max
        pis = d.cfrc_int[ref._pis_body, 3:5]
        side = -sb * pis[:, 0] + cb * pis[:, 1]
        assert np.abs(side - got.side_thrust[k]).max() <= 1e-9 * f_max


@pytest.mark.parametrize("path,tol", [("exact", EXACT_FORCE_TOL), ("soft", SOFT_TOL)])
def test_rod_axial_force_sign_at_tdc(path, tol):
    """Tension > 0 in MuJoCo too: at cylinder 1's TDC at 3000 rpm rod 1 of the thesis I4 is
    in tension with no gas force and in compression under 20 kN (the values
    tests/mechanism/test_closed_form.py pins by hand)."""
    engine = _engine("thesis_i4")
    forces = np.array([[0.0, 0.0, 0.0, 0.0], [2.0e4, 0.0, 0.0, 0.0]])
    got = _reference("thesis_i4", path).joint_reactions(0.0, 100.0 * np.pi, 0.0, forces)
    want = fpem.joint_reactions(engine, 0.0, 100.0 * np.pi, 0.0, forces)
    axial = got.rod_axial_force[:, 0]
    assert axial[0] > 3000.0 and axial[1] < -16000.0
    assert np.abs(axial - want.rod_axial_force[:, 0]).max() <= tol * _loop_force_max(want)


@pytest.mark.parametrize("stem", ["single_offset", "flat_twin"])
def test_static_equilibrium_reactions(stem):
    """Physics, not fpem: at rest (omega = 0) under piston forces and the crank torque that
    holds them (found from the reference itself: theta'' is affine in the torque), every
    body is in equilibrium.  So each rod is a two-force member: the force of the rod on the
    piston points along the rod (crank pin to piston pin), its axial component balances
    the gas force, the crank exerts the same force on the rod, the wall takes the
    transverse part, the rod's net force (tension) is 0 and the main bearing carries the
    sum of the crank-pin forces."""
    engine = _engine(stem)
    ref = _reference(stem, "exact")
    n = engine.n_cylinders
    a = engine.arrays
    forces = np.linspace(8e3, 1.5e4, n)
    for theta in (0.8, 2.0, 4.1):
        a0 = ref.crank_acceleration(theta, 0.0, 0.0, forces)
        a1 = ref.crank_acceleration(theta, 0.0, 1.0, forces)
        tau = -a0 / (a1 - a0)
        assert abs(ref.crank_acceleration(theta, 0.0, tau, forces)) <= 1e-9 * abs(a1 - a0)
        r = ref.joint_reactions(theta, 0.0, tau, forces)
        f_max = forces.max()
        # rod direction in the cylinder frame from the geometry (eq. 1.1 construction)
        ang = theta + a.pin_phase
        u = a.pin_offset - a.radius * np.sin(ang)
        c = np.sqrt(a.rod_length ** 2 - u ** 2)
        assert np.allclose(r.piston_pin[:, 0], forces, rtol=0, atol=1e-9 * f_max)
        assert np.allclose(r.piston_pin[:, 1], forces * u / c, rtol=0, atol=1e-9 * f_max)
        assert np.allclose(r.crank_pin, r.piston_pin, rtol=0, atol=1e-9 * f_max)
        assert np.allclose(r.side_thrust, -r.piston_pin[:, 1], rtol=0, atol=1e-9 * f_max)
        assert np.allclose(r.rod_tension, 0.0, rtol=0, atol=1e-9 * f_max)
        # a two-force member pushed by the gas: compression, the full |R| along the rod
        assert np.allclose(r.rod_axial_force, -np.hypot(forces, forces * u / c), rtol=0,
                           atol=1e-9 * f_max)
        cb, sb = np.asarray(a.cos_bank), np.asarray(a.sin_bank)
        world = np.stack([cb * r.crank_pin[:, 0] - sb * r.crank_pin[:, 1],
                          sb * r.crank_pin[:, 0] + cb * r.crank_pin[:, 1]], axis=-1)
        assert np.allclose(r.main_bearing, world.sum(axis=0), rtol=0, atol=1e-9 * f_max)


# --------------------------------------------------------------------------- simulation

@stems
def test_simulation_with_gas_force_matches_tight_fpem(stem):
    engine = _engine(stem)
    ref = _reference(stem, "soft")
    law = SyntheticGasForce(engine, torque=-20.0)
    t_end = 0.01
    theta0 = float(firing_angles(engine)[0]) - 0.5     # a firing inside the run
    omega0 = 3000.0 * 2 * np.pi / 60
    traj = ref.simulate(law, theta0, omega0, t_end, dt=1e-5, record_every=50)
    assert traj.time[0] == 0.0 and traj.time[-1] == pytest.approx(t_end, abs=1e-12)
    assert traj.theta.shape == traj.omega.shape == traj.loop_gap.shape == traj.energy.shape
    tight = simulate_mechanism(engine, law, theta0, omega0, traj.time[-1], t_eval=traj.time,
                               rtol=1e-12, atol=1e-12)
    alpha = np.array([fpem.crank_acceleration(engine, th, om, law.crank_torque(t, th, om),
                                              law.piston_forces(t, th, om))
                      for t, th, om in zip(tight.time, tight.theta, tight.omega)])
    a_max = np.abs(alpha).max()
    t = traj.time
    assert np.all(np.abs(traj.theta - tight.theta) <= SOFT_TOL * a_max * t ** 2 / 2 + 1e-9)
    assert np.all(np.abs(traj.omega - tight.omega) <= SOFT_TOL * a_max * t + 1e-7)
    # loop gap: far below the divergence limit, and the first sample is closed
    assert traj.loop_gap[0] <= STATE_GAP_TOL * engine.crankshaft.radius
    assert traj.loop_gap.max() <= 1e-6 * engine.crankshaft.radius
    e0 = fpem.kinetic_energy(engine, theta0, omega0)
    if not engine.has_gravity:
        # with [world] gravity MuJoCo's energy adds its potential, whose zero is its own
        # (mj_energyPos); T + V is checked for conservation in tests/mechanism/test_gravity.py
        assert traj.energy[0] == pytest.approx(float(e0), rel=1e-9)
    assert traj.info["dt"] == 1e-5 and traj.info["integrator"].startswith("RK4")


def test_free_spin_conserves_energy():
    """No input: the kinetic energy J(theta) omega^2 / 2 is constant.  Its relative error
    from the soft floor is at most 2 |d omega| / omega at the states where J is the same,
    so the bound is 2 * 3e-4 * A * t / omega_min (A = max|theta''| of the free spin)."""
    engine = _engine("thesis_i4")
    t_end = 0.02
    traj = _reference("thesis_i4", "soft").simulate(ConstantInputs(4), 0.0, 314.159, t_end,
                                                    record_every=100)
    alpha = fpem.crank_acceleration(engine, traj.theta, traj.omega, 0.0, np.zeros(4))
    bound = 2 * SOFT_TOL * np.abs(alpha).max() * t_end / traj.omega.min()
    drift = np.abs(traj.energy / traj.energy[0] - 1.0).max()
    assert drift <= bound
    assert traj.energy[0] == pytest.approx(
        float(fpem.kinetic_energy(engine, 0.0, 314.159)), rel=1e-9)
    assert np.all(np.diff(traj.theta) > 0)


def test_law_evaluated_at_every_rk_stage():
    ref = _reference("single_offset", "soft")
    calls = []

    def forces(t, theta, omega):
        calls.append((t, theta, omega))
        return np.array([1000.0 * np.cos(theta)])

    dt = 1e-5
    ref.simulate(CallableLaw(forces, lambda t, th, om: 0.0), 0.2, 300.0, 5 * dt, dt=dt)
    times = np.array([c[0] for c in calls])
    stage = np.array([0.0, 0.5, 0.5, 1.0]) * dt
    expected = (np.arange(5)[:, None] * dt + stage).ravel()
    assert times.size == expected.size
    assert np.allclose(times, expected, rtol=0, atol=1e-15)
    # intermediate stages see intermediate states (theta moves within a step)
    thetas = np.array([c[1] for c in calls]).reshape(5, 4)
    assert np.all(thetas[:, 1] > thetas[:, 0]) and np.all(thetas[:, 3] > thetas[:, 1])


class _Sentinel:
    """A previously installed mjcb_control that counts calls for foreign data."""

    def __init__(self):
        self.calls = 0

    def __call__(self, m, d):
        self.calls += 1


def test_previous_callback_restored_and_delegated():
    ref = _reference("single_offset", "soft")
    other = _reference("flat_twin", "soft")
    other_data = mujoco.MjData(other.model)
    sentinel = _Sentinel()

    def forces(t, theta, omega):
        mujoco.mj_forward(other.model, other_data)     # someone else's model, mid-run
        return np.array([0.0])

    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(sentinel)
    try:
        ref.simulate(CallableLaw(forces, lambda t, th, om: 0.0), 0.0, 100.0, 3e-5)
        assert mujoco.get_mjcb_control() is sentinel
        assert sentinel.calls == 3 * 4        # every foreign call handed on
        # also after the force law raises
        def broken(t, theta, omega):
            raise RuntimeError("law failed")
        with pytest.raises(ReferenceError, match="law failed"):
            ref.simulate(CallableLaw(broken, lambda t, th, om: 0.0), 0.0, 100.0, 1e-4)
        assert mujoco.get_mjcb_control() is sentinel
    finally:
        mujoco.set_mjcb_control(previous)
    assert mujoco.get_mjcb_control() is previous


def test_constant_inputs_set_once_give_the_callback_run():
    """A state-independent law (ConstantInputs) is written into ctrl once and the steps
    between records are one mj_step call; the same law through the callback at every stage
    gives the same run to the last bit (records every 7 steps, a tail of 2)."""
    ref = _reference("thesis_i4", "soft")
    law = ConstantInputs(4, torque=3.0, forces=(100.0, -50.0, 20.0, 0.0))
    assert is_state_independent(law)
    staged = CallableLaw(lambda t, th, om: np.array(law.forces), lambda t, th, om: law.torque)
    assert not is_state_independent(staged)
    fast = ref.simulate(law, 0.3, 200.0, 100 * 1e-5, dt=1e-5, record_every=7)
    slow = ref.simulate(staged, 0.3, 200.0, 100 * 1e-5, dt=1e-5, record_every=7)
    assert fast.omega.size == 1 + 14 + 1
    for key in ("time", "theta", "omega", "loop_gap", "energy"):
        np.testing.assert_array_equal(getattr(fast, key), getattr(slow, key))


def test_nested_simulations_restore_in_order():
    outer = _reference("single_offset", "soft")
    inner = _reference("flat_twin", "soft")
    previous = mujoco.get_mjcb_control()
    seen = []

    def forces(t, theta, omega):
        if not seen:
            traj = inner.simulate(ConstantInputs(2), 0.0, 50.0, 2e-5)
            seen.append(traj.theta[-1])
        return np.array([0.0])

    traj = outer.simulate(CallableLaw(forces, lambda t, th, om: 0.0), 0.0, 100.0, 5e-5)
    assert seen and np.isfinite(seen[0]) and traj.theta.size == 6
    assert mujoco.get_mjcb_control() is previous


# --------------------------------------------------------------------------- failures

def test_nan_inputs_raise():
    ref = _reference("thesis_i4", "soft")
    exact = _reference("thesis_i4", "exact")
    good = np.zeros(4)
    for r in (ref, exact):
        with pytest.raises(ReferenceError):
            r.crank_acceleration(np.nan, 100.0, 0.0, good)
        with pytest.raises(ReferenceError):
            r.joint_reactions(0.1, 100.0, 0.0, [0.0, np.nan, 0.0, 0.0])
        with pytest.raises(ReferenceError):
            r.crank_acceleration(0.1, np.inf, 0.0, good)
    previous = mujoco.get_mjcb_control()
    nan_law = CallableLaw(lambda t, th, om: np.full(4, np.nan), lambda t, th, om: 0.0)
    with pytest.raises(ReferenceError, match="non-finite"):
        ref.simulate(nan_law, 0.0, 100.0, 1e-4)
    assert mujoco.get_mjcb_control() is previous
    with pytest.raises(ReferenceError):
        ref.simulate(ConstantInputs(4), np.nan, 100.0, 1e-4)
    wrong_shape = CallableLaw(lambda t, th, om: np.zeros(3), lambda t, th, om: 0.0)
    with pytest.raises(ReferenceError, match="shape"):
        ref.simulate(wrong_shape, 0.0, 100.0, 1e-4)


def test_mujoco_warning_raises():
    """ctrl beyond MuJoCo's limit (1e10) makes it zero the input and warn: must raise."""
    ref = _reference("single_offset", "soft")
    with pytest.raises(ReferenceError, match="mjWARN_BADCTRL"):
        ref.simulate(ConstantInputs(1, forces=(1e12,)), 0.0, 100.0, 1e-4)
    with pytest.raises(ReferenceError, match="mjWARN_BADCTRL"):
        ref.crank_acceleration(0.0, 100.0, 0.0, [1e12])
    # and the engine is usable afterwards
    assert np.isfinite(ref.crank_acceleration(0.0, 100.0, 0.0, [1e3]))


def test_bad_construction(tmp_path):
    engine = _engine("single_offset")
    with pytest.raises(ValueError, match="path"):
        MujocoEngine(engine, path="hard")
    with pytest.raises(ReferenceError, match="not found"):
        MujocoEngine(engine, model_path=tmp_path / "missing.xml")
    text = _reference("single_offset", "soft").model_source.text
    broken = tmp_path / "no_loop.xml"
    start, end = text.index("<equality>"), text.index("</equality>") + len("</equality>")
    broken.write_text(text[:start] + text[end:])
    with pytest.raises(ReferenceError, match="loop_1"):
        MujocoEngine(engine, model_path=broken)
    # a model whose piston body is not at the assembled pose
    moved = tmp_path / "moved.xml"
    moved.write_text(text.replace('<body name="piston_1" pos="0.132489285168',
                                  '<body name="piston_1" pos="0.1325'))
    with pytest.raises(ReferenceError, match="assembled pose"):
        MujocoEngine(engine, model_path=moved)
    # a file made from another engine: refused, naming the body and both values
    committed = ROOT / "models" / "mjcf" / "single_offset.xml"
    MujocoEngine(engine, model_path=committed)          # the right engine's file is accepted
    heavier = engine.with_changes(piston={"mass": engine.cylinders[0].piston.mass * 1.01})
    with pytest.raises(ReferenceError, match="body piston_1 has mass"):
        MujocoEngine(heavier, model_path=committed)


def test_any_engine_works_without_a_model_file():
    """An engine from a dict, whose files exist nowhere: the model is generated in memory."""
    data = _engine("single_offset").to_dict()
    data["name"], data["rod"]["length"] = "from-a-dict", 0.11
    for c in data["cylinder"]:
        c.pop("rod", None)
    engine = fpem.engine_from_dict(data)
    theta, omega, torque, forces = _states(engine, n=20, seed=4)
    want = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    got = MujocoEngine(engine, path="exact").crank_acceleration(theta, omega, torque, forces)
    assert np.abs(got - want).max() <= EXACT_ACC_TOL * np.abs(want).max()


@pytest.mark.parametrize("stem", ["thesis_i4", "single_offset", "v6_60"])
def test_piston_position_from_the_model_file(stem):
    """MuJoCo's own kinematics of the file place each piston pin where the convention's
    closed form (written out here, not fpem's code) puts it:
    s = r cos a + sqrt(l^2 - (e - r sin a)^2), a = theta + throw - bank."""
    engine = _engine(stem)
    ref = _reference(stem, "soft")
    theta = np.linspace(-1.0, 7.0, 41)
    r = engine.crankshaft.radius
    a = theta[:, None] + np.radians([c.throw_deg - c.bank_deg for c in engine.cylinders])
    e = np.array([c.piston.pin_offset for c in engine.cylinders])
    length = np.array([c.rod.length for c in engine.cylinders])
    expected = r * np.cos(a) + np.sqrt(length ** 2 - (e - r * np.sin(a)) ** 2)
    got = ref.piston_position(theta)
    assert got.shape == (theta.size, engine.n_cylinders)
    # the file's 12-digit rounding: ~1e-12 m on lengths of 0.1 m
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11)


def test_simulate_holds_the_constraint_time_constant_when_asked():
    """By default MuJoCo raises the loops' time constant to 2 dt of each run, so halving dt
    changes the model; timeconst= holds it: the run at dt/2 with the coarse run's time
    constant differs from the default run at dt/2, and both say which one they used."""
    engine = _engine("thesis_i4")
    ref = _reference("thesis_i4", "soft")
    law = SyntheticGasForce(engine)
    dt = 1e-4
    held = ref.simulate(law, 0.0, 300.0, 0.01, dt=dt / 2, timeconst=2 * dt)
    default = ref.simulate(law, 0.0, 300.0, 0.01, dt=dt / 2)
    assert held.info["constraint_timeconst_s"] == pytest.approx(2 * dt)
    assert default.info["constraint_timeconst_s"] == pytest.approx(dt)
    assert np.abs(held.omega - default.omega).max() > 0.0
    # the shared model keeps the file's setting
    assert np.allclose(ref.model.eq_solref[:, 0], 2e-5)
    with pytest.raises(ValueError, match="timeconst"):
        ref.simulate(law, 0.0, 300.0, 0.01, dt=dt, timeconst=dt)
