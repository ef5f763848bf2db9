#!/usr/bin/env python
"""Wall time of the whole-engine FPEM against the reference simulators.

First, what users run (issue 23's workload; ``--users-only`` stops after it): thesis_i4 under
a square wave between the idle (75 rad/s) and the 150 rad/s throttles of ``fpem steady``
(:func:`fpem.engine.operating.steady.throttle_for_speed`), period 3 s, 6 s of engine time,
everything at its defaults (the default start, the 2 deg grid), each timed from the call to
the result:

U1. a fresh variant (``engine.with_changes(crankshaft={"inertia": 0.11})``, an ``Engine``
    given to :func:`simulate_engine`), one run; once with the process's table and start
    stores holding the base engine's (a variant of an engine already used, what a sweep or
    an identification sees after its first run), once with both emptied (the first run of
    a process: every table built); where a fresh variant's CPU goes (the step kernel, the
    other compiled calls, the Python around them: medians, with the real-time factors the
    compiled parts alone would give); and U1 again on the fixed-point sweeps
    (``march="sweeps"``, the march before the step march) with the ratio; and U1 with the
    square wave as a Python callable of time on both marches; and U1 on the 4 and 6 deg
    grids, with their errors against the 0.5 deg run;
U2. the same with ``start="settled"`` (the periodic state of the initial inputs);
U3. :func:`simulate_batch` of ``--users-batch`` (default 256; ``--quick``: 32) such
    variants, crank inertias spread evenly over +-10 % of the base's, given as ``Engine``
    objects, on one core: the aggregate real-time factor; and the same batch with
    ``workers=2`` (two processes), its ratio to one process and whether the results are
    identical (each timed three times, alternated: the best of each); the same two with
    ``keep=`` reducing each result to three numbers where it ran; and the one-core
    batch on the sweeps, with the ratio;
U4. beside them, labelled, the old easy case: one ``EngineParams`` shared, the start state
    computed outside the timing, a constant 150 rad/s throttle (the square wave too).

Each figure comes with the machine's load average.  Then, in one run on one core:

1. the full model (air path, fuel film, cylinder pressures, reduced mechanism; realization
   b) of ``thesis_i4`` for 10 s of engine time at the throttle whose steady state runs at
   150 rad/s, with :func:`fpem.engine.march.integrator.simulate_engine` at its defaults; best of
   ``--repeat`` runs; the steady-state initial condition is computed once before timing;
   and the same on the numpy sweeps (:func:`fpem.mechanism.tables.numpy_path`);
2. the same with the joint reactions (rod tensions, pin forces) evaluated at every node;
3. Pinocchio and MuJoCo driven by the same pressure-force law
   (:class:`fpem.engine.march.pressure_law.PressureForceLaw`, manifold pressure held at the steady value)
   at their accurate settings, RK4 with dt = 1e-5 s, timed over ``--ref-span`` seconds of
   engine time (best wall and CPU time of ``--ref-repeat`` runs) and scaled to 10 s (their
   cost per step is constant);
4. the FPEM mechanism alone driven by that law (:func:`fpem.engine.march.pressure_law.simulate_law`),
   and with the same classical RK4 at the same dt = 1e-5 s as the references
   (:func:`fpem.mechanism.simulation.simulate_mechanism_rk4`, compiled loop; the law's own
   cycle table, the speed-table load included): the like-for-like figure, with its ratio
   to MuJoCo's RK4 per step on CPU and wall time (target of issue 11: >= 20x);
5. ``--batch K`` (default 256) variants of the engine (crank inertia, rod length and
   throttle drawn at random around the base) for ``--t-end`` s with
   :func:`fpem.engine.march.batch.simulate_batch` (each member through ``simulate_engine`` in
   turn): the aggregate real-time factor (engine seconds per wall second; target of issue
   11: >= 5000x on one core), and the same members one by one over a sample of them; then
   K members of the base engine's own parameters (one EngineParams, the throttle drawn at
   random), which share the grid and the gas tables kept on the parameters.

``--step-deg`` sets the crank-angle grid of items 1, 2 and 5 (default 2, the integrator's
default; it must divide 720): docs/performance.md tabulates accuracy and speed against it.

The last line of the output reads exactly ``real-time factor: <number>`` (item 1).
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import fpem  # noqa: E402
from fpem.engine.commands.inputs import EngineInputs  # noqa: E402
from fpem.engine.march import grid_error, segment_sweep  # noqa: E402
from fpem.engine.march.integrator import simulate_engine  # noqa: E402
from fpem.engine.params import EngineParams  # noqa: E402
from fpem.engine.march.pressure_law import PressureForceLaw, simulate_law  # noqa: E402
from fpem.engine.operating.steady import steady_state, throttle_for_speed  # noqa: E402
from fpem.engine.march.batch import BatchMember, simulate_batch  # noqa: E402
from fpem.mechanism.simulation import simulate_mechanism_rk4  # noqa: E402


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


CPU = {}


def best_of(n, fn, key=None):
    """Best wall time of ``n`` calls (and the best CPU time of the ``n`` in ``CPU[key]``:
    on a loaded machine the two minima need not come from the same call)."""
    best, out = float("inf"), None
    for _ in range(n):
        c = time.process_time()
        t = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t
        cpu = time.process_time() - c
        best = min(best, wall)
        if key:
            CPU[key] = min(CPU.get(key, float("inf")), cpu)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default=str(ROOT / "models" / "engines" / "thesis_i4.toml"))
    ap.add_argument("--speed", type=float, default=150.0, help="target speed, rad/s")
    ap.add_argument("--t-end", type=float, default=10.0, help="engine time, s")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--ref-span", type=float, default=0.05,
                    help="engine time the references are timed over, s (scaled to --t-end)")
    ap.add_argument("--ref-repeat", type=int, default=3,
                    help="runs of each reference (best CPU and wall time)")
    ap.add_argument("--no-references", action="store_true")
    ap.add_argument("--batch", type=int, default=256, help="members of the batch (0: skip)")
    ap.add_argument("--users-batch", type=int, default=256,
                    help="variants of the users' batch U3 (default 256, the issue's workload)")
    ap.add_argument("--quick", action="store_true",
                    help="users' batch of 32 variants instead of --users-batch")
    ap.add_argument("--users-only", action="store_true",
                    help="stop after the users' workload (U1-U4)")
    ap.add_argument("--step-deg", type=float, default=2.0,
                    help="crank-angle grid of the full model and the batch, deg CA "
                         "(must divide 720; default 2)")
    args = ap.parse_args(argv)

    engine = fpem.load_engine(args.engine)
    users_rtf = users_figures(engine, args)
    if args.users_only:
        print(f"real-time factor: {users_rtf:.1f}")
        return 0
    params = EngineParams.from_engine(engine, "b")
    base = EngineInputs(throttle=0.0)
    thr = throttle_for_speed(params, base, args.speed)
    inputs = EngineInputs(throttle=thr)
    t = time.perf_counter()
    ss = steady_state(params, inputs)
    setup = time.perf_counter() - t
    x0 = ss.state(0.0)
    log(f"engine {engine.name}: throttle {thr:.3f} deg for {args.speed:g} rad/s "
        f"(steady state in {setup * 1e3:.0f} ms)")

    step = args.step_deg
    simulate_engine(params, inputs, 0.2, x0=x0, step_deg=step)        # warm-up
    log(f"FPEM full model, {args.t_end:g} s, best of {args.repeat} ...")
    wall, r = best_of(args.repeat, lambda: simulate_engine(params, inputs, args.t_end,
                                                                x0=x0, step_deg=step),
                      key="fpem")
    rtf = args.t_end / wall
    print(f"FPEM full model (realization b, {r.info['step_deg']:g} deg CA grid, "
          f"{r.info['segment_deg']:g} deg segments, rtol {r.info['rtol']:g}): "
          f"{args.t_end:g} s engine time in {wall:.3f} s wall, {r.time.size} nodes, "
          f"{r.info['mean_sweeps']:.2f} sweeps per segment; mean speed "
          f"{r.mean_speed(args.t_end / 2):.1f} rad/s, range {r.speed.min():.1f}.."
          f"{r.speed.max():.1f} rad/s; CPU time {CPU['fpem']:.3f} s "
          f"({args.t_end / CPU['fpem']:.0f}x real time on CPU time; machine load "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    from fpem.mechanism.tables import numpy_path
    with numpy_path():
        w_np, _ = best_of(args.repeat, lambda: simulate_engine(params, inputs, args.t_end,
                                                               x0=x0, step_deg=step),
                          key="numpy")
    print(f"  the same on the numpy sweeps (FPEM_COMPILED=0): {w_np:.3f} s wall, CPU time "
          f"{CPU['numpy']:.3f} s ({args.t_end / CPU['numpy']:.0f}x real time on CPU time); "
          f"compiled sweeps (info sweeps_compiled={r.info['sweeps_compiled']}) "
          f"{CPU['numpy'] / CPU['fpem']:.1f}x less CPU")
    wall_r, _ = best_of(args.repeat, lambda: simulate_engine(
        params, inputs, args.t_end, x0=x0, step_deg=step).rod_tension)
    print(f"  with joint reactions at every node: {wall_r:.3f} s wall "
          f"({args.t_end / wall_r:.0f}x real time)")
    for real in ("a", "mvem"):
        w_, ra = best_of(args.repeat, lambda: simulate_engine(params, inputs, args.t_end,
                                                                   x0=x0, realization=real),
                         key=real)
        best_of(args.repeat, lambda: simulate_engine(
            params, inputs, args.t_end, x0=x0, realization=real, march="sweeps"),
            key=real + "-sweeps")
        print(f"  realization {real}: {w_:.3f} s wall, CPU time {CPU[real]:.3f} s "
              f"({args.t_end / CPU[real]:.0f}x real time on CPU time, "
              f"{ra.info['march']} march); its numpy sweeps (march='sweeps') "
              f"{CPU[real + '-sweeps']:.3f} s CPU, {CPU[real + '-sweeps'] / CPU[real]:.1f}x more")

    law = PressureForceLaw(params, inputs, ss.manifold_pressure, ss.speed)
    w_law, tr = best_of(args.repeat, lambda: simulate_law(engine, law, 0.0, ss.speed,
                                                              args.t_end, step_deg=0.25))
    print(f"FPEM mechanism driven by the pressure-force law (0.25 deg CA grid): "
          f"{w_law:.3f} s wall for {args.t_end:g} s ({args.t_end / w_law:.0f}x real time)")

    dt = 1e-5
    law_rk4_span = min(args.t_end, 1.0)
    simulate_mechanism_rk4(engine, law, 0.0, ss.speed, 0.01, dt=dt, record_every=100)
    w_rk4, tr4 = best_of(args.repeat, lambda: simulate_mechanism_rk4(
        engine, law, 0.0, ss.speed, law_rk4_span, dt=dt, record_every=100), key="rk4")
    rk4_steps = law_rk4_span / dt
    rk4_us, rk4_cpu_us = w_rk4 / rk4_steps * 1e6, CPU["rk4"] / rk4_steps * 1e6
    print(f"FPEM mechanism, same law, classical RK4 dt = {dt:g} s ({tr4.info['loop']} loop, "
          f"best of {args.repeat}): {rk4_us:.3f} us per step wall, {rk4_cpu_us:.3f} us CPU, "
          f"{dt * 1e6 / rk4_us:.1f}x real time")

    if not args.no_references:
        from reference_sims import MujocoEngine, PinocchioEngine
        ref_steps = args.ref_span / dt
        for ref in (PinocchioEngine(engine), MujocoEngine(engine)):
            log(f"{ref.name}: RK4 dt = {dt:g} s over {args.ref_span:g} s, best of "
                f"{args.ref_repeat} ...")
            key = f"ref {ref.name}"
            w, traj = best_of(args.ref_repeat, lambda: ref.simulate(
                law, 0.0, ss.speed, args.ref_span, dt=dt, record_every=100), key=key)
            scaled = w * args.t_end / args.ref_span
            dev = float(np.max(np.abs(np.interp(traj.theta, tr.theta, tr.omega)
                                      - traj.omega)))
            us, cpu_us = w / ref_steps * 1e6, CPU[key] / ref_steps * 1e6
            print(f"{ref.name} (same law, RK4 dt = {dt:g} s): {w:.2f} s wall for "
                  f"{args.ref_span:g} s ({us:.0f} us per step wall, {cpu_us:.0f} us CPU), "
                  f"scaled to {args.t_end:g} s: {scaled:.1f} s = {args.t_end / scaled:.3f}x "
                  f"real time; FPEM full model is {scaled / wall:.0f}x faster, FPEM with the "
                  f"same law {scaled / w_law:.0f}x faster; speed difference to the FPEM "
                  f"{dev:.1e} rad/s")
            ratio, ratio_cpu = us / rk4_us, cpu_us / rk4_cpu_us
            print(f"  FPEM with the same law, RK4 and dt is {ratio_cpu:.0f}x faster than "
                  f"{ref.name}'s RK4 on CPU time ({ratio:.0f}x wall; target >= 20x: "
                  f"{'meets' if min(ratio, ratio_cpu) >= 20 else 'MISSES'}; load "
                  f"{os.getloadavg()[0]:.1f})")
    if args.batch:
        batch_figures(engine, thr, args)
    print(f"real-time factor: {rtf:.1f}")
    return 0


def load() -> str:
    """The machine's load average (1, 5, 15 min) and its cores."""
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} / {five:.2f} / {fifteen:.2f} on {os.cpu_count()} cores"


