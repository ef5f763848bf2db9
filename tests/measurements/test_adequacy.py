"""Identification that notices a wrong model (fpem/measurements/adequacy.py).

Logs simulated as in test_identification.py (OBD-like, noise, quantisation, stamp jitter)
from three engines: the truth, the truth with a manifold 1.5 times larger than the
identifying model's, and the truth under an unlogged 1.5 N m load on the tuning log (the
validation log recorded without it).  The identifying model is the shipped thesis_i4.
"""

import math

import numpy as np
import pytest

import fpem
from fpem.engine import EngineInputs, EngineParams, ThrottleProfile, simulate_engine
from fpem.measurements.adequacy import (CORRELATION_Z, DRIFT_Z, VALIDATION_RATIO,
                                       VOLUME_ERROR, _manifold_correlation, _manifold_reason,
                                       effective_correlation_z, lag1_z, runs_z)
from fpem.measurements.identification import engine_with, identify
from fpem.measurements.logs import read_log, write_log_csv
from fpem.measurements.simulated import obd_samples
from shipped_paths import ENGINES_DIR

TRUE = {"intake.discharge_coefficient": 0.35, "intake.idle_air_mass_flow": 1.4e-4,
        "friction.a0": 6.0e4, "friction.a2": 0.6}
FLOOR = 0.04      # the method's floor without noise (test_identification.py)


def test_runs_and_lag1_statistics():
    """White noise: both z-scores N(0, 1) (|z| < 4: a 6e-5 chance each to fail); a slow
    sine stays on one side for long stretches: few runs, strong lag-1 correlation."""
    rng = np.random.default_rng(5)
    white = rng.normal(size=400)
    assert abs(runs_z(white)) < 4 and abs(lag1_z(white)) < 4
    slow = np.sin(np.linspace(0.0, 6 * math.pi, 400))
    assert runs_z(slow) < -15 and lag1_z(slow) > 15


def test_effective_correlation_counts_slow_series():
    """Two unrelated slow AR(1) series (coefficient 0.9): their plain correlation z is
    overdispersed (its spread over 200 draws about 3), the effective-sample z about N(0, 1)
    (spread below 1.5: the sampling error of a spread from 200 draws is ~5 %, the Bartlett
    formula's own approximation a few per cent more; 20 lags, where 0.9^2k is 0.015)."""
    rng = np.random.default_rng(7)

    def ar1(n):
        x = np.empty(n)
        x[0] = rng.normal()
        for k in range(1, n):
            x[k] = 0.9 * x[k - 1] + rng.normal()
        return x

    plain, eff = [], []
    for _ in range(200):
        a, b = ar1(240), ar1(240)
        plain.append(np.corrcoef(a, b)[0, 1] * math.sqrt(240))
        eff.append(effective_correlation_z(a, b, 20)[0])
    assert np.std(plain) > 2.0
    assert np.std(eff) < 1.5
    # and a residual that is the regressor plus noise is seen
    x = ar1(240)
    assert effective_correlation_z(x + rng.normal(size=240), x, 20)[0] > 5


def _smooth(rng, n, width):
    """White noise through a Gaussian of ``width`` stamps (sd): a smooth series (lag-1
    autocorrelation near 1 when ``width`` is many stamps) whose memory is ~``width``, not
    an AR(1) one."""
    k = np.arange(-4 * width, 4 * width + 1)
    w = np.exp(-0.5 * (k / width) ** 2)
    return np.convolve(rng.normal(size=n + k.size - 1), w, mode="valid")


def _smooth_trace(rng, hz, residual, every=1):
    """A 20 s manifold trace at ``hz`` whose simulated pressure's gradient is a smooth
    series of 0.1 s memory, and its residual: another one (``residual == "unrelated"``) or
    that gradient plus another one (``"follows"``); ``every``: keep every so many stamps
    (the same log at a lower rate)."""
    t = np.arange(0.0, 20.0, 1.0 / hz)
    x = _smooth(rng, t.size, 0.1 * hz)
    s = 3.0e4 + np.cumsum(x) / hz
    other = _smooth(rng, t.size, 0.1 * hz)
    r = other if residual == "unrelated" else np.gradient(s, t) + other
    return t[::every], (s - r)[::every], s[::every]


