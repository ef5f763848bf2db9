"""The overrun fuel cut-off of [fuel] (fpem.engine.air.fuel_cutoff): its schema errors, the
controller's rule with its hysteresis, what a cut cycle is in a run, and the steady state."""

import numpy as np
import pytest

import fpem
from fpem.definition import engine_from_dict
from fpem.engine.air.fuel_cutoff import CUTOFF_KEYS, FuelCutoff, decide
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.operating_point import NoOperatingPoint, operating_point
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from bad_input import assert_edit_rejected
from shipped_paths import ENGINES_DIR


def _dict():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml").to_dict()


def _without_cutoff():
    d = _dict()
    for k in CUTOFF_KEYS:
        d["fuel"].pop(k)
        d["assumptions"].pop(f"fuel.{k}")
    return EngineParams.from_engine(engine_from_dict(d, source="no-cutoff.toml"))


@pytest.mark.parametrize("edit, key", [
    (lambda s: s.pop("resume_speed"), "fuel.resume_speed"),                 # one missing
    (lambda s: s.pop("cutoff_speed"), "fuel.cutoff_speed"),
    (lambda s: s.update(resume_speed=160.0), "fuel.resume_speed"),          # no hysteresis
    (lambda s: s.update(cutoff_speed=-5.0), "fuel.cutoff_speed"),
    (lambda s: s.update(cutoff_throttle_deg=-1.0), "fuel.cutoff_throttle_deg"),
])
def test_bad_cutoff_keys_name_file_and_key(edit, key):
    assert_edit_rejected(_dict(), "fuel", CUTOFF_KEYS, edit, key)


def test_the_rule_and_its_hysteresis():
    c = FuelCutoff(cutoff_speed=155.0, resume_speed=126.0, cutoff_throttle_deg=13.5)
    assert decide(False, 13.5, 156.0, c) and not decide(False, 13.6, 300.0, c)   # open: fuel
    assert not decide(False, 10.0, 150.0, c)          # below the cut-off speed: fuel stays on
    assert decide(True, 10.0, 150.0, c) and decide(True, 10.0, 126.0, c)   # cut until resume
    assert not decide(True, 10.0, 125.9, c) and not decide(True, 20.0, 150.0, c)
    assert not FuelCutoff().enabled and not decide(True, 0.0, 1e4, FuelCutoff())
    assert _without_cutoff().fuel.cutoff == FuelCutoff()


@pytest.fixture(scope="module")
def overrun(params, throttles):
    """From a steady 250 rad/s the throttle closes to the idle angle at 0.1 s, 1.6 s."""
    high = throttle_for_speed(params, EngineInputs(throttle=0.0), 250.0)
    thr = ThrottleProfile((0.0, 0.1, 0.11), (high, high, throttles[75.0]))
    x0 = steady_state(params, EngineInputs(throttle=high)).state(0.0)
    runs = {p_name: simulate_engine(p, EngineInputs(throttle=thr), 1.6, x0=x0)
            for p_name, p in (("cut", params), ("no cut", _without_cutoff()))}
    return runs, thr


def test_cut_cycles_follow_the_rule(params, overrun):
    runs, thr = overrun
    r = runs["cut"]
    cut_cfg = params.fuel.cutoff
    cyc = r.cycles
    cut = cyc["fuel_cut"]
    assert 8 <= cut.sum() < cut.size
    w_ivc = np.interp(cyc["ivc_time"], r.time, r.speed)
    # replay the controller over the cycles in IVC order: the run took the same decisions
    state, want = False, []
    for a, w in zip(thr(cyc["ivc_time"]), w_ivc):
        state = decide(state, float(a), float(w), cut_cfg)
        want.append(state)
    np.testing.assert_array_equal(cut, want)
    assert w_ivc[cut].min() >= cut_cfg.resume_speed and not cut[-1]
    # a cut cycle traps its air but no fuel: no pressure rise, and it does not burn
    assert np.all(cyc["pressure_rise"][cut] == 0.0) and np.all(cyc["trapped_air"][cut] > 0)
    t_cut = (cyc["ivc_time"][cut].min(), cyc["ivc_time"][cut].max())
    # nodes where every cylinder is in a cut cycle: a cycle (720 deg, < 0.1 s here) after the
    # first cut IVC to a cycle before the last
    mid = (r.time > t_cut[0] + 0.1) & (r.time < t_cut[1] - 0.1)
    assert mid.sum() > 100 and not r.fired[mid].any()
    assert r.fired[r.time < t_cut[0] - 0.1].all() and r.fired[-10:].all()
    # injector off: only the wall film's evaporation reaches the cylinders (its share of the
    # injection was epsilon = 0.3 of the target fuel and decays), against the target's A/F
    afr = params.fuel.air_fuel_ratio
    assert np.all(r.delivered_air_fuel_ratio[mid] > 1.5 * afr)
    other = runs["no cut"]
    assert np.all(np.interp(r.time[mid], other.time, other.delivered_air_fuel_ratio) < 1.1 * afr)
    # no fuel: faster down than the engine that keeps injecting, and back to idle
    assert not other.cycles["fuel_cut"].any()
    t_check = t_cut[1]
    assert np.interp(t_check, r.time, r.speed) < np.interp(t_check, other.time, other.speed) - 20
    assert r.speed[-1] < 100.0


def test_no_steady_state_under_the_cutoff():
    """A closed throttle above the cut-off speed gets no fuel: no fired steady state there (a
    negative load, a motoring dynamometer, would otherwise hold it; the engine without its
    positioner, which holds the plate above the cut-off angle at 200 rad/s)."""
    d = _dict()
    for k in ("positioner_speed_points", "positioner_throttle_deg"):
        d["intake"].pop(k)
        d["assumptions"].pop(f"intake.{k}")
    p = EngineParams.from_engine(engine_from_dict(d, source="no-positioner.toml"))
    with pytest.raises(NoOperatingPoint, match="fuel cut-off"):
        operating_point(p, 200.0, load_torque=-10.0)
    assert operating_point(p, 200.0, load_torque=10.0).throttle_deg > 13.5
