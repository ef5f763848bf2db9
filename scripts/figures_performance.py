"""The blocks of figures of docs/performance.md (owned by scripts/docs_figures.py)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from fpem.definition import load_engine
from fpem.shipped import engines_dir

ROOT = Path(__file__).resolve().parent.parent


def _tip_in_order() -> str:
    """A sharp tip-in on thesis_i4 (idle, +25 deg in 10 ms at 0.5 s, 1 s) on the 1, 2, 4
    and 6 deg grids against the 0.5 deg run, at the coarse runs' node times (the 0.5 deg
    run interpolated linearly there), and the observed order of the manifold-pressure
    error, for the step march (the default) and the fixed-point sweeps, each against its
    own 0.5 deg run (tests/engine/march/test_integrator.py holds 1, 2, 4 deg)."""
    import math
    from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
    from fpem.engine.march.integrator import simulate_engine
    from fpem.engine.operating.steady import steady_state, throttle_for_speed
    from fpem.engine.params import EngineParams
    params = EngineParams.from_engine(load_engine(engines_dir() / "thesis_i4.toml"))
    idle = throttle_for_speed(params, EngineInputs(throttle=0.0), 75.0)
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, 0.5, 0.51, 1.0),
                                                   (idle, idle, idle + 25.0, idle + 25.0)))
    x0 = steady_state(params, inputs).state(0.0)
    rows = ["| march | `step_deg` | P_man error | speed error | observed order of P_man "
            "(from the step before) |", "|---|---:|---:|---:|---:|"]
    for march in ("step", "sweeps"):
        ref = simulate_engine(params, inputs, 1.0, x0=x0, step_deg=0.5, march=march)
        prev = None
        for step in (1.0, 2.0, 4.0, 6.0):
            r = simulate_engine(params, inputs, 1.0, x0=x0, step_deg=step, march=march)
            keep = r.time <= ref.time[-1]
            ep = float(np.max(np.abs(r.manifold_pressure[keep] - np.interp(
                r.time[keep], ref.time, ref.manifold_pressure))))
            ew = float(np.max(np.abs(r.speed[keep] - np.interp(r.time[keep], ref.time,
                                                               ref.speed))))
            order = "-" if prev is None else \
                f"{math.log(ep / prev[1]) / math.log(step / prev[0]):.2f}"
            name = f"{march}{' (default)' if march == 'step' else ''}" if prev is None else ""
            rows.append(f"| {name} | {step:g} | {ep:.3g} Pa | {ew:.2g} rad/s | {order} |")
            prev = (step, ep)
    return "\n".join(rows)


def _users_workload() -> str:
    """`python scripts/bench_engine.py --users-only` (issue 23's workload: U1-U4), its
    lines as printed."""
    import subprocess
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_engine.py"),
                          "--users-only"], capture_output=True, text=True, check=True)
    lines = [ln.strip() for ln in run.stdout.splitlines() if ln.strip().startswith("U")]
    return "\n".join(["```", *lines, "```"])


def _grid_step() -> str:
    """thesis_i4 for 10 s at its 150 rad/s throttle on the 2, 3, 4 and 6 deg grids: the
    largest speed, manifold-pressure and cycle-IMEP differences from the 0.5 deg run at
    rtol 1e-10 (its nodes include theirs: nothing interpolated), one run's CPU time, and a
    batch of 64 crank-inertia variants' aggregate on one core."""
    from fpem.engine.commands.inputs import EngineInputs
    from fpem.engine.march.batch import BatchMember, simulate_batch
    from fpem.engine.march.integrator import simulate_engine
    from fpem.engine.operating.steady import steady_state, throttle_for_speed
    from fpem.engine.params import EngineParams
    engine = load_engine(engines_dir() / "thesis_i4.toml")
    params = EngineParams.from_engine(engine)
    inputs = EngineInputs(throttle=throttle_for_speed(params, EngineInputs(throttle=0.0),
                                                      150.0))
    x0 = steady_state(params, inputs).state(0.0)
    ref = simulate_engine(params, inputs, 10.0, x0=x0, step_deg=0.5, rtol=1e-10)
    rows = ["| `step_deg` | speed | P_man | cycle IMEP | one run, CPU | 64 variants, "
            "aggregate on CPU |", "|---|---|---|---|---|---|"]
    inertia = engine.crankshaft.inertia
    members = [BatchMember(engine.with_changes(crankshaft={"inertia": float(j)}), inputs, x0)
               for j in np.linspace(0.9 * inertia, 1.1 * inertia, 64)]
    for step in (2.0, 3.0, 4.0, 6.0):
        r = simulate_engine(params, inputs, 10.0, x0=x0, step_deg=step)
        k = int(round(step / 0.5))
        n = min(r.time.size, (ref.time.size - 1) // k + 1)
        ew = float(np.max(np.abs(r.speed[:n] - ref.speed[::k][:n])))
        ep = float(np.max(np.abs(r.manifold_pressure[:n] - ref.manifold_pressure[::k][:n])))
        c = min(r.cycle_imep.shape[0], ref.cycle_imep.shape[0])
        ei = float(np.max(np.abs(r.cycle_imep[:c] - ref.cycle_imep[:c])))
        cpu = []
        for _ in range(3):
            c0 = time.process_time()
            simulate_engine(params, inputs, 10.0, x0=x0, step_deg=step)
            cpu.append(time.process_time() - c0)
        c0 = time.process_time()
        simulate_batch(members, 10.0, step_deg=step)
        batch_cpu = time.process_time() - c0
        rows.append(f"| {step:g}{' (default)' if step == 2.0 else ''} | {ew:.2g} rad/s "
                    f"({ew / np.max(ref.speed):.1g}) | {ep:.2g} Pa "
                    f"({ep / np.max(ref.manifold_pressure):.1g}) | {ei:.2g} Pa "
                    f"({ei / np.max(ref.cycle_imep):.1g}) | {min(cpu) * 1e3:.0f} ms "
                    f"({10.0 / min(cpu):.0f}x) | {64 * 10.0 / batch_cpu:.0f}x |")
    return "\n".join(rows)


def _startup() -> str:
    """Start-up with an empty and with a filled compile cache (`NUMBA_CACHE_DIR`, new
    processes): `import fpem`, `fpem simulate --scenario misfire-single`, `fpem validate`
    of thesis_i4."""
    import subprocess
    import tempfile
    rows = ["| | wall time | CPU time |", "|---|---|---|"]

    def run(args, env):
        t0 = time.perf_counter()
        before = os.times()
        subprocess.run([sys.executable, *args], env=env, check=True, capture_output=True)
        after = os.times()
        cpu = (after.children_user - before.children_user
               + after.children_system - before.children_system)
        return time.perf_counter() - t0, cpu

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "cache"))
        out = Path(tmp) / "out"
        cases = [("`python -c \"import fpem\"`", ["-c", "import fpem"], ("",)),
                 ("`fpem simulate --scenario misfire-single`",
                  ["-m", "fpem", "simulate", "--scenario", "misfire-single", "--out",
                   str(out / "sim")], ("cold", "warm")),
                 ("`fpem validate` (thesis_i4)",
                  ["-m", "fpem", "validate", "--out", str(out / "val")], ("cold", "warm"))]
        for label, args, states in cases:
            for state in states:
                if state == "cold":
                    env["NUMBA_CACHE_DIR"] = str(Path(tmp) / f"cache-{len(rows)}")
                wall, cpu = run(args, env)
                rows.append(f"| {label}{', ' + state if state else ''} | {wall:.1f} s | "
                            f"{cpu:.1f} s |")
    return "\n".join(rows)


def _bench_output() -> str:
    """`python scripts/bench_mechanism.py` and `python scripts/bench_engine.py --batch 64`:
    their output as printed (ratios against MuJoCo and Pinocchio measured in the same
    run)."""
    import subprocess
    out = []
    for args in (["bench_mechanism.py"], ["bench_engine.py", "--batch", "64"]):
        run = subprocess.run([sys.executable, str(ROOT / "scripts" / args[0]), *args[1:]],
                             capture_output=True, text=True, check=True)
        out += [f"$ python scripts/{' '.join(args)}", *run.stdout.rstrip().splitlines(), ""]
    return "\n".join(["```", *out[:-1], "```"])