def test_smooth_series_count_by_time_not_stamps():
    """The manifold residual and dP/dt are smooth, not AR(1): the lag-1 form of the
    effective samples, n (1 - r_1 q_1) / (1 + r_1 q_1), shrinks with the stamp spacing
    (1 - r_1 ~ spacing^2), so it undercounts more the faster the log (measured: the z of
    two unrelated smooth series spread 0.77, 0.55, 0.39, 0.27 at 10, 20, 50, 100 Hz).
    Bartlett's sum over the 1 s window counts the same ~90 samples at every rate: spread
    1.00-1.11 over 300 draws (here 150 at 20 and 100 Hz; the sampling error of a spread
    ~6 %).  And one log of a residual that follows dP/dt, kept at 100 Hz and at every
    tenth stamp (10 Hz): the same z at both rates (the lag-1 form: 1.7 against 5.0)."""
    rng = np.random.default_rng(17)
    for hz in (20, 100):
        z = [_manifold_correlation(_smooth_trace(rng, hz, "unrelated"))["z"]
             for _ in range(150)]
        assert 0.8 < np.std(z) < 1.3, hz
    for _ in range(3):
        state = rng.bit_generator.state
        fast = _manifold_correlation(_smooth_trace(rng, 100, "follows"))
        rng.bit_generator.state = state
        slow = _manifold_correlation(_smooth_trace(rng, 100, "follows", every=10))
        assert fast["z"] > 4 and fast["z"] == pytest.approx(slow["z"], rel=0.25)


def _lagged_trace(delta, tau, noise, seed=3):
    """A first-order manifold (time constant ``tau``) under a square wave of its target,
    20 Hz stamps over 20 s, and the "measured" trace of a manifold ``1 + delta`` times
    larger: the same response ``delta tau`` later, plus white noise of ``noise`` Pa."""
    t = np.arange(0.0, 20.0, 0.05)
    fine = np.arange(-5.0, 20.0, 1e-4)
    target = np.where(np.floor(fine / 2.5) % 2 == 0, 3.0e4, 6.0e4)
    p = np.empty(fine.size)
    p[0] = 3.0e4
    for k in range(1, fine.size):          # implicit Euler, 0.1 ms: the exact response to 1e-3
        p[k] = (p[k - 1] + 1e-4 / tau * target[k]) / (1.0 + 1e-4 / tau)
    sim = np.interp(t, fine, p)
    meas = np.interp(t - delta * tau, fine, p)
    meas = meas + np.random.default_rng(seed).normal(0.0, noise, t.size) if noise else meas
    rate = (np.interp(t, fine, target) - sim) / tau          # the model's own dP/dt
    return (t, meas, sim), (rate, tau)


@pytest.mark.parametrize("delta", [0.2, -0.2, 0.05, 0.01, -0.01])
def test_the_lag_gives_the_volume_error(delta):
    """The residual's slope on the model's dP/dt over the time constant recovers the
    volume error of a lagged trace.  The lag is delta tau dP/dt to first order; the next
    term, (delta tau)^2 P''/2, is relative delta/2 at most next to a step (measured: 0.5 %
    off at 0.01, 2.5 % at 0.05, 11 % at 0.2), hence 2 % + |delta|/2."""
    corr = _manifold_correlation(*_lagged_trace(delta, 0.1, 0.0))
    assert corr["volume_error"] == pytest.approx(delta, rel=0.02 + 0.5 * abs(delta))
    assert corr["lag_s"] == pytest.approx(delta * 0.1, rel=0.02 + 0.5 * abs(delta))


def test_a_significant_floor_too_small_to_matter_is_adequate():
    """Noise-free, the residual of a 1 % volume error is perfectly correlated with dP/dt
    (z far beyond 3) but implies 1 % < VOLUME_ERROR: no reason; 20 % gives one; 20 %
    under noise that hides it (z below 3) gives none, as before the size gate."""
    small = _manifold_correlation(*_lagged_trace(0.01, 0.1, 0.0))
    big = _manifold_correlation(*_lagged_trace(0.2, 0.1, 0.0))
    hidden = _manifold_correlation(*_lagged_trace(0.2, 0.1, 3.0e4))
    assert abs(small["z"]) > CORRELATION_Z and abs(small["volume_error"]) < VOLUME_ERROR
    assert _manifold_reason(small) is None
    assert abs(big["z"]) > CORRELATION_Z
    assert "+22 % off" in _manifold_reason(big)      # 0.2 and its second-order term (above)
    assert abs(hidden["z"]) < CORRELATION_Z and _manifold_reason(hidden) is None
    # without a time constant the z-score alone decides (the 1 % floor fails then)
    assert _manifold_reason(_manifold_correlation(_lagged_trace(0.01, 0.1, 0.0)[0])) \
        is not None


