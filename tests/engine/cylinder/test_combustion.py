"""Cylinder-pressure model (fpem.engine.cylinder.combustion): geometry, trace shape and continuity, cycle
figures, energy bookkeeping, validation of [combustion]."""

import math

import numpy as np
import pytest

import fpem
from fpem.engine.cylinder import combustion as C
from fpem.engine.cylinder import combustion_params as CP
from fpem.definition import EngineDefinitionError, engine_from_dict

from shipped_paths import ENGINE_FILES, ENGINES_DIR

T_MAN = 298.15
BASE = {"compression_ratio": 10.5}


def with_combustion(engine, **values):
    """The engine with a [combustion] section of ``values`` over BASE (replacing its own)."""
    data = engine.to_dict()
    data["combustion"] = {**BASE, **values}
    data.pop("assumptions", None)
    return engine_from_dict(data, source="test.toml")


@pytest.fixture(scope="module")
def i4():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.fixture(scope="module")
def model(i4):
    return C.CylinderPressureModel(with_combustion(i4))


def single_cylinder_trace(model, psi_deg, **kw):
    """Cylinder 1's pressure at its cycle angles ``psi_deg`` (cylinder 1 fires at theta = 0)."""
    return model.pressure(np.radians(psi_deg), 1.0e5 if "p" not in kw else kw.pop("p"), T_MAN,
                          **kw)[..., 0]


# --------------------------------------------------------------------------- geometry

@pytest.mark.parametrize("path", ENGINE_FILES, ids=lambda p: p.stem)
def test_volume_at_dead_centres(path):
    """V(TDC) = V_c and V(BDC) - V(TDC) = A_p x piston travel (eq. 1.1 with pin offset)."""
    engine = with_combustion(fpem.load_engine(path))
    m = C.CylinderPressureModel(engine)
    a = engine.arrays
    # closed-form dead centres with pin offset e: collinear crank pin and rod,
    # s = sqrt((l +- r)^2 - e^2) at crank-pin angles asin(e/(l + r)), pi + asin(e/(l - r))
    s_top = np.sqrt((a.rod_length + a.radius) ** 2 - a.pin_offset ** 2)
    s_bot = np.sqrt((a.rod_length - a.radius) ** 2 - a.pin_offset ** 2)
    a_top = np.arcsin(a.pin_offset / (a.rod_length + a.radius))
    a_bot = np.pi + np.arcsin(a.pin_offset / (a.rod_length - a.radius))
    for i in range(engine.n_cylinders):
        th = np.array([a_top[i], a_bot[i]]) - a.pin_phase[i]
        s = fpem.piston_position(engine, th)[:, i]
        np.testing.assert_allclose(s, [s_top[i], s_bot[i]], rtol=1e-12)
        v = m.volume(th)[:, i]
        assert v[0] == pytest.approx(m.clearance_volume[i], rel=1e-12)
        assert v[1] - v[0] == pytest.approx(a.piston_area[i] * (s_top[i] - s_bot[i]), rel=1e-12)
    swept = a.piston_area * (s_top - s_bot)
    np.testing.assert_allclose(m.swept_volume, swept, rtol=1e-12)
    np.testing.assert_allclose(m.clearance_volume, swept / 9.5, rtol=1e-12)
    # nowhere outside [V_c, V_c + V_d]
    vol = m.volume(np.linspace(0.0, 2 * np.pi, 20001))
    assert np.all(vol >= m.clearance_volume * (1 - 1e-12))
    assert np.all(vol <= (m.clearance_volume + swept) * (1 + 1e-12))
    # V at each firing TDC (cycle angle 0) is exactly the clearance volume
    fire = fpem.mechanism.phasing.firing_angles(engine)
    np.testing.assert_allclose(np.diag(m.volume(fire)), m.clearance_volume, rtol=1e-12)


def test_thesis_displacement(i4):
    """Table A.1: V_d = 1294 cc; the bore in the file is derived from it."""
    m = C.CylinderPressureModel(with_combustion(i4))
    assert m.swept_volume.sum() == pytest.approx(1.294e-3, rel=1e-4)


# --------------------------------------------------------------------------- Wiebe

