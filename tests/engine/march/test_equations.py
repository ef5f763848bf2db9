"""Whole-engine state layout and right-hand side (fpem.engine.march.equations): components against
the air path and the mechanism, vectorization, the three realizations."""

import numpy as np
import pytest

import fpem
from fpem.engine.air import airpath
from fpem.engine.march.equations import rhs, STATE_NAMES
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import REALIZATIONS
from fpem.engine.operating.steady import steady_state


def test_state_layout_is_the_one_rhs_steady_state_and_results_use(params, throttles):
    """STATE_NAMES is the order rhs reads and writes, the steady state returns, the
    integrator starts from and EngineResult stores: swapping two slots anywhere fails."""
    idx = {name: i for i, name in enumerate(STATE_NAMES)}
    assert sorted(idx) == sorted(["manifold_pressure", "crank_angle", "speed", "fuel_film"])
    inp = EngineInputs(throttle=throttles[150.0])
    ss = steady_state(params, inp)
    x = ss.state(0.3)
    assert x[idx["crank_angle"]] == 0.3 and x[idx["speed"]] == ss.speed
    assert x[idx["manifold_pressure"]] == ss.manifold_pressure
    dx = rhs(0.0, x, inp, params)
    assert dx[idx["crank_angle"]] == x[idx["speed"]]               # dtheta/dt = omega
    # each slot drives its own equation: a fuel-film change moves only d m_ff/dt, a
    # manifold-pressure change moves d P_man/dt (and the torque, through the cylinders)
    bumped = x.copy()
    bumped[idx["fuel_film"]] *= 1.5
    d2 = rhs(0.0, bumped, inp, params)
    changed = np.flatnonzero(d2 != dx)
    assert changed.tolist() == [idx["fuel_film"]]
    bumped = x.copy()
    bumped[idx["manifold_pressure"]] *= 1.1
    assert rhs(0.0, bumped, inp, params)[idx["manifold_pressure"]] < dx[idx["manifold_pressure"]]
    # the integrator starts from x0 in this layout and keeps the named arrays in it
    res = simulate_engine(params, inp, 0.01, x0=x)
    for name, i in idx.items():
        assert getattr(res, name)[0] == pytest.approx(x[i], rel=1e-12), name
        np.testing.assert_array_equal(res.state[i], getattr(res, name))


def test_rhs_components(params, throttles):
    inp = EngineInputs(throttle=throttles[150.0])
    x = np.array([0.5e5, 0.7, 140.0, 2e-6])
    dx = rhs(0.0, x, inp, params)
    assert dx.shape == (4,)
    assert dx[1] == x[2]                                   # dtheta/dt = omega
    # manifold equation from the air path, eq. 4.22a
    assert dx[0] == pytest.approx(float(airpath.manifold_pressure_rate(
        throttles[150.0], x[0], x[2], params.intake, params.displacement)), rel=1e-14)
    # speed equation: the mechanism driven by the pressure model (realization b) with the
    # charge the state traps at steady state
    forces = params.piston_forces(inp, x[1], x[0], True, x[2])
    tau = params.crank_side_torque(inp, 0.0, x[2])
    assert dx[2] == pytest.approx(float(fpem.crank_acceleration(
        params.engine, x[1], x[2], tau, forces)), rel=1e-13)
    # fuel film with the steady injection for the port air
    m_ao = airpath.port_mass_flow(x[0], x[2], params.intake, params.displacement)
    m_fi = airpath.injected_fuel_for_air(m_ao, params.fuel)
    assert dx[3] == pytest.approx(float(airpath.fuel_film_rate(x[3], m_fi, params.fuel)))


def test_rhs_vectorizes_and_realizations_differ_only_in_speed(params, throttles):
    inp = EngineInputs(throttle=throttles[75.0])
    rng = np.random.default_rng(1)
    xs = np.stack([rng.uniform(3e4, 9e4, 5), rng.uniform(0, 12, 5), rng.uniform(60, 160, 5),
                   rng.uniform(0, 1e-5, 5)])
    for real in REALIZATIONS:
        p = params.with_realization(real)
        batch = rhs(0.1, xs, inp, p)
        one = np.stack([rhs(0.1, xs[:, k], inp, p) for k in range(5)], axis=1)
        np.testing.assert_allclose(batch, one, rtol=1e-13)
        np.testing.assert_allclose(batch[[0, 1, 3]],
                                   rhs(0.1, xs, inp, params)[[0, 1, 3]], rtol=1e-15)
    # MVEM: J_mean omega' = tau_i - tau_p - tau_fr - tau_L
    p = params.with_realization("mvem")
    ti, tp = p.indicated_torques(inp, xs[0], np.ones((5, 4), bool), xs[2], 0.1)
    expect = (ti - tp + p.crank_side_torque(inp, 0.1, xs[2])) / p.mean_inertia
    np.testing.assert_allclose(rhs(0.1, xs, inp, p)[2], expect, rtol=1e-13)
