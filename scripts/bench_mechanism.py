"""Benchmark: microseconds per state of the vectorized reduced mechanism.

Times ``fpem.crank_acceleration`` and ``fpem.joint_reactions`` over 1e6 random states of an
engine (default thesis_i4) on one core and prints us/state against the 0.2 us target.

    python scripts/bench_mechanism.py [--engine FILE] [--states N] [--repeat R]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

# one core: the target is per core; BLAS threads would only blur the figure
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

import fpem  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TARGET_US = 0.2


def best_time(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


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
    t_acc = best_time(lambda: fpem.crank_acceleration(engine, theta, omega, torque, forces),
                      args.repeat)
    t_rea = best_time(lambda: fpem.joint_reactions(engine, theta, omega, torque, forces),
                      args.repeat)
    print(f"engine: {engine.name} ({engine.n_cylinders} cylinders), {n:,} states, "
          f"best of {args.repeat}, one thread")
    for name, t in (("crank_acceleration", t_acc), ("joint_reactions", t_rea)):
        us = t / n * 1e6
        verdict = "meets" if us <= TARGET_US else "misses"
        print(f"{name:20s} {us:8.4f} us/state  ({t:.3f} s total; {verdict} the "
              f"{TARGET_US} us target, x{TARGET_US / us:.2f})")
    # what merely allocating and writing joint_reactions' outputs costs (first touch of fresh
    # pages), measured the same way: the part of its figure no formulation can remove
    n_out = 6 * engine.n_cylinders + 3          # pin, crank pin (x2 each), side, tension, axial
    out_bytes = 8 * n_out                       # + bearing (2) + acceleration (1), per state

    def write_outputs():
        for shape in ((2, engine.n_cylinders, n), (2, engine.n_cylinders, n),
                      (engine.n_cylinders, n), (engine.n_cylinders, n),
                      (engine.n_cylinders, n), (2, n), (n,)):
            np.empty(shape).fill(1.0)
    t_out = best_time(write_outputs, args.repeat)
    print(f"{'  of which outputs':20s} {t_out / n * 1e6:8.4f} us/state  (allocating and "
          f"writing {out_bytes} bytes per state)")


if __name__ == "__main__":
    main()
