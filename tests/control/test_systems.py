"""python-control systems (fpem.control.systems) against fpem's own simulation."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from fpem.control.systems import (INPUT_NAMES, OUTPUT_NAMES, SparkLatticeParams, engine_params,
                                  engine_system, operating_point)
from fpem.definition import load_engine
from fpem.engine import EngineInputs, EngineParams, STATE_NAMES, ThrottleProfile, simulate_engine
from shipped_paths import ENGINES_DIR

T = np.linspace(0.0, 0.3, 301)
# rtol 1e-11: at 1e-9 DOP853 itself was off by 8e-7 rad on the b realization (its rhs takes
# the work-equivalent eta_hr, whose table kinks where the trajectory crosses its cells),
# four times the crank-angle integrator's own 0.5 deg error; at 1e-11 by 1.3e-7 against the
# 0.25 deg run (measured)
SOLVER = dict(method="DOP853", rtol=1e-11, atol=[1e-4, 1e-10, 1e-9, 1e-16], max_step=1e-3)


@pytest.fixture(scope="module")
def i4():
    return load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.fixture(scope="module")
def idle(i4):
    # at 25 deg, the spark these tests' tolerances were measured at (a node of the MVEM's
    # spark lattice); the default is the engine's map (test_operating_point_default_spark)
    return operating_point(i4, 75.0, spark_advance_deg=25.0)


def test_signal_names(i4):
    sys = engine_system(i4)
    assert isinstance(sys, control.NonlinearIOSystem)
    assert sys.input_labels == list(INPUT_NAMES)
    assert sys.output_labels == list(OUTPUT_NAMES) == ["crank_speed", "manifold_pressure",
                                                       "crank_angle"]
    assert sys.state_labels == list(STATE_NAMES)
    with pytest.raises(ValueError, match="realization"):
        engine_system(i4, "c")


def _inputs(idle, spark):
    u = np.tile(idle.inputs[:, None], (1, T.size))
    u[0] += np.interp(T, [0, 0.1, 0.15, 1], [0, 0, 1.0, 1.0])      # throttle +1 deg
    u[1] = spark
    u[2] = np.interp(T, [0, 0.2, 0.25, 1], [0, 0, 3.0, 3.0])       # load +3 N m
    return u


@pytest.mark.parametrize("realization,spark", [("b", 15.0), ("mvem", 21.5)])
def test_input_output_response_matches_simulate_engine(i4, idle, realization, spark):
    sys = engine_system(i4, realization)
    u = _inputs(idle, spark)
    r = control.input_output_response(sys, T, u, idle.state, solve_ivp_kwargs=SOLVER)
    inputs = EngineInputs(throttle=ThrottleProfile(tuple(T), tuple(u[0])),
                          spark_advance_deg=spark,
                          load_torque=lambda t, w: np.interp(t, T, u[2]))
    params = EngineParams.from_engine(i4, realization)          # exact cycle work, no lattice
    # the system integrates the rhs, whose charge is the quasi-steady one
    ref = simulate_engine(params, inputs, T[-1], x0=idle.state, step_deg=0.5, rtol=1e-10,
                          charge="quasi-steady")
    sel = T <= ref.time[-1]
    at = lambda y: CubicSpline(ref.time, y)(T[sel])
    # tolerances: the crank-angle integrator on 0.5 deg CA is accurate to 4.8e-6 rad/s,
    # 2.2e-7 rad and 9e-4 Pa (docs/scenarios.md; measured here against a 0.25 deg run:
    # 4.2e-6 rad/s, 5.0e-7 rad, 6.4e-4 Pa); DOP853 at rtol 1e-11 adds less (SOLVER).  5x.
    assert np.max(np.abs(r.outputs[0][sel] - at(ref.speed))) < 2.5e-5
    assert np.max(np.abs(r.outputs[1][sel] - at(ref.manifold_pressure))) < 5e-3
    assert np.max(np.abs(r.outputs[2][sel] - at(ref.crank_angle))) < 1.1e-6
    # the inputs act: the speed moved with the throttle and load steps
    assert np.ptp(r.outputs[0]) > 0.5


def test_spark_lattice_interpolation_is_exact_on_nodes_and_close_between(i4):
    exact = EngineParams.from_engine(i4, "mvem")
    lattice = engine_params(i4, "mvem")
    assert isinstance(lattice, SparkLatticeParams)
    fired = np.ones(4, bool)
    for spark, tol in ((25.0, 0.0), (21.3, 1e-7), (33.77, 1e-7)):
        inputs = EngineInputs(throttle=8.0, spark_advance_deg=spark)
        for p_man, omega in ((3e4, 80.0), (7e4, 200.0)):
            a = np.array(exact.indicated_torques(inputs, p_man, fired, omega))
            b = np.array(lattice.indicated_torques(inputs, p_man, fired, omega))
            assert np.max(np.abs(a - b)) <= tol * np.max(np.abs(a)), (spark, p_man)


def test_spark_acts_per_call_in_the_fpem(i4, idle):
    sys = engine_system(i4, "b")
    x = idle.state.copy()
    x[1] = 0.3                                       # cylinder 1 burning, s' != 0
    base = sys._rhs(0.0, x, idle.inputs)
    u = idle.inputs.copy()
    u[1] += 5.0
    assert sys._rhs(0.0, x, u)[2] != base[2]
    u = idle.inputs.copy()
    u[1] = 200.0                                     # spark before IVC: bad input
    with pytest.raises(ValueError, match="spark_advance_deg"):
        sys._rhs(0.0, x, u)


def test_operating_point_default_spark_is_the_engines_map(i4):
    """Without a spark, the operating point runs the engine's [spark] map there (as fpem
    steady does) and is an equilibrium of the MVEM system at that spark.  The MVEM system
    interpolates the cycle work between the 0.5 deg nodes of its spark lattice (<= 1e-7 of
    the torque, test_spark_lattice_interpolation...), so off a node d(omega)/dt is bounded
    by 1e-7 x 30 N m / 0.12 kg m^2 = 2.5e-5 rad/s^2; measured 1.6e-7."""
    from fpem.engine.operating_point import operating_point as steady_point
    op = operating_point(i4, 100.0, load=4.0)
    assert "map of" in op.spark_source
    steady = steady_point(engine_params(i4, "b"), 100.0, load_torque=4.0)
    assert abs(op.inputs[1] - steady.spark_advance_deg) < 1e-3
    d = engine_system(i4, "mvem")._rhs(0.0, op.state, op.inputs)
    assert abs(d[0]) < 1e-6 * op.state[0] and abs(d[2]) < 2.5e-5


def test_operating_point_is_an_mvem_equilibrium(i4):
    op = operating_point(i4, 100.0, load=4.0, spark_advance_deg=25.0)
    sys = engine_system(i4, "mvem")
    d = sys._rhs(0.0, op.state, op.inputs)
    assert abs(op.speed - 100.0) < 1e-6
    assert abs(d[0]) < 1e-6 * op.state[0] and abs(d[2]) < 1e-8
    assert op.inputs[2] == 4.0
    with pytest.raises(ValueError, match="speed"):
        operating_point(i4, 2000.0)
