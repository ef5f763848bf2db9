"""The crank-angle integrator of the whole-engine model (:func:`simulate_engine`).

Crank angle is the independent variable.  With ``E = J(theta) omega^2 / 2`` the mechanism
equation becomes exactly ``dE/dtheta = tau_N - sum_b F_b s_b'(theta)`` (the work identity of
eq. 4.17; with ``[world] gravity`` plus the weights' generalized force, the grid's
``gravity_torque``), and ``dt/dtheta = 1/omega``, ``dP/dtheta = P_dot/omega``,
``dm_ff/dtheta = m_ff_dot/omega`` (state layout in :mod:`fpem.engine.march.equations`).
The angle axis is a fixed crank-angle grid (default 2 deg CA,
:mod:`fpem.engine.march.crank_grid`) cut into segments.  Where the compiled path runs
(every realization, charge and input: a Python callable of the throttle, spark or load is
called from the march, :mod:`fpem.engine.march.kernels.input_calls`) the default march goes node
by node (:mod:`fpem.engine.march.kernels.step_kernel`: fourth-order
Adams-Moulton, each node's implicit equations solved by a few corrections, the throttle
profile's breakpoints corrected as below; segments of up to 64 cycles, each no longer than
the run still needs at its present speed, which only bound the Python's bookkeeping).
With the compiled kernels off (``FPEM_COMPILED=0``,
:func:`fpem.mechanism.tables.numpy_path`: the numpy reference of every compiled path), or
with ``march="sweeps"``, the segments (default 2880
deg CA, four cycles) are solved by a vectorized fixed-point (Picard / Gauss-Seidel
waveform) iteration: every sweep evaluates
all right-hand sides on the whole segment at once and integrates them with a fourth-order
cumulative quadrature; the manifold equation is quasi-linearised in ``P_man`` and solved with
an integrating factor (so its own stiffness does not slow the iteration; its quadrature is
corrected at a throttle profile's breakpoints, :mod:`fpem.engine.march.kernels.kink_kernel`, so a
tip-in keeps the scheme's order, issue 23); a segment whose
sweeps fail from both first guesses is tried in halves, down to one cycle.  Because the grid
is fixed in crank angle, the geometry (``J``, ``s'``) and the gas pressures at the grid's
cycle angles are computed once per run: the pressure model is affine in ``P_man`` at fixed
spark, A/F and manifold temperature (``p = A(psi) + P_man B(psi)``, checked numerically when
the tables are built; otherwise the model is evaluated directly at every sweep), so the
forces at the grid nodes are the model's exact values.  The fuel film is linear in ``m_ff``
and solved exactly on each converged segment (it does not feed back:
:mod:`fpem.engine.params`).  Accuracy is shown against a tight ``solve_ivp`` run of
:func:`fpem.engine.march.equations.rhs` in the tests and in docs/scenarios.md.  For realization b
with the conserved charge each segment's sweeps run as one compiled kernel
(:mod:`fpem.engine.march.segment_sweep`, :mod:`fpem.engine.march.kernels.sweep_kernel`): the
same expressions in
the same order, the same trajectories to rounding.
"""

from __future__ import annotations

import math
import sys
import time as _time

import numpy as np

from fpem.definition import Engine
from fpem.engine.air import airpath
from fpem.engine.march import mean_step, periodic, segment_sweep
from fpem.engine.march.crank_grid import CrankGrid, grid_steps, segment_steps
from fpem.engine.commands.inputs import (EngineInputs, EngineStallError, ManifoldPressureError,
                                         ThrottleProfile)
from fpem.engine.march import grid_error as grid_errors
from fpem.engine.march.cycle_forcing import CHARGE_MODES, GasForcing
from fpem.engine.march.cycle_work import cycle_imep as _cycle_imep
from fpem.engine.march.mean_forcing import MeanForcing as _MeanForcing
from fpem.engine.params import EngineParams
from fpem.engine.march.result import EngineResult
from fpem.engine.march.run import Run
from fpem.engine.operating.steady import default_start
from fpem.mechanism import tables
from fpem.mechanism.phasing import firing_angles