def test_wiebe_parameters_reference_values():
    """docs/engine_sections.md: 15 and 25 deg give a ~ 4.85, m ~ 1.95; 10 % and 85 % burnt there."""
    a, m, total = CP.wiebe_parameters(15.0, 25.0)
    assert a == pytest.approx(4.85, abs=0.01)
    assert m == pytest.approx(1.95, abs=0.01)
    assert total == 55.0
    xb = lambda x: 1.0 - math.exp(-a * (x / total) ** (m + 1.0))   # noqa: E731
    assert xb(15.0) == pytest.approx(0.10, abs=1e-12)
    assert xb(40.0) == pytest.approx(0.85, abs=1e-12)


def test_combustion_efficiency():
    np.testing.assert_allclose(CP.combustion_efficiency([0.5, 1.0, 1.2], 0.95),
                               [0.95 * 0.4, 0.95, 0.95])


# --------------------------------------------------------------------------- trace

EVENTS_DEG = {"ivc": -130.0, "soc": -25.0, "tdc": 0.0, "evo": 140.0, "blowdown_end": 180.0,
              "ivo": 350.0, "evc": -350.0, "gas_exchange_tdc": 360.0}


@pytest.mark.parametrize("fired", [True, False])
@pytest.mark.parametrize("event", list(EVENTS_DEG))
def test_trace_is_continuous_at_every_join(model, event, fired):
    """No jump at IVC, spark, EVO, end of blow-down, IVO, EVC or either TDC."""
    psi = EVENTS_DEG[event]
    eps = 1e-7
    left, right = single_cylinder_trace(model, np.array([psi - eps, psi + eps]), fired=fired)
    assert abs(right - left) <= 1e-5 * max(left, right), (event, left, right)


def test_trace_has_no_jump_anywhere(model):
    """Between neighbours on a 0.01 deg grid the pressure changes by less than the bound
    from its largest slope, so no step hides between the known joins."""
    psi = np.linspace(-360.0, 360.0, 72001)
    for fired in (True, False):
        p = single_cylinder_trace(model, psi, fired=fired)
        dp = np.abs(np.diff(p))
        # a step of 1 % of the local pressure in one 0.01 deg cell would be a jump
        assert np.all(dp < 0.01 * p[1:]), psi[np.argmax(dp / p[1:])]


def test_trace_phases(model, i4):
    """Intake at p_man, exhaust stroke at p_exh, compression above p_man, blow-down ends at
    p_exh."""
    par = model.parameters
    p_man = 0.5e5
    p = single_cylinder_trace(model, np.array([-300.0, -200.0, 200.0, 300.0, -60.0]), p=p_man)
    assert p[0] == pytest.approx(p_man) and p[1] == pytest.approx(p_man)
    assert p[2] == pytest.approx(par.exhaust_pressure) and p[3] == pytest.approx(
        par.exhaust_pressure)
    v = model.volume(np.radians([-130.0, -60.0]))[:, 0]
    assert p[4] == pytest.approx(p_man * (v[0] / v[1]) ** par.polytropic_compression)


def test_peak_pressure_after_tdc(model):
    """Default spark (25 deg BTDC): peak 10-20 deg ATDC; later spark moves it later."""
    m = model.cycle(1.0e5, T_MAN)
    assert np.all((m.peak_pressure_angle_deg > 10.0) & (m.peak_pressure_angle_deg < 20.0))
    late = model.cycle(1.0e5, T_MAN, spark_advance_deg=10.0)
    assert np.all(late.peak_pressure_angle_deg > m.peak_pressure_angle_deg + 5.0)
    assert np.all(late.peak_pressure < m.peak_pressure)


def test_misfire_trace(model):
    """Misfire: peak at TDC, nearly symmetric about it (k_e vs k_c), never above the fired
    trace, identical to it before the spark."""
    psi = np.linspace(-180.0, 180.0, 3601)
    fired = single_cylinder_trace(model, psi)
    misfire = single_cylinder_trace(model, psi, fired=False)
    assert abs(psi[np.argmax(misfire)]) < 0.2
    assert np.all(misfire <= fired * (1 + 1e-12))
    before = psi < -25.0
    np.testing.assert_allclose(misfire[before], fired[before], rtol=1e-12)
    # symmetric about TDC up to the two exponents: p(+x)/p(-x) = (V/V_c)^(k_c - k_e) ... >= 0.9
    inner = np.abs(psi) <= 130.0
    ratio = misfire[inner][::-1] / misfire[inner]
    assert np.all((ratio > 0.85) & (ratio < 1.18))
    mis = model.cycle(1.0e5, T_MAN, fired=False)
    assert np.all(mis.heat_released == 0.0)
    assert np.all(mis.net_imep < 0.0)          # a motored cylinder absorbs work


