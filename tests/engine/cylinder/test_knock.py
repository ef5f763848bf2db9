"""fpem.engine.cylinder.knock: Douaud and Eyzat's induction time, Livengood and Wu's integral,
the knock-limited advance, and the calibrated spark map that keeps below it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

import fpem
from fpem.engine import EngineInputs
from fpem.engine.commands.spark import SparkMap
from fpem.engine.cylinder import knock
from fpem.engine.cylinder.spark_calibration import calibrated_advance, mbt_advance
from fpem.engine.operating_point import operating_point
from fpem.engine.cylinder import charge_tables
from fpem.engine.params import EngineParams, calibrated_spark_map
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def i4():
    return EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))


def test_induction_time_is_douaud_and_eyzats_correlation():
    """SAE 780080: tau = 17.68 ms (ON/100)^3.402 p[atm]^-1.7 exp(3800/T); at ON 100, 1 atm,
    1000 K that is 17.68 ms e^3.8 = 0.7903 s; at ON 90, 40 atm, 900 K computed by hand."""
    assert knock.induction_time(101325.0, 1000.0, 100.0) == pytest.approx(
        17.68e-3 * math.exp(3.8), rel=1e-12)          # the same formula: round-off only
    want = 17.68e-3 * 0.9 ** 3.402 * 40.0 ** -1.7 * math.exp(3800.0 / 900.0)
    assert knock.induction_time(40 * 101325.0, 900.0, 90.0) == pytest.approx(want, rel=1e-12)


def test_the_integral_agrees_with_adaptive_quadrature(i4):
    """The 0.25 deg trapezoid sum against scipy's adaptive quadrature of the same integrand
    (pressure from the charge model with its first-law wall loss, end-gas temperature
    isentropic from IVC): within 1e-4 relative (the trapezoid's error over a smooth ~10
    deg peak is ~1e-5)."""
    ch = i4.charge
    m = ch.model
    p_man, w, adv = 95e3, 80.0, 20.0
    soc = -math.radians(adv)
    air = ch.steady_trapped_air(p_man, w)
    x, y, x_r, _ = ch.cycle_values(p_man, w, air, soc)
    x = float(np.ravel(x)[0])
    y0 = np.ravel(ch.pressure_rise(air, ch.lam(), 1.0))
    z = ch.loss_amplitude(p_man, w, np.full(ch.n_cylinders, soc), y0)
    t_ivc = float(np.ravel(ch.ivc_temperature(x_r))[0])
    kc = ch.parameters.polytropic_compression

    def rate(psi):
        p = float(ch.pressure(np.array([[psi] * ch.n_cylinders]), p_man, x, y0, soc,
                              loss=(z, np.full(ch.n_cylinders, w)))[0, 0])
        t_u = t_ivc * (p / x) ** ((kc - 1.0) / kc)
        return 1.0 / (w * float(knock.induction_time(p, t_u, 95.0)))
    end = knock._burn_end_angle(ch, soc)
    ref, err = quad(rate, m._ivc, end, limit=400, epsabs=0.0, epsrel=1e-9)
    got = knock.knock_integral(ch, p_man, w, adv, 95.0)
    assert got == pytest.approx(ref, rel=1e-4)


def test_knock_grows_with_advance_and_load_and_falls_with_octane_and_speed(i4):
    ch = i4.charge
    base = knock.knock_integral(ch, 90e3, 100.0, 20.0, 95.0)
    assert knock.knock_integral(ch, 90e3, 100.0, 25.0, 95.0) > base      # earlier spark
    assert knock.knock_integral(ch, 100e3, 100.0, 20.0, 95.0) > base     # more charge
    assert knock.knock_integral(ch, 90e3, 100.0, 20.0, 100.0) < base     # better fuel
    assert knock.knock_integral(ch, 90e3, 200.0, 20.0, 95.0) < base      # less time


def test_wide_open_low_speed_is_knock_limited_part_load_is_not(i4):
    """thesis_i4 (r_c 10.5) on 95 octane: knock-limited below MBT at full load and 75 rad/s
    (as engines of that compression ratio are at low speed), free at 40 kPa (the limit meets
    MBT near 45-50 kPa there: at 50 kPa it lies 1.4 deg below it, the end gas compressed on
    k_c = 1.31); the limit is the edge of the integral reaching 1 (to the bisection's
    0.05 deg)."""
    ch = i4.charge
    mbt = mbt_advance(ch, 101e3, 75.0)
    klsa = knock.knock_limited_advance(ch, 101e3, 75.0, 95.0, mbt)
    assert klsa < mbt - 1.0
    assert knock.knock_integral(ch, 101e3, 75.0, klsa, 95.0) < 1.0
    assert knock.knock_integral(ch, 101e3, 75.0, klsa + 0.06, 95.0) >= 1.0
    mbt40 = mbt_advance(ch, 40e3, 75.0)
    assert knock.knock_limited_advance(ch, 40e3, 75.0, 95.0, mbt40) == mbt40
    # the calibrated advance holds the margin below the limit where knock binds
    low_octane = EngineParams.from_engine(i4.engine.with_changes(
        combustion={"octane_number": 85.0, "knock_margin_deg": 2.0})).charge
    mbt85 = mbt_advance(low_octane, 101e3, 150.0)
    klsa85 = knock.knock_limited_advance(low_octane, 101e3, 150.0, 85.0, mbt85)
    assert klsa85 < mbt85
    assert calibrated_advance(low_octane, 101e3, 150.0) == pytest.approx(klsa85 - 2.0)


@pytest.mark.parametrize("name", ["thesis_i4", "v6_60", "inline3", "flat_twin",
                                  "single_offset", "thesis_lumped"])
def test_every_shipped_spark_map_is_knock_free(name):
    """At every point of every shipped [spark] map the end gas does not knock."""
    params = EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / f"{name}.toml"))
    smap = SparkMap.from_engine(params.engine)
    octane = params.charge.settings.octane_number
    worst = max(knock.knock_integral(params.charge, p, w, a, octane)
                for w, row in zip(smap.speed_points, smap.advance_deg)
                for p, a in zip(smap.load_points, row))
    assert worst < 1.0


def _without_spark(name: str, **combustion):
    data = fpem.load_engine(ENGINES_DIR / f"{name}.toml").to_dict()
    data.pop("spark", None)
    data["combustion"].pop("spark_advance_deg", None)
    data["combustion"].update(combustion)
    data["assumptions"] = {k: v for k, v in data.get("assumptions", {}).items()
                           if not k.startswith("spark.") and k != "combustion.spark_advance_deg"}
    return fpem.engine_from_dict(data, source=f"{name} without spark")


def test_an_engine_without_spark_runs_on_the_calibrated_map():
    """No [spark] and no combustion.spark_advance_deg: the run's spark is the map calibrated
    on the model, and the engine idles inside the real ranges (manifold 28-45 kPa, gross
    indicated efficiency 20-38 %), where the old constant 25 deg gave 19.5 kPa and 43 %."""
    eng = _without_spark("flat_twin")
    params = EngineParams.from_engine(eng)
    sched = params.spark_schedule(EngineInputs(throttle=5.0))
    assert "calibrated on the model" in sched.description
    assert sched.advance_deg(0.0, 75.0, 35e3)[0] == pytest.approx(
        round(calibrated_advance(params, 35e3, 75.0) / 0.5) * 0.5, abs=0.5)
    op = operating_point(params, 75.0)
    assert 28e3 < op.manifold_pressure < 45e3
    assert 0.20 < op.indicated_efficiency < 0.38
    # an explicit constant is kept
    const = EngineParams.from_engine(_without_spark("flat_twin", spark_advance_deg=15.0))
    assert const.spark_schedule(EngineInputs(throttle=5.0)).is_constant


def _calibrated_maps() -> int:
    """How many calibrated spark maps the charge tables' store holds."""
    return sum(1 for key in charge_tables._STORES[False] if key[0] == "calibrated spark map")


def test_the_calibrated_map_is_reused_by_mechanism_variants_only():
    eng = _without_spark("single_offset")
    first = calibrated_spark_map(EngineParams.from_engine(eng))
    n = _calibrated_maps()
    heavier = eng.with_changes(crankshaft={"inertia": 0.09})
    assert calibrated_spark_map(EngineParams.from_engine(heavier)) is first
    assert _calibrated_maps() == n
    other = eng.with_changes(combustion={"compression_ratio": 11.5})
    assert calibrated_spark_map(EngineParams.from_engine(other)) is not first
    assert _calibrated_maps() == n + 1