__all__ = ["simulate_engine", "MARCHES", "check_settings"]

#: the marches of :func:`simulate_engine`: the fixed-point sweeps of each segment, or the
#: step-by-step march (:mod:`fpem.engine.march.kernels.step_kernel`, compiled path only)
MARCHES = ("sweeps", "step")
#: the step march's default segment, deg CA: 64 cycles (its result does not depend on the
#: segments' length beyond rounding; longer ones cost less Python per node), each cut to
#: what the run still needs (:func:`_step_nodes`; against 16 cycles uncut, measured: a
#: 0.1 s run 0.78 of the time, 1 s 0.91, U1's 6 s 0.98)
STEP_SEGMENT_DEG = 46080.0
#: ... and at most this many steps (a finer grid: fewer cycles, 16 at 0.5 deg as before; a
#: segment's tables are some 13 arrays of (steps, cylinders))
STEP_SEGMENT_STEPS = 23040
#: the step march's segment covers the nodes to ``t_end`` at its first node's speed and
#: this much more (a faster engine: another segment follows), in whole cycles
_STEP_MARGIN = 1.1


def simulate_engine(engine: Engine | EngineParams, inputs: EngineInputs, t_end: float, *,
                    realization: str | None = None, x0=None, step_deg: float = 2.0,
                    segment_deg: float | None = None, rtol: float = 1e-7, max_sweeps: int = 40,
                    forces: str = "table", min_speed: float = 2.0,
                    charge: str = "conserved", start: str = "mean-value",
                    progress: bool = False, grid_error: bool | None = None,
                    march: str | None = None) -> EngineResult:
    """Simulate the whole engine from ``x0`` for ``t_end`` seconds.

    Parameters
    ----------
    engine : Engine or EngineParams
        An engine with ``[combustion]``, ``[intake]``, ``[friction]`` (``[fuel]``,
        ``[load]`` optional), or parameters already built.
    inputs : EngineInputs
    t_end : float
        s, > 0.
    realization : {"b", "a", "mvem"}, optional
        Default ``"b"`` (or the parameters' own).
    x0 : array_like, shape (4,), optional
        ``[P_man, theta, omega, m_ff]``; default the mean-value steady state at the initial
        throttle (:func:`steady_state`) with ``theta = 0``.
    start : {"mean-value", "settled"}
        Without ``x0``: start from the mean-value steady state at the initial inputs, or
        from the cycle-resolved periodic state of those inputs held (no start-up
        transient; :mod:`fpem.engine.march.periodic`).  ``EngineResult.start`` says which
        (``"given"`` with ``x0``); ``info["settled"]`` has the search's figures.
    step_deg : float
        Crank-angle grid step, deg CA; must divide 720.
    segment_deg : float, optional
        Length of one segment, deg CA (a multiple of ``step_deg``).  The step march: default
        46080 (64 cycles; at most 23040 steps: 16 cycles on a 0.5 deg grid), each segment
        cut to the whole cycles the run still needs at its first node's speed (the result
        does not depend on it beyond rounding; ``info["segment_steps"]`` has the steps of
        each segment the run took, ``info["segment_deg"]`` the setting); the
        sweeps: default 2880 (four cycles), 720 with ``charge="quasi-steady"`` (its charge
        follows the speed at every node, which slows the sweeps' contraction at idle).
    rtol : float
        Convergence: of each node's corrections in the step march (largest relative change
        of energy and manifold pressure, and of the step's time; a node is kept after one
        evaluation when the next correction's predicted change is below half of it,
        :func:`fpem.engine.march.kernels.step_kernel._next_change`), of the fixed-point sweeps
        otherwise (of speed and manifold pressure, and of time relative to the segment's
        duration).
    march : {"step", "sweeps"}, optional
        ``"step"``: node by node, fourth-order Adams-Moulton (:mod:`fpem.engine.march.
        kernels.step_kernel`; the compiled kernels only; realizations a and MVEM through
        :mod:`fpem.engine.march.mean_step`; a Python callable of an input is called from it,
        :mod:`fpem.engine.march.kernels.input_calls`); ``"sweeps"``: fixed-point sweeps of each
        segment on the centred four-point rule (numpy's with a callable input).  Default:
        the step march, or the numpy sweeps with the compiled kernels off
        (``FPEM_COMPILED=0``).  ``info["march"]`` says which ran; the two agree within the grid error
        (docs/performance.md).
    max_sweeps : int
        The most corrections of one node on the step march (about 1.02 are taken on the
        users' workload), the most sweeps of one segment on the sweeps; beyond them a
        RuntimeError says where.
    forces : {"table", "direct"}
        ``"table"``: the pressure shapes at the grid nodes from per-run tables when the
        spark does not vary; ``"direct"``: the shapes evaluated at every sweep (slower, same
        values; always so for a varying spark).
    charge : {"conserved", "quasi-steady"}
        Realization b: each cylinder traps the port flow of its induction interval (air
        conserved, :mod:`fpem.engine.march.cycle_forcing`), or the charge the current state traps
        at steady state (the charge of :func:`fpem.engine.march.equations.rhs`).
    min_speed : float
        rad/s; below it the run stops with :class:`EngineStallError`.
    progress : bool
        Print progress to stderr.
    grid_error : bool, optional
        Also run on half the step and put the estimate of this run's grid error into
        ``info["grid_error"]`` (:mod:`fpem.engine.march.grid_error`; about twice the cost).
        Default: off, or on inside ``with fpem.engine.march.grid_error.requested():``.

    Returns
    -------
    EngineResult

    Raises
    ------
    ValueError
        Bad arguments (throttle out of range, unknown realization, bad grid, ...).
    EngineStallError
        The speed fell below ``min_speed``.
    ManifoldPressureError
        The sweeps drove the manifold pressure to zero or below on every retry of a
        segment (the message names the value, where, and what to change).
    RuntimeError
        A segment did not converge in ``max_sweeps`` sweeps.
    """
    wall0 = _time.perf_counter()
    grid_steps(step_deg)                             # checked before any work
    check_settings(rtol, max_sweeps, min_speed)
    params = _engine_params(engine, realization)
    if start not in periodic.START_MODES or (start == "settled" and x0 is not None):
        raise ValueError(f"start: one of {', '.join(periodic.START_MODES)} (and 'settled' "
                         f"without x0: it finds its own), got {start!r}")
    start = "given" if x0 is not None else start
    x0 = _checked_start(params, inputs, t_end, x0, forces, min_speed)
    first_step = math.radians(step_deg) / float(x0[2])
    if t_end < first_step:
        # the march keeps the nodes up to t_end: the start's alone, silently, before
        raise ValueError(f"t_end: {t_end:g} s is shorter than the grid's first step "
                         f"({step_deg:g} deg at {float(x0[2]):.1f} rad/s: "
                         f"{first_step:.3g} s); ask for a longer run or a finer step_deg")
    if segment_deg is not None:
        segment_steps(segment_deg, step_deg)          # checked before any work
    if charge not in CHARGE_MODES:
        raise ValueError(f"charge: one of {', '.join(CHARGE_MODES)}, got {charge!r}")
    if march is not None and march not in MARCHES:
        raise ValueError(f"march: one of {', '.join(MARCHES)} (or None: the step march where "
                         f"it runs), got {march!r}")
    settled = None
    if start == "settled":
        x0, settled = _settled_start(params, inputs, x0, step_deg, charge, forces, rtol,
                                     max_sweeps, min_speed, march)
    run = _make_run(params, inputs, x0, step_deg, charge, forces, t_end, rtol, max_sweeps,
                    min_speed, march)
    march = "step" if run.step else "sweeps"
    if segment_deg is None:
        segment_deg = min(STEP_SEGMENT_DEG, STEP_SEGMENT_STEPS * step_deg) if run.step else \
            720.0 if charge == "quasi-steady" else 2880.0
    seg_n = segment_steps(segment_deg, step_deg)
    if settled is not None and settled.get("cycles") is not None:
        run.forcing.restart(settled.pop("cycles"))
    n_seg, sweeps_total = _sweep_segments(run, x0, seg_n, progress, wall0)
    wall = _time.perf_counter() - wall0
    if run.step:        # one pass over each segment; its count is of evaluations
        evaluations, sweeps_total = sweeps_total, n_seg
    info = dict(step_deg=step_deg, segment_deg=segment_deg, rtol=rtol, segments=n_seg,
                segment_steps=run.segment_steps,
                sweeps=sweeps_total, mean_sweeps=sweeps_total / max(n_seg, 1),
                wall_time_s=wall, forces="direct" if run.forcing.direct else "table",
                charge=charge if params.realization == "b" else "quasi-steady",
                misfire=inputs.misfire, x0=x0.tolist(), start=start, settled=settled,
                integrator=("crank-angle steps, 4th-order Adams-Moulton" if run.step else
                            "crank-angle segments, fixed-point sweeps, 4th-order quadrature"),
                march=march,
                evaluations_per_node=(evaluations / max(sum(v.size for v in run.rec["t"]), 1)
                                      if run.step else None),
                sweeps_compiled=run.compiled is not None)
    result = _assemble_result(run, info)
    if grid_error or (grid_error is None and grid_errors.is_requested()):
        # the same start: the given or mean-value state, or the settled one found anew on
        # the half step (its latched cycles are the grid's)
        settled_start = start == "settled"
        result.info["grid_error"] = _half_step_error(
            result, params, inputs, t_end, dict(
                x0=None if settled_start else x0, start="settled" if settled_start else
                "mean-value", step_deg=0.5 * step_deg, segment_deg=segment_deg, rtol=rtol,
                max_sweeps=max_sweeps, forces=forces, min_speed=min_speed, charge=charge,
                progress=progress, grid_error=False, march=march))
    return result