def _u1_split(engine, square, t_end: float, repeat: int, k: int) -> int:
    """Print where U1's CPU goes: the step kernel, the other compiled calls (fuel film,
    pressures, cycle work, the events' nodes) and the Python around them, each the median
    of ``repeat`` fresh variants (only the compiled calls are timed, thirteen a run, so the
    timing adds nothing measurable); returns the variants' counter ``k``."""
    from fpem.engine.march.kernels import segment_kernels, step_kernel, sweep_kernel
    spent: dict = {}
    # (before 25 Dec 2026 the fuel film and the cycle work were sweep_kernel's)
    after = segment_kernels if hasattr(segment_kernels, "fuel_film") else sweep_kernel
    wrapped = [(step_kernel, "march"), (step_kernel, "_due"), (segment_kernels, "pressures"),
               (after, "fuel_film"), (after, "cycle_work")]
    originals = [getattr(mod, name) for mod, name in wrapped]

    def timer(fn, name):
        def run(*a):
            c = time.process_time()
            try:
                return fn(*a)
            finally:
                spent[name] = spent.get(name, 0.0) + time.process_time() - c
        return run

    rows, nodes = [], 0
    try:
        for (mod, name), fn in zip(wrapped, originals):
            setattr(mod, name, timer(fn, name))
        for _ in range(repeat):
            k += 1
            variant = engine.with_changes(crankshaft={"inertia": 0.11 + 1e-6 * k})
            spent.clear()
            c = time.process_time()
            r = simulate_engine(variant, square, t_end)
            total = time.process_time() - c
            kernel = spent.get("march", 0.0)
            rows.append((total, kernel, sum(spent.values()) - kernel))
            nodes = r.time.size
    finally:
        for (mod, name), fn in zip(wrapped, originals):
            setattr(mod, name, fn)
    total, kernel, other = (float(v) for v in np.median(np.array(rows), axis=0))
    python = total - kernel - other
    print(f"  U1's CPU split (median of {repeat}): {total * 1e3:.2f} ms; the step kernel "
          f"{kernel * 1e3:.2f} ms ({kernel / total:.0%}, {kernel / nodes * 1e9:.0f} ns a node "
          f"of {nodes}), the other compiled calls {other * 1e3:.2f} ms ({other / total:.0%}), "
          f"Python {python * 1e3:.2f} ms ({python / total:.0%}); the kernel alone would run "
          f"{t_end / kernel:.0f}x real time, with the other compiled calls "
          f"{t_end / (kernel + other):.0f}x; {load()}")
    return k


