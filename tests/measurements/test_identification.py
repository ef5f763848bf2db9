"""Two-step identification (Appendix A.2) and the eta_v fit (eq. A.1) on simulated logs.

The logs come from an engine whose parameters were changed (the truth), sampled as an OBD
logger does (10 Hz per channel, staggered stamps) with noise, quantisation and stamp
jitter on (:mod:`fpem.measurements.simulated`).

Tolerance of a recovered parameter: ``4 sigma + 2.5 %``.  ``sigma`` is the standard error
the identification reports: Gauss-Newton from the residual variance (the logger noise) and
the logged inputs' noise (:mod:`fpem.measurements.input_noise`);
2.5 % is the method's floor without noise, measured 0.81 % for ``idle_air_mass_flow`` and
0.09 % for ``friction.a2`` (at most 0.05 % for the others; 1.64 % and 1.19 % before the
first-law wall loss, at a fixed 25 deg spark): step 1's manifold equation alone,
driven by the logged firing-interval speed at 10 Hz, is the mean-value manifold, and step 2
takes its idle-air difference into a2 (:func:`test_noise_free_log_recovers_within_the_floor`).
Before the logged spark was replayed as logged and the run spanned the log from its first
sample, the floor was 3.4 % (a2).
"""

import math

import numpy as np
import pytest

import fpem
from fpem.cli import main
from fpem.engine import EngineInputs, EngineParams, ThrottleProfile, simulate_engine
from fpem.measurements.identification import engine_with, identify, simulate_manifold
from fpem.measurements.logs import read_log, write_log_csv
from fpem.measurements.simulated import obd_samples
from fpem.measurements.volumetric_fit import fit_volumetric_efficiency
from shipped_paths import ENGINES_DIR as ENGINES

TRUE = {"intake.discharge_coefficient": 0.35, "intake.idle_air_mass_flow": 1.4e-4,
        "friction.a0": 6.0e4, "friction.a2": 0.6}
FLOOR = 0.025     # measured noise-free: 0.81 % for idle air, 0.09 % for friction.a2
#: The validation fit within the logger noise: MAP 1 kPa steps + 300 Pa noise ~ 420 Pa rms
#: (twice that), speed 0.3 rad/s noise plus the idle fluctuation the logger's average
#: leaves (measured 1.08 rad/s with the first-law wall loss, 1.05 since issue 9).
#: docs/measurements.md states these (tests/test_docs.py).
PRESSURE_RMSE = 2.0 * 420.0
SPEED_RMSE = 1.3


def _log(engine, throttle, t_end, path, noise, seed):
    params = EngineParams.from_engine(engine)
    # without the accessory load and on the engine's own spark map (the logger records
    # both; the throttle range below spans ~45-120 rad/s of the engine without
    # accessories).  A fixed spark of 15 or 25 deg, as before the first-law wall loss,
    # biases the noisy fit of friction.a2 by 3-9 standard errors (a0 the other way) while
    # the noise-free fit at 15 deg lands within 0.2 % (docs/measurements.md)
    inputs = EngineInputs(throttle=throttle, load_torque=0.0)
    r = simulate_engine(params, inputs, t_end, step_deg=1.0)
    write_log_csv(path, obd_samples(r, params, inputs, noise=noise,
                                    rng=np.random.default_rng(seed)))
    return read_log(path)


@pytest.fixture(scope="module")
def logs(tmp_path_factory, request):
    i4 = fpem.load_engine(request.config.rootpath / "models/engines/thesis_i4.toml")
    true = engine_with(i4, TRUE)
    d = tmp_path_factory.mktemp("logs")
    # throttle between idle (~80 rad/s) and ~140 rad/s, ramps slower than the logger
    tuning = ThrottleProfile.square_wave(7.7, 11.2, 4.0, 8.0, ramp=0.5)
    validation = ThrottleProfile.staircase([8.5, 10.5, 9.5, 7.9], 1.5, ramp=0.5)
    return dict(i4=i4, true=true, dir=d,
                tuning=_log(true, tuning, 8.0, d / "tuning.csv", True, 1),
                validation=_log(true, validation, 6.0, d / "validation.csv", True, 2),
                clean=_log(true, tuning, 8.0, d / "clean.csv", False, 0))


def test_manifold_alone_reproduces_the_whole_engine_pressure(logs):
    """Step 1's model with the true parameters and the (noise-free) logged speed follows the
    whole engine's manifold pressure: the logger's centred speed mean keeps the error at
    the 10 Hz interpolation level, below 0.5 % of the pressure swing."""
    log = logs["clean"]
    t, p = simulate_manifold(EngineParams.from_engine(logs["true"]), log)
    ts, meas = log.samples["manifold_pressure"]
    assert np.sqrt(np.mean((np.interp(ts, t, p) - meas) ** 2)) < 5e-3 * np.ptp(meas)


