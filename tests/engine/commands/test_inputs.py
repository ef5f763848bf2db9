"""Engine inputs (fpem.engine.commands.inputs): the cycle-index convention of misfires."""

import numpy as np
import pytest

from fpem.engine.commands.inputs import checked_breakpoints, cycle_index, MisfirePattern, \
    ThrottleProfile
from fpem.engine.commands.spark import SparkProfile
from fpem.mechanism.phasing import firing_angles


def test_cycle_index_convention(params):
    eng = params.engine
    phi = firing_angles(eng)
    k = cycle_index(eng, phi[2] + 4 * np.pi * 3)
    assert k[2] == 3
    assert cycle_index(eng, phi[2] + 4 * np.pi * 3 - 2 * np.pi - 1e-6)[2] == 2
    fired = MisfirePattern.single(3, 3).fired(eng, phi[2] + 4 * np.pi * 3 + 0.1)
    assert list(fired) == [True, True, False, True]


@pytest.mark.parametrize("make,prefix", [
    (ThrottleProfile, "throttle: "), (SparkProfile, "spark_advance_deg profile: ")])
@pytest.mark.parametrize("times,values,message", [
    ((0.0, 1.0), (5.0,), "must be 1-D of the same, non-zero length, got (2,) and (1,)"),
    ((), (), "non-zero length"),
    (((0.0, 1.0),), ((5.0, 6.0),), "must be 1-D"),
    ((0.0, np.nan), (5.0, 6.0), "must be finite"),
    ((0.0, 1.0), (5.0, np.inf), "must be finite"),
    ((0.0, 1.0, 0.5), (5.0, 6.0, 7.0), "times must not decrease"),
])
def test_profiles_check_their_breakpoints_alike(make, prefix, times, values, message):
    """Both piecewise-linear profiles refuse the same bad breakpoints, each naming itself."""
    with pytest.raises(ValueError) as info:
        make(times, values)
    assert str(info.value).startswith(prefix) and message in str(info.value)


def test_checked_breakpoints_returns_floats_and_allows_steps():
    times, values = checked_breakpoints("x", np.array([0, 1, 1]), [1, 2, 3], "v")
    assert times == (0.0, 1.0, 1.0) and values == (1.0, 2.0, 3.0)
    assert all(type(x) is float for x in times + values)
    assert ThrottleProfile((0, 1, 1), (1, 2, 3))(1.0 - 1e-12) == pytest.approx(2.0)
