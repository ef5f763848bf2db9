"""The logged inputs' noise in the identified parameters' standard errors.

Both identification steps (:mod:`fpem.measurements.identification`) are driven by logged
channels: step 1's manifold by the throttle and the crank speed, step 2's whole engine by
the throttle, the spark advance and the load torque.  Those inputs are measurements with
noise of their own (errors in variables), and the Gauss-Newton standard errors of a step
(:mod:`fpem.measurements.optimise`) count only the noise of the channels it compares; step
2's also take step 1's values as exact.  Where the model is sensitive to its inputs, that
understates the uncertainty many times.  Measured on thesis_i4 at a fixed 25 deg spark,
where the engine drops to 25-31 rad/s at the low throttle: over 12 noise seeds with only
the throttle noisy (0.1 deg, the 90/255 deg steps of the OBD PID), ``friction.a2`` came
back between -66 % and +126 % of its value, with Gauss-Newton standard errors of 5-10 %.

What this module adds, from the log alone:

1. Each input channel's noise (:func:`channel_noise`): the scatter of every sample about
   the straight line through its two neighbours, ``e_i = v_i - (w_- v_{i-1} + w_+
   v_{i+1})`` (``w_+-`` the time-stamp weights), divided by ``sqrt(1 + w_-^2 + w_+^2)``
   so that it has the noise's variance for white noise; its rms with samples beyond 4 of
   it dropped until the rms settles, so that the few samples at a step or at a ramp's
   corner do not count as noise.  A signal that is not straight between its samples adds
   to it: on noise-free 10 Hz logs of thesis_i4 the crank speed gives 0.47-0.50 rad/s
   (the logger's noise is 0.3), the throttle's ramp corners 0.08 deg; the estimate errs
   high.  Quantisation counts where it
   makes the samples flicker; a channel that sits on one quantisation step has an error
   of up to half a step that this cannot see.
2. :data:`DRAWS` copies of the log with independent Gaussian noise of those levels on each
   input channel's samples (the same throttle noise in both steps of one copy).
3. The estimate's linear response to each copy: ``dx = -J^+ (r(x^, copy) - r(x^, log))``
   with the step's Jacobian ``J`` at its optimum.  Step 2's copies run at step 1's values
   moved by step 1's response to the same copy plus a draw of step 1's Gauss-Newton
   covariance, so step 1's whole uncertainty reaches step 2.  Step 2's copies run as one
   :func:`fpem.engine.simulate_batch`.
4. The inputs' part of the standard error is the rms of ``dx`` over the copies (about zero:
   a systematic shift of the estimate counts, not only its scatter); the standard error is
   ``sqrt(gauss_newton^2 + inputs^2)``.  With 64 copies the inputs' part is good to about
   1/sqrt(128) = 9 %.  A copy whose run fails (a stall) is left out and counted; when more
   than a quarter fail, the inputs' part is infinite (the log does not determine the
   parameters against its own input noise).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from fpem.measurements.logs import EngineLog
from fpem.measurements.optimise import FAILURES, StepResult

__all__ = ["STEP1_INPUTS", "STEP2_INPUTS", "DRAWS", "InputNoise", "channel_noise",
           "log_noise", "perturbed_log", "propagate"]

#: Logged channels that drive step 1 (the manifold) and step 2 (the whole engine).
STEP1_INPUTS = ("throttle_deg", "crank_speed")
STEP2_INPUTS = ("throttle_deg", "spark_advance_deg", "load_torque")
#: Perturbed copies of the log (module docstring: the inputs' part good to ~9 %).
DRAWS = 64
#: Samples beyond this many noise levels are a step or a corner, not noise.
CLIP = 4.0
#: Above this fraction of failed copies the inputs' part is infinite.
MAX_FAILED = 0.25


def channel_noise(t, v) -> float:
    """Standard deviation of a channel's white noise estimated from its samples
    (module docstring, item 1); 0 for fewer than five samples."""
    t, v = np.asarray(t, float), np.asarray(v, float)
    if v.size < 5:
        return 0.0
    h1, h2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    w1, w2 = h2 / (h1 + h2), h1 / (h1 + h2)
    e = (v[1:-1] - w1 * v[:-2] - w2 * v[2:]) / np.sqrt(1.0 + w1 ** 2 + w2 ** 2)
    s = float(np.sqrt(np.mean(e ** 2)))
    for _ in range(50):
        kept = e[np.abs(e) <= CLIP * s]
        s_new = float(np.sqrt(np.mean(kept ** 2))) if kept.size else 0.0
        if s_new == s:
            break
        s = s_new
    return s


def log_noise(log: EngineLog, names) -> dict:
    """``{channel: noise}`` of the channels ``names`` the log has (:func:`channel_noise`)."""
    out = {}
    for name in names:
        if name in log.channels:
            out[name] = channel_noise(*log.samples.get(name, (log.time, log.channels[name])))
    return out


def perturbed_log(log: EngineLog, noise: dict, limits: dict | None = None) -> EngineLog:
    """A copy of ``log`` with ``noise[name]`` (an array, one value per sample as logged)
    added to each channel named, clipped to ``limits[name] = (lo, hi)`` where given."""
    samples = dict(log.samples)
    for name, eps in noise.items():
        t, v = log.samples.get(name, (log.time, log.channels[name]))
        v = np.asarray(v, float) + eps
        if limits and name in limits:
            v = np.clip(v, *limits[name])
        samples[name] = (np.asarray(t, float), v)
    return dataclasses.replace(log, samples=samples)


@dataclass
class InputNoise:
    """The inputs' part of each step's standard errors (module docstring)."""

    #: channel -> estimated noise (SI)
    noise: dict
    draws: int
    #: step name -> its inputs' part of the standard errors (SI, parameter order)
    errors: dict = field(default_factory=dict)
    #: step name -> copies whose run failed
    failed: dict = field(default_factory=dict)


def _response(step: StepResult, r_copy) -> np.ndarray | None:
    """``-J^+ (r_copy - r)``: the step's linear response to one copy, SI units."""
    if r_copy is None or step.jacobian is None or r_copy.shape != step.residual.shape:
        return None
    return -np.linalg.lstsq(step.jacobian, r_copy - step.residual, rcond=None)[0]