def _log(engine, throttle, t_end, path, seed, hidden_load=0.0):
    params = EngineParams.from_engine(engine)
    # on the engine's own spark map, as tests/measurements/test_identification.py (a fixed
    # 25 deg, past this model's MBT, biases the noisy friction fit and stalls the engine
    # with the hidden load at the low throttle)
    inputs = EngineInputs(throttle=throttle, load_torque=hidden_load)
    r = simulate_engine(params, inputs, t_end, step_deg=1.0)
    samples = obd_samples(r, params, inputs, noise=True, rng=np.random.default_rng(seed))
    if hidden_load:            # the logger does not see the load
        t, v = samples["load_torque"]
        samples["load_torque"] = (t, 0.0 * v)
    write_log_csv(path, samples)
    return read_log(path)


@pytest.fixture(scope="module")
def engines():
    i4 = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    true = engine_with(i4, TRUE)
    big = engine_with(true, {"intake.manifold_volume":
                             1.5 * true.section("intake")["manifold_volume"]})
    return i4, true, big


TUNING = ThrottleProfile.square_wave(7.7, 11.2, 4.0, 8.0, ramp=0.5)
#: six throttle steps: two (TUNING) are too few to see a 50 % manifold error (adequacy.py)
LONG_TUNING = ThrottleProfile.square_wave(7.7, 11.2, 4.0, 24.0, ramp=0.5)
VALIDATION = ThrottleProfile.staircase([8.5, 10.5, 9.5, 7.9], 1.5, ramp=0.5)


@pytest.mark.slow
def test_same_engine_is_adequate(engines, tmp_path):
    """A log of the engine the model describes: adequate, and every parameter within its
    stated uncertainty (4 sigma + the method's floor, as test_identification.py)."""
    i4, true, _ = engines
    res = identify(i4, _log(true, TUNING, 8.0, tmp_path / "t.csv", 1),
                   validation_log=_log(true, VALIDATION, 6.0, tmp_path / "v.csv", 2),
                   parameters=list(TRUE))
    assert res.adequacy["adequate"], res.adequacy["why"]
    for name, v in res.parameter_table().items():
        assert abs(v["identified"] - TRUE[name]) <= 4 * v["standard_error"] \
            + FLOOR * TRUE[name], name
    drift = res.adequacy["diagnostics"]["step1_drift"]
    # measured z 0.05 and -0.13 on this log
    assert all(abs(d["z"]) < DRIFT_Z for d in drift.values())


@pytest.mark.slow
def test_wrong_manifold_is_not_adequate(engines, tmp_path):
    """The engine's manifold 1.5 x the model's, a 24 s log: the fit bends the idle air and
    a2, and the manifold residual follows the model's own dP/dt (measured z 3.2-4.2 over
    six noise seeds, 6 of 6 beyond 3, volume error +13.9..+17.0 %; this seed 4.04, 3.46 with
    the AR(1) form of the effective samples; a correct model -1.1..1.0,
    docs/measurements.md)."""
    i4, _, big = engines
    res = identify(i4, _log(big, LONG_TUNING, 24.0, tmp_path / "t.csv", 30),
                   validation_log=_log(big, VALIDATION, 6.0, tmp_path / "v.csv", 2),
                   parameters=list(TRUE))
    assert not res.adequacy["adequate"]
    corr = res.adequacy["diagnostics"]["manifold_residual_vs_rate"]
    assert corr["z"] > CORRELATION_Z
    assert corr["volume_error"] > VOLUME_ERROR
    assert any("dP/dt" in w for w in res.adequacy["why"])


