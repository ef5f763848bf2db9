"""Invariants of the closed-form reduced mechanism (fpem.mechanism).

The symbolic derivation (tests/mechanism/test_symbolic.py) and the rigid-body engines
(tests/test_reference_*.py) check the same equations independently; these tests check
properties any correct model must have: periodicity, eq. 1.1, energy conservation, the
Figure 4.3 fluctuation count, and balances the closed form never used to build itself.
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import fpem
from fpem.mechanism.forcelaw import ConstantInputs
from fpem.mechanism.simulation import simulate_mechanism

RNG = np.random.default_rng(20261214)


def random_states(engine, n=400, peak_force=2e4):
    theta = np.concatenate([RNG.uniform(-2 * np.pi, 4 * np.pi, n - 8),
                            np.arange(8) * np.pi / 4])      # dead centres included exactly
    omega = RNG.uniform(-400, 400, n)
    torque = RNG.uniform(-200, 200, n)
    forces = RNG.uniform(-0.1, 1.0, (n, engine.n_cylinders)) * peak_force
    return theta, omega, torque, forces


@st.composite
def geometries(draw):
    """Random valid engines: 1-4 cylinders, any throws, banks, offsets and masses."""
    n = draw(st.integers(1, 4))
    radius = draw(st.floats(0.02, 0.06))
    cylinders = []
    for i in range(n):
        length = radius * draw(st.floats(1.6, 5.0))
        offset = draw(st.floats(-0.3, 0.3)) * (length - radius)
        cylinders.append({
            "throw_deg": 0.0 if i == 0 else draw(st.floats(0, 360)),
            "bank_deg": 0.0 if i == 0 else draw(st.floats(-180, 180)),
            "rod": {"length": length, "mass": draw(st.floats(0.1, 1.5)),
                    "com_from_big_end": length * draw(st.floats(0.0, 1.0)),
                    "inertia": draw(st.floats(1e-5, 5e-3))},
            "piston": {"mass": draw(st.floats(0.1, 1.5)), "bore": 0.08, "pin_offset": offset},
        })
    mass = draw(st.floats(1.0, 20.0))
    com = draw(st.floats(0.0, 1.0)) * radius
    return fpem.engine_from_dict({
        "schema": 1, "name": "random", "title": "random geometry",
        "crankshaft": {"radius": radius, "mass": mass, "com_radius": com,
                       "inertia": mass * com ** 2 + draw(st.floats(0.005, 0.3))},
        "rod": {"length": 0.15, "mass": 0.5}, "piston": {"mass": 0.5, "bore": 0.08},
        "cylinder": cylinders,
    })


# ------------------------------------------------------------------ geometry

def test_piston_position_is_eq_1_1(engine):
    theta = np.linspace(0, 2 * np.pi, 97)
    s = fpem.piston_position(engine, theta)
    for i, c in enumerate(engine.cylinders):
        a = theta + c.throw - c.bank
        r, l, e = engine.crankshaft.radius, c.rod.length, c.piston.pin_offset
        expected = r * np.cos(a) + np.sqrt(l ** 2 - (e - r * np.sin(a)) ** 2)
        np.testing.assert_allclose(s[:, i], expected, rtol=1e-14)
        if e == 0.0:   # eq. 1.1 / 3.28 as the thesis prints it
            np.testing.assert_allclose(s[:, i], r * np.cos(a) + np.sqrt(l ** 2 - r ** 2 *
                                                                        np.sin(a) ** 2),
                                       rtol=1e-14)


def test_stroke_is_twice_the_radius_without_offset(i4):
    s = fpem.piston_position(i4, np.linspace(0, 2 * np.pi, 3601))
    np.testing.assert_allclose(s.max(0) - s.min(0), 2 * i4.crankshaft.radius, rtol=1e-6)


def test_kinematic_derivatives_by_finite_differences(engine):
    theta0, omega, alpha, h = 0.7, 150.0, -900.0, 1e-6
    pos = lambda t: fpem.kinematics(engine, theta0 + omega * t + 0.5 * alpha * t * t)
    k = fpem.kinematics(engine, theta0, omega, alpha)
    fd_v = lambda f: (f(pos(h)) - f(pos(-h))) / (2 * h)
    fd_a = lambda f: (f(pos(h)) - 2 * f(pos(0.0)) + f(pos(-h))) / h ** 2
    np.testing.assert_allclose(k.piston_velocity, fd_v(lambda q: q.piston_position), atol=1e-6)
    np.testing.assert_allclose(k.piston_acceleration, fd_a(lambda q: q.piston_position),
                               atol=2e-2)
    np.testing.assert_allclose(k.rod_angular_velocity, fd_v(lambda q: q.rod_angle), atol=1e-5)
    np.testing.assert_allclose(k.rod_com_velocity, fd_v(lambda q: q.rod_com), atol=1e-6)
    np.testing.assert_allclose(k.rod_com_acceleration, fd_a(lambda q: q.rod_com), atol=2e-2)
    # the rod's two ends are its length apart and the pin sits on the cylinder axis
    ends = k.piston_pin_world - k.crank_pin_world
    np.testing.assert_allclose(np.hypot(ends[..., 0], ends[..., 1]), engine.arrays.rod_length,
                               rtol=1e-13)


# ------------------------------------------------------------------ dynamics

def test_periodic_in_theta(engine):
    theta, omega, torque, forces = random_states(engine)
    a = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    b = fpem.crank_acceleration(engine, theta + 2 * np.pi, omega, torque, forces)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(a).max())
    ra = fpem.joint_reactions(engine, theta, omega, torque, forces)
    rb = fpem.joint_reactions(engine, theta - 2 * np.pi, omega, torque, forces)
    scale = np.abs(ra.piston_pin).max()
    np.testing.assert_allclose(ra.crank_pin, rb.crank_pin, rtol=0, atol=1e-10 * scale)


def test_control_affine_matches_crank_acceleration(engine):
    theta, omega, torque, forces = random_states(engine)
    ca = fpem.control_affine(engine, theta, omega)
    rebuilt = ca.f + ca.g_tau * torque + (ca.g_b * forces).sum(-1)
    a = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    np.testing.assert_allclose(rebuilt, a, rtol=0, atol=1e-12 * np.abs(a).max())
    np.testing.assert_allclose(ca.g_tau, 1 / fpem.effective_inertia(engine, theta), rtol=1e-14)


def test_drift_is_minus_half_dJ_omega_squared_over_J(engine):
    """f = (-J'(theta) omega^2 / 2 - V'(theta)) / J: J' and the weights' potential V'
    (0 without [world] gravity) by central differences."""
    from fpem.mechanism.closed_form import potential_energy
    theta = np.linspace(0.05, 2 * np.pi, 61)
    h = 1e-5
    dj = (fpem.effective_inertia(engine, theta + h) - fpem.effective_inertia(engine, theta - h)) \
        / (2 * h)
    dv = (potential_energy(engine, theta + h) - potential_energy(engine, theta - h)) / (2 * h)
    f = fpem.control_affine(engine, theta, 300.0).f
    expected = (-dj * 300.0 ** 2 / 2 - dv) / fpem.effective_inertia(engine, theta)
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-7 * np.abs(expected).max() + 1e-9)


def test_piston_force_gain_is_virtual_work(engine):
    """g_b J = -ds_b/dtheta: a force F toward the crank does work -F ds."""
    theta = np.linspace(0, 2 * np.pi, 50)
    h = 1e-6
    ds = (fpem.piston_position(engine, theta + h) - fpem.piston_position(engine, theta - h)) / (2 * h)
    gb = fpem.control_affine(engine, theta, 0.0).g_b
    j = fpem.effective_inertia(engine, theta)[:, None]
    np.testing.assert_allclose(gb * j, -ds, atol=1e-8)


def test_broadcasting_shapes(i4):
    theta = np.linspace(0, 1, 3)[:, None]
    omega = np.array([100.0, 200.0])
    forces = np.zeros((1, 2, 4))
    a = fpem.crank_acceleration(i4, theta, omega, 5.0, forces)
    assert a.shape == (3, 2)
    assert np.isclose(a[1, 0], fpem.crank_acceleration(i4, 0.5, 100.0, 5.0, [0, 0, 0, 0]))
    r = fpem.joint_reactions(i4, theta, omega, 5.0, forces)
    assert r.piston_pin.shape == (3, 2, 4, 2) and r.rod_tension.shape == (3, 2, 4)
    assert r.main_bearing.shape == (3, 2, 2)
    with pytest.raises(ValueError, match="n_cylinders = 4"):
        fpem.crank_acceleration(i4, 0.0, 0.0, 0.0, [0.0, 0.0])


def test_scalar_path_equals_vector_path(engine):
    theta, omega, torque, forces = random_states(engine, n=50)
    vec = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    one = [fpem.crank_acceleration(engine, theta[i], omega[i], torque[i], forces[i])
           for i in range(50)]
    np.testing.assert_allclose(one, vec, rtol=1e-13, atol=1e-13 * np.abs(vec).max())


def test_opposite_throws_give_pi_periodic_inertia(i4):
    theta = np.linspace(0, np.pi, 50)
    np.testing.assert_allclose(fpem.effective_inertia(i4, theta),
                               fpem.effective_inertia(i4, theta + np.pi), rtol=1e-14)


# ------------------------------------------------------------------ reactions

def _crank_balance_residual(engine, theta, omega, torque, forces):
    """J_c theta'' - tau - sum_i (r_pin x F_rod_on_crank): the crank's own equation of motion,
    which the closed form never used (it eliminated the pin forces)."""
    r = fpem.joint_reactions(engine, theta, omega, torque, forces)
    k = fpem.kinematics(engine, theta)
    pin = k.crank_pin                                   # cylinder frame, like crank_pin force
    moment = -(pin[..., 0] * r.crank_pin[..., 1] - pin[..., 1] * r.crank_pin[..., 0]).sum(-1)
    # the crank's own weight with [world] gravity: (R(theta) m com) x g
    mcx, mcy = engine.crankshaft.mass_moment
    gx, gy = engine.gravity[0], engine.gravity[1]
    px = mcx * np.cos(theta) - mcy * np.sin(theta)
    py = mcx * np.sin(theta) + mcy * np.cos(theta)
    weight = px * gy - py * gx
    return engine.crankshaft.inertia * r.crank_acceleration - torque - moment - weight, r


def test_reactions_satisfy_the_crank_equation(engine):
    theta, omega, torque, forces = random_states(engine)
    res, r = _crank_balance_residual(engine, theta, omega, torque, forces)
    assert np.abs(res).max() <= 1e-9 * np.abs(torque).max()
    np.testing.assert_allclose(r.crank_acceleration,
                               fpem.crank_acceleration(engine, theta, omega, torque, forces),
                               rtol=1e-13, atol=1e-13)


def test_reactions_newton_on_each_body(engine):
    """Newton on the piston, the rod and the crank with every reaction; with [world]
    gravity each body's weight enters (m a = forces + m g)."""
    theta, omega, torque, forces = random_states(engine)
    r = fpem.joint_reactions(engine, theta, omega, torque, forces)
    k = fpem.kinematics(engine, theta, omega, r.crank_acceleration)
    a = engine.arrays
    g = np.array(engine.gravity[:2])
    g_cyl = np.stack([a.cos_bank * g[0] + a.sin_bank * g[1],
                      -a.sin_bank * g[0] + a.cos_bank * g[1]], -1)       # (N, 2)
    # piston: m (s'' - g_x) = R_x - F; the wall balances R_y and the weight across
    np.testing.assert_allclose(a.piston_mass * (k.piston_acceleration - g_cyl[:, 0]),
                               r.piston_pin[..., 0] - forces, atol=1e-9 * np.abs(forces).max())
    np.testing.assert_allclose(r.side_thrust, -r.piston_pin[..., 1] - a.piston_mass * g_cyl[:, 1],
                               rtol=0, atol=1e-12 * np.abs(forces).max())
    # rod: m (a_G - g) = C - R; the thesis's tension is the kinematic m |a_G|
    net = r.crank_pin - r.piston_pin
    np.testing.assert_allclose(net, a.rod_mass[:, None] * (k.rod_com_acceleration - g_cyl),
                               atol=1e-9 * np.abs(forces).max())
    kin = a.rod_mass[:, None] * k.rod_com_acceleration
    np.testing.assert_allclose(r.rod_tension, np.hypot(kin[..., 0], kin[..., 1]),
                               atol=1e-9 * np.abs(forces).max())
    # main bearing: crank Newton, m (a_com - g) with the CoM at com (crank frame)
    c = engine.crankshaft
    mcx, mcy = c.mass_moment
    al, w = r.crank_acceleration, omega
    px = mcx * np.cos(theta) - mcy * np.sin(theta)
    py = mcx * np.sin(theta) + mcy * np.cos(theta)
    acc = np.stack([-al * py - w ** 2 * px, al * px - w ** 2 * py], -1) \
        - (c.mass or 0.0) * g
    cb, sb = a.cos_bank, a.sin_bank
    cx, cy = r.crank_pin[..., 0], r.crank_pin[..., 1]
    world = np.stack([(cb * cx - sb * cy).sum(-1), (sb * cx + cb * cy).sum(-1)], -1)
    np.testing.assert_allclose(r.main_bearing, acc + world, atol=1e-9 * np.abs(forces).max())