def test_cylinders_are_phased_by_the_firing_order(i4, model):
    """Cylinder i's trace is cylinder 1's shifted by its firing angle (order 1-3-4-2)."""
    fire = fpem.mechanism.phasing.firing_angles(i4)
    np.testing.assert_allclose(np.degrees(fire), [0.0, 540.0, 180.0, 360.0], atol=1e-9)
    psi = np.radians(np.linspace(-360.0, 359.0, 720))
    ref = model.pressure(psi, 0.6e5, T_MAN)[:, 0]
    for i in range(4):
        p = model.pressure(psi + fire[i], 0.6e5, T_MAN)[:, i]
        np.testing.assert_allclose(p, ref, rtol=1e-9)


def test_piston_forces_sign_and_value(model):
    theta = np.linspace(0, 4 * np.pi, 50)
    p = model.pressure(theta, 0.7e5, T_MAN)
    f = model.piston_forces(theta, 0.7e5, T_MAN)
    np.testing.assert_allclose(f, (p - model.parameters.crankcase_pressure) * model.piston_area)
    # firing cylinder pushes toward the crank, an intake stroke at part load pulls
    f1 = model.piston_forces(np.radians([15.0, -270.0]), 0.4e5, T_MAN)[:, 0]
    assert f1[0] > 0 > f1[1]


def test_scalar_fast_path_matches_vectorized(model):
    rng = np.random.default_rng(1)
    theta = rng.uniform(-30.0, 30.0, 400)
    for kw in ({}, {"fired": np.array([True, False, True, True])},
               {"spark_advance_deg": np.array([10.0, 20.0, 30.0, 40.0]),
                "air_fuel_ratio": np.array([12.0, 14.67, 16.0, 14.0])},
               {"fired": False, "spark_advance_deg": 5.0}):
        vec = model.piston_forces(theta, 0.55e5, 310.0, **kw)
        one = np.array([model.piston_forces(float(t), 0.55e5, 310.0, **kw) for t in theta])
        np.testing.assert_allclose(one, vec, rtol=1e-12, atol=1e-9)


def test_broadcasting(model):
    theta = np.linspace(0, 1, 6).reshape(2, 3)
    p_man = np.array([[0.4e5], [0.9e5]])
    out = model.pressure(theta, p_man, T_MAN, fired=np.array([True, True, False, True]))
    assert out.shape == (2, 3, 4)
    np.testing.assert_allclose(out[1, 2], model.pressure(theta[1, 2], 0.9e5, T_MAN,
                                                         fired=[True, True, False, True]))


def test_temperature_trace(model):
    psi = np.radians([-300.0, -130.0, -60.0, 15.0, 200.0])
    t = model.temperature(psi, 1.0e5, T_MAN)[:, 0]
    par = model.parameters
    t_ivc = (1 - par.residual_fraction) * T_MAN + par.residual_fraction * par.residual_temperature
    assert t[0] == pytest.approx(t_ivc) and t[1] == pytest.approx(t_ivc)
    assert t_ivc < t[2] < 900.0
    assert 2000.0 < t[3] < 3500.0            # burnt gas after TDC
    assert 700.0 < t[4] < 1500.0             # exhaust stroke
    psi = np.linspace(-360.0, 360.0, 14401)
    tt = model.temperature(np.radians(psi), 1.0e5, T_MAN)[:, 0]
    assert np.all(np.abs(np.diff(tt)) < 0.02 * tt[1:])


# --------------------------------------------------------------------------- cycle figures

def test_imep_plausible(model):
    """Naturally aspirated SI engine: net IMEP about 9-13 bar at WOT, ~5 bar at 0.5 bar."""
    wot = model.cycle(1.0e5, T_MAN)
    part = model.cycle(0.5e5, T_MAN)
    assert np.all((wot.net_imep > 9.0e5) & (wot.net_imep < 13.0e5))
    assert np.all((part.net_imep > 3.5e5) & (part.net_imep < 6.0e5))
    assert np.all(wot.pumping_mep < 0) and np.all(part.pumping_mep < wot.pumping_mep)
    # pumping loop: about (p_man - p_exh) over the gas-exchange strokes
    np.testing.assert_allclose(part.pumping_mep, 0.5e5 - 1.1e5, rtol=0.1)
    assert np.all((wot.peak_pressure > 4.0e6) & (wot.peak_pressure < 8.0e6))


