"""``fpem steady`` with ``[world] gravity``: what gravity changes and what it cannot.

Gravity is a conservative force on a rigid mechanism: over a cycle it does no net work
(its torque is -dV/dtheta of a potential periodic in theta).  So every cycle-mean quantity
of the operating point stays (the mean-value model that sets the throttle, the manifold
pressure and the mean effective pressures balances cycle-mean torques), while within the
cycle the weights trade kinetic energy for potential energy:
``1/2 J(theta) w_g^2 + V(theta) = 1/2 J(theta) w_0^2 + C`` to first order, with ``V`` the
weights' potential energy computed here from the slider-crank geometry (eq. 1.1), not by
fpem.  The engine is ``single_offset`` stood upright (gravity from the head toward the
crank), where nothing cancels: one cylinder and an unbalanced crank.
"""

import json
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import fpem
from fpem.cli import main
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.engine.params import EngineParams
from fpem.mechanism import potential_energy

from shipped_paths import ENGINES_DIR

G = 9.80665
SPEED = 100.0          # rad/s
SETTLE = 0.5           # s, as fpem steady's speed pattern (operating_point's settle_time)
MEANS = ("throttle_deg", "manifold_pressure", "air_mass_flow", "fuel_mass_flow",
         "imep_gross", "imep_net", "pmep", "fmep", "indicated_efficiency", "peak_pressure")


@pytest.fixture(scope="module")
def upright(tmp_path_factory):
    """single_offset.toml as shipped, and with gravity along -x (cylinder axis up)."""
    text = (ENGINES_DIR / "single_offset.toml").read_text(encoding="utf-8")
    folder = tmp_path_factory.mktemp("gravity")
    files = {}
    for name, extra in (("off", ""), ("on", f"\n[world]\ngravity = [{-G}, 0.0, 0.0]\n")):
        files[name] = folder / f"single_{name}.toml"
        files[name].write_text(text + extra, encoding="utf-8")
    return files


def _steady_json(path, capsys):
    assert main(["steady", "--engine", str(path), "--speed", str(SPEED)]) == 0
    return json.loads(capsys.readouterr().out)


def _potential(engine, theta):
    """The weights' potential energy (J) with gravity G along -x: piston pin at s (eq. 1.1
    with the pin offset), rod CoM on the line big end -> small end, crank CoM at
    com_radius along cylinder 1's crank pin."""
    c = engine.cylinders[0]
    r, l, e = engine.crankshaft.radius, c.rod.length, c.piston.pin_offset
    s = r * np.cos(theta) + np.sqrt(l ** 2 - (e - r * np.sin(theta)) ** 2)
    big = r * np.cos(theta)
    rod = big + c.rod.com_from_big_end / l * (s - big)
    cx, cy = engine.crankshaft.com                 # (0.004, 0) m in single_offset.toml
    crank = engine.crankshaft.mass * (cx * np.cos(theta) - cy * np.sin(theta))
    return G * (c.piston.mass * s + c.rod.mass * rod + crank)


def test_fpem_steady_with_gravity(upright, capsys):
    off, on = _steady_json(upright["off"], capsys), _steady_json(upright["on"], capsys)
    # cycle means: the same code computes both and gravity's cycle mean is zero, so they
    # agree to round-off (rel 1e-12: the quadratures' summation order only)
    for key in MEANS:
        assert on[key] == pytest.approx(off[key], rel=1e-12), key
    # within the cycle gravity moves the speed: its fluctuation by about the swing of
    # 2 (V_max - V_min) / (J w) (the trace test below), here 0.13 rad/s of 13.9
    engine = fpem.load_engine(upright["on"])
    th = np.linspace(0.0, 2 * math.pi, 3601)
    swing = np.ptp(_potential(engine, th)) / (engine.crankshaft.inertia * SPEED)
    assert 0.5 * swing < abs(on["speed_fluctuation"] - off["speed_fluctuation"]) < 1.5 * swing
    # the simulated cycle-mean speed: both runs start from the same state at theta = 0, so
    # gravity starts the engine (V(0) - mean V) / (J w) faster on average, an offset that
    # friction and the throttle's balance then draw back toward the set speed; it cannot
    # exceed its start
    start = (_potential(engine, 0.0) - _potential(engine, th).mean()) / (
        engine.crankshaft.inertia * SPEED)
    moved = on["simulated_mean_speed"] - off["simulated_mean_speed"]
    assert 0.0 < moved < start


def _last_cycle(path):
    """The speed over the last whole cycle of fpem steady's full-model run, on a 1 deg
    grid of theta (operating_point's _speed_pattern run)."""
    params = EngineParams.from_engine(fpem.load_engine(path))
    inputs = EngineInputs(throttle=throttle_for_speed(params, EngineInputs(throttle=0.0),
                                                      SPEED))
    ss = steady_state(params, inputs)
    r = simulate_engine(params.with_realization("b"), inputs,
                        SETTLE + 2 * 4 * math.pi / ss.speed, x0=ss.state(0.0))
    return r


def test_gravity_trades_kinetic_for_potential_energy_within_the_cycle(upright):
    """The speed with gravity against ``sqrt(w_0^2 - 2 (V - C) / J)`` from the speed
    without it, C fitted (the energy level the run settles to): within 10 % of the
    gravity effect's swing.  What the energy balance leaves out is the speed-dependent
    work of gas and friction (the heat loss and the friction change when gravity changes
    the speed): it concentrates at the combustion (largest at 21 deg after TDC, where the
    measured residual is 6.4 % of the swing).  Without gravity in the full model the
    difference would be zero and the test fails; with its sign reversed it fails too."""
    r0, r1 = _last_cycle(upright["off"]), _last_cycle(upright["on"])
    k = math.floor(min(r0.crank_angle[-1], r1.crank_angle[-1]) / (4 * math.pi))
    th = np.linspace(4 * math.pi * (k - 1), 4 * math.pi * k, 721)
    w0 = np.interp(th, r0.crank_angle, r0.speed)
    w1 = np.interp(th, r1.crank_angle, r1.speed)
    engine = fpem.load_engine(upright["on"])
    v = _potential(engine, th)
    # fpem's own potential (fpem.mechanism.potential_energy) is the same up to its zero:
    # round-off of 0.1 J sums (1e-12 of the swing)
    offset = potential_energy(engine, th) - v
    assert np.ptp(offset) < 1e-12 * np.ptp(v) + 1e-15
    j = engine.crankshaft.inertia     # the reciprocating parts add < 1 % (J 0.0451-0.0454)

    def predicted(c):
        return np.sqrt(w0 ** 2 - 2.0 * (v - c) / j)

    c = minimize_scalar(lambda c: np.sum((predicted(c) - w1) ** 2),
                        bracket=(v.mean() - 1.0, v.mean() + 1.0)).x
    effect = w1 - w0
    swing = np.ptp(effect)
    assert swing > 0.1                              # 0.126 rad/s: gravity is there
    assert np.max(np.abs(predicted(c) - w1)) < 0.1 * swing
