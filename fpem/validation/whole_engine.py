"""Whole-engine checks: the FPEM's crank-speed traces against the reference simulators.

The cylinder-pressure force law of :mod:`fpem.engine.march.pressure_law` drives each reference's
``simulate`` and the FPEM's :func:`fpem.engine.march.pressure_law.simulate_law` from the same steady
state; the traces are compared in crank speed.  This is validation, not engine modelling:
it lives here, above the engine layer, and the engine layer never imports it.
"""

from __future__ import annotations

import sys
import time as _time

import numpy as np

from fpem.definition import Engine
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, MisfirePattern
from fpem.engine.params import EngineParams
from fpem.engine.march.pressure_law import PressureForceLaw, simulate_law
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.mechanism.phasing import FOUR_PI
from fpem.validation.checks import CheckResult
# the relative floor of a hard-constraint trace (shared with the trajectory checks)
from fpem.validation.references import HARD_CONSTRAINT_FLOOR
# the soft model term's allowance for the two runs' step errors (the same argument)
from fpem.validation.trajectory_tolerance import WIDE_STEP_FACTOR

__all__ = ["engine_cross_validation", "engine_air_balance", "engine_manifold_balance",
           "engine_run_forces", "HARD_CONSTRAINT_FLOOR",
           "AIR_BALANCE_TOLERANCE"]

#: Relative tolerance of the air balance (issue 9); the spline-against-quadrature floor of
#: :func:`fpem.engine.air.air_balance.air_balance` is about 1e-10.
AIR_BALANCE_TOLERANCE = 1e-6


