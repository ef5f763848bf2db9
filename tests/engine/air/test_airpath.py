"""Air path, fuel film, friction and load (fpem.engine.air.airpath): thesis eqs. 3.21-3.23, 4.22-4.23,
A.1, validation of [intake], [fuel], [friction], [load]."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

import fpem
from fpem.engine.air import airpath as A
from fpem.engine.cylinder import combustion as C
from fpem.definition import EngineDefinitionError, engine_from_dict

from shipped_paths import ENGINES_DIR

INTAKE = {"manifold_volume": 1.127e-3, "throttle_diameter": 0.040,
          "discharge_coefficient": 0.32,
          "volumetric_efficiency": [0.6718, 0.00162, -3.19e-6, 7.623e-10]}
FRICTION = {"a0": 5.5e4, "a1": 350.41e-5, "a2": 520e-3, "a3": 6.6e-6, "a4": 4.3e-9}


@pytest.fixture(scope="module")
def i4():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


def with_sections(engine, **sections):
    data = engine.to_dict()
    data.pop("assumptions", None)
    for name in ("combustion", "intake", "fuel", "friction", "load"):
        data.pop(name, None)
    data.update(sections)
    return engine_from_dict(data, source="test.toml")


@pytest.fixture(scope="module")
def intake(i4):
    return A.IntakeParameters.from_engine(with_sections(i4, intake=INTAKE))


# --------------------------------------------------------------------------- throttle

def test_critical_ratio():
    assert A.critical_pressure_ratio(1.4) == pytest.approx(0.528282, rel=1e-6)


def test_choked_branch_is_continuous(intake):
    """beta_2 and the flow are continuous at the critical ratio, flat below it (choked)."""
    crit = A.critical_pressure_ratio(1.4)
    eps = 1e-9
    below, above = A.pressure_ratio_function([crit - eps, crit + eps], 1.4)
    assert below == pytest.approx(above, rel=1e-7)
    # the compressible-orifice choked value
    # sqrt((gamma-1)/(gamma+1)) (2/(gamma+1))^(1/(gamma-1))
    choked = math.sqrt(0.4 / 2.4) * (2 / 2.4) ** (1 / 0.4)
    np.testing.assert_allclose(A.pressure_ratio_function([0.0, 0.2, crit - 1e-6], 1.4), choked,
                               rtol=1e-12)
    p_amb = intake.ambient_pressure
    flows = A.throttle_mass_flow(30.0, np.array([crit - eps, crit + eps]) * p_amb, intake)
    assert flows[0] == pytest.approx(flows[1], rel=1e-7)


def test_thesis_printed_choked_constant_differs_by_sqrt_gamma():
    """Eq. 3.21c as printed, sqrt((1/gamma') (2/(gamma+1))^((gamma+1)/(gamma-1))), is the
    continuous choked value divided by sqrt(gamma): this documents why fpem does not use it."""
    g = 1.4
    printed = math.sqrt((g - 1) / (2 * g) * (2 / (g + 1)) ** ((g + 1) / (g - 1)))
    ours = float(A.pressure_ratio_function(0.1, g))
    assert ours == pytest.approx(math.sqrt(g) * printed, rel=1e-12)


def test_subsonic_branch_formula(intake):
    """P_r >= critical: m = C_D P_amb sqrt(gamma') / sqrt(R T) beta_1
    sqrt(P_r^(2/g) - P_r^((g+1)/g)) + m_aio (eq. 3.21), computed by hand at one point."""
    pr, alpha = 0.8, 20.0
    beta1 = math.pi / 4 * 0.04 ** 2 * (1 - math.cos(math.radians(alpha)))
    beta2 = math.sqrt(pr ** (2 / 1.4) - pr ** (2.4 / 1.4))
    expect = 0.32 * 101325.0 * math.sqrt(7.0) / math.sqrt(287.0 * 298.15) * beta1 * beta2 + 1e-4
    assert float(A.throttle_mass_flow(alpha, pr * 101325.0, intake)) == pytest.approx(expect,
                                                                                       rel=1e-12)


def test_throttle_flow_monotone(intake):
    alpha = np.linspace(0.0, 90.0, 181)
    flow = A.throttle_mass_flow(alpha, 0.4e5, intake)
    assert flow[0] == pytest.approx(intake.idle_air_mass_flow)
    assert np.all(np.diff(flow) > 0)
    pr = np.linspace(0.01, 1.0, 500)
    flow_p = A.throttle_mass_flow(40.0, pr * intake.ambient_pressure, intake)
    assert np.all(np.diff(flow_p) <= 1e-15)
    assert np.all(np.diff(flow_p[pr > 0.53]) < 0)          # subsonic: strictly falling
    assert flow_p[-1] == pytest.approx(intake.idle_air_mass_flow)   # no pressure drop, no flow


@pytest.mark.parametrize("alpha", [-1.0, 90.5, [10.0, 95.0]])
def test_throttle_out_of_range(intake, alpha):
    with pytest.raises(ValueError, match=r"throttle_deg: .* outside the throttle range \[0, 90\]"):
        A.throttle_mass_flow(alpha, 0.5e5, intake)


def test_manifold_pressure_must_be_positive(intake):
    with pytest.raises(ValueError, match="manifold_pressure"):
        A.throttle_mass_flow(10.0, 0.0, intake)


# --------------------------------------------------------------------------- manifold, port

def test_volumetric_efficiency_table_a2(intake):
    w = np.array([0.0, 75.0, 150.0])
    b = INTAKE["volumetric_efficiency"]
    expect = b[0] + b[1] * w + b[2] * w ** 2 + b[3] * w ** 3
    np.testing.assert_allclose(A.volumetric_efficiency(w, intake), expect, rtol=1e-14)
    assert 0.7 < expect[1] < expect[2] < 0.9


def test_port_flow_and_manifold_rate(intake, i4):
    vd = A.displacement(i4)
    assert vd == pytest.approx(1.294e-3, rel=1e-4)          # Table A.1
    p, w = 0.5e5, 120.0
    eta = float(A.volumetric_efficiency(w, intake))
    m_ao = float(A.port_mass_flow(p, w, intake, vd))
    assert m_ao == pytest.approx(eta * vd * w * p / (287.0 * 298.15 * 4 * math.pi), rel=1e-14)
    rate = float(A.manifold_pressure_rate(15.0, p, w, intake, vd))
    m_ai = float(A.throttle_mass_flow(15.0, p, intake))
    assert rate == pytest.approx(298.15 * 1.4 * 287.0 / 1.127e-3 * (m_ai - m_ao), rel=1e-12)
    # vectorized over states
    r = A.manifold_pressure_rate(np.array([5.0, 15.0]), np.array([0.3e5, 0.5e5]),
                                 np.array([80.0, 120.0]), intake, vd)
    assert r.shape == (2,) and r[1] == pytest.approx(rate)


def test_displacement_with_pin_offset():
    e = fpem.load_engine(ENGINES_DIR / "single_offset.toml")
    a = e.arrays
    travel = (np.sqrt((a.rod_length + a.radius) ** 2 - a.pin_offset ** 2)
              - np.sqrt((a.rod_length - a.radius) ** 2 - a.pin_offset ** 2))
    assert A.displacement(e) == pytest.approx(float(np.sum(a.piston_area * travel)), rel=1e-14)
    if np.any(a.pin_offset != 0):
        assert A.displacement(e) > float(np.sum(a.piston_area * 2 * a.radius))


# --------------------------------------------------------------------------- fuel

def test_fuel_film_steady_state_and_compensation():
    fuel = A.FuelParameters(film_fraction=0.3, film_time_constant=0.25, air_fuel_ratio=14.67)
    air = np.array([1e-3, 5e-3])
    m_fi = A.injected_fuel_for_air(air, fuel)
    np.testing.assert_allclose(m_fi, air / 14.67)
    film = 0.3 * 0.25 * m_fi                                # steady film: eps tau m_fi
    np.testing.assert_allclose(A.fuel_film_rate(film, m_fi, fuel), 0.0, atol=1e-20)
    np.testing.assert_allclose(A.fuel_into_cylinders(film, m_fi, fuel), air / 14.67, rtol=1e-12)
    # a film left from richer running: the compensating injection delivers the target now
    film = 2.0 * film
    comp = A.injected_fuel_for_air(air, fuel, film_mass=film)
    np.testing.assert_allclose(A.fuel_into_cylinders(film, comp, fuel), air / 14.67, rtol=1e-12)
    assert np.all(comp < m_fi)
    assert A.injected_fuel_for_air(1e-3, fuel, film_mass=1.0) == 0.0   # never negative


def test_fuel_film_time_response():
    """A step of injected fuel: the film relaxes with tau_f (analytic first-order response)."""
    fuel = A.FuelParameters(film_fraction=0.4, film_time_constant=0.2, air_fuel_ratio=14.67)
    dt, m_ff, m_fi = 1e-4, 0.0, 1e-4
    for _ in range(int(0.2 / dt)):                           # RK2 to t = tau
        k1 = A.fuel_film_rate(m_ff, m_fi, fuel)
        k2 = A.fuel_film_rate(m_ff + dt * k1, m_fi, fuel)
        m_ff += 0.5 * dt * (k1 + k2)
    assert m_ff == pytest.approx(0.4 * 0.2 * m_fi * (1 - math.exp(-1.0)), rel=1e-6)


# --------------------------------------------------------------------------- torques

def test_friction_table_4_3(i4):
    fr = A.FrictionParameters.from_engine(with_sections(i4, friction=FRICTION))
    vd = A.displacement(i4)
    w = 150.0
    fmep = 5.5e4 + 350.41e-5 * w + 520e-3 * w ** 2 + 6.6e-6 * w ** 3 + 4.3e-9 * w ** 4
    assert float(A.friction_mean_effective_pressure(w, fr)) == pytest.approx(fmep, rel=1e-14)
    assert float(A.friction_torque(w, fr, vd)) == pytest.approx(vd * fmep / (4 * math.pi))
    # the thesis's torque at every running speed: tanh(omega / 1 rad/s) from 19 rad/s is
    # 1 - 6e-17 at most, under half an ulp of 1, so a correctly rounded tanh gives 1.0 and
    # the torque is eq. 4.23b to the bit; numpy's tanh loops differ by machine (baseline,
    # AVX2, AVX-512) and may be an ulp low, so the bound is 2 ulp of the product (4.4e-16)
    speeds = np.linspace(19.0, 700.0, 50)
    np.testing.assert_allclose(
        A.friction_torque(speeds, fr, vd),
        vd * A.friction_mean_effective_pressure(speeds, fr) / (4 * math.pi),
        rtol=4.5e-16, atol=0)


def test_friction_opposes_the_motion_and_is_smooth_through_zero(i4):
    """A crank turning backwards is braked too (tau_fr < 0 pushes toward +theta), the torque
    is odd in omega, and it passes zero continuously with a slope bounded by
    tau_fr(omega_s) / omega_s (no jump for the integrators)."""
    fr = A.FrictionParameters.from_engine(with_sections(i4, friction=FRICTION))
    vd = A.displacement(i4)
    w = np.linspace(-300.0, 300.0, 6001)          # 0.1 rad/s apart, through 0
    tau = A.friction_torque(w, fr, vd)
    assert np.all(tau * w >= 0.0)                 # dissipative: never drives the crank
    np.testing.assert_allclose(tau, -tau[::-1], rtol=0, atol=1e-12)
    assert float(A.friction_torque(0.0, fr, vd)) == 0.0
    scale = float(A.friction_torque(A.FRICTION_SIGN_SPEED, fr, vd)) / A.FRICTION_SIGN_SPEED
    slope = np.diff(tau) / np.diff(w)
    assert np.all(np.abs(slope) <= 1.5 * scale)   # tanh' <= 1, the polynomial adds ~0


def test_load_constant_and_table(i4):
    const = A.LoadParameters.from_engine(with_sections(i4, load={"torque": 12.0}))
    assert A.load_torque(0.0, 100.0, const) == 12.0
    np.testing.assert_allclose(A.load_torque(0.0, np.array([1.0, 2.0]), const), 12.0)
    table = A.LoadParameters.from_engine(with_sections(
        i4, load={"speed_points": [50.0, 150.0], "torque_points": [5.0, 25.0]}))
    np.testing.assert_allclose(A.load_torque(0.0, np.array([0.0, 100.0, 400.0]), table),
                               [5.0, 15.0, 25.0])
    none = A.LoadParameters.from_engine(with_sections(i4))
    assert A.load_torque(0.0, 100.0, none) == 0.0


# --------------------------------------------------------------------------- thesis engine

@pytest.mark.parametrize("omega", [75.0, 150.0])
def test_thesis_operating_range_reachable(omega):
    """Steady state of the thesis I4 (mean indicated torque = friction + load, throttle flow
    = port flow) at idle and at 150 rad/s: throttle angles inside a plausible 3-30 deg."""
    e = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    model = C.CylinderPressureModel(e)
    intake = A.IntakeParameters.from_engine(e)
    friction = A.FrictionParameters.from_engine(e)
    load = A.LoadParameters.from_engine(e)
    vd = A.displacement(e)
    t_man = intake.manifold_temperature
    need = float(A.friction_torque(omega, friction, vd) + A.load_torque(0.0, omega, load))
    p_man = brentq(lambda p: model.mean_indicated_torque(p, t_man, n=721) - need,
                   5e3, intake.ambient_pressure * 0.999, xtol=1.0)
    flow = float(A.port_mass_flow(p_man, omega, intake, vd))
    alpha = brentq(lambda a: float(A.throttle_mass_flow(a, p_man, intake)) - flow, 0.0, 90.0)
    assert 3.0 < alpha < 30.0
    assert float(A.manifold_pressure_rate(alpha, p_man, omega, intake, vd)) == pytest.approx(
        0.0, abs=1e-6)


# --------------------------------------------------------------------------- validation

@pytest.mark.parametrize("section, values, key, words", [
    ("intake", {"throttle_min_deg": -5.0}, "throttle_min_deg", "must not be negative"),
    ("intake", {"throttle_max_deg": 200.0}, "throttle_max_deg", "beyond 180"),
    ("intake", {"throttle_min_deg": 50.0, "throttle_max_deg": 40.0}, "throttle_max_deg",
     "must exceed"),
    ("intake", {"volumetric_efficiency": [0.6, 0.001]}, "volumetric_efficiency", "4 coefficients"),
    ("intake", {"volumetric_efficiency": [0.6718, 0.00162, -3.19e-6, 7.623e-10],
                "max_speed": 1200.0}, "volumetric_efficiency", "outside (0, 1.5]"),
    ("intake", {"volumetric_efficiency": [-0.1, 0.0, 0.0, 0.0]}, "volumetric_efficiency",
     "outside"),
    ("intake", {"discharge_coefficient": 1.3}, "discharge_coefficient", "(0, 1]"),
    ("intake", {"heat_capacity_ratio": 1.0}, "heat_capacity_ratio", "(1, 5/3]"),
    ("intake", {"manifold_volume": 0.0}, "manifold_volume", "positive"),
    ("intake", {"ambient_temperature": -10.0}, "ambient_temperature", "positive"),
    ("intake", {"idle_air_mass_flow": -1e-4}, "idle_air_mass_flow", "negative"),
    ("fuel", {"film_fraction": 1.0}, "film_fraction", "[0, 1)"),
    ("fuel", {"film_time_constant": 0.0}, "film_time_constant", "positive"),
    ("fuel", {"air_fuel_ratio": -1.0}, "air_fuel_ratio", "positive"),
    ("friction", {"a0": -1.0e4}, "a0", "negative"),
    ("friction", {"a0": 1.0e4, "a1": -500.0}, "a1", "negative"),
    ("friction", {"a0": 1.0e4, "a3": -1.0e-3}, "a3", "negative"),
    ("load", {"speed_points": [10.0, 5.0], "torque_points": [1.0, 2.0]}, "speed_points",
     "increase strictly"),
    ("load", {"speed_points": [10.0, 20.0], "torque_points": [1.0]}, "torque_points",
     "as many values"),
    ("load", {"speed_points": [10.0, 20.0]}, "torque_points", "needs both"),
    ("load", {"torque": 3.0, "speed_points": [10.0, 20.0], "torque_points": [1.0, 2.0]},
     "torque", "not both"),
    ("load", {"torque_points": [1.0, 2.0]}, "speed_points", "needs both"),
])
def test_validation(i4, section, values, key, words):
    base = {"intake": dict(INTAKE), "fuel": {}, "friction": dict(FRICTION), "load": {}}
    if section in ("intake", "friction"):
        base[section].update(values)
    else:
        base[section] = values
    with pytest.raises(EngineDefinitionError) as err:
        with_sections(i4, **{section: base[section]})
    assert err.value.key == f"{section}.{key}"
    assert words in str(err.value)
    assert str(err.value).startswith(f"test.toml: {section}.{key}: ")


@pytest.mark.parametrize("missing", ["manifold_volume", "throttle_diameter",
                                     "discharge_coefficient", "volumetric_efficiency"])
def test_intake_required_keys(i4, missing):
    values = {k: v for k, v in INTAKE.items() if k != missing}
    with pytest.raises(EngineDefinitionError, match=rf"test\.toml: intake\.{missing}: missing"):
        with_sections(i4, intake=values)


def test_round_trip_of_sections(i4):
    e = with_sections(i4, intake=INTAKE, friction=FRICTION, fuel={}, load={})
    again = engine_from_dict(e.to_dict(), source="again.toml")
    for name in ("intake", "fuel", "friction", "load"):
        assert dict(again.section(name)) == dict(e.section(name))


def test_missing_sections(i4):
    bare = with_sections(i4)
    with pytest.raises(EngineDefinitionError, match=r"test\.toml: intake: missing section"):
        A.IntakeParameters.from_engine(bare)
    with pytest.raises(EngineDefinitionError, match=r"test\.toml: friction: missing section"):
        A.FrictionParameters.from_engine(bare)
    assert A.FuelParameters.from_engine(bare) == A.FuelParameters(0.3, 0.3, 14.67)
    assert A.LoadParameters.from_engine(bare).torque == 0.0


# --------------------------------------------------------------------------- shipped files

#: Values the thesis gives, by file: (section, key) -> (value, source).
THESIS_VALUES = {
    "thesis_i4": {("combustion", "compression_ratio"): (10.5, "Table A.1"),
                  ("intake", "manifold_volume"): (1.127e-3, "Table A.1"),
                  ("intake", "discharge_coefficient"): (0.32, "Table 4.3"),
                  ("intake", "idle_air_mass_flow"): (1.0e-4, "Table 4.3"),
                  ("friction", "a0"): (5.5e4, "Table 4.3"), ("friction", "a1"): (350.41e-5, ""),
                  ("friction", "a2"): (520e-3, ""), ("friction", "a3"): (6.6e-6, ""),
                  ("friction", "a4"): (4.3e-9, "")},
    "thesis_lumped": {("combustion", "compression_ratio"): (10.5, "Table A.1"),
                      ("intake", "manifold_volume"): (1.127e-3, "Table A.1"),
                      ("intake", "discharge_coefficient"): (0.35, "Table 3.4"),
                      ("intake", "idle_air_mass_flow"): (1.0e-4, "Table 3.4"),
                      ("friction", "a0"): (4e4, "Table 3.4"), ("friction", "a1"): (64.4e-2, ""),
                      ("friction", "a2"): (8.4e-4, ""), ("friction", "a3"): (6.4e-9, ""),
                      ("friction", "a4"): (4e-6, "")},
}
#: Keys that are physical constants or definitions rather than engine data.
NOT_ENGINE_DATA = {("intake", "throttle_max_deg"), ("intake", "volumetric_efficiency")}


@pytest.mark.parametrize("stem", sorted(THESIS_VALUES))
def test_thesis_files(stem):
    """The thesis engine files carry Tables A.1, A.2, 3.4 / 4.3, and every other value in
    the new sections is a documented assumption."""
    import tomllib
    path = ENGINES_DIR / f"{stem}.toml"
    raw = tomllib.loads(path.read_text())
    e = fpem.load_engine(path)
    for (section, key), (value, _source) in THESIS_VALUES[stem].items():
        assert e.section(section)[key] == pytest.approx(value, rel=1e-12), (section, key)
    assert tuple(e.section("intake")["volumetric_efficiency"]) == pytest.approx(
        (0.6718, 0.00162, -3.19e-6, 7.623e-10), rel=1e-12)             # Table A.2
    for section in ("combustion", "intake", "fuel", "friction", "load"):
        for key in raw[section]:
            if (section, key) in THESIS_VALUES[stem] or (section, key) in NOT_ENGINE_DATA:
                continue
            assert f"{section}.{key}" in e.assumptions, f"{stem}: {section}.{key} unexplained"