def test_heat_released_is_fuel_energy(model):
    """Q = m_f q_HV eta_f = m c_v Delta T with the trapped mass from p_ivc V_ivc / (R T_ivc)."""
    par = model.parameters
    for p_man, afr in ((1.0e5, 14.67), (0.45e5, 13.0), (0.7e5, 16.5)):
        m = model.cycle(p_man, T_MAN, air_fuel_ratio=afr)
        t_ivc = 0.93 * T_MAN + 0.07 * 1000.0
        total = p_man * model.volume_ivc / (287.0 * t_ivc)
        np.testing.assert_allclose(m.trapped_mass, total, rtol=1e-12)
        fuel = 0.93 * total / (afr + 1.0)
        np.testing.assert_allclose(m.trapped_fuel_mass, fuel, rtol=1e-12)
        np.testing.assert_allclose(m.trapped_air_mass, afr * fuel, rtol=1e-12)
        lam = afr / 14.67
        eta = 0.95 * min(1.0, 1.2 * lam - 0.2)
        np.testing.assert_allclose(m.heat_released, fuel * 44.0e6 * eta, rtol=1e-12)
        delta_t = 0.93 * 44.0e6 * eta / ((lam * 14.67 + 1.0) * par.cv)
        np.testing.assert_allclose(m.heat_released, total * par.cv * delta_t, rtol=1e-12)


def _asymptote_work_numeric(model, p_man, fired=True):
    """oint p dV of the asymptotic cycle, integrated numerically and built independently."""
    par = model.parameters
    kc, ke = par.polytropic_compression, par.polytropic_expansion
    t_ivc = (1 - par.residual_fraction) * T_MAN + par.residual_fraction * par.residual_temperature
    psi_c = np.radians(np.linspace(-130.0, 0.0, 200001))
    psi_e = np.radians(np.linspace(0.0, 140.0, 200001))
    vc = model.volume(psi_c)[:, 0]
    ve = model.volume(psi_e)[:, 0]
    pc = p_man * (vc[0] / vc) ** kc
    t2 = t_ivc * (vc[0] / vc[-1]) ** (kc - 1)
    lam = 1.0
    dT = 0.93 * 44e6 * 0.95 / ((lam * 14.67 + 1) * par.cv) if fired else 0.0
    k_exp = ke if fired else kc        # a misfired charge expands on its compression polytrope
    pe = pc[-1] * (t2 + dT) / t2 * (ve[0] / ve) ** k_exp
    trap = lambda p, v: np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(v))   # noqa: E731
    return trap(pc, vc) + trap(pe, ve)


@pytest.mark.parametrize("fired", [True, False])
def test_first_law_of_the_asymptotic_cycle(model, fired):
    """W = Q_released - Q_rejected,c - Q_rejected,e - (U_EVO - U_IVC), with the work integrated
    numerically from independently built polytropes."""
    m = model.cycle(0.8e5, T_MAN, fired=fired)
    w_num = _asymptote_work_numeric(model, 0.8e5, fired)
    np.testing.assert_allclose(m.asymptote_work, w_num, rtol=1e-6)
    balance = (m.heat_released - m.heat_rejected_compression - m.heat_rejected_expansion
               - m.exhaust_energy)
    np.testing.assert_allclose(balance, w_num, rtol=1e-6)


def test_blended_cycle_work_close_to_asymptote(model):
    """The Wiebe blend spreads the burn over 55 deg; the closed-part work of the trace stays
    within 10 % of the instant-burn asymptotic cycle and below it (finite-burn loss)."""
    m = model.cycle(1.0e5, T_MAN)
    psi = np.radians(np.linspace(-130.0, 140.0, 54001))
    p = model.pressure(psi, 1.0e5, T_MAN)[:, 0]
    v = model.volume(psi)[:, 0]
    w_closed = np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(v))
    assert 0.9 * m.asymptote_work[0] < w_closed < m.asymptote_work[0]