@pytest.mark.slow
@pytest.mark.parametrize("factor", [1.0, 1.5])
def test_a_fast_noise_free_log_of_a_wrong_manifold_is_seen(tmp_path, factor):
    """The README's square-wave log of the shipped engine (20 s), noise-free at 50 Hz, step
    1 identified: the residual of a manifold 1.5 times the model's is smooth (lag-1
    autocorrelation 0.99), and the lag-1 form of the effective samples counted its 1000
    stamps as 20 (z 2.85, adequate; docs/measurements.md).  Bartlett's sum over 1 s: 107
    effective samples, z 6.7, volume error +16.3 %, not adequate; the same engine's log
    stays adequate (z -2.0 on 549, volume error -0.06 %)."""
    from fpem.engine.scenarios.common import _idle_high_square_wave
    i4 = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    truth = engine_with(i4, {"intake.manifold_volume":
                             factor * i4.section("intake")["manifold_volume"]})
    params = EngineParams.from_engine(truth)
    _, _, thr = _idle_high_square_wave(EngineParams.from_engine(i4), 20.0)
    inputs = EngineInputs(throttle=thr)
    r = simulate_engine(params, inputs, 20.0)
    write_log_csv(tmp_path / "log.csv", obd_samples(r, params, inputs, period=0.02,
                                                    noise=False))
    res = identify(i4, read_log(tmp_path / "log.csv"),
                   parameters=["intake.discharge_coefficient", "intake.idle_air_mass_flow"])
    corr = res.adequacy["diagnostics"]["manifold_residual_vs_rate"]
    if factor == 1.0:
        assert res.adequacy["adequate"], res.adequacy["why"]
        assert abs(corr["volume_error"]) < 0.2 * VOLUME_ERROR
    else:
        assert not res.adequacy["adequate"]
        assert corr["z"] > 1.5 * CORRELATION_Z and corr["effective_samples"] > 50
        assert corr["volume_error"] > 2 * VOLUME_ERROR
        assert any("dP/dt" in w for w in res.adequacy["why"])


@pytest.mark.slow
def test_unlogged_load_is_not_adequate(engines, tmp_path):
    """An unlogged 1.5 N m load on the tuning log is a0 + 4 pi tau / V_d to the model: a0
    fits 24 % off at a 0.6 % standard error; the validation log without the load is
    missed by 5.5 (speed) and 3.3 (pressure) times the tuning rmse (measured)."""
    i4, true, _ = engines
    res = identify(i4, _log(true, TUNING, 8.0, tmp_path / "t.csv", 1, hidden_load=1.5),
                   validation_log=_log(true, VALIDATION, 6.0, tmp_path / "v.csv", 2),
                   parameters=list(TRUE))
    assert not res.adequacy["adequate"]
    ratios = res.adequacy["diagnostics"]["validation_over_tuning_rmse"]
    assert max(ratios.values()) > VALIDATION_RATIO


def test_what_could_not_be_tested_is_said(tmp_path):
    """Without a validation log the test that sees an unlogged load cannot run, and without
    step 1 the manifold tests cannot: the verdict says so (metrics.json "not_tested", the
    report's "Not tested:"), so "adequate" is never read as "every test passed"."""
    from fpem.measurements.adequacy import assess

    class _Ident:
        fits = {"tuning": {"crank_speed": {"rmse": 1.0}}}
        traces = {}

    a = assess(_Ident(), log=None)
    assert a["adequate"] and len(a["not_tested"]) == 2
    assert any("no validation log" in n for n in a["not_tested"])
    assert any("step 1 did not run" in n for n in a["not_tested"])


def test_long_run_inflation_of_correlated_residuals():
    """White noise: no inflation (within the sampling error of 20 Bartlett-weighted
    autocorrelations of 4000 samples, ~0.05); an AR(1) residual of coefficient 0.5: the
    long-run variance ratio (1 + 0.5) / (1 - 0.5) = 3, sqrt 1.73, less the Bartlett
    weights' bias over 20 lags (sum_k 2 (k / 21) 0.5^k = 0.19: sqrt(2.81) = 1.68)."""
    from fpem.measurements.adequacy import long_run_inflation
    rng = np.random.default_rng(11)
    t = np.arange(4000) * 0.05                       # 20 Hz: the 1 s window is 20 lags
    assert long_run_inflation(rng.normal(size=t.size), t) == pytest.approx(1.0, abs=0.08)
    x = np.empty(t.size)
    x[0] = 0.0
    e = rng.normal(size=t.size)
    for k in range(1, t.size):
        x[k] = 0.5 * x[k - 1] + e[k]
    assert long_run_inflation(x, t) == pytest.approx(1.68, abs=0.1)
