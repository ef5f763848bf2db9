"""Can the model explain the log?  Diagnostics of an identification's residuals.

A least-squares fit always returns parameters, and its standard errors (Gauss-Newton, from
the residual variance) assume that the model is right and the residual is noise.  When the
model's structure is wrong -- a manifold volume that is not the engine's, a load the log
does not record -- the fit bends the free parameters to absorb the error: the cost looks
good, the standard errors small, and the parameters are wrong.  These diagnostics look for
the traces such an error leaves; the fit is **adequate** when none of the decisive ones
fires.

Decisive (each a reason in ``why``):

* **The manifold residual against the model's own filling rate.**  Step 1's residual (the
  manifold alone with the identified parameters, driven by the logged throttle and speed)
  is correlated with that model's ``dP_man/dt`` at the log's stamps.  A manifold that fills
  faster or slower than the model's (its volume, the flows into it) leaves a residual
  proportional to it; for a correct model the two are unrelated.  Both series are slow,
  so the z-score is the correlation times the square root of their effective samples,
  Bartlett's ``n / (1 + 2 sum_k w_k rho_r(k) rho_x(k))`` (the sample autocorrelations,
  Newey and West's weights ``1 - k/(L+1)``, the lags ``L`` within 1 s,
  :data:`CORRELATION_WINDOW`: the drift's window, where the residual's autocorrelation has
  died out): N(0, 1) under a correct model, ``|z| > 3`` is significant (0.3 %).  The
  AR(1) closed form ``n (1 - r_1 q_1) / (1 + r_1 q_1)`` from the lag-1 autocorrelations
  alone, used before, fails on these series, which are smooth, not AR(1): a smooth
  series has ``1 - r_1`` of the order of the stamp spacing squared, so the form counts a
  faster log of the same engine as fewer samples.  On the square-wave log of a manifold
  1.5 times the model's (noise-free) it counted 66, 42 and 20 effective samples at 10, 20
  and 50 Hz (z +5.8, +4.3, +2.9: the 50 Hz log was adequate); its residual's
  autocorrelation is 0.99 at one 50 Hz stamp but 0.74, 0.27 and -0.20 at 0.1, 0.2 and
  0.5 s, where AR(1) extrapolates 0.94, 0.88 and 0.73.  Bartlett's sum: 91, 102 and 107
  (z +6.8, +6.7, +6.7), the same at every rate; over 0.5-4 s of lags the 50 Hz z is
  +7.1..+6.2.  The other way, the jagged residual of a correct model's noise-free 50 Hz
  log (lag-1 -0.37) made 1000 stamps 2109 effective samples (z -3.9); Bartlett's sum
  gives 549 (z -2.0), and never more than ``n``.  Two unrelated smooth series (white
  noise through a 0.1 s Gaussian) give a z spread of 0.77, 0.55, 0.39 and 0.27 at 10, 20,
  50 and 100 Hz with the AR(1) form and 1.00-1.11 with the sum.  (The exact small-sample
  test, ``t = r sqrt(n_eff - 2) / sqrt(1 - r^2)`` on ``n_eff - 2`` degrees of freedom at
  the same tail, moved the AR(1) form's 50 Hz miss to 3.03 only, a hair, and on the
  sum's ``n_eff`` changes no correct model's z by 0.1; the regressor is not the cause
  either: the trace's ``np.gradient`` and the model's :func:`manifold_rate` correlate
  0.645 and 0.642 with that residual.)  Significance alone is not enough:
  the model has a floor (the logged inputs between their stamps, the logger's speed
  average) that is not noise, and on a noise-free or a long, fast log any floor becomes
  significant (a correct model at z -3.6 on a noise-free 10 Hz log, -3.1 at 20 Hz).  So
  the residual's part along ``dP_man/dt`` is also sized: its slope on ``dP_man/dt`` is a
  lag (a manifold ``1 + delta`` times the model's fills ``delta tau`` later, ``tau`` the
  filling time constant, :func:`manifold_rate`), and the lag over ``tau`` is the
  volume error it implies.  The test fails when both ``|z| > 3`` and ``|delta| > 5 %``
  (:data:`VOLUME_ERROR`).  Measured on thesis_i4 under the square-wave scenario (20 s,
  noise-free and with noise, 10/20/50 Hz; docs/measurements.md has the table): a correct
  model implies ``delta`` of -0.8 % (noise-free 10 Hz, its floor: the 50 ms throttle ramps
  fall between the stamps), -0.2 % (20 Hz), -0.06 % (50 Hz) and -1.9..+1.3 % with noise
  (-2.0..+4.5 % over the six seeds below, whose short noisy logs scatter most), at z
  -1.6..+1.3 with noise (-2.3..+1.7 over 32 noise seeds of the 20 Hz log, spread 1.04); a
  manifold 1.5 times the model's +13.9..+23.3 % (the fit bends the other parameters to
  absorb part of the 50 %), at z +6.4..+6.8 on these logs (+5.7..+6.8 over the 32 seeds)
  and +2.3..+4.2 on the short logs below.  5 % lies beyond every correct model measured
  and at about a third of the smallest effect.
* **Parameter drift with the fit window.**  Step 1 is fitted again on the first and on the
  second half of the tuning log (disjoint: independent estimates under a correct model),
  each from the identified values; ``z = (x_1 - x_2) / (f sqrt(s_1^2 + s_2^2))`` with the
  Gauss-Newton errors (which assume white residuals) inflated by ``f``, the square root of
  the residual's long-run variance over its variance (:func:`long_run_inflation`: Newey
  and West's Bartlett-weighted autocorrelations over 1 s of lags, about eight manifold
  time constants); ``|z| > 3`` fails.  The lag-1 (AR(1)) factor used before
  under-corrected a 20 Hz log, whose residual stays correlated past one stamp: over 32
  noise seeds of a correct model's 20 s square-wave log the idle air's drift z spread
  1.26 (1 beyond 3, seed 0 of ``fpem simulate`` among them); with the 1 s window 1.07 (C_D
  0.93) and none beyond 2.6.
* **Tuning against validation.**  With a validation log, the identified model's rmse on it
  against its rmse on the tuning log, per channel.  For a correct model both are the logger
  noise plus the model's floor: an rmse from ``n`` samples has a relative standard error
  ``1/sqrt(2n)`` (9 % for 60 samples, 13 % for the ratio of two), and the floor measured
  on the simulated logs of ``tests/measurements/test_adequacy.py`` moves the ratio over
  0.9-1.2.  A ratio above 2 (more than five standard errors beyond 1.2) says the
  parameters fit the tuning log and not the engine.

Measured on simulated OBD logs of the thesis engine (six noise seeds each,
``docs/measurements.md``, block adequacy-seeds of ``scripts/docs_figures.py``): a correct
model gives correlation z -1.1..1.0 on 24 s logs (six throttle steps) and -0.5..1.5 on 8 s
logs (two steps), drift z within 1.8; a manifold 1.5 times the model's gives correlation
z 3.2-4.2 on 24 s logs (not adequate in 6 of 6 seeds; 2.8-3.7 and 5 of 6 with the AR(1)
form) and 2.3-3.0 on 8 s logs, where it goes unseen (one seed at 3.04): two throttle
steps are too few to tell a 50 % manifold error from the noise.  Without the inflation
the drift z of a correct model reached 3.9 (2 false alarms in 12 seeds).

Informational (in ``diagnostics``, never decisive): the runs test (Wald-Wolfowitz) and the
lag-1 autocorrelation of each channel's residual, and its correlation with the logged
throttle, each as a z-score.  At the logger's 10 Hz the residuals of a *correct* model are
not white (its floor, the logger's speed average over a firing interval, is correlated:
runs z about -7 and lag-1 z about 7 on the speed of the simulated logs), so whiteness alone
cannot tell a wrong model from the floor.

Not covered: step 2's parameters are not refitted per window (it would double the
identification's time); a constant unlogged load is, in speed and manifold pressure, the
same as a change of ``friction.a0`` (``Delta a0 = 4 pi tau / V_d``), so on one log alone
no diagnostic can see it -- the tuning-against-validation test sees it when the
validation log was recorded without it.
"""