def test_heat_rejection_sign_and_zero_at_gamma(i4):
    """Heat leaves the gas when k_c < gamma < k_e; none when the polytropes are isentropes
    (the exponents given: the shipped k_e is the burnt gas's isentrope, below gamma)."""
    m = C.CylinderPressureModel(with_combustion(
        i4, polytropic_compression=1.25, polytropic_expansion=1.30)).cycle(1.0e5, T_MAN)
    assert np.all(m.heat_rejected_compression > 0) and np.all(m.heat_rejected_expansion > 0)
    gamma = 1.0 + 287.0 / 1000.0
    iso = C.CylinderPressureModel(with_combustion(
        i4, polytropic_compression=gamma, polytropic_expansion=gamma)).cycle(1.0e5, T_MAN)
    np.testing.assert_allclose(iso.heat_rejected_compression, 0.0, atol=1e-9)
    np.testing.assert_allclose(iso.heat_rejected_expansion, 0.0, atol=1e-9)
    # then the Otto efficiency holds: W / Q = 1 - (V_3 / V_EVO)^(gamma-1) ... up to the
    # unexpanded remainder: W = Q - (U_EVO - U_IVC)
    np.testing.assert_allclose(iso.asymptote_work, iso.heat_released - iso.exhaust_energy,
                               rtol=1e-12)


def test_mean_indicated_torque(model):
    m = model.cycle(1.0e5, T_MAN)
    tau = model.mean_indicated_torque(1.0e5, T_MAN, n=2881)
    assert tau == pytest.approx(m.indicated_work.sum() / (4 * np.pi), rel=1e-12)
    assert 80.0 < tau < 140.0                   # 1.3 L naturally aspirated at WOT
    one_down = model.mean_indicated_torque(1.0e5, T_MAN, fired=[True, False, True, True])
    mis = model.cycle(1.0e5, T_MAN, fired=False)
    expect = (3 * m.indicated_work[0] + mis.indicated_work[0]) / (4 * np.pi)
    assert one_down == pytest.approx(expect, rel=2e-3)


def test_cycle_work_converges_with_grid(model):
    coarse = model.cycle(0.6e5, T_MAN, n=1441).net_imep
    fine = model.cycle(0.6e5, T_MAN, n=11521).net_imep
    np.testing.assert_allclose(coarse, fine, rtol=2e-3)


# --------------------------------------------------------------------------- validation

@pytest.mark.parametrize("values, key, words", [
    ({"compression_ratio": 1.0}, "compression_ratio", "greater than 1"),
    ({"polytropic_compression": 1.0}, "polytropic_compression", "greater than 1"),
    ({"polytropic_expansion": 0.9}, "polytropic_expansion", "greater than 1"),
    ({"residual_temperature": 0.0}, "residual_temperature", "positive"),
    ({"residual_temperature": -300.0}, "residual_temperature", "positive"),
    ({"cv": -1.0}, "cv", "positive"),
    ({"residual_fraction": 1.0}, "residual_fraction", "[0, 1)"),
    ({"exhaust_pressure": 0.0}, "exhaust_pressure", "positive"),
    ({"heating_value": 0.0}, "heating_value", "positive"),
    ({"combustion_efficiency": 1.2}, "combustion_efficiency", "(0, 1]"),
    ({"relative_air_fuel_ratio": 0.1}, "relative_air_fuel_ratio", "lambda"),
    ({"stoichiometric_afr": -14.0}, "stoichiometric_afr", "positive"),
    ({"spark_advance_deg": -150.0}, "spark_advance_deg", "EVO"),
    ({"spark_advance_deg": 140.0}, "spark_advance_deg", "IVC"),
    ({"ivc_deg": 10.0}, "ivc_deg", "between"),
    ({"evo_deg": -10.0}, "evo_deg", "between"),
    ({"ivo_deg": 130.0}, "ivo_deg", "after EVO"),
    ({"evc_deg": -375.0}, "evc_deg", "after IVO"),
    ({"evc_deg": -120.0}, "evc_deg", "before IVC"),
    ({"ivc_deg": -340.0, "evc_deg": -330.0}, "evc_deg", "before IVC"),
    ({"blowdown_deg": 230.0}, "blowdown_deg", "end by IVO"),
    ({"burn_delay_deg": 0.0}, "burn_delay_deg", "positive"),
    ({"combustion_angle_deg": 150.0}, "combustion_angle_deg", "outside"),
    ({"compresion_ratio": 10.0}, "compresion_ratio", "did you mean 'compression_ratio'"),
])
def test_validation(i4, values, key, words):
    with pytest.raises(EngineDefinitionError) as err:
        with_combustion(i4, **values)
    assert err.value.source == "test.toml"
    assert err.value.key == f"combustion.{key}"
    assert words in str(err.value)
    assert str(err.value).startswith("test.toml: combustion.")


