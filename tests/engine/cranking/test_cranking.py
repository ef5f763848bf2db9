"""The cranking engine: its mechanism tables against the closed form, the energy balance of
motored cylinders, the step, and plugs in against plugs out."""

import math
from dataclasses import replace

import numpy as np
import pytest

import fpem
from fpem.engine.cranking.command import summary
from fpem.engine.cranking.simulation import (CrankingModel, mechanism_tables,
                                             simulate_cranking)
from fpem.mechanism.closed_form import control_affine, effective_inertia
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def engine():
    return fpem.load_engine(ENGINES_DIR / "mitsubishi_6g75.toml")


def test_tables_are_the_mechanism(engine):
    """J, J'/2 and s' from the tables, interpolated between nodes, against control_affine."""
    t = mechanism_tables(engine)
    h = 2 * np.pi / t["J"].size
    theta = (np.arange(40) + 0.37) * 0.157
    k = np.floor(theta / h).astype(int)
    f = theta / h - k
    j = t["J"][k] + f * (t["J"][(k + 1) % t["J"].size] - t["J"][k])
    # linear interpolation over 0.1 deg: error ~ h^2/8 J''/J ~ 1e-6 relative
    np.testing.assert_allclose(j, effective_inertia(engine, theta), rtol=1e-5)
    ca = control_affine(engine, theta, 1.0)
    sp = t["s_prime"][:, k] + f * (t["s_prime"][:, (k + 1) % t["J"].size] - t["s_prime"][:, k])
    np.testing.assert_allclose(sp.T, -ca.g_b / ca.g_tau[:, None], rtol=1e-4, atol=1e-7)


def _conservative(engine):
    """Valves always closed, no wall heat, no leak, no starter, no friction."""
    m = CrankingModel.from_engine(engine)
    gas = m.gas.with_values(ivc_deg=-719.0, evo_deg=719.0, woschni_multiplier=0.0,
                            blowby_area=0.0, friction_torque=0.0, friction_viscous=0.0)
    st = m.starter.with_values(stall_torque=0.0, pinion_inertia=0.0)
    return replace(m, gas=gas, starter=st)


def _speed_back_at_start(run):
    k = int(np.argmax(run.theta))
    back = k + int(np.argmax(run.theta[k:] <= run.theta[0]))
    assert back > k
    f = (run.theta[back - 1] - run.theta[0]) / (run.theta[back - 1] - run.theta[back])
    return run.omega[back - 1] + f * (run.omega[back] - run.omega[back - 1])


def test_motored_cylinders_return_their_compression_work(engine):
    """With no heat loss and no blow-by the gas is a spring: kinetic energy + internal energy
    + the crankcase's p V is constant, and after one revolution the crank is back at its
    speed (the compression work came back on expansion)."""
    model = _conservative(engine)
    run = simulate_cranking(model, 0.5, theta0=0.3, omega0=60.0)
    j = effective_inertia(engine, run.theta)
    vol_tab = model.volume_tables()
    h = 2 * np.pi / vol_tab.shape[1]
    x = (run.theta % (2 * np.pi)) / h
    k = np.floor(x).astype(int)
    f = x - k
    vol = vol_tab[:, k] + f * (vol_tab[:, (k + 1) % vol_tab.shape[1]] - vol_tab[:, k])
    g = model.gas
    energy = (0.5 * j * run.omega ** 2 + (run.mass * g.cv * run.temperature).sum(axis=1)
              + g.ambient_pressure * vol.sum(axis=0))
    kinetic = 0.5 * j * run.omega ** 2
    swing = kinetic.max() - kinetic.min()
    assert swing > 100.0                 # the compression takes and gives back > 100 J
    assert run.pressure.max() > 15e5     # compressed ~ r_c^1.4 = 25 times
    # RK4 at 1e-4 s: the drift is below 1e-6 of the energy that sloshes (measured 2e-8)
    assert np.ptp(energy) < 1e-6 * swing
    # all six charges trapped at once stop the crank and throw it back: when it passes its
    # start again it has its speed again, backwards (the compression work came back)
    assert _speed_back_at_start(run) == pytest.approx(-60.0, rel=1e-5)


