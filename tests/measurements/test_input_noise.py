"""The logged inputs' noise in the identified parameters' standard errors
(fpem/measurements/input_noise.py)."""

import dataclasses
import math

import numpy as np
import pytest

import fpem
from fpem.engine import EngineInputs, EngineParams, ThrottleProfile, simulate_engine
from fpem.measurements.identification import engine_with, identify
from fpem.measurements.input_noise import (channel_noise, log_noise, perturbed_log,
                                           propagate)
from fpem.measurements.logs import EngineLog, read_log, write_log_csv
from fpem.measurements.optimise import StepResult
from fpem.measurements.simulated import obd_samples
from shipped_paths import ENGINES_DIR

TRUE = {"intake.discharge_coefficient": 0.35, "intake.idle_air_mass_flow": 1.4e-4,
        "friction.a0": 6.0e4, "friction.a2": 0.6}


def _stamps(rng, n, period=0.1):
    return np.sort(np.arange(n) * period + rng.uniform(0.0, 2e-3, n))


def test_channel_noise_of_a_signal_with_steps_and_ramps():
    """White noise of 0.1 on a square wave with steps and ramps, 10 Hz with jittered
    stamps: the estimate within 10 % (400 samples: the estimate's own spread is about
    1/sqrt(2 * 400 / 1.5) = 4 %; the few corners add a little); without noise, a signal
    that is straight between its corners gives a small fraction of that."""
    rng = np.random.default_rng(3)
    t = _stamps(rng, 400)
    clean = np.where((t % 8.0) < 4.0, 7.7, 11.2) + np.clip((t % 4.0) - 3.5, 0.0, None)
    assert channel_noise(t, clean + rng.normal(0.0, 0.1, t.size)) == pytest.approx(0.1,
                                                                                  rel=0.10)
    line = 2.0 + 0.5 * t
    assert channel_noise(t, line) < 1e-12
    assert channel_noise(t[:4], line[:4]) == 0.0


def _log(**channels):
    t = next(iter(channels.values()))[0]
    return EngineLog(time=t, channels={k: v for k, (_, v) in channels.items()},
                     samples=dict(channels))


def test_perturbed_log_changes_only_the_named_channels_within_limits():
    t = np.linspace(0.0, 1.0, 11)
    log = _log(throttle_deg=(t, np.full(11, 0.05)), crank_speed=(t, np.full(11, 80.0)))
    eps = np.linspace(-0.2, 0.2, 11)
    copy = perturbed_log(log, {"throttle_deg": eps}, {"throttle_deg": (0.0, 90.0)})
    tt, v = copy.samples["throttle_deg"]
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(v, np.clip(0.05 + eps, 0.0, 90.0))
    assert copy.samples["crank_speed"] is log.samples["crank_speed"]
    assert log.samples["throttle_deg"][1][0] == 0.05          # the original is untouched


def _step(name, jac, residual, cov):
    p = jac.shape[1]
    return StepResult(name=name, parameters=[f"{name}.{k}" for k in range(p)],
                      initial=np.zeros(p), identified=np.zeros(p), initial_cost=0.0, cost=0.0,
                      evaluations=0, history=[], wall_time_s=0.0, message="",
                      standard_error=np.sqrt(np.diag(cov)), covariance=cov, jacobian=jac,
                      residual=residual)


def test_propagate_reproduces_the_linear_errors_in_variables_covariance():
    """Linear residuals ``r1 = J1 x1 + G1 u_speed``, ``r2 = J2 x2 + A x1 + G2 u_spark``:
    the least-squares response to input noise of level s is ``dx1 = -J1^+ G1 e`` and
    ``dx2 = -J2^+ (A dx1_total + G2 e')``, with step 1's whole uncertainty (its inputs'
    part and its Gauss-Newton covariance C1) in ``dx1_total``.  2000 copies: the rms
    within 6 % of the analytic one (the sampling spread of an rms from 2000 copies is
    1/sqrt(4000) = 1.6 %)."""
    rng = np.random.default_rng(11)
    n = 200
    t = _stamps(rng, n)
    speed = 80.0 + rng.normal(0.0, 0.5, n)
    spark = 10.0 + rng.normal(0.0, 0.3, n)
    log = _log(crank_speed=(t, speed), spark_advance_deg=(t, spark))
    j1, g1 = rng.normal(size=(30, 2)), rng.normal(size=(30, n)) * 0.1
    j2, a, g2 = rng.normal(size=(40, 2)), rng.normal(size=(40, 2)), rng.normal(size=(40, n)) * 0.1
    c1 = np.array([[0.04, 0.01], [0.01, 0.09]])
    r1, r2 = rng.normal(size=30), rng.normal(size=40)
    s1, s2 = _step("step 1", j1, r1, c1), _step("step 2", j2, r2, np.eye(2))

    def residual1(copy):
        return r1 + g1 @ (copy.samples["crank_speed"][1] - speed)

    def residuals2(pairs):
        return [r2 + a @ dx1 + g2 @ (copy.samples["spark_advance_deg"][1] - spark)
                for copy, dx1 in pairs]

    got = propagate(log, s1, residual1, s2, residuals2, draws=2000, seed=1)
    sw, ss = got.noise["crank_speed"], got.noise["spark_advance_deg"]
    assert sw == pytest.approx(0.5, rel=0.15) and ss == pytest.approx(0.3, rel=0.15)
    p1, p2 = np.linalg.pinv(j1), np.linalg.pinv(j2)
    cov1_in = sw ** 2 * p1 @ g1 @ g1.T @ p1.T
    cov2 = p2 @ (a @ (cov1_in + c1) @ a.T + ss ** 2 * g2 @ g2.T) @ p2.T
    np.testing.assert_allclose(got.errors["step 1"], np.sqrt(np.diag(cov1_in)), rtol=0.06)
    np.testing.assert_allclose(got.errors["step 2"], np.sqrt(np.diag(cov2)), rtol=0.06)
    assert got.failed == {"step 1": 0, "step 2": 0}


