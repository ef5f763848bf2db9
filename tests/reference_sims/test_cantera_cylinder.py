"""The Cantera cylinder: its own first law closes, its step is resolved."""

import dataclasses
import math

import numpy as np
import pytest

import fpem
from reference_sims.cantera_cylinder import CanteraCylinder, OperatingPoint, _mixtures
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def engine():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


OP = OperatingPoint(manifold_pressure=60e3, manifold_temperature=298.15, omega=209.4,
                    spark_advance_deg=23.0, trapped_fuel=1.4e-5, residual_fraction=0.08,
                    ivc_temperature=340.0)


def _sensible_energy(cyl, run, index, x_r):
    """m u_s of the zone at grid point ``index`` (the tables the run integrates)."""
    c = cyl.combustion
    _, _, u_u, u_b, *_ = _mixtures(cyl.lam * c["stoichiometric_afr"])
    grid = np.arange(200.0, 4000.01, 2.0)
    xb = x_r + (1.0 - x_r) * run.burnt_fraction[index]
    t = run.temperature[index]
    return run.mass * ((1 - xb) * np.interp(t, grid, u_u) + xb * np.interp(t, grid, u_b))


def test_first_law_closes(engine):
    """U(EVO) - U(IVC) = Q_fuel x_b(EVO) - W - Q_wall: the work is a trapezoid sum on the
    0.1 deg grid (error ~ h^2 p'' V' ~ 1e-5 of the work), the RK4 state ~ h^4; 1e-4 of the
    fuel heat is above both (measured 2e-7) and far below any missing term (the wall loss
    is 26 % of the fuel heat)."""
    cyl = CanteraCylinder(engine)
    run = cyl.run(OP)
    du = _sensible_energy(cyl, run, -1, OP.residual_fraction) - \
        _sensible_energy(cyl, run, 0, OP.residual_fraction)
    balance = run.heat_released * run.burnt_fraction[-1] - run.work - run.heat_to_wall
    assert run.heat_to_wall > 0.1 * run.heat_released
    assert abs(du - balance) < 1e-4 * run.heat_released


def test_step_resolved(engine):
    """0.1 deg against 0.05 deg: peak pressure within 1e-6 relative (RK4, the error falls
    as h^4; measured 2e-8) and the work within 1e-5 (trapezoid, h^2; measured 5e-7)."""
    a = CanteraCylinder(engine, step_deg=0.1).run(OP)
    b = CanteraCylinder(engine, step_deg=0.05).run(OP)
    assert abs(a.pressure.max() / b.pressure.max() - 1.0) < 1e-6
    assert abs(a.work / b.work - 1.0) < 1e-5


def test_motored_adiabatic_limit_is_isentropic():
    """With the smallest wall loss the section allows (C_w = 0.01) a motored compression
    keeps the entropy of the unburnt gas: T at TDC from Cantera's isentrope within 0.5 K
    (the 1 % Woschni loss left moves it about 0.3 K)."""
    data = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml").to_dict()
    data["combustion"]["woschni_multiplier"] = 0.01
    eng = fpem.engine_from_dict(data)
    cyl = CanteraCylinder(eng)
    op = dataclasses.replace(OP, fired=False, residual_fraction=0.0)
    run = cyl.run(op)
    k = int(np.argmin(np.abs(run.angle_deg)))
    r_u, _, u_u, _, cv_u, _, _ = _mixtures(cyl.lam * eng.section("combustion")["stoichiometric_afr"])
    grid = np.arange(200.0, 4000.01, 2.0)
    # isentrope of the unburnt gas: ds = cv dT / T - R dv / v = 0 on the table
    s = np.concatenate([[0.0], np.cumsum(0.5 * (cv_u[1:] / grid[1:] + cv_u[:-1] / grid[:-1])
                                         * np.diff(grid))])
    target = np.interp(op.ivc_temperature, grid, s) + r_u * math.log(run.volume[0] /
                                                                     run.volume[k])
    t_isentrope = np.interp(target, s, grid)
    assert abs(run.temperature[k] - t_isentrope) < 0.5


def test_the_adiabat_is_the_polytrope_of_its_gamma():
    """``CanteraCylinder.adiabat`` integrates ``d ln T = -(gamma - 1) d ln V``: its pressure is
    ``p0 (V0/V)^gamma`` to the Simpson step error (< 1e-12 at 0.1 deg), and it ends exactly
    at the angle asked for."""
    ref = CanteraCylinder(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))
    ang, p = ref.adiabat(40e3, -130.0, 0.0, 1.3)
    assert ang[0] == -130.0 and ang[-1] == 0.0
    vol = ref.volume(np.radians(ang))
    assert np.max(np.abs(p / (40e3 * (vol[0] / vol) ** 1.3) - 1.0)) < 1e-12