#: U3's one-core and two-worker batches, each timed this many times, alternated (one pair
#: varied from 1.16x to 1.96x on the 2-core development host, 24 Dec; the best of each and
#: the pairs' median are printed)
BATCH_REPEAT = 5


def _summary(result):
    """U3's ``keep=``: what a design study keeps of a member (three numbers)."""
    return (result.mean_speed(0.0), float(result.speed.min()), float(result.speed.max()))


def _u1_callable(engine, square, t_end: float, repeat: int, k: int, timed, line) -> int:
    """U1 with the square wave given as a Python callable of time (``np.interp`` of the
    profile, as users write one): on the step march, which calls it once a node's
    evaluation (fpem/engine/march/kernels/input_calls.py), and on the numpy sweeps, which call it
    vectorized once a sweep; alternated, best CPU of each.  Returns the variant counter."""
    if "callables" not in inspect.signature(segment_sweep.input_tables).parameters:
        return k                      # (before 25 Dec 2026: callables ran the sweeps only)
    profile = square.throttle
    calls = EngineInputs(throttle=lambda t: profile(t))
    got = {None: [], "sweeps": []}
    for rep in range(repeat):
        for march in got:
            k += 1
            variant = engine.with_changes(crankshaft={"inertia": 0.11 + 1e-6 * k})
            got[march].append(timed(lambda: simulate_engine(variant, calls, t_end,
                                                            march=march))[:2])
    step, sweeps = min(got[None], key=lambda x: x[1]), min(got["sweeps"], key=lambda x: x[1])
    line(f"U1 the square wave as a Python callable (np.interp), step march (best CPU of "
         f"{repeat})", *step, t_end)
    line(f"U1 the same callable on the numpy sweeps (march='sweeps')", *sweeps, t_end,
         f": the step march {sweeps[1] / step[1]:.2f}x faster on CPU")
    return k


