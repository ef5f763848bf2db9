"""fpem.engine.march.kernels.input_calls: the inputs' Python callables on the step march.

A throttle, load or spark given as a Python callable runs on the compiled step march, which
calls it at each node's and event's state.  Three independent checks:

* the same inputs as tables (a :class:`ThrottleProfile`, a :class:`SparkMap`, the engine
  file's load table, ...) and as callables of those tables give the same run to rounding:
  the callables return the tables' values, which enter the same expressions (the same
  bits on every case of realizations a, MVEM and b's quasi-steady charge; on realization
  b's conserved charge numpy's spark map and the kernel's differ in the last bits, measured
  5.7e-14 rad/s and 7.3e-12 Pa, and the same bits elsewhere; bound ``ROUNDING`` of each
  field's largest value).  Corrections to convergence instead of the one-evaluation
  shortcut would differ by up to rtol = 1e-7 (measured 1e-7 rad/s and 2.9e-5 Pa when a
  callable load had no shortcut), which the bound does not allow.  A throttle profile's
  breakpoints are the exception: the tables' march integrates their kinks in closed form
  (:mod:`fpem.engine.march.kernels.kink_kernel`), a callable's kinks are not known to it;
* against the fine-grid reference (the sweeps on 0.5 deg with the tables), the step march
  with callables is within ``WORSE`` (tests/engine/march/kernels/test_step_kernel.py) of the numpy
  sweeps with the same callables, which call them vectorized by other code: measured
  0.32-2.77 (2.77: the speed on the tip-out under the positioner, whose kinks neither
  march sees in a callable);
* a callable that raises, or returns NaN, stops the run with its own exception.
"""

import re

import numpy as np
import pytest

from fpem.engine.air import airpath
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.operating.steady import steady_state
from test_step_kernel import CASES, WORSE, _errors, _inputs

#: rounding, relative to each field's largest value (module docstring)
ROUNDING = 1e-11
#: cases whose throttle profile has breakpoints inside the run (kinks a callable hides)
KINKED = ("throttle step from idle", "tip-out under the positioner")


def as_callables(params, inputs):
    """``inputs`` with the throttle, spark and load each given as a Python callable of
    the same values (vectorized, as the numpy sweeps call them)."""
    thr = inputs.throttle
    throttle = (lambda t: thr(t)) if isinstance(thr, ThrottleProfile) else \
        (lambda t: thr + 0.0 * np.asarray(t))
    sched = params.spark_schedule(inputs)
    if sched.is_constant:
        value = float(sched.constant[0])
        assert np.all(sched.constant == value)     # one value: a callable gives one
        spark = lambda t, w, p: value + 0.0 * np.asarray(t)         # noqa: E731
    else:
        fn = sched.function
        spark = lambda t, w, p: fn(t, w, p)                         # noqa: E731
    lt = inputs.load_torque
    if lt is None:
        load = lambda t, w: airpath.load_torque(t, w, params.load)  # noqa: E731
    elif callable(lt):
        load = lambda t, w: lt(t, w)                                # noqa: E731
    else:
        load = lambda t, w: float(lt) + 0.0 * np.asarray(w)         # noqa: E731
    return EngineInputs(throttle=throttle, spark_advance_deg=spark, load_torque=load,
                        air_fuel_ratio=inputs.air_fuel_ratio, misfire=inputs.misfire)


def _same_run(got, ref):
    """``got`` is ``ref`` to rounding (module docstring)."""
    assert got.time.size == ref.time.size
    for name in ("time", "speed", "manifold_pressure", "crank_angle"):
        a, b = getattr(got, name), getattr(ref, name)
        assert float(np.max(np.abs(a - b))) <= ROUNDING * float(np.max(np.abs(b))), name


@pytest.mark.parametrize("case", list(CASES))
def test_callables_on_the_step_march(params, throttles, case):
    inputs, x0 = _inputs(params, throttles, case)
    calls = as_callables(params, inputs)
    got = simulate_engine(params, calls, 0.6, x0=x0)
    assert got.info["march"] == "step" and got.info["sweeps_compiled"]
    if case not in KINKED:
        _same_run(got, simulate_engine(params, inputs, 0.6, x0=x0))
    ref = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=0.5, march="sweeps")
    sweeps = simulate_engine(params, calls, 0.6, x0=x0, march="sweeps")
    assert not sweeps.info["sweeps_compiled"]        # the numpy sweeps: their own calls
    (ew, ep), (sw, sp) = _errors(got, ref), _errors(sweeps, ref)
    assert ew <= WORSE * sw and ep <= WORSE * sp, (ew, sw, ep, sp)


@pytest.mark.parametrize("case", ["spark map", "spark profile", "load profile", "misfire"])
def test_callables_of_the_quasi_steady_charge(mean_engine, case):
    """Realizations a and MVEM (the spark enters their cycle-mean torque at each node) and
    realization b's quasi-steady charge: callables give the tables' run."""
    p, throttles, charge = mean_engine
    inputs, x0 = _inputs(p, throttles, case)
    got = simulate_engine(p, as_callables(p, inputs), 0.6, x0=x0, charge=charge)
    assert got.info["march"] == "step"
    _same_run(got, simulate_engine(p, inputs, 0.6, x0=x0, charge=charge))


def test_a_constant_callable_is_the_constant(params, throttles):
    """The callable's value enters the same expressions as the constant's: the same bits
    (the positioner is looked up at every node for a callable, and ``max`` of the plate
    and a table angle below it is the plate angle exactly)."""
    thr = throttles[150.0]
    x0 = steady_state(params, EngineInputs(throttle=thr)).state(0.1)
    ref = simulate_engine(params, EngineInputs(throttle=thr), 0.3, x0=x0)
    got = simulate_engine(params, EngineInputs(throttle=lambda t: thr), 0.3, x0=x0)
    for name in ("time", "speed", "manifold_pressure", "fuel_film", "throttle_deg",
                 "cylinder_pressure"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)


