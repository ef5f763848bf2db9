"""Spark advance as an input (fpem.engine.commands.spark): constant, per cylinder, profile, map, the
[spark] section, and the integrator's per-cycle spark at IVC."""

import tomllib

import numpy as np
import pytest

import fpem
from fpem.definition import EngineDefinitionError
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.commands.spark import SparkMap, SparkProfile, SparkSchedule
from shipped_paths import ENGINES_DIR


def _i4_dict():
    with open(ENGINES_DIR / "thesis_i4.toml", "rb") as f:
        return tomllib.load(f)


def test_constant_and_per_cylinder(params):
    eng = params.engine
    s = SparkSchedule.from_input(12.0, eng, 25.0)
    assert s.is_constant and np.all(s.advance_deg(0.0, 100.0, 3e4) == 12.0)
    s = SparkSchedule.from_input([10.0, 11.0, 12.0, 13.0], eng, 25.0)
    assert s.advance_deg(np.zeros(3), 100.0, 3e4).shape == (3, 4)
    assert list(s.constant) == [10.0, 11.0, 12.0, 13.0]
    with pytest.raises(ValueError, match="spark_advance_deg"):
        SparkSchedule.from_input([1.0, 2.0], eng, 25.0)
    with pytest.raises(ValueError, match="spark_advance_deg"):
        SparkSchedule.from_input("early", eng, 25.0)


def test_profile_and_map_values():
    prof = SparkProfile((0.0, 1.0), (10.0, 20.0))
    assert prof(0.5) == pytest.approx(15.0) and prof(5.0) == 20.0
    m = SparkMap((50.0, 150.0), (2e4, 6e4), [[0.0, 10.0], [20.0, 30.0]])
    # bilinear inside, held beyond the points
    assert m(0.0, 100.0, 4e4) == pytest.approx(15.0)
    assert m(0.0, 10.0, 1e3) == pytest.approx(0.0)
    assert m(0.0, 1e3, 1e6) == pytest.approx(30.0)
    np.testing.assert_allclose(m(0.0, np.array([50.0, 150.0]), 2e4), [0.0, 20.0])
    with pytest.raises(ValueError, match="increase"):
        SparkMap((50.0, 40.0), (2e4, 6e4), [[0.0, 10.0], [20.0, 30.0]])


def test_default_is_the_engine_map_and_it_retards_at_idle(params):
    """thesis_i4's [spark] map is the default; at idle it lies below the part-load MBT."""
    sched = params.spark_schedule(EngineInputs(throttle=0.0))
    assert not sched.is_constant
    idle = float(sched.advance_deg(0.0, 75.0, 3e4)[0])
    part = float(sched.advance_deg(0.0, 150.0, 3e4)[0])
    assert idle < part - 5.0


def test_spark_section_errors():
    d = _i4_dict()
    d["spark"]["advance_deg"] = d["spark"]["advance_deg"][:-1]
    with pytest.raises(EngineDefinitionError, match="spark.advance_deg"):
        fpem.engine_from_dict(d)
    d = _i4_dict()
    d["spark"]["load_points"] = [3e4, 2e4, 5e4, 7e4, 9e4]
    with pytest.raises(EngineDefinitionError, match="spark.load_points"):
        fpem.engine_from_dict(d)
    d = _i4_dict()
    d["spark"]["advance"] = 1.0
    with pytest.raises(EngineDefinitionError, match="spark.advance"):
        fpem.engine_from_dict(d)


def test_spark_outside_the_closed_cycle_is_refused(params):
    with pytest.raises(ValueError, match="spark_advance_deg"):
        params.spark_schedule(EngineInputs(throttle=10.0, spark_advance_deg=200.0))
    bad = SparkMap((50.0, 150.0), (2e4, 6e4), [[0.0, 10.0], [20.0, 300.0]])
    with pytest.raises(ValueError, match="spark_advance_deg"):
        params.spark_schedule(EngineInputs(throttle=10.0, spark_advance_deg=bad))


def test_each_cycle_takes_the_spark_at_its_ivc(params, throttles):
    """A profile stepping 5 -> 25 deg at 0.2 s: cycles that close their inlet valve before
    the step burn at 5 deg, those after it at 25 deg; the later spark gives more work at
    this part load (5 deg is far after MBT)."""
    prof = SparkProfile((0.0, 0.2, 0.2 + 1e-9), (5.0, 5.0, 25.0))
    r = simulate_engine(params, EngineInputs(throttle=throttles[150.0],
                                             spark_advance_deg=prof), 0.4)
    c = r.cycles
    early, late = c["ivc_time"] < 0.2, c["ivc_time"] > 0.2
    assert np.all(c["spark_advance_deg"][early] == pytest.approx(5.0))
    assert np.all(c["spark_advance_deg"][late] == pytest.approx(25.0))
    assert r.speed[-1] > r.speed[np.searchsorted(r.time, 0.2)] + 1.0
    # a callable of (t, omega, P_man) works the same way
    f = lambda t, w, p: np.where(np.asarray(t) < 0.2, 5.0, 25.0)
    r2 = simulate_engine(params, EngineInputs(throttle=throttles[150.0],
                                              spark_advance_deg=f), 0.4)
    np.testing.assert_allclose(r2.cycles["spark_advance_deg"], c["spark_advance_deg"])