def engine_cross_validation(engine: Engine, references, *, cycles: int = 10,
                            dt: float = 1e-4, speeds=(("idle", 75.0), ("150", 150.0)),
                            misfire: tuple[int, int] = (1, 3), fpem_step_deg: float = 0.25,
                            progress: bool = True, fpem_engine: Engine | None = None,
                            cache: dict | None = None) -> list:
    """Whole-engine crank-speed traces of the FPEM against reference simulators.

    For each operating point of ``speeds`` (label, target mean speed in rad/s) the throttle
    whose mean-value steady state runs at that speed is found; its manifold pressure is
    *held* (the law is then a function of crank angle, speed and time only:
    :class:`PressureForceLaw`), and the pressure-force law, evaluated at every RK stage,
    drives each reference's ``simulate`` for ``cycles`` engine cycles from the steady
    speed, healthy and with a single misfire (``misfire = (cylinder, cycle)``).  The FPEM
    runs the same law with :func:`simulate_law`.  Crank speeds are compared at the
    reference's samples, the FPEM's speed interpolated there by a cubic spline in crank
    angle.

    Tolerance (each term stated in the result's ``tolerance_reason``)::

        tol = e_fpem + 2 e_step + e_model

    ``e_fpem = max|omega_h - omega_2h|``, the FPEM at ``fpem_step_deg`` against twice that:
    the finer run's error is ``e_fpem / (2^p - 1) <= e_fpem`` for a scheme of order
    ``p >= 1`` (measured p = 2).  ``e_step = max|omega_dt - omega_dt/2|`` over the whole run,
    the reference at ``dt`` against ``dt / 2`` *with its constraint model held fixed*
    (MuJoCo: the loops' time constant stays at ``2 dt``; by default MuJoCo would raise it
    to ``2 dt`` of each run and halving would compare two models); the run at ``dt`` errs
    by ``e_step 2^p / (2^p - 1) <= 2 e_step`` for any order ``p >= 1``.  ``e_model``: the
    reference's constraint model against rigid loops.  MuJoCo (soft loops):
    ``e_model = e_wide + 4 e_step`` with ``e_wide = max|omega(dt, 4 dt) - omega(dt, 2 dt)|``,
    the run with the time constant doubled at the same ``dt``.  The soft model's departure
    ``D`` grows with the time constant (the loop gap as its square, measured), so for an
    order ``q >= 1``, ``|D(2 dt)| <= |D(4 dt) - D(2 dt)|``; that difference is ``e_wide``
    less the two runs' step errors, each at most ``2 e_step`` (the looser loops are
    resolved better: their step error is no larger, which
    ``tests/validation/test_whole_engine.py`` measures), the argument of
    :mod:`fpem.validation.trajectory_tolerance`.  Hard constraints (Pinocchio):
    :data:`HARD_CONSTRAINT_FLOOR` x mean speed.

    Parameters
    ----------
    engine : Engine
        With the model sections; the references are built from it, and the steady state
        and the force law come from it.
    references : sequence of ReferenceEngine
    cycles : int
        Engine cycles per run (>= 10 for the published checks).
    dt : float
        Reference RK4 step, s.  Default 1e-4: at 150 rad/s that is 0.86 deg CA, some 30
        steps over the combustion pulse; the step-halving estimate enters the tolerance.
    speeds : sequence of (str, float)
    misfire : (int, int)
        Cylinder and cycle of the single misfire of the misfiring runs.
    fpem_step_deg : float
    progress : bool
        Progress lines on stderr.
    fpem_engine : Engine, optional
        The engine the FPEM side integrates (default ``engine``): the sensitivity self-test
        gives the FPEM a slightly wrong engine while the references keep the true one.
    cache : dict, optional
        Reference trajectories by (reference, check, run); give the same dict to several
        calls with the same ``engine`` to simulate each reference once.

    Returns
    -------
    list of fpem.validation.checks.CheckResult
        Named ``engine-<label>-healthy`` and ``engine-<label>-misfire``.
    """
    if not cycles > misfire[1] + 1:
        raise ValueError(f"cycles: {cycles} runs would not reach the misfire in cycle "
                         f"{misfire[1]} and the cycle after it")
    fpem_engine = engine if fpem_engine is None else fpem_engine
    cache = {} if cache is None else cache
    params = EngineParams.from_engine(engine, "b")
    MisfirePattern.single(*misfire).check(engine)
    base = EngineInputs(throttle=0.0)
    results = []
    for label, target in speeds:
        thr = throttle_for_speed(params, base, target)
        ss = steady_state(params, base, thr)
        n_steps = int(round(cycles * FOUR_PI / ss.speed / dt))
        n_short = int(round(FOUR_PI / ss.speed / dt))
        for case, pattern in (("healthy", MisfirePattern()),
                              ("misfire", MisfirePattern.single(*misfire))):
            inputs = EngineInputs(throttle=thr, misfire=pattern)
            law = PressureForceLaw(params, inputs, ss.manifold_pressure, ss.speed)
            fine, e_fpem, steps_case, stall_note = _fpem_runs(
                fpem_engine, law, ss.speed, n_steps, n_short, dt, fpem_step_deg)
            name = f"engine-{label}-{case}"
            run = dict(law=law, fine=fine, e_fpem=e_fpem, speed=ss.speed, throttle=thr,
                       manifold_pressure=ss.manifold_pressure, steps=steps_case, dt=dt,
                       cycles=cycles, fpem_step_deg=fpem_step_deg,
                       setting=(f"single misfire of cylinder {misfire[0]} in cycle "
                                f"{misfire[1]}" if case == "misfire"
                                else "all cylinders firing"),
                       stall_note=stall_note)
            results += [_reference_check(name, ref, progress, cache, **run)
                        for ref in references]
    # the air path of the model users run (simulate_engine on the FPEM side's engine):
    # its charge against its port flow, its manifold against the definition's balance
    air_run = _air_path_run(fpem_engine)
    results.append(engine_air_balance(fpem_engine, progress=progress, run=air_run))
    results.append(engine_manifold_balance(engine, air_run, progress=progress))
    results += engine_run_forces(fpem_engine, air_run, references, progress=progress)
    return results


def engine_run_forces(fpem_engine: Engine, air_run, references, *,
                      progress: bool = True) -> list:
    """``engine-run-forces`` of :mod:`fpem.validation.run_forces`: the references with hard
    constraints (and the sensitivity self-test's FPEM of the true engine) driven by the
    forces of the air-path run (``air_run`` of :func:`_air_path_run`) along its trajectory;
    the run on half its grid gives the FPEM's grid error."""
    from fpem.engine.march.integrator import simulate_engine
    from fpem.validation.run_forces import run_force_check
    hard = [r for r in references if not _soft(r)]
    if not hard:
        return []
    r = air_run[0]
    params = EngineParams.from_engine(fpem_engine, "b")
    half = simulate_engine(params, air_run[4], float(r.time[-1]),
                           step_deg=0.5 * float(r.info["step_deg"]))
    # 0.5 s: the throttle step at 0.2 s and its transient
    return [run_force_check(r, half, ref, duration=0.5, progress=progress) for ref in hard]