def check_settings(rtol: float, max_sweeps: int, min_speed: float) -> None:
    """ValueError naming the first of the march's settings out of its range (``rtol`` 0
    or below ran every node to ``max_sweeps`` corrections and failed with "did not
    converge"; a negative ``min_speed`` never detected a stall)."""
    if not (isinstance(rtol, (int, float, np.floating)) and 0.0 < rtol < 1.0):
        raise ValueError(f"rtol: a relative tolerance in (0, 1), got {rtol!r} (the default "
                         "is 1e-7)")
    if isinstance(max_sweeps, (bool, np.bool_)) or not isinstance(
            max_sweeps, (int, np.integer)) or max_sweeps < 1:
        raise ValueError(f"max_sweeps: a whole number, at least 1, got {max_sweeps!r} (the "
                         "default is 40)")
    if not (isinstance(min_speed, (int, float, np.floating)) and 0.0 < min_speed
            < math.inf):
        raise ValueError(f"min_speed: a positive speed in rad/s, got {min_speed!r} (the "
                         "default is 2; the run stops as a stall below it)")


def _half_step_error(result, params, inputs, t_end, settings) -> dict:
    """``info["grid_error"]`` of ``result`` from the same run on half the step."""
    try:
        fine = simulate_engine(params, inputs, t_end, **settings)
    except EngineStallError as exc:            # only the finer run stalls
        return dict(step_deg=2.0 * settings["step_deg"], half_step_deg=settings["step_deg"],
                    half_step_stall_time=exc.time)
    return grid_errors.compare(result, fine)


