"""The pressure force law and the mechanism it drives (fpem.engine.march.pressure_law)."""

from pathlib import Path

import numpy as np
import pytest

import fpem
from fpem.engine.commands.inputs import EngineInputs, MisfirePattern
from fpem.engine.params import EngineParams
from fpem.engine.march.pressure_law import PressureForceLaw, simulate_law
from fpem.engine.operating.steady import steady_state, throttle_for_speed

from shipped_paths import ROOT


def test_pressure_force_law(params, throttles):
    inp = EngineInputs(throttle=throttles[75.0], misfire=MisfirePattern.single(1, 2))
    law = PressureForceLaw(params, inp, 3.0e4)
    assert law.interpolation_error < 1e-5 * law.peak_force
    th = np.random.default_rng(3).uniform(0, 40 * np.pi, 50)
    scalar = np.array([law.piston_forces(0.0, x, 100.0) for x in th])
    np.testing.assert_allclose(scalar, law.piston_forces(0.0, th, 100.0), rtol=1e-12,
                               atol=1e-9)
    assert law.crank_torque(0.0, 1.0, 120.0) == pytest.approx(
        float(params.crank_side_torque(inp, 0.0, 120.0)), rel=1e-12)


@pytest.mark.parametrize("load", ["shipped table", "constant", "callable"])
def test_one_state_paths_equal_the_vectorized_law(params, throttles, load):
    """The plain-float paths the references call at every RK stage (a speed-table load,
    a constant, healthy and misfiring forces) give the vectorized law's values; a callable
    load takes the vectorized path."""
    assert params.load.speed_points is not None      # the shipped load is a speed table
    extra = {"shipped table": {}, "constant": {"load_torque": 7.5},
             "callable": {"load_torque": lambda t, w: 0.01 * w + t}}[load]
    for pattern in (MisfirePattern(), MisfirePattern.single(2, 1)):
        inp = EngineInputs(throttle=throttles[150.0], misfire=pattern, **extra)
        law = PressureForceLaw(params, inp, 3.0e4, 150.0)
        assert (law._scalar_torque is None) == (load == "callable")
        w = np.concatenate([np.linspace(-450.0, 450.0, 181), params.load.speed_points,
                            [0.0, 1e-4]])
        one = np.array([law.crank_torque(0.3, 0.0, float(x)) for x in w])
        np.testing.assert_allclose(one, params.crank_side_torque(inp, 0.3, w), rtol=1e-13,
                                   atol=1e-12)
        th = np.random.default_rng(5).uniform(0, 12 * np.pi, 200)
        one = np.array([law.piston_forces(0.0, float(x), 150.0) for x in th])
        np.testing.assert_allclose(one, law.forces_at(th), rtol=1e-13, atol=1e-9)


@pytest.mark.parametrize("name", ["flat_twin", "thesis_lumped"])
def test_simulate_law_survives_a_misfire_at_idle_on_light_engines(name):
    """Regression: the 720 deg sweeps stopped converging after a misfire at idle on light
    engines (the sweep contraction grows as the speed falls); segments now halve."""
    engine = fpem.load_engine(ROOT / "models" / "engines" / f"{name}.toml")
    params = EngineParams.from_engine(engine, "b")
    # without the accessory load: thesis_lumped's single cylinder carrying 13.5 N m stalls
    # after one missed burn at idle, which is not what this regression is about
    free = dict(load_torque=0.0)
    thr = throttle_for_speed(params, EngineInputs(throttle=0.0, **free), 75.0)
    ss = steady_state(params, EngineInputs(throttle=0.0, **free), thr)
    law = PressureForceLaw(params, EngineInputs(throttle=thr,
                                                misfire=MisfirePattern.single(1, 3), **free),
                           ss.manifold_pressure, ss.speed)
    t_end = 10 * 4 * np.pi / ss.speed
    traj = simulate_law(engine, law, 0.0, ss.speed, t_end)
    assert traj.time[-1] == pytest.approx(t_end, rel=1e-3)
    assert np.all(np.isfinite(traj.omega)) and traj.omega.min() > 10.0
    # the misfire slows the engine: its lowest speed is well below the healthy run's
    healthy = simulate_law(engine, PressureForceLaw(params, EngineInputs(throttle=thr, **free),
                                                    ss.manifold_pressure, ss.speed),
                           0.0, ss.speed, t_end)
    assert traj.omega.min() < healthy.omega.min() - 5.0


def test_simulate_law_rejects_a_segment_shorter_than_four_steps(params, throttles):
    """Regression: ``simulate_law`` took any ``segment_deg``; below one step it failed deep
    in the quadrature (a one-node segment) instead of naming the argument."""
    law = PressureForceLaw(params, EngineInputs(throttle=throttles[150.0]), 3.0e4)
    with pytest.raises(ValueError, match="segment_deg"):
        simulate_law(params.engine, law, 0.0, 150.0, 0.01, segment_deg=0.1)
