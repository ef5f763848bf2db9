"""Mean-value steady state (fpem.engine.operating.steady): the throttle for a speed."""

import pytest

from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.operating.steady import steady_state, throttle_for_speed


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