def _make_run(params, inputs, x0, step_deg, charge, forces, t_end, rtol, max_sweeps,
              min_speed, march=None) -> Run:
    """The run's grid, forcing (gas forces of realization b, else the cycle-mean torques)
    and, when the run allows, the compiled kernels' data; the step march where it runs,
    unless ``march`` is ``"sweeps"`` (``"step"`` where it cannot run: ValueError)."""
    grid = _grid(params, float(x0[1]), step_deg)
    if params.realization == "b":
        forcing = GasForcing(params, inputs, grid, charge, x0, direct=forces == "direct")
    else:
        forcing = _MeanForcing(params, inputs, grid)
    run = Run(params, inputs, grid, forcing, t_end, rtol, max_sweeps, min_speed)
    steps = march != "sweeps"
    if isinstance(forcing, GasForcing) and forcing.mode == "conserved":
        run.compiled = segment_sweep.sweep_data(params, inputs, forcing, run.rel_step,
                                                run.slope_renewal, callables=steps)
    elif isinstance(forcing, GasForcing) and steps:
        # the quasi-steady charges (realization b's; a and MVEM below): compiled on the
        # step march only, their sweeps run on numpy
        run.compiled = segment_sweep.quasi_steady_data(params, inputs, forcing,
                                                       run.rel_step, run.slope_renewal)
    elif steps:
        run.compiled = mean_step.mean_data(params, inputs, run.rel_step, run.slope_renewal)
    if march == "step" and run.compiled is None:
        raise ValueError("march='step' needs the compiled kernels (they are off: "
                         "FPEM_COMPILED=0 or fpem.mechanism.tables.numpy_path)")
    if run.compiled is not None and steps:
        run.step = True
        run.step_kinks = np.zeros((4, 4))
    return run


