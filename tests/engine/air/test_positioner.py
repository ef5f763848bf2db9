"""The throttle positioner (overrun dashpot) of [intake]: fpem.engine.air.airpath.plate_angle,
its schema errors, that it never holds the engine above idle, and what it does on overrun."""

import numpy as np
import pytest

import fpem
from fpem.control.linear import rhs_jacobian
from fpem.definition import engine_from_dict
from fpem.engine import EngineInputs, rhs
from fpem.engine.air import airpath as A
from fpem.engine.commands.inputs import ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import (_balanced_manifold_pressure, _mean_net_torque, steady_state,
                                throttle_for_speed)
from bad_input import assert_edit_rejected
from shipped_paths import ENGINES_DIR

KEYS = ("positioner_speed_points", "positioner_throttle_deg")


def _dict(name="thesis_i4"):
    return fpem.load_engine(ENGINES_DIR / f"{name}.toml").to_dict()


def _without_positioner(name="thesis_i4"):
    d = _dict(name)
    for k in KEYS:
        d["intake"].pop(k)
        d["assumptions"].pop(f"intake.{k}")
    return EngineParams.from_engine(engine_from_dict(d, source="no-positioner.toml"))


@pytest.fixture(scope="module")
def params():
    return EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / "thesis_i4.toml"))


def test_plate_angle_is_the_larger_of_input_and_table(params):
    intake = params.intake
    sp, th = np.array(intake.positioner_speed_points), np.array(intake.positioner_throttle_deg)
    w = np.array([50.0, 100.0, 125.0, 300.0, 1000.0])
    held = np.interp(w, sp, th)
    np.testing.assert_array_equal(A.plate_angle(5.0, w, intake), np.maximum(5.0, held))
    assert A.plate_angle(30.0, 300.0, intake) == 30.0          # the pedal above the hold
    assert A.plate_angle(5.0, 1000.0, intake) == th[-1]        # constant beyond the table
    assert A.plate_angle(5.0, 50.0, intake) == 5.0             # no hold below 100 rad/s
    # the slope the Jacobian uses: the table's where it holds, 0 where the pedal rules
    k = np.searchsorted(sp, 275.0) - 1
    assert A.positioner_slope(5.0, 275.0, intake) == pytest.approx(
        (th[k + 1] - th[k]) / (sp[k + 1] - sp[k]), rel=1e-12)
    assert A.positioner_slope(30.0, 275.0, intake) == 0.0
    # without a table the plate is the input
    bare = _without_positioner().intake
    assert A.plate_angle(5.0, 300.0, bare) == 5.0 and A.positioner_slope(5.0, 300.0, bare) == 0


@pytest.mark.parametrize("edit, key", [
    (lambda s: s.pop("positioner_throttle_deg"), "intake.positioner_throttle_deg"),   # missing
    (lambda s: s.pop("positioner_speed_points"), "intake.positioner_speed_points"),
    (lambda s: s.update(positioner_throttle_deg=[0.0, 10.0]), "intake.positioner_throttle_deg"),
    (lambda s: s.update(positioner_speed_points=[100, 90, 200, 250, 300, 400]),
     "intake.positioner_speed_points"),
    (lambda s: s.update(positioner_throttle_deg=[0, 12, 15, 17, 19, 95.0]),
     "intake.positioner_throttle_deg"),
])
def test_bad_positioner_tables_name_file_and_key(edit, key):
    assert_edit_rejected(_dict(), "intake", KEYS, edit, key)


@pytest.mark.parametrize("name", ["thesis_i4", "thesis_lumped"])
def test_the_positioner_never_holds_the_engine_above_idle(name):
    """Held by the positioner alone (pedal closed), the shipped engines decelerate at every
    speed from 100 to 650 rad/s even with no load: the net torque is negative, fuelled up to
    the overrun fuel cut-off speed and without fuel above it (a closed throttle gets none
    there, fpem.engine.air.fuel_cutoff; thesis_lumped's positioner holds more air than its
    unloaded, fuelled engine needs above 162 rad/s)."""
    p = EngineParams.from_engine(fpem.load_engine(ENGINES_DIR / f"{name}.toml"))
    cut = p.fuel.cutoff
    assert cut.enabled and 0.0 <= cut.cutoff_throttle_deg
    inputs = EngineInputs(throttle=0.0, load_torque=0.0)
    unfuelled = np.zeros(p.engine.n_cylinders, bool)
    for w in np.linspace(100.0, 650.0, 23):
        if w <= cut.cutoff_speed:
            assert _mean_net_torque(p, inputs, 0.0, w) < 0.0, w
        else:
            pm = _balanced_manifold_pressure(p, 0.0, w)
            ti, tp = p.indicated_torques(inputs, pm, unfuelled, w)
            assert ti - tp + p.crank_side_torque(inputs, 0.0, w) < 0.0, w
    w = np.linspace(100.0, cut.cutoff_speed, 12)
    assert all(_mean_net_torque(p, inputs, 0.0, x) < 0.0 for x in w)
    # and the idle operating points are untouched: the positioner holds nothing there
    for load in (None, 0.0):
        inp = EngineInputs(throttle=0.0, load_torque=load)
        thr = throttle_for_speed(p, inp, 75.0)
        assert A.plate_angle(thr, 75.0, p.intake) == thr


def test_jacobian_where_the_positioner_holds(params):
    """The analytic Jacobian carries d(plate)/d omega where the positioner holds the plate
    (overrun at 275 rad/s, pedal at 5 deg) and no throttle gain: central differences."""
    x = np.array([18e3, 0.3, 275.0, 1e-6])
    u = np.array([5.0, 20.0, 15.0])
    assert A.plate_angle(u[0], x[2], params.intake) > u[0]
    f = lambda x, u: rhs(0.0, x, EngineInputs(throttle=u[0], spark_advance_deg=u[1],
                                               load_torque=u[2]), params)
    a, b = rhs_jacobian(params, x, u)
    h = 1e-3
    fd = (f(x + [0, 0, h, 0], u) - f(x - [0, 0, h, 0], u)) / (2 * h)
    assert a[0, 2] == pytest.approx(fd[0], rel=1e-5)
    assert b[0, 0] == 0.0
    fd_thr = (f(x, u + [1e-4, 0, 0]) - f(x, u - [1e-4, 0, 0])) / 2e-4
    assert fd_thr[0] == 0.0


def test_overrun_manifold_pressure_with_and_without_the_positioner(params):
    """The throttle closes to the idle angle from 300 rad/s: the positioner keeps the manifold
    above 15 kPa (a real engine rarely goes below 15-20 kPa); without it the cylinders pump it
    down below 10 kPa."""
    base = EngineInputs(throttle=0.0)
    lo, hi = (throttle_for_speed(params, base, w) for w in (75.0, 300.0))
    thr = ThrottleProfile((0.0, 0.3, 0.4), (hi, hi, lo))
    lows = []
    for p in (params, _without_positioner()):
        ss = steady_state(p, EngineInputs(throttle=hi), hi)
        r = simulate_engine(p, EngineInputs(throttle=thr), 3.0, x0=ss.state(0.0))
        lows.append(r.manifold_pressure.min())
        assert r.speed[-1] < 110.0               # back towards idle within 2.6 s
    assert lows[0] > 15e3
    assert lows[1] < 10e3