def test_identification_recovers_the_true_parameters(logs):
    res = identify(logs["i4"], logs["tuning"], validation_log=logs["validation"],
                   parameters=list(TRUE))
    table = res.parameter_table()
    for name, true in TRUE.items():
        got, sigma = table[name]["identified"], table[name]["standard_error"]
        assert abs(got - true) <= 4 * sigma + FLOOR * abs(true), (name, got, true, sigma)
        # and the log moved it away from the (wrong) initial value towards the truth
        assert abs(got - true) < abs(table[name]["initial"] - true), name
    assert [s.name for s in res.steps] == ["step 1", "step 2"]
    assert all(s.cost < s.initial_cost for s in res.steps)
    # identified on one log, validated on another: within the logger noise of both channels
    # (MAP: 1 kPa steps + 300 Pa noise ~ 420 Pa rms; speed 0.3 rad/s noise)
    val = res.fits["validation"]
    assert val["manifold_pressure"]["rmse"] < PRESSURE_RMSE
    # issue 9's calibration (conserved charge, wall heat loss) lets the idle speed fluctuate
    # more, which the logger's averaging leaves in the residual: measured 1.08 rad/s (was
    # below 1.0 before)
    assert val["crank_speed"]["rmse"] < SPEED_RMSE
    init = res.traces["validation"]["initial"]
    init_err = np.sqrt(np.mean((init["crank_speed"][2] - init["crank_speed"][1]) ** 2))
    assert val["crank_speed"]["rmse"] < 0.5 * init_err


def test_noise_free_log_recovers_within_the_floor(logs):
    """Nelder-Mead on the noise-free log: the method's own floor (FLOOR)."""
    res = identify(logs["i4"], logs["clean"], parameters=list(TRUE))
    table = res.parameter_table()
    for name, true in TRUE.items():
        assert table[name]["identified"] == pytest.approx(true, rel=FLOOR), name


def test_least_squares_reaches_the_nelder_mead_cost_on_step_1(logs):
    step1 = ["intake.discharge_coefficient", "intake.idle_air_mass_flow"]
    nm = identify(logs["i4"], logs["tuning"], parameters=step1).steps[0]
    ls = identify(logs["i4"], logs["tuning"], parameters=step1, method="least-squares").steps[0]
    assert ls.cost == pytest.approx(nm.cost, rel=1e-3)
    np.testing.assert_allclose(ls.identified, nm.identified, rtol=0.2 * FLOOR)


def test_volumetric_efficiency_fit(tmp_path, logs):
    """eq. A.1 from the steady points of a staircase: the points' eta_v agree with the true
    cubic within 3 sigma of the logger's pressure noise.  At these zero-load points the
    manifold sits near 14-15 kPa; 1 kPa MAP steps dithered by 300 Pa noise average to
    sigma_P ~ 420 Pa / sqrt(10 samples) ~ 130 Pa per point, sigma_eta ~ 0.85 x 130 / 14400
    ~ 0.008, so 3 sigma = 0.025 (the speed noise adds < 0.001)."""
    levels = [7.8, 8.6, 9.4, 10.2, 11.0, 11.8, 12.6]
    log = _log(logs["i4"], ThrottleProfile.staircase(levels, 4.0, ramp=0.3), 4.0 * len(levels),
               tmp_path / "stairs.csv", True, 3)
    fit = fit_volumetric_efficiency(logs["i4"], log)
    assert fit.speed.size >= 6
    b = np.asarray(logs["i4"].section("intake")["volumetric_efficiency"])
    true_eta = np.polyval(b[::-1], fit.speed)
    assert np.max(np.abs(fit.eta - true_eta)) < 0.025
    assert fit.rms < 0.025
    # the fitted cubic itself follows the truth over the fitted speeds
    w = np.linspace(fit.speed.min(), fit.speed.max(), 50)
    assert np.max(np.abs(np.polyval(fit.coefficients[::-1], w) - np.polyval(b[::-1], w))) < 0.025
    # the command: identified.toml carries the cubic, metrics.json the RMS
    import json
    out = tmp_path / "eta"
    assert main(["identify", "--engine", str(logs["i4"].source), "--log",
                 str(tmp_path / "stairs.csv"), "--volumetric-efficiency", "--out", str(out)]) == 0
    eng = fpem.load_engine(out / "identified.toml")
    np.testing.assert_allclose(eng.section("intake")["volumetric_efficiency"], fit.coefficients)
    m = json.loads((out / "metrics.json").read_text())
    assert m["fit"]["tuning"]["volumetric_efficiency"]["rmse"] == pytest.approx(fit.rms)


