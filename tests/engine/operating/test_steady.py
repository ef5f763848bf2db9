"""Mean-value steady state (fpem.engine.operating.steady): the throttle for a speed."""

import pytest

from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.engine.params import EngineParams


def test_throttle_for_speed_returns_only_a_throttle_that_runs_at_that_speed(params):
    """Regression: where a throttle has no equilibrium, the search guessed the side from the
    throttle's position in its range (not from the engine), so a bracket closed on that
    guess's jump at mid-range: 45 deg, a throttle without any steady state, came back for
    600 rad/s (reached at 31.5 deg) and for 8 rad/s (below the lowest steady speed)."""
    base = EngineInputs(throttle=0.0)
    thr = throttle_for_speed(params, base, 600.0)
    assert steady_state(params, base, thr).speed == pytest.approx(600.0, rel=1e-6)
    # with the conserved charge and the accessory load of issue 9 the mean-value model holds
    # 8 rad/s (at 3.6 deg); below the 5 rad/s the equilibrium search starts at, and above
    # the 650 rad/s of the eta_v fit, no throttle may come back
    for speed in (4.0, 700.0):
        with pytest.raises(ValueError, match="speed"):
            throttle_for_speed(params, base, speed)


def test_the_default_start_is_kept_for_variants_that_do_not_change_it():
    """default_start: a crank-inertia (or rod-mass) variant gets the base's steady state
    (the same object; a fresh steady_state of the variant gives the same numbers, since no
    mass enters it); a load, friction or spark-input change gets its own; a callable load
    is not kept but computed."""
    import fpem
    from fpem.engine.operating.steady import default_start, steady_key
    from shipped_paths import ENGINES_DIR
    base = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    inputs = EngineInputs(throttle=16.0)
    p0 = EngineParams.from_engine(base)
    s0 = default_start(p0, inputs)
    for change in ({"crankshaft": {"inertia": 0.13}}, {"rod": {"mass": 0.7}}):
        p = EngineParams.from_engine(base.with_changes(**change))
        assert default_start(p, inputs) is s0
        assert steady_state(p, inputs) == s0
    for change in ({"load": {"torque_points": [16.0, 16.0, 19.0, 22.0, 26.0]}},
                   {"friction": {"a0": 56000.0}}):
        p = EngineParams.from_engine(base.with_changes(**change))
        assert steady_key(p) != steady_key(p0)
        got = default_start(p, inputs)
        assert got == steady_state(p, inputs) and got.speed != s0.speed
    spark = EngineInputs(throttle=16.0, spark_advance_deg=20.0)
    assert default_start(p0, spark) == steady_state(p0, spark) != s0
    load = EngineInputs(throttle=16.0, load_torque=lambda t, w: 15.0 + 0.02 * w)
    a, b = default_start(p0, load), default_start(p0, load)
    assert a == steady_state(p0, load) and a is not b


def test_the_scan_for_the_bracket_is_the_scalar_balance_at_each_speed(params):
    """steady_state scans 40 speeds for the sign change of the net torque all at once
    (``_scan_net_torques``: the manifold balance by bisection of all speeds together) and
    then finds the root on the scalar balance.  At each speed the scan is the scalar
    ``_mean_net_torque`` to 1e-9 N m (measured 9e-13 on the shipped engines), with its nan
    where no manifold balance exists, through the positioner's hold (thesis_i4 holds the
    plate open above 100 rad/s), a throttle wide open, and speeds beyond the engine's
    range where the cylinders draw more than the throttle passes (above 1100 rad/s)."""
    import numpy as np
    from fpem.engine.operating import steady
    grid = np.concatenate([np.linspace(5.0, params.intake.max_speed, 40),
                           np.geomspace(1000.0, 1e4, 8)])
    seen_nan = False
    for throttle in (0.0, 3.0, 12.8, 60.0, 90.0):
        inputs = EngineInputs(throttle=throttle, load_torque=10.0)
        scan = steady._scan_net_torques(params, inputs, throttle, grid)
        scalar = np.array([steady._mean_net_torque(params, inputs, throttle, w) for w in grid])
        np.testing.assert_array_equal(np.isnan(scan), np.isnan(scalar))
        seen_nan |= bool(np.isnan(scalar).any())
        ok = ~np.isnan(scalar)
        np.testing.assert_allclose(scan[ok], scalar[ok], rtol=0.0, atol=1e-9)
    assert seen_nan, "a speed without a manifold balance was not reached"
