"""The settled start (simulate_engine(..., start="settled"), fpem.engine.march.periodic): no
start-up transient at constant inputs, the orbit the default start reaches after seconds,
and the result saying how it started."""

import numpy as np
import pytest

from fpem.engine.commands.inputs import EngineInputs, LoadProfile, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.march.periodic import held_inputs
from fpem.mechanism.phasing import FOUR_PI


def _cycle_means(r):
    """Mean speed of each whole 720 deg cycle from the start, rad/s."""
    k = np.arange(int(r.crank_angle[-1] // FOUR_PI) + 1) * FOUR_PI
    return FOUR_PI / np.diff(np.interp(k, r.crank_angle, r.time))


@pytest.fixture(scope="module")
def idle_runs(params, throttles):
    inputs = EngineInputs(throttle=throttles[75.0])
    return (simulate_engine(params, inputs, 1.5),
            simulate_engine(params, inputs, 1.5, start="settled"))


def test_a_settled_start_has_no_start_up_transient(idle_runs):
    """Constant idle throttle: the cycle-mean speed of the first 8 cycles (1.3 s) varies by
    less than 1e-3 rad/s from the settled start (measured 3e-5: the sweeps' rtol 1e-7 and
    the search's 1e-6), and by more than 0.5 rad/s from the mean-value start (measured
    1.75 rad/s: its state at theta = 0 is not on the cycle-resolved orbit)."""
    default, settled = idle_runs
    assert np.ptp(_cycle_means(settled)[:8]) < 1e-3
    assert np.ptp(_cycle_means(default)[:8]) > 0.5


def test_the_settled_start_is_where_the_default_start_ends_up(params, throttles, idle_runs):
    """The periodic state is the attractor: the default start's last cycles after 8 s of
    running agree with the settled run's first cycle to 2e-4 rad/s (measured 2e-5; the
    default start's transient has decayed by a factor of about 1e5 by then)."""
    long = simulate_engine(params, EngineInputs(throttle=throttles[75.0]), 8.0)
    _, settled = idle_runs
    assert abs(_cycle_means(long)[-3:].mean() - _cycle_means(settled)[0]) < 2e-4


def test_the_result_says_how_the_run_started(params, throttles, idle_runs):
    default, settled = idle_runs
    assert (default.start, default.info["start"]) == ("mean-value", "mean-value")
    assert settled.start == "settled"
    info = settled.info["settled"]
    assert info["residual"] < 1e-6 and info["cycles_marched"] >= 2
    assert settled.info["x0"][2] != default.info["x0"][2]     # another point of the orbit
    given = simulate_engine(params, EngineInputs(throttle=throttles[75.0]), 0.05,
                            x0=settled.info["x0"])
    assert given.start == "given"
    with pytest.raises(ValueError, match="start"):
        simulate_engine(params, EngineInputs(throttle=throttles[75.0]), 0.05,
                        x0=settled.info["x0"], start="settled")
    with pytest.raises(ValueError, match="start"):
        simulate_engine(params, EngineInputs(throttle=throttles[75.0]), 0.05, start="cold")


def test_a_settled_start_of_realization_a(params, throttles):
    """Realization a (cycle-mean torques, no latched charge) settles too: the first cycles
    vary by less than 1e-3 rad/s (measured 4e-5; 1.8 rad/s from the mean-value start)."""
    r = simulate_engine(params, EngineInputs(throttle=throttles[75.0]), 1.0,
                        realization="a", start="settled")
    assert np.ptp(_cycle_means(r)) < 1e-3


def test_held_inputs_are_the_inputs_at_time_zero(throttles):
    """The orbit's inputs: the throttle, a load profile, a spark profile at t = 0, every
    cylinder firing."""
    from fpem.engine.commands.inputs import MisfirePattern
    from fpem.engine.commands.spark import SparkProfile
    inputs = EngineInputs(throttle=ThrottleProfile.steps([0.5], [13.0, 20.0], 0.05),
                          load_torque=LoadProfile((0.0, 1.0), (10.0, 30.0)),
                          spark_advance_deg=SparkProfile((0.0, 1.0), (15.0, 25.0)),
                          misfire=MisfirePattern.persistent_in(2))
    held = held_inputs(inputs)
    assert held.throttle == 13.0 and held.load_torque == 10.0
    assert held.spark_advance_deg == 15.0 and held.misfire.is_healthy


def test_a_batch_reports_and_passes_the_start(params, throttles):
    """simulate_batch: members without x0 start as simulate_engine would (and say so), a
    settled batch member is the settled run alone, a member with its own x0 the run given
    it, array for array (the same code)."""
    from fpem.engine.march.batch import BatchMember, simulate_batch
    inputs = EngineInputs(throttle=throttles[150.0])
    alone = simulate_engine(params, inputs, 0.3, start="settled")
    given = alone.info["x0"]
    (plain,) = simulate_batch([BatchMember(params, inputs)], 0.3)
    settled, own = simulate_batch([BatchMember(params, inputs),
                                   BatchMember(params, inputs, given)], 0.3, start="settled")
    assert (plain.start, settled.start, own.start) == ("mean-value", "settled", "given")
    np.testing.assert_array_equal(settled.speed, alone.speed)
    # x0 alone is not the settled start: the run latches the steady charge of that state
    np.testing.assert_array_equal(own.speed, simulate_engine(params, inputs, 0.3,
                                                             x0=given).speed)
    with pytest.raises(ValueError, match="start"):
        simulate_batch([BatchMember(params, inputs)], 0.3, start="cold")


def _running_engines():
    import fpem
    from shipped_paths import ENGINE_FILES
    return [f for f in ENGINE_FILES if fpem.load_engine(f).section("combustion")]


@pytest.mark.parametrize("path", _running_engines(), ids=lambda p: p.stem)
def test_every_shipped_engine_settles(path):
    """Each shipped engine with a combustion model at its 100 rad/s throttle: the first
    cycles from the settled start vary by less than 1e-3 rad/s (measured 2e-5..2e-4),
    a tenth of the mean-value start's or less (measured 0.29..9 rad/s). The single
    cylinder's orbit lies 9 % below its mean-value speed, which the search reaches only
    with Broyden's update of its Jacobian (without it: no convergence in the 12 steps
    it then had)."""
    import fpem
    from fpem.engine.operating.steady import throttle_for_speed
    from fpem.engine.params import EngineParams
    params = EngineParams.from_engine(fpem.load_engine(path))
    inputs = EngineInputs(throttle=throttle_for_speed(params, EngineInputs(throttle=0.0),
                                                      100.0))
    settled = np.ptp(_cycle_means(simulate_engine(params, inputs, 1.0, start="settled")))
    default = np.ptp(_cycle_means(simulate_engine(params, inputs, 1.0)))
    assert settled < 1e-3 and settled < 0.1 * default