def test_fpem_identify_command_outputs(tmp_path, logs, capsys):
    import json
    out = tmp_path / "id"
    argv = ["identify", "--engine", str(logs["i4"].source), "--log", str(logs["dir"] /
            "tuning.csv"), "--validation-log", str(logs["dir"] / "validation.csv"),
            "--parameters", "intake.discharge_coefficient,friction.a0", "--max-evaluations",
            "30", "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["parameters"]) == {"intake.discharge_coefficient", "friction.a0"}
    assert {"initial", "identified"} <= set(metrics["parameters"]["friction.a0"])
    assert set(metrics["fit"]) == {"tuning", "validation", "adequate", "why", "not_tested"}
    # with a validation log and step 1, every adequacy test ran
    assert metrics["fit"]["not_tested"] == []
    assert set(metrics["fit"]["tuning"]["crank_speed"]) == {"rmse", "nrmse"}
    # the adequacy verdict (fpem/measurements/adequacy.py): in the report, and on stderr
    # exactly when the fit is not adequate (the exit status stays 0)
    md = (out / "report.md").read_text()
    assert "Model adequacy:" in md and "assumes a correct model" in md
    assert ("the fit is not adequate" in err) == (not metrics["fit"]["adequate"])
    assert bool(metrics["fit"]["why"]) == (not metrics["fit"]["adequate"])
    assert metrics["method"] == "nelder-mead" and metrics["evaluations"] > 10
    eng = fpem.load_engine(out / "identified.toml")
    assert eng.section("friction")["a0"] == pytest.approx(
        metrics["parameters"]["friction.a0"]["identified"])
    assert eng.section("identification")["method"] == "nelder-mead"
    assert "tuning.csv" in eng.section("identification")["log"]
    html = (out / "report.html").read_text()
    assert html.count("<img") == 3 and "initial" in (out / "report.md").read_text()
    capsys.readouterr()
    for bad in (["--parameters", "intake.nothing"], ["--log", str(tmp_path / "none.csv")],
                ["--step-deg", "7"]):
        a = list(argv)
        a[a.index("--out") + 1] = str(tmp_path / "bad")
        assert main(a + bad) == 2          # the last occurrence of an option counts
        err = capsys.readouterr().err
        assert err.startswith("fpem: error: ") and err.count("\n") == 1, err
        assert not (tmp_path / "bad").exists()


def test_a_noise_free_log_of_the_shipped_engine_gives_it_back(tmp_path):
    """The README's workflow on the shipped engine as it runs by default (its spark map, its
    accessory load): a noise-free log of a square wave between the idle and the 150 rad/s
    throttles at the rate ``fpem simulate`` logs (20 Hz), identified from the same engine
    with the default parameters: every parameter within 1 % (issue 26) and the fit
    adequate.  The log's spark is the controller's last commanded advance and the model
    replays it as logged; the run spans the log from its first sample.  Measured on this
    log (25 Dec, docs/measurements.md): C_D +0.009 %, idle air +0.15 %, a0 -0.010 %, a2
    +0.37 % (step march).  At 10 Hz (``obd_samples``' default) the 50 ms throttle ramps fall
    between the stamps: C_D +0.095 %, idle air -0.89 %, a0 +0.035 %, a2 +1.99 %, which this
    test fails (SCENARIO_LOG_PERIOD is the 20 Hz).  Before the spark and span fixes: a0 +12.6 %, a2 -> 0."""
    from fpem.engine.scenarios.common import _idle_high_square_wave
    from fpem.measurements.simulated import SCENARIO_LOG_PERIOD
    i4 = fpem.load_engine(ENGINES / "thesis_i4.toml")
    params = EngineParams.from_engine(i4)
    _, _, thr = _idle_high_square_wave(params, 10.0, period=5.0)
    inputs = EngineInputs(throttle=thr)
    r = simulate_engine(params, inputs, 10.0)
    write_log_csv(tmp_path / "log.csv", obd_samples(r, params, inputs,
                                                    period=SCENARIO_LOG_PERIOD))
    res = identify(i4, read_log(tmp_path / "log.csv"))
    table = res.parameter_table()
    assert set(table) == {"intake.discharge_coefficient", "intake.idle_air_mass_flow",
                          "friction.a0", "friction.a2"}
    for name, row in table.items():
        # issue 26's bound; the floor measured here is 0.37 % at most (docstring)
        assert row["identified"] == pytest.approx(row["initial"], rel=0.01), (name, row)
    assert res.adequacy["adequate"], res.adequacy["why"]