def _settled_start(params, inputs, x_guess, step_deg, charge, forces, rtol, max_sweeps,
                   min_speed, march=None):
    """The periodic state of the inputs held at t = 0 (:func:`fpem.engine.march.periodic.
    settle`), each one-cycle map a fresh run's first 720 deg: ``(x0, info)``; the start's
    latched cycles (conserved charge) in ``info["cycles"]``."""
    held = periodic.held_inputs(inputs)
    n = segment_steps(720.0, step_deg)

    def advance(x0, cycles):
        run = _make_run(params, held, x0, step_deg, charge, forces, math.inf, rtol,
                        max_sweeps, min_speed, march)
        latches = isinstance(run.forcing, GasForcing) and run.forcing.mode == "conserved"
        if latches and cycles is not None:
            run.forcing.restart(cycles)
        e0 = 0.5 * run.inertia(np.zeros(1, np.intp))[0] * x0[2] ** 2
        if run.step:
            m, seg, (y_t, y_p, _, w, _), _, _ = _step_segment(run, 0, n, (0.0, x0[0], e0),
                                                              None)
        else:
            m, seg, (y_t, y_p, _, w, _), _ = _solve_segment(run, 0, n, (0.0, x0[0], e0),
                                                            None, None)
        if m != n:
            raise RuntimeError("start='settled': the sweeps of one cycle at the initial "
                               "inputs did not converge")
        run.forcing.commit(seg)
        y_m = run.fuel_film(y_p, w, x0[3], seg.get("inject"))[0]
        period = float(y_t[-1])
        x1 = np.array([y_p[-1], x0[1], w[-1], y_m[-1]])
        return x1, period, run.forcing.shifted_start(x1, period) if latches else None
    return periodic.settle(advance, x_guess, params.fuel.film_time_constant, tol=10.0 * rtol)


def _grid(params: EngineParams, theta0: float, step_deg: float) -> CrankGrid:
    """The run's crank-angle grid, kept on the parameters per start angle and step (runs
    from the same angle share it, and with it the gas forcing's tables: nothing writes
    into it); at most a few grids per parameters.  The compiled and the numpy path keep
    their own (their tables agree to rounding, not bit for bit)."""
    store = params.__dict__.setdefault("_cache", {}).setdefault("grids", {})
    key = (theta0, float(step_deg), tables.compiled_enabled())
    grid = store.get(key)
    if grid is None:
        grid = CrankGrid(params.engine, theta0, step_deg)
        if len(store) >= 8:
            del store[next(iter(store))]          # the oldest
        store[key] = grid
    return grid