def test_the_energy_check_can_fail(engine):
    """The same balance with wall heat on: energy leaves the gas, the check sees it."""
    model = _conservative(engine)
    model = replace(model, gas=model.gas.with_values(woschni_multiplier=1.0,
                                                     wall_temperature=250.0))
    run = simulate_cranking(model, 0.5, theta0=0.3, omega0=60.0)
    assert abs(_speed_back_at_start(run) / -60.0 - 1.0) > 1e-3


def test_half_the_step_changes_little(engine):
    model = CrankingModel.from_engine(engine)
    a = simulate_cranking(model, 2.0)
    b = simulate_cranking(model, 2.0, step=0.5e-4)
    # the same crank angle reached at nearly the same time: 2 s of cranking (about 5
    # revolutions) agree to 1 ms (the valve and clutch switches are first order in the step)
    th = np.radians(np.arange(300.0, 1800.0, 10.0))
    assert np.nanmax(np.abs(a.time_at(th) - b.time_at(th))) < 1e-3


def test_plugs_out_the_pressure_barely_rises(engine):
    s_in = summary(simulate_cranking(CrankingModel.from_engine(engine, "in"), 4.0), 6)
    s_out = summary(simulate_cranking(CrankingModel.from_engine(engine, "out"), 4.0), 6)
    # compression ratio 10 with heat and blow-by: well above 10 bar; through a 12.2 mm hole
    # the cylinder stays within 0.3 bar of ambient
    assert s_in["peak_pressure"] > 10e5
    assert s_out["peak_pressure"] < 1.3e5
    assert s_in["ripple"] > 1.5 and s_out["ripple"] < 1.05
    assert s_out["mean_rpm"] > s_in["mean_rpm"]


def test_rk4_against_solve_ivp(engine):
    """The compiled RK4 against scipy's DOP853 on the same right-hand side, where it is
    smooth (valves closed throughout, the clutch driving, plugs out so the gas flows too)."""
    from scipy.integrate import solve_ivp
    from fpem.engine.cranking import kernel as k
    from fpem.mechanism.phasing import firing_angles
    model = _conservative(engine)
    model = replace(model, plugs="out",
                    gas=model.gas.with_values(woschni_multiplier=1.0, friction_torque=10.0),
                    starter=model.starter.with_values(stall_torque=15.0))
    run = simulate_cranking(model, 0.3, theta0=0.3, omega0=20.0)
    t = mechanism_tables(engine)
    P, vol = model.parameter_vector(), model.volume_tables()
    fire = np.ascontiguousarray(firing_angles(engine), dtype=float)
    n = engine.n_cylinders
    closed = np.ones(n, dtype=np.bool_)
    pres = np.empty(n)

    def f(time, y):
        dy = np.empty_like(y)
        k.rhs(time, y, closed, True, P, t["J"], t["half_dJ"], t["s_prime"], vol, fire, dy,
              pres)
        return dy

    y0 = np.concatenate([[0.3, 20.0], run.mass[0], run.temperature[0], [20.0]])
    ref = solve_ivp(f, (0.0, 0.3), y0, method="DOP853", rtol=1e-10, atol=1e-12,
                    t_eval=run.time[::500])
    # measured 7.4e-7 rad and 1.5e-7 relative: the tables' linear interpolation has a kink
    # every 0.1 deg, which takes RK4 to second order there; 3e-6 rad is 2e-4 deg, far below
    # a tooth (10 deg).  A 1e-4 error in RK4's weights fails it.
    np.testing.assert_allclose(run.theta[::500], ref.y[0], rtol=0, atol=3e-6)
    np.testing.assert_allclose(run.omega[::500], ref.y[1], rtol=1e-6)