def test_missing_compression_ratio(i4):
    data = i4.to_dict()
    data.pop("assumptions", None)
    data["combustion"] = {"exhaust_pressure": 1.0e5}
    with pytest.raises(EngineDefinitionError, match=r"x\.toml: combustion\.compression_ratio: "
                                                    r"missing required key"):
        engine_from_dict(data, source="x.toml")


def test_missing_section_names_file(i4):
    data = i4.to_dict()
    data.pop("assumptions", None)
    for name in ("combustion", "intake", "fuel", "friction", "load"):
        data.pop(name, None)
    bare = engine_from_dict(data, source="bare.toml")
    with pytest.raises(EngineDefinitionError, match=r"bare\.toml: combustion: missing section"):
        CP.CombustionParameters.from_engine(bare)


@pytest.mark.parametrize("kwargs, argument", [
    ({"spark_advance_deg": -145.0}, "spark_advance_deg"),
    ({"spark_advance_deg": np.array([25.0, 25.0, 200.0, 25.0])}, "spark_advance_deg"),
    ({"air_fuel_ratio": 1.0}, "air_fuel_ratio"),
])
@pytest.mark.parametrize("theta", [0.1, np.linspace(0, 1, 5)])
def test_bad_arguments_name_the_argument(model, kwargs, argument, theta):
    with pytest.raises(ValueError, match=argument):
        model.pressure(theta, 0.5e5, T_MAN, **kwargs)


@pytest.mark.parametrize("theta", [0.1, np.linspace(0, 1, 5)])
def test_bad_manifold_state(model, theta):
    with pytest.raises(ValueError, match="manifold_pressure"):
        model.pressure(theta, -1.0, T_MAN)
    with pytest.raises(ValueError, match="manifold_temperature"):
        model.pressure(theta, 0.5e5, 0.0)


def test_defaults_filled(i4):
    par = CP.CombustionParameters.from_engine(with_combustion(i4))
    assert par.air_fuel_ratio == par.stoichiometric_afr == 14.67
    assert par.ivc_deg == -130.0 and par.evo_deg == 140.0
    assert par.evc_unwrapped_deg == 370.0
    assert par.heat_capacity_ratio == pytest.approx(1.287)
    rich = CP.CombustionParameters.from_engine(with_combustion(i4, relative_air_fuel_ratio=0.9,
                                                              stoichiometric_afr=14.5))
    assert rich.air_fuel_ratio == pytest.approx(0.9 * 14.5)


def test_engine_round_trip(i4):
    """to_dict / with_changes keep the sections (defaults filled) valid."""
    e = with_combustion(i4, ivc_deg=-120.0)
    again = engine_from_dict(e.to_dict(), source="again.toml")
    assert dict(again.section("combustion")) == dict(e.section("combustion"))
    changed = e.with_changes(combustion={"spark_advance_deg": 30.0})
    assert changed.section("combustion")["spark_advance_deg"] == 30.0
    assert changed.section("combustion")["ivc_deg"] == -120.0


#: Shipped engines with a cylinder-pressure model (the MSL engines have a gas-force law of
#: their own, [gas_force2], and no [combustion]).
COMBUSTION_FILES = [p for p in ENGINE_FILES
                    if "[combustion]" in p.read_text(encoding="utf-8")]


@pytest.mark.parametrize("path", COMBUSTION_FILES, ids=lambda p: p.stem)
def test_every_shipped_engine(path):
    """Each shipped engine file carries a [combustion] section the model accepts: WOT net
    IMEP 9-13 bar, peak 10-20 deg after each cylinder's firing TDC, the same for every
    cylinder of equal geometry, and cycle-mean torque = sum of works / 4 pi."""
    engine = fpem.load_engine(path)
    model = C.CylinderPressureModel(engine)
    m = model.cycle(1.0e5, T_MAN)
    assert np.all((m.net_imep > 9.0e5) & (m.net_imep < 13.0e5))
    assert np.all((m.peak_pressure_angle_deg > 10.0) & (m.peak_pressure_angle_deg < 20.0))
    np.testing.assert_allclose(m.net_imep, m.net_imep[0], rtol=1e-9)
    # the trace over one 720 deg cycle in crank angle: every cylinder fires once
    theta = np.linspace(0.0, 4 * np.pi, 14401)
    p = model.pressure(theta, 1.0e5, T_MAN)
    peaks = np.degrees(theta[np.argmax(p, axis=0)])
    expect = np.mod(np.degrees(fpem.mechanism.phasing.firing_angles(engine)) + m.peak_pressure_angle_deg,
                    720.0)
    np.testing.assert_allclose(peaks, expect, atol=0.1)


