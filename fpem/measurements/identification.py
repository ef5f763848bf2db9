"""Two-step identification of thesis Appendix A.2 (Figures A.4, A.5) and the eta_v fit (A.1).

Step 1 (Figure A.4) tunes intake-manifold parameters (default ``intake.discharge_coefficient``
and ``intake.idle_air_mass_flow``): the manifold equation alone,
``dP_man/dt = (T_amb gamma R / V_man)(m_ai(alpha, P_man) - m_ao(P_man, omega))``, driven by
the *logged* throttle and the *logged* crank speed, against the logged manifold pressure.

Step 2 (Figure A.5) tunes the torque production (default ``friction.a0`` and ``a2``, the
terms that a log of running speeds determines) with step 1's values fixed: the whole engine
(:func:`fpem.engine.simulate_engine`) over the log's span (:func:`log_span`), driven by the
logged throttle, spark advance (as logged, piecewise linear between its samples; without a
spark channel the engine's own spark map) and load torque, against the logged crank speed
and manifold pressure.

Cost of a step: ``sum over channels of (rmse / (max - min of the measured channel))^2``,
i.e. the squared nrmse, the simulation compared at the channel's own time stamps; the
simulated crank speed is averaged over the last firing interval as the logger's
(:func:`fpem.measurements.simulated.mean_speed_at`).

The standard errors count, besides the compared channels' noise (Gauss-Newton, per step),
the noise of the logged inputs that drive each step and, in step 2, step 1's uncertainty
(:mod:`fpem.measurements.input_noise`).

Parameters are optimised in scaled units ``u = x / scale`` within bounds
(:func:`parameter_spec`) by :func:`fpem.measurements.optimise.optimise`: Nelder-Mead (the
thesis's method) or bounded least squares, whose finite-difference Jacobian and the
standard errors run step 2's whole-engine simulations as one
:func:`fpem.engine.simulate_batch` call each.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from fpem.definition import Engine, EngineDefinitionError, engine_from_dict
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, LoadProfile, ThrottleProfile
from fpem.engine.march.batch import BatchMember, simulate_batch
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.commands.spark import SparkProfile
from fpem.engine.air.airpath import injected_fuel_for_air, manifold_pressure_rate, port_mass_flow
from fpem.errors import UsageError
from fpem.measurements.input_noise import DRAWS, InputNoise, propagate
from fpem.measurements.logs import EngineLog
from fpem.measurements.optimise import FAILED_COST, FAILURES, StepResult, optimise
from fpem.measurements.simulated import mean_speed_at

__all__ = ["ParameterSpec", "parameter_spec", "identifiable", "check_parameters",
           "engine_with", "simulate_manifold",
           "simulate_log", "fit_errors", "StepResult", "Identification", "identify",
           "STEP1_DEFAULT", "STEP2_DEFAULT", "FIT_CHANNELS"]

STEP1_DEFAULT = ("intake.discharge_coefficient", "intake.idle_air_mass_flow")
#: Step 2's default: the friction terms a log of running speeds determines.  Over idle to
#: 150 rad/s a1 omega, a3 omega^3 and a4 omega^4 are below 0.5, 22 and 2.2 Pa of an fmep of
#: 55-67 kPa (Table 4.3), so a 1 % change of any of them moves the fmep by < 0.3 Pa (5e-6):
#: no log determines them, and freed they wander along the cost's valley with a0 and a2
#: (docs/measurements.md).  Free them with ``parameters`` for a log that spans more speeds.
STEP2_DEFAULT = ("friction.a0", "friction.a2")
#: Channels the whole-engine fit compares.
FIT_CHANNELS = ("crank_speed", "manifold_pressure")
#: Manifold integration step, s (trapezoidal, 2nd order: the manifold time constant is
#: 70-150 ms on the thesis engine, so the step error is ~1e-5 of P_man).
MANIFOLD_DT = 2e-3


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class ParameterSpec:
    """A free parameter: ``section.key``, bounds and scale (all in its SI unit)."""

    name: str
    initial: float
    lower: float
    upper: float
    scale: float


def identifiable(engine: Engine) -> list[str]:
    """The ``section.key`` names :func:`identify` can fit on ``engine``: every number of its
    model sections (``[intake]``, ``[fuel]``, ``[friction]``, ``[load]``, ``[combustion]``,
    ...).  The mechanism (``[crankshaft]``, ``[rod]``, ``[piston]``, ``[[cylinder]]``) is
    measured, not fitted to a log."""
    return [f"{sec}.{key}" for sec, values in engine.sections.items()
            if sec != "identification" for key, v in values.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)]


def check_parameters(engine: Engine, names) -> None:
    """UsageError (listing what can be identified) unless every name is a number of one of
    ``engine``'s model sections."""
    for name in names:
        _value(engine, name)


