"""Analytic Jacobian and linear models (fpem.control.linear)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from fpem.control.linear import (kinematic_derivatives, linear_model, pressure_derivatives,
                                 rhs_jacobian)
from fpem.control.systems import engine_params, operating_point
from fpem.definition import load_engine
from fpem.engine import EngineInputs, MisfirePattern, rhs, simulate_engine
from fpem.mechanism.closed_form import control_affine
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def i4():
    return load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.mark.parametrize("name", ["thesis_i4", "single_offset", "v6_60"])
def test_kinematics_and_pressure_match_the_engine_model(name):
    engine = load_engine(ENGINES_DIR / f"{name}.toml")
    params = engine_params(engine, "b")
    for theta in np.linspace(-3.0, 15.0, 37):
        j, j1, _, s1, _ = kinematic_derivatives(engine, theta)
        ca = control_affine(engine, theta, 1.0)
        assert abs(1.0 / j - ca.g_tau) < 1e-14 / j
        assert abs(-0.5 * j1 / j - ca.f) < 1e-12 * (abs(ca.f) + 1e-3)
        assert np.allclose(-s1 / j, ca.g_b, rtol=0, atol=1e-14)
        for fired in (True, False):
            p = pressure_derivatives(params.pressure_model, theta, 3e4, 298.15, 20.0, None,
                                     fired, s1)[0]
            ref = params.pressure_model.pressure(theta, 3e4, 298.15, spark_advance_deg=20.0,
                                                 fired=fired)
            assert np.allclose(p, ref, rtol=1e-12, atol=0)


def test_analytic_jacobian_matches_central_differences(i4):
    params = engine_params(i4, "b")
    op = operating_point(i4, 75.0)
    rng = np.random.default_rng(7)
    f = lambda x, u, mis: rhs(0.0, x, EngineInputs(throttle=u[0], spark_advance_deg=u[1],
                                                   load_torque=u[2], misfire=mis), params)
    for mis in (MisfirePattern(), MisfirePattern.single(1, 0)):
        for _ in range(40):
            x = op.state * [rng.uniform(0.7, 2.0), 1, rng.uniform(0.8, 2.0), 1]
            x[1] = rng.uniform(-2 * np.pi, 4 * np.pi)
            u = op.inputs + [rng.uniform(0, 10), rng.uniform(-10, 15), rng.uniform(0, 10)]
            a, b = rhs_jacobian(params, x, u, misfire=mis)
            hx, hu = np.array([1e-4 * x[0], 1e-6, 1e-4, 1e-9]), np.array([1e-4, 1e-4, 1e-3])
            af = np.column_stack([(f(x + e * h, u, mis) - f(x - e * h, u, mis)) / (2 * h)
                                  for e, h in zip(np.eye(4), hx)])
            bf = np.column_stack([(f(x, u + e * h, mis) - f(x, u - e * h, mis)) / (2 * h)
                                  for e, h in zip(np.eye(3), hu)])
            got, fd = np.hstack([a, b]), np.hstack([af, bf])
            # central differences: truncation ~h^2 f''' (measured <= 1e-5 relative); a kink
            # of the pressure model (IVC) inside +-h would show as an outlier: none drawn
            scale = np.abs(fd).max(axis=1, keepdims=True)
            assert np.all(np.abs(got - fd) <= 1e-4 * np.abs(fd) + 1e-9 * scale), (x, u)


@pytest.fixture(scope="module")
def idle_models(i4):
    return {m: linear_model(i4, 75.0, 0.0, model=m) for m in ("mvem", "fpem")}


def test_linear_models_at_idle(idle_models):
    mvem, fpem = idle_models["mvem"], idle_models["fpem"]
    for lm in (mvem, fpem):
        assert lm.system.input_labels == ["throttle_deg", "spark_advance_deg", "load_torque"]
        assert lm.system.output_labels == ["crank_speed", "manifold_pressure"]
        assert np.all(lm.poles().real < 0)
        assert abs(lm.speed - 75.0) < 1e-5
    g_m, g_f = mvem.dc_gain(), fpem.dc_gain()
    # the FPEM's cycle means follow the mean-value balance: speed gains within 1 %
    assert np.allclose(g_f[0], g_m[0], rtol=1e-2)
    assert g_f[0, 0] > 0 and g_f[0, 2] < 0              # throttle speeds up, load slows down
    assert np.allclose(np.sort_complex(fpem.poles()), np.sort_complex(mvem.poles()), rtol=2e-2)


def test_fpem_continuous_model_reproduces_its_cycle_map(idle_models):
    lm = idle_models["fpem"]
    d = control.c2d(lm.system, lm.period, method="zoh")
    assert np.allclose(d.A, lm.cycle_map.A, rtol=1e-9, atol=1e-12)
    assert np.allclose(d.B, lm.cycle_map.B, rtol=1e-8, atol=1e-12)


def test_fpem_dc_gain_against_a_nonlinear_step(i4, idle_models):
    """An independent check: 0.1 deg more throttle, 4 s on the full FPEM, mean speed."""
    lm = idle_models["fpem"]
    params = engine_params(i4, "b")
    x0 = operating_point(i4, 75.0).state
    mean = []
    for thr in (lm.throttle_deg, lm.throttle_deg + 0.1):
        # the linear model's operating point: no load, its spark; the FPEM's rhs charge
        r = simulate_engine(params, EngineInputs(throttle=thr, load_torque=lm.load,
                                                 spark_advance_deg=lm.spark_advance_deg),
                            4.0, x0=x0, charge="quasi-steady")
        mean.append(r.mean_speed(3.0, 4.0))
    gain = (mean[1] - mean[0]) / 0.1
    # the response at 3-4 s has settled to e^-(3.76 * 3) of its step (poles -3.76 +- 2j);
    # the 0.1 deg step leaves a second-order term of about 1 %
    assert abs(gain - lm.dc_gain()[0, 0]) < 2e-2 * lm.dc_gain()[0, 0]


def test_the_linear_models_run_the_engines_own_spark(i4, idle_models):
    """Without a spark given, the linear models sit at the spark ``fpem steady`` runs (the
    engine's [spark] map at the operating point), say so, and their speed/spark gain has
    the sign and size of finite differences of the steady solver around that spark (at
    25 deg, past MBT, the old default gave -0.49 (rad/s)/deg against the map's +0.46)."""
    from fpem.engine.operating_point import operating_point as steady_point
    from fpem.engine.operating.steady import steady_state
    params = engine_params(i4, "b")
    steady = steady_point(params, 75.0, load_torque=0.0)
    sched = params.spark_schedule(EngineInputs(throttle=0.0))
    for lm in idle_models.values():
        # the engine's map at the model's own operating point (the FPEM's: its orbit's cycle
        # means), to the convergence of the steady solver and of the spark's fixed point
        # (measured 6.8e-6 deg: the MVEM's point is the steady solver's, to its tolerance)
        at = float(np.asarray(sched.advance_deg(0.0, lm.speed, lm.manifold_pressure)).ravel()[0])
        assert abs(lm.spark_advance_deg - at) < 1e-4
        # and that point is fpem steady's: the FPEM's orbit means differ from the MVEM's
        # equilibrium by the speed ripple's nonlinearity, 6 Pa at idle (0.03 %; the map
        # moves by 0.2 deg/kPa there, so the sparks differ by 1.2e-3 deg)
        assert abs(lm.manifold_pressure - steady.manifold_pressure) < 1e-3 * steady.manifold_pressure
        assert abs(lm.spark_advance_deg - steady.spark_advance_deg) < 1e-2
        assert "map of" in lm.spark_source and "thesis_i4.toml" in lm.spark_source
    lm = idle_models["mvem"]
    h = 0.25
    speeds = [steady_state(params, EngineInputs(throttle=lm.throttle_deg, load_torque=0.0,
                                                spark_advance_deg=lm.spark_advance_deg + d)
                           ).speed for d in (-h, h)]
    fd = (speeds[1] - speeds[0]) / (2 * h)
    gain = lm.dc_gain()[0, 1]
    assert fd > 0.2 and gain > 0.2            # below MBT: more advance, more torque, more speed
    # the MVEM's DC gain is the derivative of its own equilibrium: central differences of
    # +-0.25 deg agree to their truncation (the speed's curvature in spark, < 1 % here) and
    # the brentq tolerance of the steady solver
    assert abs(gain - fd) <= 1e-2 * abs(fd)
    given = linear_model(i4, 75.0, 0.0, model="mvem", spark_advance_deg=20.0)
    assert given.spark_advance_deg == 20.0 and given.spark_source == "given"