# --------------------------------------------------------------------------- invariants

from hypothesis import given, settings, strategies as st   # noqa: E402


@st.composite
def timings(draw):
    ivc = draw(st.floats(-220.0, -90.0))
    evo = draw(st.floats(90.0, 175.0))
    blowdown = draw(st.floats(10.0, 80.0))       # blends of >= 10 deg: no steep cells
    ivo = draw(st.floats(evo + blowdown + 1.0, 359.0))
    evc = draw(st.floats(ivo + 10.0, min(ivo + 80.0, 719.0 + ivc))) - 720.0
    spark = draw(st.floats(-30.0, 50.0))
    return {"ivc_deg": ivc, "evo_deg": evo, "blowdown_deg": blowdown, "ivo_deg": ivo,
            "evc_deg": evc, "spark_advance_deg": spark,
            "burn_delay_deg": draw(st.floats(5.0, 30.0)),
            "burn_duration_deg": draw(st.floats(10.0, 50.0)),
            "compression_ratio": draw(st.floats(6.0, 14.0)),
            "polytropic_compression": draw(st.floats(1.2, 1.4)),
            "polytropic_expansion": draw(st.floats(1.2, 1.4))}


@settings(max_examples=25, deadline=None)
@given(values=timings(), p_man=st.floats(0.2e5, 1.0e5))
def test_random_valid_timings_give_continuous_positive_traces(i4, values, p_man):
    """For any valid cam, spark and burn: positive, jump-free traces, misfire below fired,
    the first law of the asymptotic cycle, and the scalar path equal to the vector path."""
    model = C.CylinderPressureModel(with_combustion(i4, **values))
    psi = np.linspace(-360.0, 360.0, 14401)
    events = [values[k] for k in ("ivc_deg", "evo_deg", "ivo_deg", "evc_deg")]
    events += [values["evo_deg"] + values["blowdown_deg"], -values["spark_advance_deg"], 0.0]
    for fired in (True, False):
        p = single_cylinder_trace(model, psi, p=p_man, fired=fired)
        assert np.all(p > 0)
        jump = np.abs(np.diff(p)) / p.max()                   # 0.05 deg cells
        assert jump.max() < 0.02, (psi[np.argmax(jump)], jump.max())
        for ev in events:
            left, right = single_cylinder_trace(model, np.array([ev - 1e-7, ev + 1e-7]),
                                                p=p_man, fired=fired)
            assert abs(right - left) <= 1e-5 * max(left, right)
    # up to theta_c (TDC) a misfire follows the compression polytrope, the fired trace lies
    # on or above it; once the burn is complete the fired trace is the expansion polytrope
    # of the hotter charge, above the misfire's.  (During a burn that starts after TDC the
    # fired trace blends from the compression polytrope continued past TDC, which lies
    # below the misfire's k_e expansion when k_e < k_c: Eriksson and Andersson's blend.)
    a, m_w, total = CP.wiebe_parameters(values["burn_delay_deg"], values["burn_duration_deg"])
    soc = -values["spark_advance_deg"]
    done = soc + total                          # x_b = 1 - exp(-a) there, a > 1
    check = ((psi > values["ivc_deg"]) & (psi <= 0.0)) | ((psi > done) & (psi < values["evo_deg"]))
    fired_p = single_cylinder_trace(model, psi[check], p=p_man)
    mis_p = single_cylinder_trace(model, psi[check], p=p_man, fired=False)
    assert a > 1.0
    assert np.all(mis_p <= fired_p * (1 + 1e-12))
    m = model.cycle(p_man, T_MAN)
    balance = (m.heat_released - m.heat_rejected_compression - m.heat_rejected_expansion
               - m.exhaust_energy)
    np.testing.assert_allclose(balance, m.asymptote_work, rtol=1e-9)
    theta = np.radians(psi[::400])
    np.testing.assert_allclose(np.array([model.pressure(float(t), p_man, T_MAN) for t in theta]),
                               model.pressure(theta, p_man, T_MAN), rtol=1e-12)