def _value(engine: Engine, name: str) -> float:
    sec, _, key = name.partition(".")
    values = engine.section(sec)
    if not key or sec not in engine.sections or key not in values:
        import difflib
        names = identifiable(engine)
        near = difflib.get_close_matches(name, names, n=1, cutoff=0.8)
        hint = f" (did you mean {near[0]}?)" if near else ""
        kind = ("the mechanism's geometry and masses are measured, not fitted"
                if sec in ("crankshaft", "rod", "piston", "cylinder", "world") else
                f"{engine.source} has no such number")
        listed = "; ".join(
            f"{s}.{{{', '.join(n.split('.', 1)[1] for n in names if n.startswith(s + '.'))}}}"
            for s in dict.fromkeys(n.split(".", 1)[0] for n in names))
        raise UsageError(f"--parameters: {name!r} cannot be identified{hint}: {kind}; "
                         f"the numbers that can be: {listed}")
    val = values[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise UsageError(f"--parameters: {name} is not a number in {engine.source} ({val!r}): "
                         "only numbers can be identified")
    return float(val)


def parameter_spec(engine: Engine, name: str, speed_ref: float) -> ParameterSpec:
    """Bounds and scale of a free parameter.

    * ``intake.discharge_coefficient``: [0.02, 1], scale its initial value;
    * ``intake.idle_air_mass_flow``: [0, 5 g/s], scale max(initial, 0.1 g/s);
    * ``friction.a0``: [0, 5 a0], scale a0; ``friction.ak`` (k = 1..4):
      [0, 5 a0 / w_ref^k], scale ``a0 / w_ref^k`` with ``w_ref`` the largest logged speed
      (a unit step in u changes the fmep at w_ref by a0: every term weighs alike);
    * any other number key: [x/5, 5x] (sign kept), scale |x| (0 -> [-1, 1], scale 1).
    """
    x = _value(engine, name)
    if name == "intake.discharge_coefficient":
        return ParameterSpec(name, x, 0.02, 1.0, abs(x) or 0.3)
    if name == "intake.idle_air_mass_flow":
        return ParameterSpec(name, x, 0.0, 5e-3, max(abs(x), 1e-4))
    if name.startswith("friction.a") and name[-1] in "01234":
        a0 = _value(engine, "friction.a0") or 5e4
        k = int(name[-1])
        s = a0 / speed_ref ** k
        return ParameterSpec(name, x, 0.0, 5.0 * s, s)
    if x == 0.0:
        return ParameterSpec(name, x, -1.0, 1.0, 1.0)
    lo, hi = sorted((x / 5.0, 5.0 * x))
    return ParameterSpec(name, x, lo, hi, abs(x))


def engine_with(engine: Engine, values: dict) -> Engine:
    """The engine with ``{"section.key": value}`` changed, validated again."""
    data = engine.to_dict()
    for name, v in values.items():
        sec, _, key = name.partition(".")
        data.setdefault(sec, {})[key] = v
    return engine_from_dict(data, source=f"{engine.source} (identified)")


# --------------------------------------------------------------------------- simulations

def _cumtrapz(f: np.ndarray, h: float) -> np.ndarray:
    out = np.empty_like(f)
    out[0] = 0.0
    np.cumsum(0.5 * h * (f[1:] + f[:-1]), out=out[1:])
    return out


def simulate_manifold(params: EngineParams, log: EngineLog, dt: float = MANIFOLD_DT,
                      chunk: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Manifold pressure from the logged throttle and crank speed (step 1, Figure A.4).

    Solved on a uniform grid by quasi-linearised sweeps (Newton in function space) on
    chunks of ``chunk`` steps: ``P' = a + b P`` with ``b = dP'/dP`` at the last iterate,
    solved exactly with a trapezoidal integrating factor, until the change is below 1e-10.

    Returns
    -------
    (t, p) : ndarray, shape (m,)
        s and Pa, from the log's first to its last time stamp.
    """
    t = np.arange(log.time[0], log.time[-1] + 0.5 * dt, dt)
    thr = log.at("throttle_deg", t)
    omega = log.at("crank_speed", t)
    vd = params.displacement
    p = np.empty(t.size)
    p[0] = log.at("manifold_pressure", t[0])
    p_amb = params.intake.ambient_pressure
    i = 0
    while i < t.size - 1:
        j = min(i + chunk, t.size - 1)
        sl = slice(i, j + 1)
        a_thr, w = thr[sl], omega[sl]
        y = np.full(j + 1 - i, p[i])
        for _ in range(50):
            y = np.clip(y, 1e-3 * p_amb, 0.999 * p_amb)
            r0 = manifold_pressure_rate(a_thr, y, w, params.intake, vd)
            dp = 1e-6 * y
            b = (manifold_pressure_rate(a_thr, y - dp, w, params.intake, vd) - r0) / -dp
            phi = np.exp(_cumtrapz(b, dt))
            y_new = phi * (p[i] + _cumtrapz((r0 - b * y) / phi, dt))
            change = float(np.max(np.abs(y_new - y) / y_new))
            y = y_new
            if change < 1e-10:
                break
        p[sl] = y
        i = j
    return t, p


def _channel(log: EngineLog, name: str):
    """``(times, values)`` of a channel as logged (its own time stamps)."""
    t, v = log.samples.get(name, (log.time, log[name]))
    return np.asarray(t, float), np.asarray(v, float)


def log_span(log: EngineLog) -> tuple[float, float]:
    """``(t0, t1)``: the first and the last time stamp of any channel step 2 uses.

    The whole-engine run of a log starts at ``t0`` (the logger's first sample of any
    channel, not the first time all channels have one) and ends at ``t1``, so every
    logged sample is compared with the model at its own time, none with a clipped end.
    """
    names = [c for c in ("throttle_deg", *FIT_CHANNELS, "spark_advance_deg", "load_torque")
             if c in log.channels]
    times = [_channel(log, c)[0] for c in names]
    return float(min(t[0] for t in times)), float(max(t[-1] for t in times))


def _initial_state(params: EngineParams, log: EngineLog) -> np.ndarray:
    """The state of ``start="log"``: the first logged manifold pressure and crank speed."""
    t0 = log_span(log)[0]
    p0 = float(np.interp(t0, *_channel(log, "manifold_pressure")))
    w0 = float(np.interp(t0, *_channel(log, "crank_speed")))
    m_ao = float(port_mass_flow(p0, w0, params.intake, params.displacement))
    film = params.fuel.film_fraction * params.fuel.film_time_constant * float(
        injected_fuel_for_air(m_ao, params.fuel))
    return np.array([p0, 0.0, w0, film])


def _start(params: EngineParams, log: EngineLog, start: str):
    """``x0`` of a log's run: None (the engine's own steady state at the logged inputs at
    ``t0``, :func:`fpem.engine.simulate_engine`'s default) or the logged state."""
    if start == "steady":
        return None
    if start == "log":
        return _initial_state(params, log)
    raise ValueError(f"start: 'steady' or 'log', got {start!r}")


def log_inputs(log: EngineLog) -> EngineInputs:
    """Throttle, spark advance and load torque of a log as profiles in time from its start
    (``log_span(log)[0]``).

    The spark is the logged spark as logged (piecewise linear between its samples) when the
    log has ``spark_advance_deg``; without it, None: the engine's own spark (its ``[spark]``
    map, else ``combustion.spark_advance_deg``), as the engine ran when it wrote the log.
    The load likewise: the logged ``load_torque``, else the engine's ``[load]``.
    """
    t0 = log_span(log)[0]
    tt, aa = _channel(log, "throttle_deg")
    throttle = ThrottleProfile(tuple(tt - t0), tuple(aa))
    spark = None
    if "spark_advance_deg" in log.channels:
        ts, sv = _channel(log, "spark_advance_deg")
        spark = SparkProfile(tuple(ts - t0), tuple(sv))
    load = None
    if "load_torque" in log.channels:
        tl, lv = _channel(log, "load_torque")
        load = LoadProfile(tuple(tl - t0), tuple(lv))
    return EngineInputs(throttle=throttle, spark_advance_deg=spark, load_torque=load)


def simulate_log(params: EngineParams, log: EngineLog, step_deg: float = 4.0,
                 start: str = "steady"):
    """The whole engine driven by a log's throttle, spark and load over
    :func:`log_span` (step 2, Figure A.5).  ``start``: ``"steady"`` (default) begins at
    the engine's steady state of the logged inputs at ``t0`` (a log that starts in steady
    running, as OBD logs from idle do; the model's own start, so a log the model wrote is
    replayed exactly), ``"log"`` at the first logged manifold pressure and crank speed.
    Returns the :class:`fpem.engine.EngineResult` (time from ``t0``)."""
    t0, t1 = log_span(log)
    return simulate_engine(params, log_inputs(log), t1 - t0, x0=_start(params, log, start),
                           step_deg=step_deg)


def _simulated_channels(params, log, result) -> dict:
    """The fit channels of a whole-engine run at each channel's own log time stamps."""
    n_cyl = params.engine.n_cylinders
    t0 = log_span(log)[0]
    out = {}
    for ch in FIT_CHANNELS:
        ts, meas = _channel(log, ch)
        tr = np.clip(ts - t0, 0.0, result.time[-1])     # clips only a run that stalled
        if ch == "crank_speed":
            sim = mean_speed_at(result.time, result.crank_angle, tr, 4.0 * math.pi / n_cyl)
        else:
            sim = np.interp(tr, result.time, result.manifold_pressure)
        out[ch] = (ts, meas, sim)
    return out


def fit_errors(channels: dict) -> dict:
    """``{channel: {"rmse", "nrmse"}}`` from ``{channel: (t, measured, simulated)}``;
    nrmse = rmse / (max - min of the measured channel)."""
    out = {}
    for ch, (_, meas, sim) in channels.items():
        rmse = float(np.sqrt(np.mean((sim - meas) ** 2)))
        span = float(np.ptp(meas)) or 1.0
        out[ch] = {"rmse": rmse, "nrmse": rmse / span}
    return out


def _residuals(channels: dict) -> np.ndarray:
    """Residuals whose sum of squares is the cost (sum of squared nrmse)."""
    parts = []
    for _, meas, sim in channels.values():
        span = float(np.ptp(meas)) or 1.0
        parts.append((sim - meas) / (span * math.sqrt(meas.size)))
    return np.concatenate(parts)


def _log_residuals_many(base: Engine, names, xs, log: EngineLog, step_deg: float,
                        start: str = "steady") -> list:
    """Step 2's residuals of the parameter sets ``xs`` (values of ``names`` in ``base``),
    their whole-engine runs of the log as one :func:`simulate_batch` call: each the run
    :func:`simulate_log` gives alone.  ``None`` for a set that fails (one of
    :data:`fpem.measurements.optimise.FAILURES`); any other error is raised."""
    runs = []
    for x in xs:
        try:
            runs.append((engine_with(base, dict(zip(names, x))), log))
        except FAILURES:
            runs.append((None, log))
    return _batch_residuals(runs, step_deg, start)


def _batch_residuals(runs, step_deg: float, start: str) -> list:
    """The whole-engine residuals of ``runs``, pairs ``(engine, log)`` (engine None: a set
    that failed before it ran; the logs share one :func:`log_span`), each engine driven by
    its log's inputs and compared with its log's channels, as one :func:`simulate_batch`
    call; ``None`` for a failed run."""
    out: list = [None] * len(runs)
    members, index = [], []
    for k, (engine, log) in enumerate(runs):
        if engine is None:
            continue
        try:
            params = EngineParams.from_engine(engine)
            members.append(BatchMember(params, log_inputs(log), _start(params, log, start)))
        except FAILURES:
            continue
        index.append(k)
    if not members:
        return out
    t0, t1 = log_span(runs[index[0]][1])
    try:
        results = simulate_batch(members, t1 - t0, step_deg=step_deg, errors="return")
    except FAILURES:                   # a bad grid: every set fails, as each run alone would
        return out
    for k, member, res in zip(index, members, results):
        if isinstance(res, BaseException):
            if not isinstance(res, FAILURES):
                raise res
            continue
        try:
            out[k] = _residuals(_simulated_channels(member.engine, runs[k][1], res))
        except FAILURES:
            pass
    return out


def _manifold_channels(params, log) -> dict:
    t, p = simulate_manifold(params, log)
    ts, meas = log.samples.get("manifold_pressure", (log.time, log["manifold_pressure"]))
    return {"manifold_pressure": (np.asarray(ts), np.asarray(meas), np.interp(ts, t, p))}


# --------------------------------------------------------------------------- identification

@dataclass
class Identification:
    """The result of :func:`identify`."""

    engine: Engine
    identified: Engine
    method: str
    steps: list
    fits: dict = field(default_factory=dict)         # "tuning"/"validation" -> fit_errors
    traces: dict = field(default_factory=dict)       # same keys -> {"initial", "identified"}
    manifold_fit: dict = field(default_factory=dict)
    #: :func:`fpem.measurements.adequacy.assess`: can the model explain the log?
    adequacy: dict = field(default_factory=dict)
    #: :func:`fpem.measurements.input_noise.propagate`: the logged inputs' noise
    input_noise: InputNoise | None = None

    @property
    def evaluations(self) -> int:
        return sum(s.evaluations for s in self.steps)

    @property
    def cost(self) -> float:
        return self.steps[-1].cost if self.steps else math.nan

    def parameter_table(self) -> dict:
        """``{name: {"initial", "identified", "standard_error", ...}}``.  With the inputs'
        noise propagated (:mod:`fpem.measurements.input_noise`), ``standard_error`` is
        ``sqrt(standard_error_output^2 + standard_error_inputs^2)``: the Gauss-Newton part
        of the compared channels' noise and the part of the logged inputs' noise (and, in
        step 2, of step 1's uncertainty); without it, the Gauss-Newton part alone."""
        out = {}
        errors = self.input_noise.errors if self.input_noise is not None else {}
        for s in self.steps:          # the first step's initial, the last step's result
            for name, a, b in zip(s.parameters, s.initial, s.identified):
                row = out.setdefault(name, {"initial": float(a)})
                row["identified"] = float(b)
                for key in ("standard_error", "standard_error_output",
                            "standard_error_inputs"):
                    row.pop(key, None)
            if s.standard_error is None:
                continue
            inputs = errors.get(s.name)
            for k, (name, e) in enumerate(zip(s.parameters, s.standard_error)):
                out[name]["standard_error"] = float(e)
                if inputs is not None:
                    out[name]["standard_error_output"] = float(e)
                    out[name]["standard_error_inputs"] = float(inputs[k])
                    out[name]["standard_error"] = float(math.hypot(e, inputs[k]))
        return out


def split_parameters(names) -> tuple[list, list]:
    """Step 1 takes the ``intake.*`` names, step 2 the rest."""
    names = list(dict.fromkeys(n.strip() for n in names if n.strip()))
    return [n for n in names if n.startswith("intake.")], \
        [n for n in names if not n.startswith("intake.")]


def identify(engine: Engine, log: EngineLog, *, validation_log: EngineLog | None = None,
             parameters=None, method: str = "nelder-mead", step_deg: float = 4.0,
             max_evaluations: int = 400, progress: bool = False,
             start: str = "steady", input_noise: bool = True) -> Identification:
    """Two-step identification (module docstring) and the fits on tuning and validation log.

    Parameters
    ----------
    engine : Engine
        Initial values (and everything that stays fixed).
    log : EngineLog
        Tuning log: the five channels.
    validation_log : EngineLog, optional
    parameters : sequence of str, optional
        Free ``section.key`` names; default :data:`STEP1_DEFAULT` + :data:`STEP2_DEFAULT`.
    method : {"nelder-mead", "least-squares"}
    step_deg : float
        Crank-angle step of the whole-engine runs, deg CA (must divide 720).  4 deg keeps
        the mean speed and pressure within ~1e-4 of a 1 deg run on the thesis engine
        (docs/measurements.md); the misfire and fluctuation studies use 1-2 deg.
    max_evaluations : int
        Per step.
    progress : bool
    start : {"steady", "log"}
        Start of step 2's whole-engine runs (:func:`simulate_log`).
    input_noise : bool
        Count the logged inputs' noise in the standard errors
        (:mod:`fpem.measurements.input_noise`: 64 more runs of each step).
    """
    _start(EngineParams.from_engine(engine), log, start)          # ValueError for a bad one
    names = list(STEP1_DEFAULT + STEP2_DEFAULT) if parameters is None else list(parameters)
    step1, step2 = split_parameters(names)
    if not step1 and not step2:
        raise UsageError("--parameters: no parameter given")
    w_ref = float(np.max(log["crank_speed"]))
    specs1 = [parameter_spec(engine, n, w_ref) for n in step1]
    specs2 = [parameter_spec(engine, n, w_ref) for n in step2]
    steps = []
    current = engine
    if specs1:
        if progress:
            print(f"identify step 1 (manifold, logged speed): {', '.join(step1)}",
                  file=sys.stderr, flush=True)

        def r1(x):
            params = EngineParams.from_engine(engine_with(current, dict(zip(step1, x))))
            return _residuals(_manifold_channels(params, log))
        s1 = optimise("step 1", specs1, r1, method, max_evaluations, progress)
        steps.append(s1)
        current = engine_with(current, dict(zip(step1, s1.identified)))
    if specs2:
        if progress:
            print(f"identify step 2 (whole engine): {', '.join(step2)}", file=sys.stderr,
                  flush=True)
        base = current
        specs2 = [dataclasses.replace(s, initial=_value(base, s.name)) for s in specs2]

        def r2(x):
            params = EngineParams.from_engine(engine_with(base, dict(zip(step2, x))))
            res = simulate_log(params, log, step_deg, start)
            return _residuals(_simulated_channels(params, log, res))
        s2 = optimise("step 2", specs2, r2, method, max_evaluations, progress,
                      residual_many=lambda xs: _log_residuals_many(base, step2, xs, log,
                                                                   step_deg, start))
        steps.append(s2)
        current = engine_with(current, dict(zip(step2, s2.identified)))
    out = Identification(engine=engine, identified=current, method=method, steps=steps)
    if input_noise and steps:
        if progress:
            print(f"identify: the logged inputs' noise ({DRAWS} perturbed copies of the log)",
                  file=sys.stderr, flush=True)
        out.input_noise = _input_noise(current, log, steps, step1 if specs1 else [],
                                       step2 if specs2 else [], step_deg, start)
    for label, lg in (("tuning", log), ("validation", validation_log)):
        if lg is None:
            continue
        traces = {}
        for which, eng in (("initial", engine), ("identified", current)):
            params = EngineParams.from_engine(eng)
            try:
                res = simulate_log(params, lg, step_deg, start)
                traces[which] = _simulated_channels(params, lg, res)
            except (EngineStallError, RuntimeError) as exc:
                traces[which] = None
                if progress:
                    print(f"  {label} log, {which} model: {exc}", file=sys.stderr)
        out.traces[label] = traces
        if traces.get("identified") is not None:
            out.fits[label] = fit_errors(traces["identified"])
        p_id = EngineParams.from_engine(current)
        out.manifold_fit[label] = fit_errors(_manifold_channels(p_id, lg))
    out.adequacy = _assess(out, log, validation_log, step1 if specs1 else [])
    return out


def _input_noise(identified: Engine, log: EngineLog, steps: list, step1: list, step2: list,
                 step_deg: float, start: str):
    """:func:`fpem.measurements.input_noise.propagate` for the steps of :func:`identify`:
    step 1's manifold and step 2's whole engine at the identified values on copies of the
    log."""
    s1 = steps[0] if step1 else None
    s2 = steps[-1] if step2 else None
    x1 = np.asarray(s1.identified) if s1 is not None else None
    params = EngineParams.from_engine(identified)          # step 1's: the manifold's

    def residual1(copy):
        return _residuals(_manifold_channels(params, copy))

    def residuals2(pairs):
        runs = []
        for copy, dx1 in pairs:
            try:
                eng = identified if dx1 is None else engine_with(
                    identified, dict(zip(step1, x1 + dx1)))
            except FAILURES:
                eng = None
            runs.append((eng, copy))
        return _batch_residuals(runs, step_deg, start)

    intake = params.intake
    limits = {"throttle_deg": (intake.throttle_min_deg, intake.throttle_max_deg),
              "crank_speed": (1e-3, math.inf)}
    return propagate(log, s1, residual1, s2, residuals2, limits=limits)


def _assess(ident: Identification, log: EngineLog, validation_log, step1: list) -> dict:
    """:func:`fpem.measurements.adequacy.assess` with step 1's refit on parts of the log
    (least squares from the identified values) and its trace at the identified values."""
    from fpem.measurements.adequacy import assess, manifold_rate
    if not step1:
        return assess(ident, log, validation_log)
    base = ident.identified
    w_ref = float(np.max(log["crank_speed"]))
    specs = [dataclasses.replace(parameter_spec(ident.engine, n, w_ref),
                                 initial=_value(base, n)) for n in step1]

    def refit(mask):
        def residual(x):
            params = EngineParams.from_engine(engine_with(base, dict(zip(step1, x))))
            t, m, s = _manifold_channels(params, log)["manifold_pressure"]
            return _residuals({"manifold_pressure": (t[mask], m[mask], s[mask])})
        s = optimise("step 1 on part of the log", specs, residual, "least-squares", 200,
                     False)
        se = s.standard_error if s.standard_error is not None else np.full(len(specs),
                                                                            np.nan)
        return s.identified, se
    params = EngineParams.from_engine(base)
    trace = _manifold_channels(params, log)["manifold_pressure"]
    return assess(ident, log, validation_log, step1_names=step1, refit=refit,
                  manifold_trace=trace, rate=manifold_rate(params, log, trace))
