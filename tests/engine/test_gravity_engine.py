"""[world] gravity in the whole-engine model: the crank-angle integrator's gravity term
(the weights' work in dE/dtheta, ``CrankGrid.gravity_torque``) against a tight solve_ivp of
the time-domain right-hand side, whose crank acceleration has gravity from the mechanism
itself (an independent path through the same physics)."""

import numpy as np
from scipy.integrate import solve_ivp

import fpem
from fpem.engine.march.equations import rhs
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed

from shipped_paths import ENGINES_DIR


def _engine(gravity):
    d = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml").to_dict()
    d.pop("assumptions", None)
    d["crankshaft"].pop("com_radius", None)
    d["crankshaft"].update(mass=11.0, com_offset=[0.03, -0.01], inertia=0.12)
    if gravity:
        d["world"] = {"gravity": [-9.80665, 0.0, 0.0]}
    return fpem.engine_from_dict(d)


def test_integrator_with_gravity_matches_tight_solve_ivp():
    """At idle (75 rad/s) with gravity and an unbalanced crank, on a 1 deg CA grid: the
    speed within 3e-5 rad/s of DOP853 at rtol 1e-10 (measured 1.7e-5 with gravity, 1.4e-5
    without: the grid's own fourth-order error, 7.8e-5 / 8.1e-5 at the default 2 deg),
    while gravity moves the speed by over a hundred times that (the test fails if the
    integrator leaves the weights out)."""
    on, off = EngineParams.from_engine(_engine(True)), EngineParams.from_engine(_engine(False))
    inp = EngineInputs(throttle=throttle_for_speed(on, EngineInputs(throttle=0.0), 75.0))
    x0 = steady_state(on, inp).state()
    t_end = 0.15
    sol = solve_ivp(lambda t, x: rhs(t, x, inp, on), (0, t_end), x0, method="DOP853",
                    rtol=1e-10, atol=[1e-6, 1e-10, 1e-8, 1e-14], dense_output=True)
    assert sol.success
    r = simulate_engine(on, inp, t_end, x0=x0, charge="quasi-steady", step_deg=1.0)
    y = sol.sol(r.time)
    err = np.max(np.abs(y[2] - r.speed))
    assert err < 3e-5
    r0 = simulate_engine(off, inp, t_end, x0=x0, charge="quasi-steady", step_deg=1.0)
    n = min(r0.speed.size, r.speed.size)
    assert np.max(np.abs(r0.speed[:n] - r.speed[:n])) > 100 * 3e-5
