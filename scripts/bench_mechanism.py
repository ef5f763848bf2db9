"""Benchmark: microseconds per state of the reduced mechanism, with MuJoCo in the same run.

Times, on one core, best of ``--repeat``:

- ``fpem.crank_acceleration`` and ``fpem.joint_reactions`` vectorized over 1e6 random states
  of an engine (default thesis_i4), compiled kernels and the numpy path;
- one state from Python, ``fpem.crank_acceleration(engine, 0.3, 117.0, 0.0, [0.0] * N)``;
- MuJoCo's bare ``mj_forward`` at consistent states (``bench_references.mujoco_kernel``),

and prints each figure against its target (issue 11: vectorized crank acceleration
<= 0.03 us/state and >= 150x mj_forward, joint reactions <= 0.08 us/state, one state
<= 1 us).

    python scripts/bench_mechanism.py [--engine FILE] [--states N] [--repeat R]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import timeit
from pathlib import Path

# one core: the target is per core; BLAS threads would only blur the figure
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import fpem  # noqa: E402
from fpem.mechanism.tables import numpy_path  # noqa: E402

#: issue 11's targets, us per state (one thread)
TARGETS = {"crank_acceleration": 0.03, "joint_reactions": 0.08, "one state": 1.0}
TARGET_MJ_RATIO = 150.0


def best_time(fn, repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls, s; the shortest CPU time goes to CPU_TIMES."""
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        start, cpu = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - start)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    CPU_TIMES.append(best_cpu)
    return best


CPU_TIMES: list[float] = []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", default=str(ROOT / "models/engines/thesis_i4.toml"))
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    engine = fpem.load_engine(args.engine)
    rng = np.random.default_rng(0)
    n = args.states
    theta = rng.uniform(0, 2 * np.pi, n)
    omega = rng.uniform(-400, 400, n)
    torque = rng.uniform(-200, 200, n)
    forces = rng.uniform(-2e3, 2e4, (n, engine.n_cylinders))
    fpem.crank_acceleration(engine, theta[:10], omega[:10], torque[:10], forces[:10])  # warm up
    fpem.joint_reactions(engine, theta[:10], omega[:10], torque[:10], forces[:10])
    zeros = [0.0] * engine.n_cylinders
    fpem.crank_acceleration(engine, 0.3, 117.0, 0.0, zeros)
    t_acc = best_time(lambda: fpem.crank_acceleration(engine, theta, omega, torque, forces),
                      args.repeat)
    t_rea = best_time(lambda: fpem.joint_reactions(engine, theta, omega, torque, forces),
                      args.repeat)
    calls = 100_000
    t_one = min(timeit.repeat(lambda: fpem.crank_acceleration(engine, 0.3, 117.0, 0.0, zeros),
                              number=calls, repeat=args.repeat)) / calls
    cpu_one = min(timeit.repeat(lambda: fpem.crank_acceleration(engine, 0.3, 117.0, 0.0,
                                                                zeros),
                                number=calls, repeat=args.repeat,
                                timer=time.process_time)) / calls
    with numpy_path():
        m = min(n, 200_000)
        np_acc = best_time(lambda: fpem.crank_acceleration(engine, theta[:m], omega[:m],
                                                           torque[:m], forces[:m]),
                           args.repeat) / m
        np_rea = best_time(lambda: fpem.joint_reactions(engine, theta[:m], omega[:m],
                                                        torque[:m], forces[:m]),
                           args.repeat) / m
        np_one = min(timeit.repeat(lambda: fpem.crank_acceleration(engine, 0.3, 117.0, 0.0,
                                                                   zeros),
                                   number=calls // 10, repeat=args.repeat)) / (calls // 10)
    from bench_references import mujoco_kernel
    k = min(n, 2000)
    mj = mujoco_kernel(engine, theta[:k], omega[:k], torque[:k], forces[:k], args.repeat,
                       with_public=False)[0]
    print(f"engine: {engine.name} ({engine.n_cylinders} cylinders), {n:,} states, "
          f"best of {args.repeat}, one thread; {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f} (timings on a loaded machine are upper bounds)")
    print(f"{'MuJoCo mj_forward (kernel)':28s} {mj:8.4f} us/state")
    cpu = {"crank_acceleration": CPU_TIMES[0] / n, "joint_reactions": CPU_TIMES[1] / n,
           "one state": cpu_one}
    for name, t, t_np in (("crank_acceleration", t_acc / n, np_acc),
                          ("joint_reactions", t_rea / n, np_rea),
                          ("one state", t_one, np_one)):
        us = t * 1e6
        target = TARGETS[name]
        verdict = "meets" if us <= target else "MISSES"
        print(f"{name:28s} {us:8.4f} us/state wall, {cpu[name] * 1e6:.4f} CPU  ({verdict} "
              f"the {target} us target on wall time; {mj / us:6.1f}x mj_forward; numpy "
              f"path {t_np * 1e6:.4f} us, x{t_np / t:.1f})")
    ratio = mj / (t_acc / n * 1e6)
    print(f"vectorized crank_acceleration is {ratio:.0f}x faster than mj_forward per state "
          f"(target >= {TARGET_MJ_RATIO:.0f}x: {'meets' if ratio >= TARGET_MJ_RATIO else 'MISSES'})")
    # what merely allocating and writing joint_reactions' outputs costs (first touch of fresh
    # pages), measured the same way: the part of its figure no formulation can remove
    n_out = 7 * engine.n_cylinders + 3          # pin, crank pin (x2 each), side, tension, axial
    out_bytes = 8 * n_out                       # + bearing (2) + acceleration (1), per state

    def write_outputs():
        for shape in ((2, engine.n_cylinders, n), (2, engine.n_cylinders, n),
                      (engine.n_cylinders, n), (engine.n_cylinders, n),
                      (engine.n_cylinders, n), (2, n), (n,)):
            np.empty(shape).fill(1.0)
    t_out = best_time(write_outputs, args.repeat)
    print(f"{'  of which outputs':28s} {t_out / n * 1e6:8.4f} us/state  (allocating and "
          f"writing {out_bytes} bytes per state)")


if __name__ == "__main__":
    main()