def _rms(step: StepResult, dxs: list) -> tuple[np.ndarray, int]:
    ok = [d for d in dxs if d is not None]
    failed = len(dxs) - len(ok)
    if not ok or failed > MAX_FAILED * len(dxs):
        return np.full(len(step.parameters), math.inf), failed
    return np.sqrt(np.mean(np.square(ok), axis=0)), failed


def _covariance_factor(step: StepResult) -> np.ndarray:
    """A factor ``L`` of the step's Gauss-Newton covariance (``L L^T = C``); its diagonal
    alone where ``C`` is not positive definite; zero where it is NaN."""
    cov = step.covariance
    if cov is None or not np.all(np.isfinite(cov)):
        return np.zeros((len(step.parameters),) * 2)
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return np.diag(np.sqrt(np.maximum(np.diag(cov), 0.0)))


def propagate(log: EngineLog, step1: StepResult | None, residual1,
              step2: StepResult | None, residuals2, *, limits: dict | None = None,
              draws: int = DRAWS, seed: int = 0) -> InputNoise:
    """The inputs' part of the standard errors of ``step1`` and ``step2`` (either None).

    ``residual1(copy)``: step 1's residuals at its identified values on a copy of the log
    (raises one of :data:`fpem.measurements.optimise.FAILURES` for one that fails);
    ``residuals2([(copy, dx1), ...])``: step 2's residuals at its identified values with
    step 1's values moved by ``dx1`` (SI, None without step 1), one array or None per pair.
    """
    names = (STEP1_INPUTS if step1 is not None else ()) + \
        (STEP2_INPUTS if step2 is not None else ())
    noise = log_noise(log, dict.fromkeys(names))
    out = InputNoise(noise=noise, draws=draws)
    rng = np.random.default_rng(seed)
    sizes = {n: log.samples.get(n, (log.time, log.channels[n]))[1].size for n in noise}
    eps = [{n: rng.normal(0.0, s, sizes[n]) for n, s in noise.items()} for _ in range(draws)]
    dx1 = [None] * draws
    if step1 is not None:
        for k, e in enumerate(eps):
            copy = perturbed_log(log, {n: e[n] for n in STEP1_INPUTS if n in e}, limits)
            try:
                dx1[k] = _response(step1, residual1(copy))
            except FAILURES:
                dx1[k] = None
        out.errors[step1.name], out.failed[step1.name] = _rms(step1, dx1)
    if step2 is not None:
        factor = _covariance_factor(step1) if step1 is not None else None
        pairs = []
        for k, e in enumerate(eps):
            copy = perturbed_log(log, {n: e[n] for n in STEP2_INPUTS if n in e}, limits)
            shift = None
            if step1 is not None:
                base = dx1[k] if dx1[k] is not None else np.zeros(len(step1.parameters))
                shift = base + factor @ rng.standard_normal(len(step1.parameters))
            pairs.append((copy, shift))
        dx2 = [_response(step2, r) for r in residuals2(pairs)]
        out.errors[step2.name], out.failed[step2.name] = _rms(step2, dx2)
    return out