from __future__ import annotations

import math

import numpy as np

from fpem.engine.air.airpath import manifold_pressure_rate

__all__ = ["assess", "manifold_rate", "long_run_inflation", "DRIFT_WINDOW", "DRIFT_Z",
           "CORRELATION_Z", "CORRELATION_WINDOW", "VOLUME_ERROR", "VALIDATION_RATIO",
           "runs_z", "lag1_z", "effective_correlation_z"]

#: ``|z|`` of a parameter's drift between the halves of the log that fails the fit.
DRIFT_Z = 3.0
#: s of residual lags the drift's standard errors take in (about eight of the manifold's
#: 0.13 s time constant; module docstring).
DRIFT_WINDOW = 1.0
#: ``|z|`` of the manifold residual's correlation with the model's own ``dP_man/dt`` that
#: fails the fit.
CORRELATION_Z = 3.0
#: s of lags the correlation's effective samples take in (Bartlett's sum; the drift's
#: window, about eight of the manifold's time constants; module docstring).
CORRELATION_WINDOW = 1.0
#: Volume error (a fraction) the manifold residual's lag must imply, beyond its z-score,
#: to fail the fit (module docstring: beyond every correct model measured, about a third of
#: the least a 50 % larger manifold leaves).
VOLUME_ERROR = 0.05
#: Validation rmse over tuning rmse (per channel) that fails the fit.
VALIDATION_RATIO = 2.0