def _fpem_runs(engine: Engine, law, speed: float, n_steps: int, n_short: int, dt: float,
               fpem_step_deg: float):
    """The FPEM under ``law`` at ``fpem_step_deg`` and twice that.

    Returns the fine run, the grid error ``e_fpem`` (rad/s), the number of reference steps
    to compare and a note when the engine stalls (then the comparison stops at 80 % of the
    time to the stall, while the speed is well above zero).
    """
    t_end = n_steps * dt
    steps_case, stall_note = n_steps, ""
    try:
        fine = simulate_law(engine, law, 0.0, speed, t_end + 0.01, step_deg=fpem_step_deg)
    except EngineStallError as exc:
        # e.g. a single cylinder with a light flywheel after a missed burn: compare
        # up to 80 % of the time to the stall (while the speed is well above zero)
        steps_case = int(0.8 * exc.time / dt)
        if steps_case < n_short + 1:
            raise
        stall_note = (f"; the engine stalls at t = {exc.time:.3f} s, compared up to "
                      f"{steps_case * dt:.3f} s")
        fine = simulate_law(engine, law, 0.0, speed, 0.9 * exc.time, step_deg=fpem_step_deg)
    coarse = simulate_law(engine, law, 0.0, speed, fine.time[-1], step_deg=2 * fpem_step_deg)
    e_fpem = float(np.max(np.abs(
        np.interp(coarse.theta, fine.theta, fine.omega) - coarse.omega)))
    return fine, e_fpem, steps_case, stall_note


def _reference_check(name: str, ref, progress: bool, cache: dict, **run) -> CheckResult:
    """One reference's run against the FPEM's (:func:`_compare`), with progress lines."""
    if progress:
        print(f"  {name} vs {ref.name}: {run['cycles']} cycles at {run['speed']:.1f} rad/s, "
              f"dt = {run['dt']:g} s ({run['steps']} steps)", file=sys.stderr, flush=True)
    r = _compare(name, ref, _reference_runs(name, ref, cache, **run), **run)
    if progress:
        print(f"    max |d omega| = {r.max_abs_error:.2e} rad/s, tolerance "
              f"{r.tolerance:.2e}: {'pass' if r.passed else 'FAIL'} "
              f"({r.extra['reference_wall_time']:.1f} s)", file=sys.stderr, flush=True)
    return r


def _soft(ref) -> bool:
    """MuJoCo's ``simulate`` integrates its soft loops on either path (its docstring)."""
    return ref.name.startswith("mujoco")


def _reference_runs(name: str, ref, cache: dict, *, law, speed: float, steps: int,
                    dt: float, **_) -> dict:
    """The reference's runs of one check (from ``cache`` when there): ``full`` at ``dt``,
    ``half`` at ``dt / 2`` with the same constraint model, and for soft loops ``wide`` at
    ``dt`` with the loops' time constant doubled.  Also the wall time of ``full``.  A
    reference with ``tolerance_runs = False`` (the sensitivity self-test's FPEM of the true
    engine, whose error alone is used) runs ``full`` only."""
    key = (ref.name, name, steps, dt)
    if key in cache:
        return cache[key]
    soft = _soft(ref)
    kw = {"timeconst": 2 * dt} if soft else {}
    t_end = steps * dt
    wall = _time.perf_counter()
    runs = {"full": ref.simulate(law, 0.0, speed, t_end, dt=dt, **kw)}
    runs["wall"] = _time.perf_counter() - wall
    if not getattr(ref, "tolerance_runs", True):
        # the FPEM in a reference's place (sensitivity self-test): only its error, the
        # FPEM's move, is used; its tolerance needs no runs
        cache[key] = runs
        return runs
    runs["half"] = ref.simulate(law, 0.0, speed, t_end, dt=dt / 2, **kw)
    if soft:
        runs["wide"] = ref.simulate(law, 0.0, speed, t_end, dt=dt, timeconst=4 * dt)
    cache[key] = runs
    return runs


