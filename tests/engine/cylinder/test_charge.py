"""The conserved charge (fpem.engine.cylinder.charge, cycle_forcing, air_balance), the residual gas and
the Woschni heat-release efficiency; MBT of the calibrated thesis engine."""

import math

import numpy as np
import pytest

from fpem.engine.air import airpath
from fpem.engine.air.air_balance import air_balance
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.cylinder.residual_gas import fox_cheng_heywood


def test_air_balance_at_steady_state_and_through_a_throttle_step(params, throttles):
    """Every cycle traps the port flow of its induction interval to 1e-6 (measured 1e-10);
    at steady state that is eta_v V_d,i P_man / (R T_man) per cylinder."""
    thr = throttles[75.0]
    inp = EngineInputs(throttle=ThrottleProfile.steps([0.2], [thr, thr + 6.0], ramp=0.05))
    r = simulate_engine(params, inp, 0.8)
    bal = air_balance(r)
    assert bal["port"].size >= 20
    assert np.max(np.abs(bal["relative_error"])) < 1e-6
    assert bal["trapped"].max() > 1.3 * bal["trapped"].min()      # the step changed it
    # the sum over the run is the port flow: nothing lost between cycles
    assert bal["trapped"].sum() == pytest.approx(bal["port"].sum(), rel=1e-9)
    # steady state: the thesis's eta_v charge
    r = simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 3.0)
    last = r.cycles["trapped_air"][-4:]
    steady = params.charge.steady_trapped_air(r.manifold_pressure[-1], r.mean_speed(2.5))
    np.testing.assert_allclose(last, steady, rtol=2e-3)   # the speed fluctuates over a cycle


def test_air_balance_needs_the_conserved_charge(params, throttles):
    r = simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 0.1,
                        charge="quasi-steady")
    with pytest.raises(ValueError, match="conserved"):
        air_balance(r)
    with pytest.raises(ValueError, match="charge"):
        simulate_engine(params, EngineInputs(throttle=10.0), 0.1, charge="fresh")


def test_conserved_and_quasi_steady_charge_agree_at_steady_state(params, throttles):
    inp = EngineInputs(throttle=throttles[150.0])
    a = simulate_engine(params, inp, 2.0)
    b = simulate_engine(params, inp, 2.0, charge="quasi-steady")
    # the quasi-steady charge follows the speed fluctuation within the cycle (eta_v(omega),
    # the spark map), the conserved one is fixed per cycle: measured 2.6e-4 apart
    assert a.mean_speed(1.5) == pytest.approx(b.mean_speed(1.5), rel=1e-3)


def test_residual_fraction_against_manifold_pressure():
    """Fox-Cheng-Heywood: falls as P_man rises toward p_exh, falls with speed; 15-25 % at
    idle and 5-8 % at full load with the thesis engine's coefficient (Heywood 6.4)."""
    kw = dict(exhaust_pressure=1.1e5, compression_ratio=10.5, overlap_coefficient=0.004)
    idle = fox_cheng_heywood(3.0e4, omega=75.0, **kw)
    full = fox_cheng_heywood(1.0e5, omega=300.0, **kw)
    assert 0.15 <= idle <= 0.25 and 0.05 <= full <= 0.08
    p = np.linspace(2e4, 1e5, 9)
    assert np.all(np.diff(fox_cheng_heywood(p, omega=100.0, **kw)) < 0)
    assert fox_cheng_heywood(3e4, omega=300.0, **kw) < fox_cheng_heywood(3e4, omega=75.0, **kw)


def test_heat_release_efficiency_moves_with_the_operating_point(params):
    """Woschni by the first law: more of the fuel's work is lost at idle than at part load,
    and more with advanced spark; the tables the model uses match the direct root."""
    from fpem.engine.cylinder import wall_loss
    ch = params.charge
    eta = lambda p, w, sa: float(ch.heat_release_efficiency(p, w, -math.radians(sa))[0])
    assert eta(3e4, 75.0, 10.0) < eta(6e4, 300.0, 10.0) - 0.05
    assert eta(4e4, 150.0, 35.0) < eta(4e4, 150.0, 10.0)
    rng = np.random.default_rng(3)
    n = 400
    p = np.exp(rng.uniform(np.log(1.5e4), np.log(1.05e5), n))
    w = rng.uniform(50.0, 600.0, n)
    soc = np.radians(rng.uniform(-45.0, 10.0, n))
    air = ch.steady_trapped_air(p, w)[:, 0]
    y0 = ch.pressure_rise(air[:, None], ch.lam(), 1.0)[:, 0]
    x_r = ch.residual_fraction(p, w)
    direct = ch.heat_release_efficiency_direct(p, y0, w, soc, x_r)
    table = ch.heat_release_efficiency(p[:, None], w[:, None], soc[:, None])[:, 0]
    # the work-equivalent efficiency of the whole wall loss (spark to EVO): measured
    # 0.29 (24 kPa, 78 rad/s, 42 deg before TDC: the burn at TDC at idle) to 0.95
    assert np.all((0.2 < direct) & (direct < 1.0))
    # the root is converged: more nodes and regula-falsi steps move r by < 5e-5 of it
    r = ch.loss_ratio_direct(p[:20], y0[:20], w[:20], soc[:20], x_r[:20])
    fine = wall_loss.loss_ratio_direct(ch, p[:20], y0[:20], w[:20], soc[:20], x_r[:20],
                                       n_nodes=321, iterations=30)
    np.testing.assert_allclose(r, fine, rtol=5e-5)
    # interpolation on the 9 x 11 x 21 grid (ln X, ln omega linear; spark Catmull-Rom)
    err = float(np.max(np.abs(table - direct)))
    assert err < 1e-2, err
    lr = ch.loss_ratio(p[:, None], w[:, None], soc[:, None])[:, 0]
    direct_r = ch.loss_ratio_direct(p, y0, w, soc, x_r)
    assert float(np.max(np.abs(lr / direct_r - 1.0))) < 2e-2


def test_mbt_exists_with_peak_pressure_after_tdc(params):
    """Gross work against spark has an interior maximum (MBT) at part load, and the peak
    pressure there lies 12-18 deg after TDC (Heywood)."""
    ch = params.charge
    sparks = np.arange(0.0, 50.0, 1.0)
    work = np.array([ch.steady_cycle(4e4, 150.0, s, peak=False).gross_work[0]
                     for s in sparks])
    k = int(np.argmax(work))
    assert 0 < k < sparks.size - 1
    assert work[k] > work[0] * 1.05 and work[k] > work[-1] * 1.05
    cyc = ch.steady_cycle(4e4, 150.0, sparks[k])
    assert 12.0 <= cyc.peak_pressure_deg[0] <= 18.0
    assert 0.30 <= cyc.indicated_efficiency[0] <= 0.38


def test_steady_cycle_fuel_and_work(params):
    """The steady cycle's air is the port flow per cylinder and cycle; its gross efficiency
    is the gross work over the fuel's heat."""
    ch = params.charge
    cyc = ch.steady_cycle(3.5e4, 100.0, 15.0)
    port = airpath.port_mass_flow(3.5e4, 100.0, params.intake, params.displacement)
    assert cyc.trapped_air.sum() == pytest.approx(port * 4 * math.pi / 100.0, rel=1e-12)
    np.testing.assert_allclose(cyc.indicated_efficiency, cyc.gross_work / cyc.fuel_heat)