def runs_z(residual) -> float:
    """Wald-Wolfowitz runs test on the signs of ``residual``: ``(R - mu) / sigma`` (few
    runs, a residual that stays on one side, give a negative z)."""
    s = np.asarray(residual) > 0
    n1, n2 = int(s.sum()), int((~s).sum())
    n = n1 + n2
    if n1 == 0 or n2 == 0 or n < 3:
        return -math.inf
    runs = 1 + int(np.count_nonzero(s[1:] != s[:-1]))
    mu = 2.0 * n1 * n2 / n + 1.0
    var = (mu - 1.0) * (mu - 2.0) / (n - 1.0)
    return float((runs - mu) / math.sqrt(var)) if var > 0 else 0.0


def lag1_z(residual) -> float:
    """Lag-1 autocorrelation of ``residual`` times ``sqrt(n)`` (N(0, 1) for white noise)."""
    r = np.asarray(residual, dtype=float)
    r = r - r.mean()
    den = float(r @ r)
    return float(r[1:] @ r[:-1] / den * math.sqrt(r.size)) if den > 0 else 0.0


def _window_lags(t, window: float, n: int) -> int:
    """The stamps of ``t`` within ``window`` seconds: at least 1, at most ``n - 2``."""
    spacing = float(np.median(np.diff(np.asarray(t, dtype=float))))
    return int(min(max(round(window / spacing), 1) if spacing > 0 else 1, n - 2))