def _compare(name: str, ref, runs: dict, *, law, fine, e_fpem: float, speed: float,
             throttle: float, manifold_pressure: float, steps: int, dt: float, cycles: int,
             fpem_step_deg: float, setting: str, stall_note: str) -> CheckResult:
    """One reference's runs under ``law`` against the FPEM's ``fine`` run, in crank speed."""
    from scipy.interpolate import CubicSpline
    tr, half = runs["full"], runs.get("half")
    e_step = 0.0       # no half-step run: a reference without a tolerance (tolerance_runs)
    if half is not None:
        n = min(tr.omega.size, half.omega[::2].size)
        # the half-step run sampled at the full steps (every second sample)
        e_step = float(np.max(np.abs(half.omega[::2][:n] - tr.omega[:n])))
    # compare at the reference's samples, the FPEM interpolated by cubic splines
    # in crank angle (interpolation error ~h^4, far below the tolerance)
    w_fpem = CubicSpline(fine.theta, fine.omega)(tr.theta)
    t_fpem = CubicSpline(fine.theta, fine.time)(tr.theta)
    err = float(np.max(np.abs(tr.omega - w_fpem)))
    err_t = float(np.max(np.abs(tr.time - t_fpem)))
    span = float(tr.omega.max() - tr.omega.min())
    mean = float(np.mean(tr.omega))
    e_wide = None
    if "wide" in runs:
        e_wide = float(np.max(np.abs(runs["wide"].omega - tr.omega)))
        # the two runs' step errors, each <= 2 e_step (trajectory_tolerance's argument)
        e_model = e_wide + WIDE_STEP_FACTOR * e_step
        model_text = (f"soft-loop model {e_model:.2e} [e_wide {e_wide:.2e}, time constant "
                      f"2 dt vs 4 dt at dt = {dt:g} s, the departure from rigid loops grows "
                      f"with it; + {WIDE_STEP_FACTOR:g} e_step: both runs' step errors]")
    else:
        e_model = HARD_CONSTRAINT_FLOOR * mean
        model_text = f"constraint-solver floor {HARD_CONSTRAINT_FLOOR:g} x mean speed"
    tol = e_fpem + 2.0 * e_step + e_model
    return CheckResult(
        name=name, reference=ref.name, passed=bool(err <= tol),
        max_abs_error=err, max_rel_error=err / mean, tolerance=float(tol),
        unit="rad/s", scale=mean,
        tolerance_reason=(f"FPEM grid error {e_fpem:.2e} [{fpem_step_deg:g} vs "
                          f"{2 * fpem_step_deg:g} deg CA, bounds the finer run's for order "
                          f">= 1] + 2 x reference step error {e_step:.2e} [dt = {dt:g} s vs "
                          f"dt/2 over the whole run, constraint model held fixed; 2 bounds "
                          f"2^p/(2^p - 1) for order p >= 1] + {model_text}"),
        detail=(f"{cycles} cycles at {mean:.1f} rad/s (throttle {throttle:.3f} deg, "
                f"P_man held at {manifold_pressure / 1e3:.2f} kPa), {setting}; "
                f"speed range {span:.2f} rad/s; max time error at equal angle "
                f"{err_t:.2e} s{stall_note}"),
        extra=dict(dt=dt, steps=steps, cycles=cycles, throttle_deg=throttle,
                   manifold_pressure=manifold_pressure, mean_speed=mean,
                   speed_range=span, e_fpem=e_fpem, e_step=e_step, e_model=e_model,
                   e_wide=e_wide,
                   max_time_error=err_t, reference_wall_time=runs["wall"],
                   law_interpolation_error=law.interpolation_error,
                   law_peak_force=law.peak_force, max_loop_gap=float(np.max(tr.loop_gap))))


def _air_path_run(engine: Engine):
    """``simulate_engine`` (realization b, conserved charge, its defaults) at idle and
    through a throttle step (+6 deg after 0.2 s, 0.8 s run): ``(result, throttle, step to,
    wall time)``."""
    from fpem.engine.commands.inputs import ThrottleProfile
    from fpem.engine.march.integrator import simulate_engine

    params = EngineParams.from_engine(engine, "b")
    base = EngineInputs(throttle=0.0)
    thr = throttle_for_speed(params, base, 75.0)
    hi = min(thr + 6.0, params.intake.throttle_max_deg)
    inputs = EngineInputs(throttle=ThrottleProfile.steps([0.2], [thr, hi], ramp=0.05))
    wall = _time.perf_counter()
    r = simulate_engine(params, inputs, 0.8)
    return r, thr, hi, _time.perf_counter() - wall, inputs