def _u1_coarse(engine, square, t_end: float, repeat: int, k: int, timed, line) -> int:
    """U1 on the 4 and 6 deg grids (``step_deg``), with each grid's error: the largest
    speed and manifold-pressure differences of the base variant's run from its 0.5 deg
    run, at the coarse run's node times (what a user trades for the speed)."""
    base = engine.with_changes(crankshaft={"inertia": 0.11})
    ref = simulate_engine(base, square, t_end, step_deg=0.5)
    for step in (4.0, 6.0):
        best = []
        for rep in range(repeat):
            k += 1
            variant = engine.with_changes(crankshaft={"inertia": 0.11 + 1e-6 * k})
            best.append(timed(lambda: simulate_engine(variant, square, t_end,
                                                      step_deg=step))[:2])
        # the differences at the coarse run's node times, as simulate_engine's grid_error
        diff = grid_error.compare(simulate_engine(base, square, t_end, step_deg=step), ref)
        line(f"U1 on step_deg={step:g} (best of {repeat})", *min(best), t_end,
             f"; against the 0.5 deg run: speed {diff['speed_difference']:.2g} rad/s, "
             f"manifold pressure {diff['manifold_pressure_difference']:.2g} Pa")
    return k


def users_figures(engine, args) -> float:
    """U1-U4 of the module docstring; returns U1's real-time factor (warm stores)."""
    from fpem.engine.commands.inputs import ThrottleProfile
    from fpem.engine.operating import steady
    from fpem.engine.march import cycle_forcing
    try:                     # (the code before issue 23 had no stores: "before" figures)
        from fpem.engine.cylinder import charge_tables
    except ImportError:
        charge_tables = None

    t_end, period = 6.0, 3.0
    params = EngineParams.from_engine(engine)
    base = EngineInputs(throttle=0.0)
    idle, high = (throttle_for_speed(params, base, w) for w in (75.0, 150.0))
    square = EngineInputs(throttle=ThrottleProfile.square_wave(idle, high, period, t_end))
    log(f"users' workload: square wave {idle:.3f} / {high:.3f} deg, period {period:g} s, "
        f"{t_end:g} s ...")
    simulate_engine(engine, square, 0.2)                 # compiled code loaded, stores filled

    def timed(fn):
        c, t = time.process_time(), time.perf_counter()
        out = fn()
        return time.perf_counter() - t, time.process_time() - c, out

    def line(label, wall, cpu, engine_time, extra=""):
        print(f"  {label}: {wall * 1e3:.1f} ms wall, {cpu * 1e3:.1f} ms CPU for "
              f"{engine_time:g} s: {engine_time / wall:.0f}x real time ({engine_time / cpu:.0f}x "
              f"on CPU){extra}; {load()}")
        return engine_time / wall

    print(f"users' workload (thesis_i4, square wave {idle:.2f} <-> {high:.2f} deg, period "
          f"{period:g} s, {t_end:g} s, defaults, timed from the call to the result):")
    inertia = engine.crankshaft.inertia
    rtf, made, k = [], [], 0
    for rep in range(max(3, args.repeat)):
        k += 1
        w_made, _, variant = timed(lambda: engine.with_changes(
            crankshaft={"inertia": 0.11 + 1e-6 * k}))
        made.append(w_made)
        wall, cpu, r = timed(lambda: simulate_engine(variant, square, t_end))
        rtf.append((wall, cpu))
    wall, cpu = min(rtf)
    kept = "tables and start kept for the base" if charge_tables else "no stores (the code " \
        "before issue 23)"
    out = line(f"U1 a fresh variant (crank inertia 0.11), {kept} (best of {len(rtf)})",
               wall, cpu, t_end,
               f", mean speed {r.mean_speed(0.0):.2f} rad/s")
    print(f"  U1's variant made by Engine.with_changes (before the call, not in U1's time; "
          f"best of {len(made)}): {min(made) * 1e3:.2f} ms, {min(made) / wall:.0%} of the run")
    if "march" in simulate_engine.__code__.co_varnames:     # (before: the sweeps alone)
        print(f"  U1's march: {r.info['march']}, {r.info['evaluations_per_node']:.2f} "
              "evaluations a node")
        if r.info["march"] == "step":
            k = _u1_split(engine, square, t_end, max(3, args.repeat), k)
        old = []
        for rep in range(max(3, args.repeat)):
            k += 1
            variant = engine.with_changes(crankshaft={"inertia": 0.11 + 1e-6 * k})
            old.append(timed(lambda: simulate_engine(variant, square, t_end,
                                                     march="sweeps"))[:2])
        w_old, c_old = min(old)
        line(f"U1 the same on the fixed-point sweeps (march='sweeps'; best of {len(old)})",
             w_old, c_old, t_end, f": the step march {w_old / wall:.2f}x faster")
        k = _u1_callable(engine, square, t_end, max(3, args.repeat), k, timed, line)
    k = _u1_coarse(engine, square, t_end, max(3, args.repeat), k, timed, line)
    cold = []
    for rep in range(max(3, args.repeat) if charge_tables else 0):
        k += 1
        variant = engine.with_changes(crankshaft={"inertia": 0.11 + 1e-6 * k})
        charge_tables.clear()
        steady._STARTS.clear()
        if hasattr(cycle_forcing, "clear_run_tables"):     # (before: no such store)
            cycle_forcing.clear_run_tables()
        cold.append(timed(lambda: simulate_engine(variant, square, t_end))[:2])
    if cold:
        line(f"U1 the same, the first run of a process (stores emptied, every table built; "
             f"best of {len(cold)})", *min(cold), t_end)
    settled = []
    for rep in range(max(3, args.repeat) if charge_tables else 0):
        k += 1
        variant = engine.with_changes(crankshaft={"inertia": 0.11 + 1e-6 * k})
        wall, cpu, r = timed(lambda: simulate_engine(variant, square, t_end, start="settled"))
        settled.append((wall, cpu))
    if settled:
        line(f"U2 a fresh variant, start='settled' ({r.info['settled']['cycles_marched']} "
             f"one-cycle marches to find it; best of {len(settled)})", *min(settled), t_end)
    n = 32 if args.quick else args.users_batch
    if n:
        members = [BatchMember(engine.with_changes(crankshaft={"inertia": float(j)}), square)
                   for j in np.linspace(0.9 * inertia, 1.1 * inertia, n)]
        log(f"U3 simulate_batch: {n} variants x {t_end:g} s, one core and workers=2 "
            f"alternated, best of {BATCH_REPEAT} each ...")
        one, two, one_k, two_k = [], [], [], []
        for _ in range(BATCH_REPEAT):
            # the last pair's results only: a process that holds every repeat's (2.6 GB at
            # the fifth pair) forks its workers ever slower (25 Dec: the pairs' ratios 1.49,
            # then 0.97, 1.03, 0.95, 0.94 with all held)
            res = res2 = None
            w_one, c_one, res = timed(lambda: simulate_batch(members, t_end))
            one.append((w_one, c_one))
            t0 = time.perf_counter()
            res2 = simulate_batch(members, t_end, workers=2)
            two.append(time.perf_counter() - t0)
            for held, kw in ((one_k, {}), (two_k, dict(workers=2))):
                t0 = time.perf_counter()
                reduced = simulate_batch(members, t_end, keep=_summary, **kw)
                held.append(time.perf_counter() - t0)
        wall, cpu = min(o[0] for o in one), min(o[1] for o in one)
        wall2 = min(two)
        speeds = [x.mean_speed(0.0) for x in res]
        if "march" in simulate_batch.__code__.co_varnames:
            w_old = timed(lambda: simulate_batch(members, t_end, march="sweeps"))[0]
            print(f"  U3 on the fixed-point sweeps (march='sweeps'): {w_old:.2f} s wall: "
                  f"aggregate {n * t_end / w_old:.0f}x real time; the step march "
                  f"{w_old / wall:.2f}x faster; {load()}")
        print(f"  U3 simulate_batch, {n} variants (crank inertia {0.9 * inertia:.3f}.."
              f"{1.1 * inertia:.3f} kg m^2), one core: {wall:.2f} s wall, {cpu:.2f} s CPU: "
              f"aggregate {n * t_end / wall:.0f}x real time ({n * t_end / cpu:.0f}x on CPU); "
              f"mean speeds {min(speeds):.2f}..{max(speeds):.2f} rad/s; {load()}")
        same = all(np.array_equal(a.speed, b.speed) for a, b in zip(res, res2))
        print(f"  U3 the same batch, workers=2 (two processes): {wall2:.2f} s wall: aggregate "
              f"{n * t_end / wall2:.0f}x real time, {wall / wall2:.2f}x one process "
              f"({os.cpu_count()} CPUs; results {'identical' if same else 'DIFFERENT'}; "
              f"the {BATCH_REPEAT} pairs' ratios "
              f"{', '.join(f'{o[0] / w2:.2f}' for o, w2 in zip(one, two))}, their median "
              f"{float(np.median([o[0] / w2 for o, w2 in zip(one, two)])):.2f}); {load()}")
        same = reduced == [_summary(x) for x in res]
        print(f"  U3 the same batch with keep= (three numbers a member, reduced where it ran): "
              f"one core {min(one_k):.2f} s wall, aggregate {n * t_end / min(one_k):.0f}x; "
              f"workers=2 {min(two_k):.2f} s, aggregate {n * t_end / min(two_k):.0f}x real "
              f"time, {min(one_k) / min(two_k):.2f}x one process with keep= and "
              f"{wall / min(two_k):.2f}x one process without (values "
              f"{'identical' if same else 'DIFFERENT'}; the pairs' ratios "
              f"{', '.join(f'{a / b:.2f}' for a, b in zip(one_k, two_k))}, their median "
              f"{float(np.median([a / b for a, b in zip(one_k, two_k)])):.2f}); {load()}")
    const = EngineInputs(throttle=high)
    x0 = steady_state(params, const).state(0.0)
    simulate_engine(params, const, 0.2, x0=x0)
    best = min(timed(lambda: simulate_engine(params, const, t_end, x0=x0))[:2]
               for _ in range(max(3, args.repeat)))
    line("U4 old case (labelled): one EngineParams shared, start given, constant 150 rad/s "
         "throttle", *best, t_end)
    x0 = steady_state(params, square).state(0.0)
    best = min(timed(lambda: simulate_engine(params, square, t_end, x0=x0))[:2]
               for _ in range(max(3, args.repeat)))
    line("U4 old case, the square wave: one EngineParams shared, start given", *best, t_end)
    return out


