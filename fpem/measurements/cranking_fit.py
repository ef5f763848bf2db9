"""A cranking engine fitted to a real crank capture (``fpem cranking fit``).

The capture is decoded by the robust decoder (:mod:`fpem.measurements.wheel.robust`); its
first run of teeth (until the engine stops) is cut after the last steady cycle (the starter
is released there, which the model does not know).  The model
(:mod:`fpem.engine.cranking.simulation`) starts from rest half a tooth interval before the
first tooth and is sampled at the capture's own tooth angles, so both are measured alike
(:mod:`fpem.engine.cranking.metrics`).

What the speed of a cranking engine can tell, and what is fitted:

* ``crankshaft.inertia``: the spin-up rate and the ripple's depth both scale with 1/J;
* the net torque line ``tau_starter - tau_friction = (S - T_0) - (S / w_free + b) omega``
  (S the starter's stall torque on the crank): its intercept and slope set the spin-up and
  the steady speed.  Only these two combinations are identifiable, so ``starter.stall_torque``
  and ``cranking.friction_torque`` are fitted and ``starter.free_speed_rpm`` and
  ``cranking.friction_viscous`` are kept at the file's values (their correlations in fit.json
  show what trades against what);
* the effective compression: ``cranking.blowby_area`` (the ring leak; the wall heat, its
  twin in effect, keeps ``woschni_multiplier``);
* ``cranking.wheel_tdc_deg``: the wheel angle of cylinder 1's firing TDC, from the phase of
  the compression dips against the wheel (cross-correlation of the steady speed traces over
  one firing interval, with the file's values), then fitted with the rest.  With n cylinders firing evenly it is known only
  modulo 720/n deg (which dip is cylinder 1's needs a cam signal and the cam's timing): the
  value in [0, 720/n) is taken.

The residuals: of each tooth interval ``ln(w_model / w_measured)`` at the same angles, and
of the time the crank takes for each 120 deg from the first tooth on,
``ln(dt_model / dt_measured)`` (weighted by the square root of the teeth per 120 deg, so
that together they count as much as the teeth: they hold the mean speed, which the
per-tooth speeds weigh only through their harmonic mean).  Not the cumulative time from
the first tooth: with it a model that spins up late is pulled to run fast after, to catch
up.
The first tooth after each gap of the wheel is left out of every speed, measured and
model (its interval is merged with the next): a magnetic sensor's edge moves where the
tooth spacing changes, and on the 6G75 the interval after each gap reads 30 % slow, the one
before it fast.  Uncertainties: ``sigma = sqrt(diag(s^2 (J^T J)^-1))`` from the Jacobian of
the residuals at the optimum, ``s^2`` = sum of squares / (m - p); the residuals of
neighbouring teeth are correlated (model error is smooth), so these are lower bounds.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from fpem.definition import Engine
from fpem.engine.cranking.metrics import cranking_metrics, interval_speeds
from fpem.engine.cranking.simulation import CrankingModel, simulate_cranking
from fpem.measurements.wheel.command import decode_capture
from fpem.measurements.wheel.pattern import Wheel

__all__ = ["CaptureTeeth", "capture_teeth", "FIT_NAMES", "CrankingFit", "fit_cranking",
           "model_teeth", "tdc_from_dips", "compare_capture"]

#: What is fitted, in this order (module docstring).
FIT_NAMES = ("crankshaft.inertia", "starter.pinion_inertia", "starter.stall_torque",
             "cranking.friction_torque", "cranking.blowby_area")
#: The 120 deg durations of the first SPIN_UP_DEG after the first tooth weigh SPIN_UP_WEIGHT
#: times more: the spin-up is one figure of the fit but only 6 of the 6G75's 37 durations.
#: On the 6G75 the spin-up time came out +46 % with weight 1, +29 % with 3 and +15 % with
#: 6, while the mean speed (+1.2, +1.8, +1.0 %) and the ripple (-2.7, -0.5, +0.6 %) stayed
#: within their targets: 6 is kept.
SPIN_UP_DEG = 720.0
SPIN_UP_WEIGHT = 6.0
#: Lower bound of the blow-by area in the fit (ln space), m^2.
BLOWBY_FLOOR = 1.0e-8


@dataclass(frozen=True)
class CaptureTeeth:
    """The teeth of a capture's first run that the fit sees.

    Attributes
    ----------
    time : ndarray
        s, of each kept tooth.
    angle_deg : ndarray
        Unwrapped wheel angle of each, deg (the first tooth's wheel angle first).
    all_time, all_angle_deg : ndarray
        Every decoded tooth of the run before the post-gap teeth are dropped.
    rest_angle_deg : float
        Wheel angle where the engine rests before the first tooth (half the interval
        before it).
    end_time : float
        Last tooth of the steady cranking kept.
    source : str
    wheel_check : dict or None
        :func:`fpem.measurements.wheel.check.check_wheel` of the capture and wheel.
    """

    time: np.ndarray
    angle_deg: np.ndarray
    all_time: np.ndarray
    all_angle_deg: np.ndarray
    rest_angle_deg: float
    end_time: float
    source: str
    wheel_check: dict | None = None


def _post_gap_teeth(wheel: Wheel) -> np.ndarray:
    """0-based wheel teeth whose interval before them is longer than the wheel's pitch."""
    gaps = wheel.intervals_deg()
    return np.nonzero(gaps > 1.01 * gaps.min())[0]


def capture_teeth(path, wheel_spec: str, n_cylinders: int, channel=None) -> CaptureTeeth:
    """Decode ``path`` and keep its first run, cut after the last steady cycle."""
    _, dec = decode_capture(path, wheel_spec, channel=channel)
    ok = dec.accepted
    t = dec.capture.time[ok]
    a = dec.angle_deg[ok]
    tooth = dec.tooth[ok]
    stop = np.nonzero(np.diff(t) > 1.0)[0]
    if stop.size:
        t, a, tooth = t[:stop[0] + 1], a[:stop[0] + 1], tooth[:stop[0] + 1]
    if t.size < 3 * dec.wheel.n_teeth:
        raise ValueError(f"{path}: fewer than three revolutions decoded before the first stop")
    m = cranking_metrics(t, a, n_cylinders)
    if not m["cycles"]:
        raise ValueError(f"{path}: no complete 720 deg cycle of cranking")
    # the last cycle whose mean is steady
    start, k_end = a[0], None
    for c in range(int((a[-1] - start) // 720.0)):
        lo, hi = start + 720.0 * c, start + 720.0 * (c + 1)
        t_lo, t_hi = np.interp([lo, hi], a, t)
        if 120.0 / (t_hi - t_lo) >= 0.95 * m["mean_rpm"]:
            k_end = int(np.searchsorted(a, hi, side="right"))
    t, a, tooth = t[:k_end], a[:k_end], tooth[:k_end]
    keep = ~np.isin(tooth, _post_gap_teeth(dec.wheel))
    keep[0] = True
    before = dec.wheel.intervals_deg()[tooth[0]]
    return CaptureTeeth(time=t[keep], angle_deg=a[keep], all_time=t, all_angle_deg=a,
                        rest_angle_deg=float(a[0] - 0.5 * before), end_time=float(t[-1]),
                        source=str(path), wheel_check=dec.wheel_check)


def model_teeth(model: CrankingModel, teeth: CaptureTeeth, tdc_deg: float,
                margin: float = 2.0):
    """Model times at the capture's kept tooth angles, shifted so the first tooth is at the
    capture's time; and the run."""
    span = teeth.time[-1] - teeth.time[0]
    run = simulate_cranking(model, margin * span + 1.0,
                            theta0=math.radians(teeth.rest_angle_deg - tdc_deg))
    tm = run.time_at(np.radians(teeth.angle_deg - tdc_deg))
    return tm - tm[0] + teeth.time[0], run


def _profile(time, angle_deg, period_deg, bins):
    """Mean log speed over the steady part, binned by angle mod ``period_deg``."""
    s = interval_speeds(time, angle_deg)
    half = s["time"] >= s["time"][0] + 0.5 * (s["time"][-1] - s["time"][0])
    phase = s["angle_deg"][half] % period_deg
    lw = np.log(s["speed"][half])
    k = np.minimum((phase / period_deg * bins).astype(int), bins - 1)
    out = np.full(bins, np.nan)
    for b in range(bins):
        if np.any(k == b):
            out[b] = lw[k == b].mean() - lw.mean()
    return out


def tdc_from_dips(model: CrankingModel, teeth: CaptureTeeth) -> float:
    """Wheel angle of cylinder 1's firing TDC, deg in [0, 720/n): the shift that lines the
    model's steady speed profile (theta) up with the capture's (wheel angle), over one
    firing interval, at 0.5 deg (module docstring)."""
    period = 720.0 / model.engine.n_cylinders
    bins = int(round(period * 2))
    meas = _profile(teeth.time, teeth.angle_deg, period, bins)
    tm, run = model_teeth(model, teeth, 0.0)
    ok = np.isfinite(tm)
    virtual = np.arange(np.degrees(run.theta[0]) + 1.0, np.degrees(run.theta.max()), 2.0)
    sim = _profile(run.time_at(np.radians(virtual)), virtual, period, bins)
    del ok
    fill = lambda x: np.where(np.isfinite(x), x, 0.0)   # noqa: E731
    meas, sim = fill(meas), fill(sim)
    # the wheel angle w = theta + tdc: meas(w) ~ sim(w - tdc)
    score = [np.dot(meas, np.roll(sim, k)) for k in range(bins)]
    return float(np.argmax(score) * period / bins)


@dataclass(frozen=True)
class CrankingFit:
    """The result of :func:`fit_cranking`."""

    model: CrankingModel
    names: tuple
    initial: dict
    values: dict
    sigma: dict
    correlation: np.ndarray
    tdc_deg: float
    cost: float
    evaluations: int
    teeth: CaptureTeeth
    model_time: np.ndarray


def _set(base: CrankingModel, values: dict) -> CrankingModel:
    """The model with ``{"section.key": value}`` of :data:`FIT_NAMES` changed."""
    j0 = base.engine.crankshaft.inertia
    st = {k.split(".")[1]: v for k, v in values.items() if k.startswith("starter.")}
    gas = {k.split(".")[1]: v for k, v in values.items() if k.startswith("cranking.")}
    out = replace(base, starter=base.starter.with_values(**st), gas=base.gas.with_values(**gas))
    if "crankshaft.inertia" in values:
        out = replace(out, extra_inertia=values["crankshaft.inertia"] - j0)
    return out


def _values(x: np.ndarray) -> dict:
    """Every fitted value is ``exp(x)``."""
    return {n: math.exp(xi) for n, xi in zip(FIT_NAMES, x)}


def _x0(base: CrankingModel) -> np.ndarray:
    start = {"crankshaft.inertia": base.engine.crankshaft.inertia,
             "starter.pinion_inertia": max(base.starter.pinion_inertia, 1e-6),
             "starter.stall_torque": base.starter.stall_torque,
             "cranking.friction_torque": max(base.gas.friction_torque, 1.0),
             "cranking.blowby_area": max(base.gas.blowby_area, BLOWBY_FLOOR)}
    return np.log([start[n] for n in FIT_NAMES])


def fit_cranking(engine: Engine, teeth: CaptureTeeth, plugs: str = "in",
                 progress=None) -> CrankingFit:
    """Fit :data:`FIT_NAMES` (and the TDC phase first) to a capture's teeth."""
    base = CrankingModel.from_engine(engine, plugs)
    base = replace(base, starter=base.starter.with_values(engage_time=0.0))
    x0 = _x0(base)
    base = _set(base, _values(x0))
    tdc0 = tdc_from_dips(base, teeth) if plugs == "in" else base.gas.wheel_tdc_deg
    free_tdc = plugs == "in"
    w_meas = interval_speeds(teeth.time, teeth.angle_deg)["speed"]
    # the time of every 120 deg from the first tooth: the mean speed and the spin-up
    marks = teeth.angle_deg[0] + np.arange(120.0, teeth.angle_deg[-1] - teeth.angle_deg[0],
                                            120.0)
    t_marks = np.interp(marks, teeth.angle_deg, teeth.time)
    weight = math.sqrt(teeth.angle_deg.size / max(marks.size, 1)) * np.where(
        marks[1:] - teeth.angle_deg[0] <= SPIN_UP_DEG, SPIN_UP_WEIGHT, 1.0)
    calls = [0]

    def residual(x):
        calls[0] += 1
        tdc = x[-1] if free_tdc else tdc0
        tm, _ = model_teeth(_set(base, _values(x[:len(FIT_NAMES)])), teeth, tdc)
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.radians(np.diff(teeth.angle_deg)) / np.diff(tm)
            r = np.log(w / w_meas)
            tm_marks = np.interp(marks, teeth.angle_deg, tm)
            r = np.concatenate([r, weight * np.log(np.diff(tm_marks) / np.diff(t_marks))])
        r = np.where(np.isfinite(r), r, 3.0)       # the model stalled before this tooth
        if progress and calls[0] % 10 == 0:
            progress(f"fpem: cranking fit, {calls[0]} runs, cost {0.5 * r @ r:.4g}")
        return r

    lo = x0 - 3.0
    hi = x0 + 3.0
    lo[FIT_NAMES.index("cranking.blowby_area")] = math.log(BLOWBY_FLOOR)
    hi[FIT_NAMES.index("cranking.blowby_area")] = math.log(1e-4)
    x0 = np.clip(x0, lo, hi)
    if free_tdc:        # the phase, refined from the dips' estimate (deg)
        period = 720.0 / engine.n_cylinders
        x0, lo, hi = (np.append(x0, tdc0), np.append(lo, tdc0 - 0.25 * period),
                      np.append(hi, tdc0 + 0.25 * period))
    scale = np.ones(x0.size)
    steps = np.full(x0.size, 1e-2)
    if free_tdc:
        scale[-1] = 5.0
        steps[-1] = 0.2 / max(abs(tdc0), 1.0)      # 0.2 deg
    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale=scale, diff_step=steps,
                        xtol=1e-6, ftol=1e-8, max_nfev=300)
    tdc = float(sol.x[-1]) % (720.0 / engine.n_cylinders) if free_tdc else tdc0
    if free_tdc:
        sol.x[-1] = tdc
    m, p = sol.fun.size, sol.x.size
    s2 = 2.0 * sol.cost / max(m - p, 1)
    jac = sol.jac
    try:
        cov_x = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov_x = np.full((p, p), np.nan)
    vals = _values(sol.x[:len(FIT_NAMES)])
    # x = ln(value): sigma(value) = value sigma(x)
    sig_x = np.sqrt(np.clip(np.diag(cov_x), 0.0, None))
    sigma = {n: math.exp(sol.x[i]) * sig_x[i] for i, n in enumerate(FIT_NAMES)}
    names = FIT_NAMES
    if free_tdc:
        vals["cranking.wheel_tdc_deg"] = tdc
        sigma["cranking.wheel_tdc_deg"] = float(sig_x[-1])
        names = FIT_NAMES + ("cranking.wheel_tdc_deg",)
    corr = cov_x / np.outer(sig_x, sig_x)
    fitted = _set(base, {n: vals[n] for n in FIT_NAMES})
    tm, _ = model_teeth(fitted, teeth, tdc)
    initial = _values(x0[:len(FIT_NAMES)])
    if free_tdc:
        initial["cranking.wheel_tdc_deg"] = tdc0
    return CrankingFit(model=fitted, names=names, initial=initial, values=vals,
                       sigma=sigma, correlation=corr, tdc_deg=tdc, cost=float(sol.cost),
                       evaluations=calls[0], teeth=teeth, model_time=tm)


def compare_capture(engine: Engine, path, wheel_spec: str, plugs: str, channel=None) -> dict:
    """An engine's prediction sampled at a capture's teeth (from rest half a tooth before
    its first, the engine's ``wheel_tdc_deg``), measured like the capture: ``{"measured",
    "model", "relative_error"}`` of :func:`fpem.engine.cranking.metrics.cranking_metrics`."""
    teeth = capture_teeth(path, wheel_spec, engine.n_cylinders, channel=channel)
    model = CrankingModel.from_engine(engine, plugs)
    model = replace(model, starter=model.starter.with_values(engage_time=0.0))
    tm, _ = model_teeth(model, teeth, model.gas.wheel_tdc_deg)
    meas = cranking_metrics(teeth.time, teeth.angle_deg, engine.n_cylinders)
    mod = cranking_metrics(tm, teeth.angle_deg, engine.n_cylinders)
    rel = {k: (mod[k] / meas[k] - 1.0 if meas[k] and mod[k] is not None else None)
           for k in ("mean_rpm", "ripple", "spin_up_s")}
    return {"capture": str(path), "plugs": plugs, "teeth": int(teeth.time.size),
            "measured": meas, "model": mod, "relative_error": rel}


def progress_stderr(msg: str) -> None:
    print(msg, file=sys.stderr)