def _autocorrelation(x, lags: int) -> np.ndarray:
    """Sample autocorrelations of ``x`` at lags ``1 .. lags``."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    den = float(x @ x)
    if den <= 0:
        return np.zeros(lags)
    return np.array([float(x[k:] @ x[:-k]) / den for k in range(1, lags + 1)])


def effective_correlation_z(residual, regressor, lags: int) -> tuple[float, float]:
    """Correlation of ``residual`` with ``regressor`` as a z-score on their effective
    number of samples, Bartlett's ``n / (1 + 2 sum_k w_k rho_r(k) rho_x(k))`` over
    ``k = 1 .. lags`` (``rho`` the sample autocorrelations, ``w_k = 1 - k / (lags + 1)``
    Newey and West's weights, which keep the sum positive; at most ``n``): N(0, 1) when
    they are unrelated, however slowly each varies, once ``lags`` spans the time over which
    the residual's autocorrelation dies out.  Returns ``(z, n_eff)``.

    Not the AR(1) closed form ``n (1 - r_1 q_1) / (1 + r_1 q_1)`` from the lag-1
    autocorrelations alone: a smooth series (a derivative that exists) has
    ``1 - r_1`` proportional to the stamp spacing squared, so that form's ``n_eff``
    shrinks in proportion to the spacing, and more stamps of the same log count as fewer
    samples (module docstring)."""
    r = np.asarray(residual, dtype=float)
    x = np.asarray(regressor, dtype=float)
    if np.ptp(r) == 0 or np.ptp(x) == 0:
        return 0.0, float(r.size)
    c = float(np.corrcoef(r, x)[0, 1])
    lags = int(min(max(lags, 1), r.size - 2))
    w = 1.0 - np.arange(1, lags + 1) / (lags + 1.0)
    s = 1.0 + 2.0 * float(np.sum(w * _autocorrelation(r, lags) * _autocorrelation(x, lags)))
    n_eff = r.size / max(s, 1.0)
    return c * math.sqrt(n_eff), float(n_eff)


def _residual_diagnostics(traces, log) -> dict:
    out = {}
    for ch, (t, meas, sim) in traces.items():
        r = np.asarray(sim) - np.asarray(meas)
        thr = log.at("throttle_deg", np.asarray(t))
        c = np.corrcoef(r, thr)[0, 1] if np.ptp(thr) > 0 and np.ptp(r) > 0 else 0.0
        out[ch] = {"runs_z": runs_z(r), "lag1_z": lag1_z(r),
                   "throttle_correlation_z": float(c * math.sqrt(r.size)),
                   "rmse": float(np.sqrt(np.mean(r * r)))}
    return out


def long_run_inflation(residual, t, window: float | None = None) -> float:
    """``sqrt`` of the long-run variance of ``residual`` over its variance: the factor by
    which its autocorrelation inflates the standard error of a mean-like estimate (Newey and
    West's Bartlett-weighted sum ``1 + 2 sum_k (1 - k/(L+1)) rho_k``, at least 1), the lags
    ``L`` the stamps within ``window`` seconds (:data:`DRIFT_WINDOW`; module docstring)."""
    window = DRIFT_WINDOW if window is None else window
    r = np.asarray(residual, dtype=float)
    r = r - r.mean()
    den = float(r @ r)
    if den <= 0 or r.size < 3:
        return 1.0
    lags = _window_lags(t, window, r.size)
    k = np.arange(1, lags + 1)
    rho = np.array([float(r[j:] @ r[:-j]) / den for j in k])
    return math.sqrt(max(1.0 + 2.0 * float(np.sum((1.0 - k / (lags + 1.0)) * rho)), 1.0))


def _step1_drift(ident, log, step1_names, refit, manifold_trace) -> dict | None:
    """Step 1 refitted on each half of ``log`` (``refit(mask) -> (values, standard
    errors)``, from the identified values; module docstring); ``None`` when step 1 did not
    run."""
    if not step1_names:
        return None
    ts = np.asarray(log.samples.get("manifold_pressure", (log.time, None))[0])
    mid = ts[0] + 0.5 * (ts[-1] - ts[0])
    (a, sa), (b, sb) = (tuple(np.asarray(v, dtype=float) for v in refit(mask))
                        for mask in (ts < mid, ts >= mid))
    # the Gauss-Newton errors assume white residuals; the manifold residual is correlated,
    # which inflates the variance of a mean-like estimate by its long-run variance ratio
    t, m, s_ = manifold_trace
    inflate = long_run_inflation(np.asarray(s_) - np.asarray(m), np.asarray(t))
    z = (a - b) / (inflate * np.sqrt(sa ** 2 + sb ** 2))
    return {n: {"first": float(x), "second": float(y), "z": float(zz),
                "error_inflation": inflate}
            for n, x, y, zz in zip(step1_names, a, b, z)}


def _manifold_correlation(manifold_trace, rate=None) -> dict | None:
    """The step-1 residual (manifold alone, identified parameters) against the model's own
    ``dP_man/dt`` at the log's stamps: a manifold that fills too fast or too slow leaves a
    residual proportional to it.  With ``rate = (dP_man/dt, time constant)`` of the model
    at the stamps (:func:`manifold_rate`) also the size of that part: the residual's slope
    on the rate is the lag it amounts to (s), and the lag over the time constant the
    volume error it implies (module docstring).  The z-score takes the trace's own
    differences (``np.gradient``), which a sharp step blurs at the log's spacing; the
    slope the model's rate, which it does not (a 1 % error at 20 Hz on a 0.1 s manifold
    would read 0.7 %)."""
    t, m, s = (np.asarray(v, dtype=float) for v in manifold_trace)
    if t.size < 10:
        return None
    r = s - m
    z, n_eff = effective_correlation_z(r, np.gradient(s, t),
                                       _window_lags(t, CORRELATION_WINDOW, t.size))
    out = {"z": z, "effective_samples": n_eff, "samples": int(t.size)}
    if rate is not None:
        rate, time_constant = np.asarray(rate[0], dtype=float), rate[1]
        var = float(np.var(rate))
        lag = float(np.mean((r - r.mean()) * (rate - rate.mean())) / var) if var > 0 else 0.0
        out.update(lag_s=lag, time_constant_s=float(time_constant),
                   volume_error=lag / float(time_constant))
    return out


def _manifold_reason(corr) -> str | None:
    """Why the manifold residual fails the fit, or None (module docstring): significant
    (``|z|`` beyond :data:`CORRELATION_Z`) and, where its size is known, an implied
    volume error beyond :data:`VOLUME_ERROR`."""
    if corr is None or not abs(corr["z"]) > CORRELATION_Z:
        return None
    size = ""
    if "volume_error" in corr:
        if not abs(corr["volume_error"]) > VOLUME_ERROR:
            return None
        size = (f", a lag of {corr['lag_s'] * 1e3:.1f} ms on its "
                f"{corr['time_constant_s'] * 1e3:.0f} ms time constant: a manifold "
                f"{100 * corr['volume_error']:+.0f} % off")
    return (f"manifold pressure: the residual of the manifold model follows its own dP/dt "
            f"(z = {corr['z']:.1f} on {corr['effective_samples']:.0f} effective samples, "
            f"beyond {CORRELATION_Z:g}{size}): the manifold fills at another rate than the "
            "model's (its volume, or the flows into it)")


def manifold_rate(params, log, trace) -> tuple[np.ndarray, float]:
    """The model's ``dP_man/dt`` at the stamps of a step-1 ``trace`` ``(t, measured,
    simulated)`` (the manifold equation at the simulated pressure and the logged throttle
    and speed, the inputs the trace was driven by; Pa/s) and the manifold's filling time
    constant along it (s): the median over the stamps of ``-1 / (d P_man' / d P_man)``.
    A manifold volume error ``delta`` leaves a lag of ``delta`` times that constant
    (module docstring)."""
    t, _, p = (np.asarray(v, dtype=float) for v in trace)
    thr, w = log.at("throttle_deg", t), log.at("crank_speed", t)
    vd = params.displacement
    r0 = manifold_pressure_rate(thr, p, w, params.intake, vd)
    dp = 1e-6 * p
    slope = (manifold_pressure_rate(thr, p + dp, w, params.intake, vd) - r0) / dp
    return r0, float(np.median(-1.0 / slope))


def assess(ident, log, validation_log=None, *, step1_names=(), refit=None,
           manifold_trace=None, rate=None):
    """``{"adequate": bool, "why": [str], "not_tested": [str], "diagnostics": {...}}`` of an
    :class:`~fpem.measurements.identification.Identification` (module docstring).

    Parameters
    ----------
    step1_names : sequence of str
        Step 1's free parameters (empty: step 1 did not run, its tests are skipped).
    refit : callable
        ``refit(mask) -> (values, standard errors)``: step 1 on the manifold samples of
        ``log`` selected by ``mask``, from the identified values.
    manifold_trace : (t, measured, simulated)
        Step 1's model with the identified parameters on ``log``'s manifold samples.
    rate : (ndarray, float), optional
        The model's ``dP_man/dt`` at that trace's stamps and the manifold's time constant
        (:func:`manifold_rate`): the size gate of the correlation test; None decides on
        the z-score alone.
    """
    why = []
    diag = {"assumption": "standard errors assume the model is right (the residual is "
                          "noise); these diagnostics test that assumption"}
    step1_names = list(step1_names)
    drift = _step1_drift(ident, log, step1_names, refit, manifold_trace) \
        if step1_names else None
    diag["step1_drift"] = drift
    for name, d in (drift or {}).items():
        if not math.isfinite(d["z"]):
            why.append(f"{name}: the halves of the log give no standard error (drift "
                       "cannot be measured)")
        elif abs(d["z"]) > DRIFT_Z:
            why.append(f"{name} drifts with the fit window: {d['first']:.4g} on the first "
                       f"half of the log, {d['second']:.4g} on the second (z = {d['z']:.1f}, "
                       f"beyond {DRIFT_Z:g}): the model absorbs something that differs "
                       "between them")
    corr = _manifold_correlation(manifold_trace, rate) if step1_names else None
    diag["manifold_residual_vs_rate"] = corr
    reason = _manifold_reason(corr)
    if reason:
        why.append(reason)
    fits = ident.fits
    if "validation" in fits and "tuning" in fits:
        ratios = {}
        for ch, e in fits["validation"].items():
            tun = fits["tuning"].get(ch, {}).get("rmse")
            if tun:
                ratios[ch] = e["rmse"] / tun
                if ratios[ch] > VALIDATION_RATIO:
                    why.append(f"{ch}: the identified model misses the validation log by "
                               f"{ratios[ch]:.1f} times its tuning rmse (beyond "
                               f"{VALIDATION_RATIO:g}): the parameters fit the tuning log, "
                               "not the engine")
        diag["validation_over_tuning_rmse"] = ratios
    else:
        diag["validation_over_tuning_rmse"] = None
    for label, lg in (("tuning", log), ("validation", validation_log)):
        tr = ident.traces.get(label, {}).get("identified")
        if tr is not None and lg is not None:
            diag[f"residuals_{label}"] = _residual_diagnostics(tr, lg)
    not_tested = []
    if not step1_names:
        not_tested.append("the manifold tests (residual against dP/dt, drift with the fit "
                          "window): step 1 did not run")
    if diag["validation_over_tuning_rmse"] is None:
        not_tested.append("tuning against validation: no validation log (an unlogged "
                          "constant load is an a0 to the model and goes unseen without one)")
    return {"adequate": not why, "why": why, "not_tested": not_tested, "diagnostics": diag}