def batch_figures(engine, throttle, args) -> None:
    """Aggregate real-time factor of ``args.batch`` variants in one simulate_batch call."""
    rng = np.random.default_rng(0)
    members = []
    log(f"building {args.batch} variants (parameters and steady states) ...")
    for _ in range(args.batch):
        variant = engine.with_changes(
            crankshaft={"inertia": engine.crankshaft.inertia * float(rng.uniform(0.8, 1.2))},
            rod={"length": engine.cylinders[0].rod.length * float(rng.uniform(0.95, 1.05))})
        p = EngineParams.from_engine(variant, "b")
        inputs = EngineInputs(throttle=throttle * float(rng.uniform(0.97, 1.03)))
        members.append(BatchMember(p, inputs, steady_state(p, inputs).state(0.0)))
    step = args.step_deg
    simulate_batch(members[:2], 0.2, step_deg=step)                     # warm-up
    log(f"simulate_batch: {args.batch} members x {args.t_end:g} s, best of {args.repeat} ...")
    wall, res = best_of(args.repeat, lambda: simulate_batch(members, args.t_end,
                                                            step_deg=step), key="batch")
    sample = members[:: max(1, args.batch // 16)]
    w_alone, _ = best_of(1, lambda: [simulate_engine(m.engine, m.inputs, args.t_end, x0=m.x0,
                                                     step_deg=step) for m in sample])
    agg = args.batch * args.t_end / wall
    alone = len(sample) * args.t_end / w_alone
    speeds = [r.mean_speed(args.t_end / 2) for r in res]
    print(f"simulate_batch: {args.batch} variants x {args.t_end:g} s on the {step:g} deg CA "
          f"grid in {wall:.2f} s wall (CPU {CPU['batch']:.2f} s): aggregate {agg:.0f}x real "
          f"time on wall time, {args.batch * args.t_end / CPU['batch']:.0f}x on CPU time "
          f"(target >= 5000x: {'meets' if agg >= 5000 else 'MISSES'}; load "
          f"{os.getloadavg()[0]:.1f}); the same members one by one: "
          f"{alone:.0f}x real time (x{agg / alone:.2f}); mean speeds "
          f"{min(speeds):.1f}..{max(speeds):.1f} rad/s")
    base = EngineParams.from_engine(engine, "b")
    shared = []
    for _ in range(args.batch):
        inputs = EngineInputs(throttle=throttle * float(rng.uniform(0.97, 1.03)))
        shared.append(BatchMember(base, inputs, steady_state(base, inputs).state(0.0)))
    wall_s, _ = best_of(args.repeat, lambda: simulate_batch(shared, args.t_end, step_deg=step),
                        key="shared")
    print(f"simulate_batch, {args.batch} members sharing one EngineParams (throttles "
          f"+-3 %): {wall_s:.2f} s wall (CPU {CPU['shared']:.2f} s): aggregate "
          f"{args.batch * args.t_end / wall_s:.0f}x on wall time, "
          f"{args.batch * args.t_end / CPU['shared']:.0f}x on CPU time (load "
          f"{os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    sys.exit(main())