def test_rod_axial_force_is_the_component_along_the_rod(i4):
    theta = np.array([0.0, np.pi])      # dead centres: rod along the axis
    r = fpem.joint_reactions(i4, theta, 0.0, 0.0, np.full((2, 4), 1e4))
    # the rod pushes the piston toward the head (+x): compression, so tension > 0 is -R_x
    np.testing.assert_allclose(r.rod_axial_force, -r.piston_pin[..., 0], rtol=1e-12)


def tdc_axial_force_by_hand(engine, omega, gas_force):
    """Axial force (tension > 0) in rod 1 at cylinder 1's TDC, by hand: with no pin offset
    the rod lies on the axis and ``s' = 0``, so the piston's acceleration is
    ``s'' omega^2 = -r omega^2 (1 + r/l)`` (toward the crank) whatever the crank
    acceleration; Newton on the piston along x, ``m_p a = R_x - F``, gives the rod's push
    ``R_x``, and the tension is ``-R_x = m_p r omega^2 (1 + r/l) - F``."""
    r, l = engine.crankshaft.radius, engine.cylinders[0].rod.length
    return engine.cylinders[0].piston.mass * r * omega ** 2 * (1.0 + r / l) - gas_force


@pytest.mark.parametrize("gas_force,sign", [(0.0, 1.0), (2.0e4, -1.0)])
def test_rod_axial_force_sign_at_tdc(i4, gas_force, sign):
    """Contract: rod_axial_force > 0 in tension.  At TDC at 3000 rpm with no gas force the
    piston's inertia pulls on the rod (tension, 3402 N); 20 kN of gas force on top puts it
    in compression (-16 598 N)."""
    assert i4.cylinders[0].piston.pin_offset == 0.0
    omega = 100.0 * np.pi
    forces = np.array([gas_force, 0.0, 0.0, 0.0])
    r = fpem.joint_reactions(i4, 0.0, omega, 0.0, forces)
    want = tdc_axial_force_by_hand(i4, omega, gas_force)
    assert np.sign(r.rod_axial_force[0]) == sign == np.sign(want)
    # the hand formula has 4 operations, the reduced model some 50: 1e-12 is round-off
    assert r.rod_axial_force[0] == pytest.approx(want, rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(geometries())
def test_random_geometries_balance_and_periodicity(engine):
    theta, omega, torque, forces = random_states(engine, n=64)
    res, _ = _crank_balance_residual(engine, theta, omega, torque, forces)
    assert np.abs(res).max() <= 1e-8 * (np.abs(torque).max() + 1.0)
    a = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    b = fpem.crank_acceleration(engine, theta + 2 * np.pi, omega, torque, forces)
    assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max()


# ------------------------------------------------------------------ trajectories

def test_zero_input_conserves_kinetic_energy_over_100_revolutions(engine):
    omega0 = 300.0     # at theta = 0 (TDC, smallest J): the mean speed is lower
    t_end = 1.15 * 100 * 2 * np.pi / omega0
    traj = simulate_mechanism(engine, ConstantInputs(engine.n_cylinders), 0.0, omega0, t_end,
                              t_eval=np.linspace(0, t_end, 2001), rtol=1e-13, atol=1e-13)
    assert traj.theta[-1] >= 100 * 2 * np.pi
    drift = np.abs(traj.energy - traj.energy[0]).max() / traj.energy[0]
    assert drift <= 1e-10, f"relative kinetic-energy drift {drift:.2e}"


def test_constant_torque_power_balance(i4):
    """With a constant torque, kinetic energy grows by exactly tau * (theta - theta0)."""
    tau = 20.0
    traj = simulate_mechanism(i4, ConstantInputs(4, torque=tau), 0.0, 117.0, 0.2)
    np.testing.assert_allclose(traj.energy - traj.energy[0], tau * traj.theta,
                               atol=1e-9 * traj.energy[0])


def _fluctuations(theta, omega, span):
    """Local maxima of the speed over [0, span) once the mean trend is removed."""
    mask = theta <= span
    th, w = theta[mask], omega[mask]
    w = w - np.polyval(np.polyfit(th, w, 1), th)
    peaks = (w[1:-1] > w[:-2]) & (w[1:-1] >= w[2:])
    return int(peaks.sum())


def test_i4_figure_4_3_four_fluctuations_per_720_degrees(i4):
    """Thesis Figure 4.3: theta = 0, omega = 117 rad/s, no piston force, constant torque:
    four speed fluctuations in 4 pi (two revolutions)."""
    t_end = 4 * np.pi / 117.0 * 1.05
    traj = simulate_mechanism(i4, ConstantInputs(4, torque=5.0), 0.0, 117.0, t_end,
                              t_eval=np.linspace(0, t_end, 4001))
    assert traj.theta[-1] > 4 * np.pi
    # start on a maximum of the speed? theta = 0 is TDC, J is smallest there: the speed is
    # at a maximum at 0, pi, 2 pi, 3 pi; count the maxima in (0, 4 pi]
    assert _fluctuations(traj.theta, traj.omega, 4 * np.pi + 0.01) == 4