def _engine_params(engine: Engine | EngineParams, realization: str | None) -> EngineParams:
    """The run's parameters: ``engine``'s own (with ``realization`` if given) or built."""
    if isinstance(engine, EngineParams):
        return engine if realization is None else engine.with_realization(realization)
    return EngineParams.from_engine(engine, realization or "b")


def _checked_start(params: EngineParams, inputs: EngineInputs, t_end: float, x0,
                   forces: str, min_speed: float) -> np.ndarray:
    """Check the run's arguments (ValueError naming the argument); the initial state x0,
    shape (4,) (default: the steady state at the initial throttle, ``theta = 0``)."""
    eng = params.engine
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end: must be positive and finite, got {t_end}")
    if forces not in ("table", "direct"):
        raise ValueError(f"forces: 'table' or 'direct', got {forces!r}")
    inputs.check_callables()
    if isinstance(inputs.throttle, ThrottleProfile):
        inputs.throttle.check_range(params.intake)
    else:
        times = np.linspace(0.0, t_end, 1001)
        thr = np.broadcast_to(np.asarray(inputs.throttle_deg(times), dtype=float), times.shape)
        k = airpath.throttle_outside(thr, params.intake)
        if k is not None:
            value = airpath.throttle_angle_text(thr[k])
            raise ValueError(f"throttle: {value} at t = {times[k]:g} s lies outside "
                             f"{airpath.throttle_range_text(params.intake)}")
    inputs.misfire.check(eng)
    params.spark_schedule(inputs)
    if x0 is None:
        x0 = default_start(params, inputs).state(0.0)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (4,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0: [P_man, theta, omega, m_ff] of finite numbers, got {x0!r}")
    if not (x0[0] > 0 and x0[2] > min_speed and x0[3] >= 0):
        raise ValueError(f"x0: needs P_man > 0, omega > {min_speed} rad/s, m_ff >= 0, got {x0}")
    return x0


def _sweep_segments(run: Run, x0: np.ndarray, seg_n: int, progress: bool,
                    wall0: float) -> tuple[int, int]:
    """March segment by segment from ``x0`` to ``t_end``, recording into ``run.rec``.

    Returns ``(segments, sweeps in total)``.
    """
    grid, t_end = run.grid, run.t_end
    t0, p0, m0 = 0.0, x0[0], x0[3]
    i0 = 0
    j0 = grid.inertia[0] if not run.mvem else run.params.mean_inertia
    e0 = 0.5 * j0 * x0[2] ** 2
    prev = prev_prev = None          # the last two segments' (t, P_man, E)
    sweeps_total = 0
    last_report = wall0
    hist = None                      # the step march: the last segment's last five nodes
    w0 = float(x0[2])                # the speed at the segment's first node
    while True:
        if run.step:
            n_step = _step_nodes(run, seg_n, t0, w0)
            n, seg, out, sweeps, hist = _step_segment(run, i0, n_step, (t0, p0, e0), hist)
        else:
            n, seg, out, sweeps = _solve_segment(run, i0, seg_n, (t0, p0, e0), prev,
                                                 prev_prev)
        y_t, y_p, y_e, w, tau = out
        done = y_t[-1] >= t_end
        if done and not run.step and isinstance(run.forcing, GasForcing):
            # the cycles closing after the first node at or past t_end are not the run's
            # (the sweeps' nodes there hold the energy at min_speed); the step march drops
            # them itself
            run.forcing.drop_events_after(seg, int(np.searchsorted(y_t, t_end, side="left")))
        run.forcing.commit(seg)
        sweeps_total += sweeps
        run.segment_steps.append(int(n))
        y_m, m_ao, m_fo = run.fuel_film(y_p, w, m0, seg.get("inject"))
        keep = slice(0, n)
        if done:
            last = int(np.searchsorted(y_t, t_end, side="right"))
            keep = slice(0, max(last, 1))
        run.record(seg, seg["idx"], keep, y_t, y_p, w, y_m, tau, m_ao, m_fo)
        if done:
            return len(run.segment_steps), sweeps_total
        if n == seg_n:
            prev_prev, prev = prev, (y_t, y_p, y_e)
        else:
            prev = prev_prev = None           # a shortened segment: no increments to reuse
        t0, p0, e0, m0, w0 = y_t[-1], y_p[-1], y_e[-1], y_m[-1], w[-1]
        if isinstance(run.forcing, GasForcing):
            run.forcing.w_before = float(w[n - 1])    # the events' node -1 (both marches)
        i0 += n
        if progress and _time.perf_counter() - last_report > 2.0:
            last_report = _time.perf_counter()
            print(f"  simulate_engine[{run.params.realization}]: t = {t0:.2f} / {t_end:g} s, "
                  f"omega = {w[-1]:.1f} rad/s", file=sys.stderr, flush=True)


def _step_nodes(run: Run, seg_n: int, t0: float, w0: float) -> int:
    """The step march's segment from time ``t0`` at speed ``w0``: ``seg_n`` steps, or
    fewer when the run ends sooner: the whole cycles that hold the steps to ``t_end`` at
    that speed, and a tenth more (``_STEP_MARGIN``; an engine that speeds up gets another
    segment).  A segment's tables are built for all its nodes, so a 0.3 s run on a segment
    of 64 cycles cost 1.6 times one of 16 (measured)."""
    grid = run.grid
    steps = (run.t_end - t0) * w0 / grid.h * _STEP_MARGIN
    if not steps < seg_n:                         # (also an infinite t_end)
        return seg_n
    return min(seg_n, max(1, math.ceil(steps / grid.n)) * grid.n)


def _cannot_go_on(exc, tried: str, run: Run, start, inertia) -> ManifoldPressureError:
    """``exc``, a non-positive manifold pressure, with where the run stopped and what to
    change (``tried``: what was tried before giving up)."""
    return ManifoldPressureError(
        f"{exc}{tried}: the run cannot go on from t = {start[0]:.4f} s (omega = "
        f"{math.sqrt(2.0 * start[2] / inertia[0]):.1f} rad/s, P_man = {start[1]:.0f} Pa); "
        f"try a finer step_deg (now {math.degrees(run.grid.h):g}), or inputs the engine can "
        "follow there (a throttle or load that keeps it running)",
        pressure=exc.pressure, time=exc.time)


def _segment_data(run: Run, i0: int, n: int):
    """The segment of ``n`` steps from node ``i0``: ``(seg, theta, inertia)``."""
    grid = run.grid
    idx = i0 + np.arange(n + 1)
    theta = grid.theta(idx)
    j, inertia, e_min = run.rows(i0, n + 1)
    seg = run.forcing.segment(idx, theta, j)
    seg["idx"], seg["e_min"] = idx, e_min
    if grid.gravity_torque is not None and "g0" in seg:
        # [world] gravity: the weights' work per angle joins the gas forcing's constant
        # term of dE/dtheta (both marches read it; a new array: the rows are shared)
        seg["g0"] = seg["g0"] + grid.gravity_torque[j]
    return seg, theta, inertia


def _step_segment(run: Run, i0: int, n: int, start, hist):
    """The step march on the segment of ``n`` steps from node ``i0`` (at least four at the
    run's start): ``(n, seg, (t, P_man, E, omega, tau), evaluations, history)``.  The march
    is deterministic: a stall or a non-positive pressure is raised as found."""
    seg, theta, inertia = _segment_data(run, i0, n)
    step = mean_step.march if isinstance(run.compiled, mean_step.MeanData) else \
        segment_sweep.march
    try:
        y_t, y_p, y_e, w, tau, evals, der = step(run, run.compiled, seg, theta, inertia,
                                                 start, hist, run.step_kinks)
    except ManifoldPressureError as exc:
        raise _cannot_go_on(exc, "", run, start, inertia) from None
    return n, seg, (y_t, y_p, y_e, w, tau), evals, np.vstack([der[:, n - 4:], tau[None, n - 4:]])


def _solve_segment(run: Run, i0: int, n: int, start, prev, prev_prev):
    """Converge the segment of ``n`` steps from node ``i0``: ``(n, seg, (t, P_man, E,
    omega, tau), sweeps)``.

    The extrapolated guess can lie far off after a sharp speed reversal and lead the sweeps
    astray; a true stall or failure shows again from the constant-speed guess.  When that
    fails too, the segment is tried in halves down to four steps (a long segment on overrun
    can see the sweeps' early speeds cut the fuel of every cycle, :mod:`fpem.engine.
    fuel_cutoff`, and stall before the later sweeps resume it); a true stall shows there
    again.  Below one cycle too: a segment whose nodes past ``t_end`` crawl through a stall
    (their energy held at ``min_speed``) may not converge as a whole, and before issue 23
    a run that ended 2-60 ms before a stall failed that way (thesis_i4 with a 0.04 kg m^2
    flywheel on overrun, docs/plausibility.md); in halves it reaches ``t_end``.
    """
    min_n = 4
    while True:
        seg, theta, inertia = _segment_data(run, i0, n)
        guesses = [(prev, prev_prev)] if prev is not None else []
        guesses.append((None, None))
        for k, (d1, d2) in enumerate(guesses):
            guess = run.first_guess(theta, inertia, start, d1, d2)
            try:
                *out, sweeps = run.solve(seg, theta, inertia, start, guess)
                return n, seg, out, sweeps
            except ManifoldPressureError as exc:      # retried like a stall, then explained
                if k == len(guesses) - 1 and n // 2 < min_n:
                    raise _cannot_go_on(exc, ", also from a constant-speed guess and on a "
                                        "segment of one cycle", run, start, inertia) from None
            except (EngineStallError, RuntimeError):
                if k == len(guesses) - 1 and n // 2 < min_n:
                    raise
        n //= 2
        prev = prev_prev = None


def _assemble_result(run: Run, info: dict) -> EngineResult:
    """The :class:`EngineResult` of the recorded nodes."""
    params, inputs, grid = run.params, run.inputs, run.grid
    eng = params.engine
    cat = {k: (np.concatenate(v) if v else None) for k, v in run.rec.items()}
    theta_all = grid.theta(cat["idx"])
    pressure = force_scale = imep = imep_time = None
    ti = tp = None
    tau_n = cat["tau"]
    if params.realization == "b":
        pressure = cat["pres"]
        # the piston force is the result's, from the pressure when first read
        force_scale = (params.pressure_model.parameters.crankcase_pressure,
                       params.pressure_model.piston_area)
        imep, imep_time = _cycle_imep(eng, params, grid, cat["idx"], cat["t"], pressure)
    else:
        ti, tp = cat["ti"], cat["tp"]
        tau_n = tau_n + ti - tp
    return EngineResult(
        realization=params.realization, engine=eng, time=cat["t"], crank_angle=theta_all,
        speed=cat["w"], manifold_pressure=cat["p"], fuel_film=cat["m"],
        throttle_deg=inputs.throttle_deg(cat["t"]),
        delivered_air_fuel_ratio=cat["mao"] / np.maximum(cat["mfo"], 1e-300),
        crank_torque=tau_n, indicated_torque=ti, pumping_torque=tp,
        cylinder_pressure=pressure, force_scale=force_scale, fired=cat["fired"],
        firing_angles=firing_angles(eng), cycle_imep=imep, cycle_firing_time=imep_time,
        info=info, port_air_mass_flow=cat["mao"], start=info["start"],
        cycles=run.forcing.cycle_table() if isinstance(run.forcing, GasForcing)
        and run.forcing.mode == "conserved" else None)