def _load_failing_after(t_fail, error):
    def load(t, w):
        if np.any(np.asarray(t) > t_fail):
            if error is None:
                return np.full(np.broadcast_shapes(np.shape(t), np.shape(w)), np.nan)
            raise error
        return 2.0 + 0.0 * np.asarray(w)
    return load


@pytest.mark.parametrize("realization", ["b", "a"])
def test_a_failing_callable_stops_the_run(params, throttles, realization):
    p = params.with_realization(realization)
    thr = throttles[150.0]
    x0 = steady_state(p, EngineInputs(throttle=thr)).state(0.1)
    inputs = EngineInputs(throttle=thr, load_torque=_load_failing_after(0.1, KeyError("no")))
    with pytest.raises(KeyError, match="no") as info:
        simulate_engine(p, inputs, 0.5, x0=x0)
    note, = info.value.__notes__
    when = float(re.search(r"t = ([0-9.]+) s", note).group(1))
    assert "load_torque callable" in note and 0.1 < when < 0.102   # stopped at once
    inputs = EngineInputs(throttle=thr, load_torque=_load_failing_after(0.1, None))
    with pytest.raises(ValueError, match=r"load_torque: the callable returned nan at t = 0\.10"):
        simulate_engine(p, inputs, 0.5, x0=x0)
    # the spark's callable, at the events (b) or the nodes (a)
    spark = lambda t, w, pm: 20.0 + 0.0 * np.asarray(t) if np.all(np.asarray(t) < 0.2) \
        else 1 / 0                                                 # noqa: E731
    with pytest.raises(ZeroDivisionError) as info:
        simulate_engine(p, EngineInputs(throttle=thr, spark_advance_deg=spark), 0.5, x0=x0)
    assert "spark_advance_deg callable" in info.value.__notes__[0]


@pytest.mark.parametrize("realization, charge", [("b", "conserved"), ("b", "quasi-steady"),
                                                 ("a", "conserved"), ("mvem", "conserved")])
def test_a_throttle_outside_its_range_stops_the_step_march(params, throttles, realization,
                                                           charge):
    """An excursion shorter than the front door's 1001 samples (0.3 ms in 0.5 s) reaches
    the march: the step march stops at it as the numpy sweeps' throttle area does (the
    area of eq. 3.21b is defined on the engine's range); before, it ran on at 120 deg."""
    p = params.with_realization(realization)
    thr = throttles[150.0]
    glitch = EngineInputs(throttle=lambda t: np.where((t > 0.3001) & (t < 0.3004), 120.0, thr))
    with pytest.raises(ValueError, match=r"throttle: 120 deg at t = 0\.300[1-4][0-9]* s lies "
                       r"outside the throttle range \[0, 90\] deg .*step march"):
        simulate_engine(p, glitch, 0.5, charge=charge)
    with pytest.raises(ValueError, match="outside the throttle range"):
        simulate_engine(p, glitch, 0.5, charge=charge, march="sweeps")


@pytest.mark.parametrize("march", ["step", "sweeps"])
def test_a_spark_outside_the_closed_part_of_the_cycle_stops_the_run(params, throttles, march):
    """A spark callable's advances are held to what a constant advance is (inside IVC..EVO,
    finite): before, 500 deg ended in 'no running equilibrium at 15 deg' from the default
    start, NaN in 'no manifold balance', and one excursion mid-run ran on with the spark
    in the exhaust stroke."""
    thr = throttles[150.0]
    for value, text in ((500.0, r"returned 500 deg at t = 0 s.* outside the closed part of "
                                r"the cycle \(IVC -130 to EVO 140 deg after firing TDC"),
                        (np.nan, r"returned nan at t = 0 s")):
        spark = lambda t, w, pm, v=value: v + 0.0 * np.asarray(t)          # noqa: E731
        with pytest.raises(ValueError, match=r"spark_advance_deg: the callable " + text):
            simulate_engine(params, EngineInputs(throttle=thr, spark_advance_deg=spark), 0.3,
                            march=march)
    # mid-run, from a start given: at an event of the step march or a sweep's events
    x0 = steady_state(params, EngineInputs(throttle=thr)).state(0.0)
    late = lambda t, w, pm: 20.0 + 200.0 * (np.asarray(t) > 0.1)             # noqa: E731
    with pytest.raises(ValueError, match=r"spark_advance_deg.* 220 deg at t = 0\.1.*outside "
                                         r"the closed part of the cycle"):
        simulate_engine(params, EngineInputs(throttle=thr, spark_advance_deg=late), 0.3,
                        x0=x0, march=march)


def test_an_infinite_load_stops_the_step_march(params, throttles):
    thr = throttles[150.0]
    x0 = steady_state(params, EngineInputs(throttle=thr)).state(0.1)
    load = lambda t, w: np.where(np.asarray(t) > 0.1, np.inf, 2.0 + 0.0 * np.asarray(w))  # noqa
    with pytest.raises(ValueError, match=r"load_torque: the callable returned inf at t = 0\.10"):
        simulate_engine(params, EngineInputs(throttle=thr, load_torque=load), 0.3, x0=x0)


def test_a_callable_for_one_value_is_caught_at_the_front_door(params):
    """Written for one value, a callable passes on the step march but not through the
    start and the checks, which call it with arrays: simulate_engine says so first."""
    with pytest.raises(ValueError, match=r"throttle: called with arrays \(t\) at t = 0"):
        simulate_engine(params, EngineInputs(throttle=lambda t: 10.0 if t < 1.0 else 20.0),
                        0.1)