def test_propagate_calls_too_many_failed_copies_undetermined():
    """More than a quarter of the copies fail to run: the inputs' part is infinite."""
    t = np.linspace(0.0, 10.0, 101)
    log = _log(spark_advance_deg=(t, 10.0 + np.random.default_rng(2).normal(0, 0.3, 101)))
    s2 = _step("step 2", np.eye(3)[:, :2], np.zeros(3), np.eye(2))
    calls = iter(range(10 ** 6))

    def residuals2(pairs):
        return [None if next(calls) % 3 == 0 else np.zeros(3) for _ in pairs]
    got = propagate(log, None, None, s2, residuals2, draws=30)
    assert got.failed["step 2"] == 10 and np.all(np.isinf(got.errors["step 2"]))


def test_log_noise_skips_absent_channels():
    t = np.linspace(0.0, 1.0, 11)
    got = log_noise(_log(throttle_deg=(t, t)), ["throttle_deg", "load_torque"])
    assert list(got) == ["throttle_deg"] and got["throttle_deg"] < 1e-12   # a line: round-off


def test_fixed_spark_log_within_its_stated_uncertainty(tmp_path):
    """thesis_i4 at a fixed 25 deg spark drops to 25-31 rad/s at the low throttle, where
    the logged throttle's noise moves the fit far: on this log (seed 5) the Gauss-Newton
    standard errors alone put friction.a2 9 of them off (-46 %) and a0 6.6 off.  With the
    inputs' noise every parameter lies within 2 of its standard error (measured: |z| 0.3 -
    1.0 here; over 23 logs of seeds 1-12 at 25 deg and on the spark map, all |z| < 1.9)."""
    i4 = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    true = engine_with(i4, TRUE)
    params = EngineParams.from_engine(true)
    inputs = EngineInputs(throttle=ThrottleProfile.square_wave(7.7, 11.2, 4.0, 8.0, ramp=0.5),
                          load_torque=0.0, spark_advance_deg=25.0)
    run = simulate_engine(params, inputs, 8.0, step_deg=1.0)
    write_log_csv(tmp_path / "t.csv", obd_samples(run, params, inputs, noise=True,
                                                  rng=np.random.default_rng(5)))
    res = identify(i4, read_log(tmp_path / "t.csv"), parameters=list(TRUE))
    table = res.parameter_table()
    z_output = {k: (v["identified"] - TRUE[k]) / v["standard_error_output"]
                for k, v in table.items()}
    z = {k: (v["identified"] - TRUE[k]) / v["standard_error"] for k, v in table.items()}
    assert abs(z_output["friction.a2"]) > 5, z_output            # the gap this closes
    assert all(abs(x) < 2 for x in z.values()), z
    for v in table.values():
        assert v["standard_error"] == pytest.approx(
            math.hypot(v["standard_error_output"], v["standard_error_inputs"]), rel=1e-12)
    assert res.adequacy["adequate"], res.adequacy["why"]
    assert set(res.input_noise.noise) == {"throttle_deg", "crank_speed",
                                          "spark_advance_deg", "load_torque"}
    # the throttle's noise as logged: 0.1 deg and the 90/255 deg steps' sqrt(1/12)
    assert res.input_noise.noise["throttle_deg"] == pytest.approx(
        math.hypot(0.1, 90 / 255 / math.sqrt(12)), rel=0.25)
