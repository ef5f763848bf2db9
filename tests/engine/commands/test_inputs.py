"""Engine inputs (fpem.engine.commands.inputs): the cycle-index convention of misfires, the
profiles' breakpoints, the callables' check at the front door."""

import numpy as np
import pytest

from fpem.engine.commands.inputs import checked_breakpoints, cycle_index, EngineInputs, \
    LoadProfile, MisfirePattern, ThrottleProfile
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


@pytest.mark.parametrize("kw, message", [
    (dict(throttle=lambda t: 10.0 if t < 1.0 else 20.0),
     r"throttle: called with arrays \(t\) at t = 0, the function raised ValueError: .*"
     r"np\.where"),
    (dict(throttle=15.0, load_torque=lambda t, w: 5.0 if w > 100 else 2.0),
     r"load_torque: called with arrays \(t, omega\) at t = 0"),
    (dict(throttle=15.0, spark_advance_deg=lambda t, w, p: np.full(4, 20.0)),
     r"spark_advance_deg: the function returned shape \(4,\) for arrays \(t, omega, P_man\) "
     r"of shape \(2,\)"),
    (dict(throttle=lambda t: [15.0]),
     r"throttle: the function returned shape \(1,\) for single values \(t\) at t = 0"),
    (dict(throttle=15.0, load_torque=lambda t, w: 2.0 + 0.0 * w[...]),   # arrays only
     r"load_torque: called with single values \(t, omega\) at t = 0, the function raised "
     r"TypeError"),
])
def test_a_callable_for_one_value_is_named(kw, message):
    """The mistake of a function written for one value is caught at the front door, with
    the input's name and the remedy (it used to fail inside the start's steady state)."""
    with pytest.raises(ValueError, match=message):
        EngineInputs(**kw).check_callables()


def test_callables_that_take_arrays_and_values_pass():
    inputs = EngineInputs(throttle=lambda t: 12.8 + 5.4 * (t % 3.0 > 1.5),
                          load_torque=lambda t, w: 2.0 + 0.01 * w,
                          spark_advance_deg=lambda t, w, p: 20.0 + 0.0 * t,
                          misfire=MisfirePattern())
    inputs.check_callables()
    EngineInputs(throttle=ThrottleProfile((0.0, 1.0), (10.0, 20.0)),
                 load_torque=LoadProfile((0.0, 1.0), (2.0, 3.0))).check_callables()


@pytest.mark.parametrize("kw, message", [
    (dict(throttle="15"), r"^throttle: a number \(deg\), a ThrottleProfile or a function"),
    (dict(throttle=True), r"^throttle: "),
    (dict(throttle=[10.0, 20.0]), r"^throttle: "),
    (dict(throttle=15.0, load_torque="2"), r"^load_torque: a number \(N m\)"),
    (dict(throttle=15.0, misfire=(1, 3)), r"^misfire: a MisfirePattern"),
])
def test_an_input_of_the_wrong_kind_is_named(kw, message):
    """``throttle="15"`` failed inside the run with numpy's "could not convert string to
    float": each input of the wrong kind is named where it is given."""
    with pytest.raises(TypeError, match=message):
        EngineInputs(**kw)


def test_an_air_fuel_ratio_must_be_positive():
    with pytest.raises(ValueError, match=r"^air_fuel_ratio: a positive number, got -14"):
        EngineInputs(throttle=15.0, air_fuel_ratio=-14.7)


def test_numbers_of_every_kind_are_inputs():
    for value in (15, 15.0, np.float64(15.0), np.float32(15.0), np.array(15.0), np.int64(15)):
        EngineInputs(throttle=value, load_torque=value, air_fuel_ratio=value)
