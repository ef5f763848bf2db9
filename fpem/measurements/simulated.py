"""Simulated measurements: an OBD-like log and crank-wheel edges from an engine run.

:func:`obd_samples` samples a run as an OBD-II logger does (Appendix A.1.1): the five
variables are polled in turn, each with its own time stamp, ``period`` seconds per round,
and the crank speed is the engine controller's mean over one firing interval (the
tooth-time average an ECU reports), not the instantaneous speed
(:func:`mean_speed_at`); the load torque likewise its mean over that interval
(:func:`window_mean_at`), and the spark advance the controller's last commanded value (the
spark of the latest cycle whose IVC has passed).  With ``noise`` on, each
value gets Gaussian noise and is quantised to the resolution of its OBD-II PID (SAE J1979
mode 01: throttle PID 0x11 in 100/255 % steps of 90 deg, MAP PID 0x0B in 1 kPa, engine speed
PID 0x0C in 0.25 rpm, timing advance PID 0x0E in 0.5 deg; load torque in 1 N m), and the
time stamps get a few milliseconds of jitter.

:func:`scenario_writer` is the hook ``fpem simulate`` passes to
:func:`fpem.engine.scenarios.run_scenario`: after a scenario ran it writes ``log.csv`` of its
first run (and ``log_<k>.csv`` of further runs), and for misfire scenarios ``edges.csv``
(thesis wheel 12-1) with ``edges.json`` recording the wheel.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fpem.mechanism.phasing import firing_angles
from fpem.outputs import json_text
from fpem.measurements.logs import CHANNELS, write_log_csv
from fpem.measurements.sensor import (THESIS_GAP_DEG, THESIS_WHEEL, Wheel, tooth_edges,
                                      write_edges)

__all__ = ["obd_samples", "mean_speed_at", "window_mean_at", "NOISE", "RESOLUTION",
           "scenario_writer", "SCENARIO_LOG_PERIOD", "EDGE_JITTER"]

#: Standard deviation of the logger noise per channel (SI units), with ``noise`` on.
NOISE = {"throttle_deg": 0.1, "manifold_pressure": 300.0, "crank_speed": 0.3,
         "load_torque": 0.3, "spark_advance_deg": 0.3}
#: Quantisation step per channel (SI), the OBD-II PID resolutions (module docstring).
RESOLUTION = {"throttle_deg": 90.0 / 255.0, "manifold_pressure": 1000.0,
              "crank_speed": 0.25 * math.pi / 30.0, "load_torque": 1.0,
              "spark_advance_deg": 0.5}
#: Time-stamp jitter of the logger with ``noise`` on, s.
STAMP_JITTER = 2e-3
#: s per polling round of the logs ``fpem simulate`` writes: 20 Hz, a fast CAN logger
#: (OBD-II mode 01 takes up to six PIDs in one request).  :func:`obd_samples` alone keeps
#: the 10 Hz of a slow OBD-II logger.  At 10 Hz the scenarios' 50 ms throttle ramps fall
#: between two stamps, and `fpem identify` on a noise-free square-wave log of thesis_i4
#: misses ``friction.a2`` by 1.6 % and the idle air by 0.9 %; at 20 Hz every parameter
#: comes back within 0.4 % (docs/measurements.md, "Identification").
SCENARIO_LOG_PERIOD = 0.05
#: Edge-time jitter of simulated wheel edges, s (a 1 MHz capture timer plus sensor noise).
EDGE_JITTER = 2e-6


def mean_speed_at(time, theta, t_samples, window: float) -> np.ndarray:
    """Mean crank speed over the ``window`` (rad) of crank angle centred on each sample
    time, rad/s (the window is cut at the ends of the run).

    This is the logger's ``crank_speed``: an engine controller's tooth-time average over one
    firing interval, time-stamped at the middle of its window (a trailing average would lag
    the speed by half an interval, ~20 ms at idle, and bias the manifold fit of step 1 by
    some 2 % of the pressure swing)."""
    time, theta = np.asarray(time, float), np.asarray(theta, float)
    th_s = np.interp(t_samples, time, theta)
    th_a = np.maximum(th_s - 0.5 * window, theta[0])
    th_b = np.minimum(th_s + 0.5 * window, theta[-1])
    dt = np.interp(th_b, theta, time) - np.interp(th_a, theta, time)
    inst = np.interp(t_samples, time, np.gradient(theta, time))
    ok = dt > 1e-9
    return np.where(ok, (th_b - th_a) / np.where(ok, dt, 1.0), inst)


def window_mean_at(time, theta, values, t_samples, window: float) -> np.ndarray:
    """Time mean of ``values`` (given at the run's nodes) over the same centred crank-angle
    ``window`` as :func:`mean_speed_at`: the logger's ``load_torque``, the controller's
    torque estimate over one firing interval (a sample of the instantaneous load would
    alias the firing ripple of a speed-dependent load into the log)."""
    time, theta = np.asarray(time, float), np.asarray(theta, float)
    values = np.asarray(values, float)
    area = np.concatenate([[0.0], np.cumsum(0.5 * (values[1:] + values[:-1]) * np.diff(time))])
    th_s = np.interp(t_samples, time, theta)
    t_a = np.interp(np.maximum(th_s - 0.5 * window, theta[0]), theta, time)
    t_b = np.interp(np.minimum(th_s + 0.5 * window, theta[-1]), theta, time)
    ok = t_b - t_a > 1e-9
    mean = (np.interp(t_b, time, area) - np.interp(t_a, time, area)) / np.where(ok, t_b - t_a,
                                                                                 1.0)
    return np.where(ok, mean, np.interp(t_samples, time, values))


def obd_samples(result, params, inputs, *, period: float = 0.1, noise: bool = False,
                rng: np.random.Generator | None = None) -> dict:
    """Per-channel ``(times, values)`` of an OBD-like log of an engine run.

    Parameters
    ----------
    result : fpem.engine.EngineResult
    params : fpem.engine.EngineParams
    inputs : fpem.engine.EngineInputs
        Of that run (spark advance and load torque).
    period : float
        s per polling round (each channel once per round, staggered by period / 5).
    noise : bool
        Noise, quantisation and time-stamp jitter (module docstring).
    rng : numpy.random.Generator, optional
        Default seed 0.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    t_end = float(result.time[-1])
    n_cyl = params.engine.n_cylinders
    schedule = params.spark_schedule(inputs)     # the run's spark (a map varies with it)
    out = {}
    for k, name in enumerate(CHANNELS):
        t = np.arange(k * period / len(CHANNELS), t_end, period)
        if noise:
            t = np.sort(np.clip(t + rng.uniform(0.0, STAMP_JITTER, t.size), 0.0, t_end))
            t = t[np.concatenate([[True], np.diff(t) > 0])]
        if name == "throttle_deg":
            v = np.asarray(inputs.throttle_deg(t), float)
        elif name == "manifold_pressure":
            v = np.interp(t, result.time, result.manifold_pressure)
        elif name == "crank_speed":
            v = mean_speed_at(result.time, result.crank_angle, t, 4.0 * math.pi / n_cyl)
        elif name == "load_torque":
            tau = np.broadcast_to(np.asarray(params.load_torque(inputs, result.time,
                                                                result.speed), float),
                                  result.time.shape)
            v = window_mean_at(result.time, result.crank_angle, tau, t, 4.0 * math.pi / n_cyl)
        else:
            v = _commanded_spark(result, schedule, t)
        if noise:
            v = v + rng.normal(0.0, NOISE[name], t.size)
            v = np.round(v / RESOLUTION[name]) * RESOLUTION[name] + 0.0   # no -0
        if name == "throttle_deg":
            v = np.clip(v, params.intake.throttle_min_deg, params.intake.throttle_max_deg)
        out[name] = (t, v)
    return out


def _commanded_spark(result, schedule, t) -> np.ndarray:
    """The advance the engine controller last commanded at the times ``t``, deg: the spark
    of the latest cylinder cycle whose IVC has passed (the model latches each cycle's spark
    at its IVC, from the speed and pressure there, :mod:`fpem.engine.march.cycle_forcing`), as
    the timing-advance PID reports the controller's current value.  Before the run's first
    IVC, the first cycle's; a run without a cycle table, the schedule at each sample's
    speed and pressure."""
    cyc = getattr(result, "cycles", None) or {}
    times = np.asarray(cyc.get("ivc_time", []), float)
    if times.size == 0:
        w = np.interp(t, result.time, result.speed)
        pm = np.interp(t, result.time, result.manifold_pressure)
        return np.asarray(schedule.advance_deg(t, w, pm), float).mean(axis=-1)
    order = np.argsort(times, kind="stable")
    times, spark = times[order], np.asarray(cyc["spark_advance_deg"], float)[order]
    k = np.searchsorted(times, t, side="right") - 1
    return spark[np.maximum(k, 0)]


def _edges_for(result, folder: Path, name: str) -> None:
    wheel = Wheel.parse(THESIS_WHEEL, THESIS_GAP_DEG)
    edges = tooth_edges(wheel, result.time, result.crank_angle, jitter=EDGE_JITTER,
                        first_cylinder_angle=float(firing_angles(result.engine)[0]),
                        source=name)
    write_edges(folder / "edges.csv", edges)
    (folder / "edges.json").write_text(json_text(
        {"wheel": wheel.name, "gap_deg": wheel.gap_deg, "jitter_s": EDGE_JITTER,
         "engine": result.engine.name, "run": name,
         "command": f"fpem misfire --engine {result.engine.source} --edges edges.csv "
                    f"--wheel {wheel.name} --gap-deg {wheel.gap_deg:g}"}, indent=1),
        encoding="utf-8")


def scenario_writer(noise: bool = False, seed: int = 0, period: float = SCENARIO_LOG_PERIOD):
    """The ``after_run`` hook of :func:`fpem.engine.scenarios.run_scenario`.

    Returns ``write(folder, runs)``; ``runs`` is the list of ``(label, params, inputs,
    result)`` the scenario simulated; ``period``: s per polling round of the logs
    (:data:`SCENARIO_LOG_PERIOD`).
    """
    def write(folder: Path, runs: list) -> None:
        rng = np.random.default_rng(seed)
        for k, (label, params, inputs, result) in enumerate(runs):
            name = "log.csv" if k == 0 else f"log_{k + 1}.csv"
            write_log_csv(folder / name, obd_samples(result, params, inputs, period=period,
                                                     noise=noise, rng=rng))
        misfire = [r for r in runs if not r[2].misfire.is_healthy]
        if misfire:
            _edges_for(misfire[0][3], folder, misfire[0][0])
    return write