def engine_manifold_balance(engine: Engine, air_run, *, progress: bool = True) -> CheckResult:
    """``engine-manifold-balance``: the run's manifold pressure against the manifold mass
    balance of ``engine``'s definition integrated on its own from the flows the run reports
    (:mod:`fpem.validation.manifold_balance`, which derives the tolerance)."""
    from fpem.validation.manifold_balance import manifold_balance
    r, thr, hi = air_run[:3]
    bal = manifold_balance(r, engine)
    rtol, segments = float(r.info["rtol"]), int(r.info["segments"])
    sweep = rtol * float(np.max(r.manifold_pressure)) * segments
    tol = bal["quadrature"] + sweep
    if progress:
        print(f"  engine-manifold-balance: {bal['nodes']} nodes, max |P - balance| "
              f"{bal['error']:.2e} Pa (tolerance {tol:.2e})", file=sys.stderr, flush=True)
    return CheckResult(
        name="engine-manifold-balance", reference="definition manifold balance",
        passed=bool(bal["error"] <= tol), max_abs_error=bal["error"],
        max_rel_error=bal["error"] / bal["swing"], tolerance=tol, unit="Pa",
        scale=bal["swing"],
        tolerance_reason=(f"quadrature bound {bal['quadrature']:.2e} Pa (the spline integral "
                          f"on every second node) + the march's convergence {sweep:.2e} Pa "
                          f"(rtol {rtol:g} x max P_man x {segments} segments)"),
        detail=(f"simulate_engine from {thr:.2f} deg, throttle step to {hi:.2f} deg at 0.2 s: "
                f"P_man swings {bal['swing'] / 1e3:.2f} kPa; dP/dtheta = (T_amb gamma R / "
                "V_man)(m_ai - m_ao)/omega with the definition's V_man, the reported port "
                "flow and the throttle flow at the reported state"),
        extra=dict(quadrature=bal["quadrature"], sweep=sweep, swing=bal["swing"],
                   nodes=bal["nodes"]))


def engine_air_balance(engine: Engine, *, progress: bool = True,
                       run=None) -> CheckResult:
    """``engine-air-balance``: the air every cycle traps equals the port flow of its
    induction interval, at idle and through a throttle step (+6 deg after 0.2 s, 0.8 s run;
    ``run`` from :func:`_air_path_run`, made when not given).

    The FPEM against itself by an independent quadrature
    (:func:`fpem.engine.air.air_balance.air_balance`); tolerance 1e-6 relative.
    """
    from fpem.engine.air.air_balance import air_balance

    r, thr, hi, elapsed = (run if run is not None else _air_path_run(engine))[:4]
    bal = air_balance(r)
    err = float(np.max(np.abs(bal["relative_error"])))
    scale = float(np.max(bal["port"]))
    if progress:
        print(f"  engine-air-balance: {bal['port'].size} cycles, max relative error "
              f"{err:.1e} ({elapsed:.1f} s)", file=sys.stderr, flush=True)
    return CheckResult(
        name="engine-air-balance", reference="fpem port flow (cubic spline in crank angle)",
        passed=bool(err <= AIR_BALANCE_TOLERANCE), max_abs_error=err * scale,
        max_rel_error=err, tolerance=AIR_BALANCE_TOLERANCE * scale, unit="kg", scale=scale,
        tolerance_reason="1e-6 relative, the accuracy asked of the air path; the floor of two "
                         "fourth-order quadratures "
                         "of the same nodes is about 1e-10",
        detail=(f"{bal['port'].size} cycles from {thr:.2f} deg, throttle step to {hi:.2f} deg "
                f"at 0.2 s: trapped air {bal['trapped'].min() * 1e6:.1f}.."
                f"{bal['trapped'].max() * 1e6:.1f} mg per cycle against the port flow "
                "integrated between consecutive inlet-valve closings"),
        extra=dict(cycles=int(bal["port"].size), throttle_deg=thr, step_to_deg=hi))
