"""The gas forcing of realization b (fpem.engine.march.cycle_forcing): the start's latched
cycles kept for variants of equal values, and the cycle table built from the commits'
columns."""

import numpy as np
import pytest

import fpem
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march import cycle_forcing
from fpem.engine.march.crank_grid import CrankGrid
from fpem.engine.march.cycle_forcing import GasForcing
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.operating.steady import throttle_for_speed
from fpem.engine.params import EngineParams

from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def base():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


def _fresh_start(forcing, x0):
    """The start's latched cycles computed, not looked up."""
    kept = forcing.__dict__.pop("_start_cache")
    try:
        return forcing._steady_start(x0)
    finally:
        forcing._start_cache = kept


def _overrun(engine):
    """A start on overrun: the throttle closed at 200 rad/s, where the cut-off (above
    155 rad/s with the throttle at or below 13.5 deg) decides at the start's events."""
    x0 = np.array([2.5e4, 0.0, 200.0, 0.0])
    return EngineInputs(throttle=10.0), x0


def test_a_variants_start_is_kept_and_equals_the_computed_one(base):
    """A crank-inertia variant finds the start its base latched (the same cycles, bit for
    bit, as computing them), gets a copy (what its segments latch does not reach the kept
    start), and a start of other values (the state, the throttle at the events) is
    computed, not found."""
    cycle_forcing.clear_run_tables()
    inputs = EngineInputs(throttle=15.0)
    x0 = np.array([5.0e4, 0.0, 150.0, 0.0])
    p0 = EngineParams.from_engine(base)
    f0 = GasForcing(p0, inputs, CrankGrid(base, 0.0, 2.0), "conserved", x0)
    assert len(f0._start_cache) == 1
    variant = base.with_changes(crankshaft={"inertia": 0.105})
    p1 = EngineParams.from_engine(variant)
    f1 = GasForcing(p1, inputs, CrankGrid(variant, 0.0, 2.0), "conserved", x0)
    assert f1._start_cache is f0._start_cache and len(f1._start_cache) == 1   # found
    fresh, last_event, last_cut = _fresh_start(f1, x0)
    assert f1.latched == fresh and f1.last_event == last_event and f1.last_cut == last_cut
    assert f1.latched is not f0.latched
    f1.latched[(0, 99)] = fresh[next(iter(fresh))]
    assert (0, 99) not in f0._steady_start(x0)[0]
    # another state, another throttle at the events: computed and kept beside
    GasForcing(p1, inputs, CrankGrid(variant, 0.0, 2.0), "conserved", x0 * [1.01, 1, 1, 1])
    profile = EngineInputs(throttle=ThrottleProfile((-1.0, 0.0), (12.0, 15.0)))
    f2 = GasForcing(p1, profile, CrankGrid(variant, 0.0, 2.0), "conserved", x0)
    assert len(f2._start_cache) == 3
    assert f2.latched == _fresh_start(f2, x0)[0]


def test_the_cutoff_settings_are_part_of_the_kept_start(base):
    """Two engines alike but for the cut-off's speeds share their run tables (the key
    holds only whether there is a cut-off) but not their start: on overrun one cuts the
    start's cycles, the other does not; nor does a throttle open at the start's events."""
    cycle_forcing.clear_run_tables()
    inputs, x0 = _overrun(base)
    late = base.with_changes(fuel={"cutoff_speed": 260.0, "resume_speed": 240.0})
    forcings = [GasForcing(EngineParams.from_engine(e), inputs, CrankGrid(e, 0.0, 2.0),
                           "conserved", x0) for e in (base, late)]
    assert forcings[0]._start_cache is forcings[1]._start_cache
    # the throttle at the start's events: open before t = 0, the same engine does not cut
    opened = EngineInputs(throttle=ThrottleProfile((-1.0, -0.001, 0.0), (20.0, 20.0, 10.0)))
    forcings.append(GasForcing(EngineParams.from_engine(base), opened,
                               CrankGrid(base, 0.0, 2.0), "conserved", x0))
    cuts = [[v[8] for v in f.latched.values()] for f in forcings]
    assert all(cuts[0]) and not any(cuts[1]) and not any(cuts[2])
    for f in forcings:
        assert f.latched == _fresh_start(f, x0)[0]


def test_the_cycle_table_from_the_commits_columns_is_the_latched_cycles(base):
    """The cycle table stacks the start's cycles and each commit's columns; it equals the
    table built from the latched tuples (a run with the fuel cut-off, so cut cycles are
    among them), and the tuples are taken when the two do not add up."""
    params = EngineParams.from_engine(base)
    high = throttle_for_speed(params, EngineInputs(throttle=0.0), 250.0)
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, 0.2, 0.21), (high, high, 10.0)))
    grabbed = []
    table = GasForcing.cycle_table
    try:
        GasForcing.cycle_table = lambda self: grabbed.append(self) or table(self)
        res = simulate_engine(params, inputs, 0.8)
    finally:
        GasForcing.cycle_table = table
    forcing = grabbed[0]
    assert res.cycles["fuel_cut"].any() and len(forcing._committed) >= 1
    from_tuples = dict(forcing.__dict__, _committed=[], _start_keys=[])
    tuples = GasForcing.__new__(GasForcing)
    tuples.__dict__.update(from_tuples)
    expect = tuples.cycle_table()
    assert expect["cylinder"].size == len(forcing.latched)
    for k, v in expect.items():
        np.testing.assert_array_equal(res.cycles[k], v, err_msg=k)
    # a cycle latched again (not what a run does): the tuples are the table
    forcing.latched[next(iter(forcing.latched))] = forcing.latched[list(forcing.latched)[-1]]
    del forcing.latched[list(forcing.latched)[-1]]
    again = forcing.cycle_table()
    expect = tuples.cycle_table()
    for k, v in expect.items():
        np.testing.assert_array_equal(again[k], v, err_msg=k)
