"""Engine logs: CSV and MDF 4 reading, unit suffixes, alignment, errors; simulated logs and
the files ``fpem simulate`` adds (log.csv, edges.csv)."""

import json
import math

import numpy as np
import pytest

from fpem.engine import EngineInputs, EngineParams, ThrottleProfile, simulate_engine
from fpem.engine.scenarios import run_scenario
from fpem.errors import UsageError
from fpem.measurements.logs import CHANNELS, read_log, write_log_csv, write_log_mdf
from fpem.measurements.sensor import Wheel, read_edges, synchronise
from fpem.measurements.misfire import detect_misfires
from fpem.measurements.simulated import (RESOLUTION, SCENARIO_LOG_PERIOD, mean_speed_at,
                                         obd_samples, scenario_writer)

HEADER = "t,throttle_deg,manifold_pressure_kpa,crank_speed_rpm,load_torque,spark_advance_deg"


def _shared_csv(path, rows):
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    return path


def _good_rows(n=6):
    return [f"{0.1 * k:.1f},{8 + k},{40 + k},{750 + 10 * k},5,20" for k in range(n)]


def test_shared_time_column_and_unit_suffixes(tmp_path):
    log = read_log(_shared_csv(tmp_path / "a.csv", _good_rows()))
    assert set(log.channels) == set(CHANNELS)
    np.testing.assert_allclose(log.time, 0.1 * np.arange(6))
    np.testing.assert_allclose(log["manifold_pressure"], 1e3 * (40 + np.arange(6)))
    np.testing.assert_allclose(log["crank_speed"], (750 + 10 * np.arange(6)) * math.pi / 30)


def test_per_channel_time_stamps_are_aligned_by_linear_interpolation(tmp_path):
    """Each channel with its own stamps (as OBD loggers write); columns of different length."""
    samples = {"throttle_deg": (np.array([0.0, 1.0, 2.0]), np.array([10.0, 20.0, 10.0])),
               "manifold_pressure": (np.array([0.25, 0.75, 1.25, 1.75]),
                                     np.array([3e4, 4e4, 5e4, 4e4])),
               "crank_speed": (np.array([0.1, 1.9]), np.array([80.0, 100.0])),
               "load_torque": (np.array([0.0, 2.0]), np.array([0.0, 0.0])),
               "spark_advance_deg": (np.array([0.0, 2.0]), np.array([20.0, 22.0]))}
    path = tmp_path / "obd.csv"
    write_log_csv(path, samples)
    log = read_log(path)
    # the time base: every stamp inside the interval all channels cover, [0.25, 1.75]
    assert log.time[0] == pytest.approx(0.25) and log.time[-1] == pytest.approx(1.75)
    assert np.all(np.diff(log.time) > 0)
    k = np.argmin(np.abs(log.time - 1.0))
    assert log["throttle_deg"][k] == pytest.approx(20.0)
    assert log["manifold_pressure"][k] == pytest.approx(4.5e4)
    assert log["crank_speed"][k] == pytest.approx(80 + 20 * 0.9 / 1.8)
    # the raw samples are kept for fitting at each channel's own stamps
    np.testing.assert_allclose(log.samples["manifold_pressure"][0], [0.25, 0.75, 1.25, 1.75])


def test_mdf4_log_written_with_asammdf(tmp_path):
    from asammdf import MDF, Signal
    t = np.linspace(0.0, 3.0, 31)
    path = tmp_path / "log.mf4"
    mdf = MDF(version="4.10")
    mdf.append([Signal(8.0 + 0 * t, t, name="throttle_deg", unit="deg"),
                Signal(40.0 + t, t + 0.01, name="manifold_pressure", unit="kPa"),
                Signal(900.0 + 0 * t, t + 0.02, name="crank_speed", unit="rpm"),
                Signal(0 * t, t, name="load_torque", unit="N m"),
                Signal(25.0 + 0 * t, t, name="spark_advance_deg", unit="deg")])
    mdf.save(str(path), overwrite=True)
    mdf.close()
    log = read_log(path)
    assert log["crank_speed"][0] == pytest.approx(900 * math.pi / 30)
    assert log.at("manifold_pressure", 1.01) == pytest.approx(41e3)
    # our own writer round-trips (SI units)
    out = tmp_path / "ours.mf4"
    write_log_mdf(out, {k: v for k, v in log.samples.items()})
    back = read_log(out)
    np.testing.assert_allclose(back["manifold_pressure"], log["manifold_pressure"])


