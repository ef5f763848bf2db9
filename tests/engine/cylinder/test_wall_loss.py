"""The first-law wall loss (fpem/engine/cylinder/wall_loss.py): its table against the integral
it tabulates, the compiled lookup against numpy's, the march's pressure against the charge
model's, and the loss doing what the first law says."""

import math

import numpy as np
import pytest

import fpem
from fpem.engine import EngineInputs, EngineParams, simulate_engine
from fpem.engine.cylinder import charge_kernel, wall_loss
from fpem.mechanism.tables import numpy_path
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def charge():
    return EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"), "b").charge


def _direct_integral(ch, u, soc, omega):
    """``F`` by the trapezoid rule at 0.01 deg (no table): the x_b-weighted shape."""
    m = ch.model
    z = np.linspace(0.0, min(u, m._evo) - soc, max(2, int((min(u, m._evo) - soc) / 1.745e-4)))
    g = wall_loss._burnt_shape(ch, 0, soc + z, np.array([omega]))[0]
    f = ch.burn_fraction(z, 0.0) * g
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(z)))


def test_the_table_is_the_integral_it_tabulates(charge):
    """F from the table (Hermite in z at 1 deg, linear in spark at 2 deg and in ln omega over
    11 speeds) against the integral itself, at points between the nodes of every axis:
    within 2 % of the cycle's whole loss F(EVO) (measured 1.2 %, at 34 rad/s: the flux's
    shape moves fastest with the speed at the lowest speeds), exactly 0 before the spark
    and frozen after EVO."""
    m = charge.model
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(12):
        soc = math.radians(rng.uniform(-45.0, 5.0))
        u = soc + math.radians(rng.uniform(10.0, 150.0))
        w = float(np.exp(rng.uniform(np.log(30.0), np.log(600.0))))
        got = float(wall_loss.loss_integral(charge._loss_table, u, soc, w, 0))
        want = _direct_integral(charge, u, soc, w)
        worst = max(worst, abs(got - want) / _direct_integral(charge, m._evo, soc, w))
    assert worst < 2e-2, worst
    assert float(wall_loss.loss_integral(charge._loss_table, -0.5, -0.4, 100.0, 0)) == 0.0
    at_evo = wall_loss.loss_integral(charge._loss_table, m._evo, -0.3, 100.0, 0)
    after = wall_loss.loss_integral(charge._loss_table, m._evo + 0.3, -0.3, 100.0, 0)
    assert float(after) == float(at_evo) > 0.0


def test_the_compiled_lookup_is_numpys(charge):
    """charge_kernel.loss_integral evaluates the same expressions as the numpy lookup: equal
    to round-off (the logarithm of the speed is math's against numpy's)."""
    tab = charge._loss_table
    rng = np.random.default_rng(3)
    u = rng.uniform(-1.0, 2.8, 200)
    soc = rng.uniform(-1.0, 0.5, 200)
    w = np.exp(rng.uniform(np.log(15.0), np.log(800.0), 200))
    with numpy_path():
        want = wall_loss.loss_integral(tab, u, soc, w, 0)
    got = np.array([charge_kernel.loss_integral(a, b, math.log(c), 0, tab["axes"],
                                                tab["sizes"], tab["flat"], tab["evo"])
                    for a, b, c in zip(u, soc, w)])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-300)
    # the public lookup runs the kernel value by value (the tables' builders call it on
    # broadcast (M, n) arrays): the same values, in the broadcast shape
    cyl = np.array([0, 1, 2, 3])[:, None]
    u2, soc2, w2 = u[None, :50], soc[:50, None][:4], w[:4, None]
    with numpy_path():
        want2 = wall_loss.loss_integral(tab, u2, soc2, w2, cyl)
    got2 = wall_loss.loss_integral(tab, u2, soc2, w2, cyl)
    assert got2.shape == want2.shape == (4, 50) and (want2 > 0).sum() > 20
    np.testing.assert_allclose(got2, want2, rtol=1e-13, atol=1e-300)