@pytest.mark.parametrize("mutate,message", [
    (lambda r: r[:3] + [r[2]] + r[4:], r"row 5, channel throttle_deg: time stamps must increase"),
    (lambda r: r[:2] + ["0.2,9,nan,770,5,20"] + r[3:], r"row 4, column manifold_pressure_kpa: "
                                                       r"not a finite number"),
    (lambda r: r[:2] + ["0.2,9,abc,770,5,20"] + r[3:], r"row 4, column manifold_pressure_kpa: "
                                                       r"not a number: 'abc'"),
    (lambda r: r[:2] + ["0.2,9,-41,770,5,20"] + r[3:], r"row 4, channel manifold_pressure: "
                                                       r"-41000 Pa is outside"),
    (lambda r: r[:2] + ["0.2,95,41,770,5,20"] + r[3:], r"row 4, channel throttle_deg: 95 deg"),
    (lambda r: r[:1], r"channel throttle_deg: 1 sample"),
])
def test_bad_logs_name_file_channel_and_row(tmp_path, mutate, message):
    path = _shared_csv(tmp_path / "bad.csv", mutate(_good_rows()))
    with pytest.raises(UsageError, match="bad.csv: " + message):
        read_log(path)


def test_missing_channel_short_log_and_wrong_unit(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("t,throttle_deg,manifold_pressure\n0,8,40000\n1,8,40000\n")
    with pytest.raises(UsageError, match="m.csv: missing channel.*crank_speed"):
        read_log(p)
    with pytest.raises(UsageError, match="covers 0.5 s.*at least 2 s"):
        read_log(_shared_csv(tmp_path / "s.csv", _good_rows()), min_duration=2.0)
    p.write_text("t,throttle_deg,manifold_pressure\n0,8,40\n1,8,40\n")    # kPa read as Pa
    with pytest.raises(UsageError, match="manifold_pressure: 40 Pa .*manifold_pressure_kpa"):
        read_log(p, required=("throttle_deg", "manifold_pressure"))
    (tmp_path / "x.txt").write_text("t\n")
    with pytest.raises(UsageError, match="x.txt: unknown log format"):
        read_log(tmp_path / "x.txt")


def test_simulated_obd_log_sampling_noise_and_speed_mean(i4):
    params = EngineParams.from_engine(i4)
    # without the accessory load (this is about the logger, not the engine)
    inputs = EngineInputs(throttle=ThrottleProfile.steps([1.0], [8.0, 11.0], ramp=0.3),
                          load_torque=0.0)
    r = simulate_engine(params, inputs, 2.5, step_deg=2.0)
    clean = obd_samples(r, params, inputs)
    t, w = clean["crank_speed"]
    assert np.allclose(np.diff(t), 0.1)
    # the logged speed is the mean over one firing interval (pi for the I4), centred
    th = np.interp(t[5], r.time, r.crank_angle)
    ta, tb = np.interp([th - math.pi / 2, th + math.pi / 2], r.crank_angle, r.time)
    assert w[5] == pytest.approx(math.pi / (tb - ta), rel=1e-9)
    assert mean_speed_at(r.time, r.crank_angle, [r.time[0]], math.pi)[0] > 0
    noisy = obd_samples(r, params, inputs, noise=True, rng=np.random.default_rng(1))
    p = noisy["manifold_pressure"][1]
    assert np.allclose(p / RESOLUTION["manifold_pressure"],
                       np.round(p / RESOLUTION["manifold_pressure"]))
    dp = p - np.interp(noisy["manifold_pressure"][0], r.time, r.manifold_pressure)
    assert 200.0 < np.std(dp) < 700.0           # 300 Pa noise and 1 kPa steps (289 Pa rms)


def test_simulate_scenario_writes_log_and_edges(tmp_path, i4):
    out = tmp_path / "sim"
    summary = run_scenario("misfire-single", i4, out, progress=False,
                           after_run=scenario_writer(noise=True))
    assert {"log.csv", "edges.csv", "edges.json"} <= set(summary["files"])
    log = read_log(out / "log.csv")
    assert log.duration > 2.0 and 60.0 < np.mean(log["crank_speed"]) < 90.0
    # each channel once per SCENARIO_LOG_PERIOD (20 Hz): the median spacing of its stamps
    # is the period within the 2 ms of stamp jitter
    for ch in CHANNELS:
        spacing = np.median(np.diff(log.samples[ch][0]))
        assert abs(spacing - SCENARIO_LOG_PERIOD) < 2e-3, (ch, spacing)
    meta = json.loads((out / "edges.json").read_text())
    wheel = Wheel.parse(meta["wheel"], meta["gap_deg"])
    assert wheel.name == "12-1"
    res = detect_misfires(i4, synchronise(read_edges(out / "edges.csv"), wheel))
    assert list(res.cylinder[res.misfire]) == [1]