def test_the_march_runs_the_charge_models_pressure(charge):
    """The compiled march's cylinder pressure at its nodes is ChargeModel.pressure with each
    cycle's latched X, Y, spark, Z and speed (the cycle table): one pressure path with the
    loss too.  1e-9 of the peak: the table look-ups in the same order (measured 3e-12)."""
    eng = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    params = EngineParams.from_engine(eng, "b")
    r = simulate_engine(params, EngineInputs(throttle=15.0), 0.4)
    assert r.info["march"] == "step"
    cyc = r.cycles
    assert np.all(cyc["wall_loss_amplitude"][~cyc["fuel_cut"]] > 0.0)
    ch, pm = params.charge, params.pressure_model
    psi = pm.cycle_angle(r.crank_angle)                     # (m, N)
    theta_ivc = cyc["ivc_angle"]
    worst = 0.0
    for c in range(eng.n_cylinders):
        mine = cyc["cylinder"] == c + 1
        for k in np.nonzero(mine)[0][1:-1]:                   # whole cycles of the run
            # the nodes of this cycle's closed part: from its IVC to the end of blow-down
            start = theta_ivc[k]
            sel = (r.crank_angle >= start) & (r.crank_angle < start + 4 * math.pi - 1e-9) \
                & (psi[:, c] < pm._closed_end)
            if not sel.any():
                continue
            soc = -math.radians(cyc["spark_advance_deg"][k])
            n = eng.n_cylinders
            col = lambda v: np.full(n, v)                        # noqa: E731
            p = ch.pressure(psi[sel], r.manifold_pressure[sel], col(cyc["ivc_pressure"][k]),
                            col(cyc["gas_rise"][k]), col(soc), True,
                            loss=(col(cyc["wall_loss_amplitude"][k]), col(cyc["ivc_speed"][k])))
            worst = max(worst, float(np.max(np.abs(p[:, c] - r.cylinder_pressure[sel, c]))))
    assert worst < 1e-9 * float(np.max(r.cylinder_pressure)), worst


def test_the_loss_lowers_the_expansion_by_the_first_law(charge):
    """Without its loss the trace is the loss-free blend; with it, lower after the spark by
    (k - 1) V^-k Z F, so the expansion's secant exponent rises (idle: 1.245 isentrope ->
    above 1.40) and the cycle's work falls by the tabulated work-equivalent eta_hr."""
    n = charge.n_cylinders
    p_man, w, spark = 35e3, 75.0, 9.4
    soc = np.full(n, -math.radians(spark))
    air = charge.steady_trapped_air(p_man, w)
    y0 = charge.pressure_rise(air, charge.lam(), 1.0)
    z = charge.loss_amplitude(np.full(n, p_man), np.full(n, w), soc, y0)
    psi = np.radians(np.linspace(-130.0, 130.0, 5201))[:, None] + np.zeros(n)
    lossless = charge.pressure(psi, p_man, np.full(n, p_man), y0, soc, True)[:, 0]
    lossy = charge.pressure(psi, p_man, np.full(n, p_man), y0, soc, True,
                            loss=(z, np.full(n, w)))[:, 0]
    before = psi[:, 0] < soc[0]
    np.testing.assert_array_equal(lossy[before], lossless[before])
    assert np.all(lossy[~before] <= lossless[~before])
    assert lossy[-1] < 0.9 * lossless[-1]
    vol = charge.model._volume_psi(psi)[:, 0]
    i0 = int(np.argmin(np.abs(psi[:, 0] - math.radians(60.0))))
    k_e = math.log(lossy[i0] / lossy[-1]) / math.log(vol[-1] / vol[i0])
    assert k_e > 1.40 > charge.model._ke
    work = lambda p: float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(vol)))    # noqa: E731
    eta = float(charge.heat_release_efficiency(p_man, w, soc)[0])
    y_eff = float(y0[0]) * eta
    lumped = charge.pressure(psi, p_man, np.full(n, p_man), np.full(n, y_eff), soc, True)[:, 0]
    # the same closed-part work (eta_hr's interpolation on its grid: 1e-2 of the burn's)
    assert abs(work(lumped) - work(lossy)) < 1e-2 * (work(lossless) - work(lossy) + 1.0) + \
        5e-3 * work(lossless)
