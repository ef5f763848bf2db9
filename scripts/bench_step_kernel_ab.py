#!/usr/bin/env python
"""A/B of the step march's kernel in one process: this checkout's
``fpem/engine/march/kernels/step_kernel.py`` (A) against an edited copy (B).

    python scripts/bench_step_kernel_ab.py /tmp/step_kernel_variant.py [--repeat 30]

The users' workload's U1 (thesis_i4, a fresh crank-inertia variant, 6 s of the square
wave between the 75 and 150 rad/s throttles, defaults) runs once with A while its
segment calls are captured; then both kernels replay those calls, alternated, and the
script prints B's time over A's (median and quartiles of the repeats), each side's
evaluations, whether B gives the same bits, and its largest relative difference.

B is loaded as a module of its own from the file, so it may change only what
``step_kernel.py`` itself defines; its imports are this checkout's.  B gets a copy of
each argument, with the slot scratch ``base`` given four rows more than A's, so a variant
may keep more per slot.

Read the ratio with its spread: the two kernels' machine code lies at different addresses
in each process, and identical kernels read anywhere from 0.63 to 1.20 here within an
hour (25 Dec 2026, the 2-core KVM host).  Run it in several processes and take the median
of their medians; a change below about 5 % does not show.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import fpem  # noqa: E402
from fpem.engine import EngineInputs, ThrottleProfile, simulate_engine  # noqa: E402
from fpem.engine.march.kernels import step_kernel  # noqa: E402
from fpem.engine.operating.steady import throttle_for_speed  # noqa: E402
from fpem.engine.params import EngineParams  # noqa: E402

#: the march's arguments by name (the slot scratch is padded for B, the outputs compared)
_ARGS = step_kernel.march.py_func.__code__.co_varnames[
    :step_kernel.march.py_func.__code__.co_argcount]
_BASE, _INFO = _ARGS.index("base"), _ARGS.index("info")
_OUTPUTS = tuple(_ARGS.index(name) for name in ("y_t", "y_p", "y_e"))


def _variant(path: str, folder: Path):
    """``march`` of the file at ``path``, loaded as a module of its own from a copy in
    ``folder`` (numba's disk cache, keyed by the file's place, then holds nothing of
    another variant or module name: B is compiled afresh)."""
    source = Path(path)
    if not source.is_file():
        raise SystemExit(f"{path}: no such file (an edited copy of "
                         "fpem/engine/march/kernels/step_kernel.py)")
    copy = folder / "step_kernel_variant.py"
    copy.write_text(source.read_text())
    name = "fpem.engine.march.kernels._step_kernel_variant"
    spec = importlib.util.spec_from_file_location(name, copy)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    if not hasattr(module, "march"):
        raise SystemExit(f"{path}: defines no march")
    return module.march


def _captured_calls() -> tuple[list, int]:
    """U1's segment calls of ``step_kernel.march`` (copies of their arguments), and its
    nodes."""
    engine = fpem.load_engine(ROOT / "models" / "engines" / "thesis_i4.toml")
    params = EngineParams.from_engine(engine)
    idle, high = (throttle_for_speed(params, EngineInputs(throttle=0.0), w)
                  for w in (75.0, 150.0))
    square = EngineInputs(throttle=ThrottleProfile.square_wave(idle, high, 3.0, 6.0))
    march, calls = step_kernel.march, []

    def capture(*args):
        calls.append([a.copy() if isinstance(a, np.ndarray) else a for a in args])
        return march(*args)
    step_kernel.march = capture
    try:
        simulate_engine(engine, square, 0.2)       # the base's tables and start
        calls.clear()
        run = simulate_engine(engine.with_changes(crankshaft={"inertia": 0.1101}), square,
                              6.0)
    finally:
        step_kernel.march = march
    return calls, run.time.size


def _replay(march, calls, pad: int):
    """Every captured call on copies of its arguments: ``(seconds, evaluations, outputs)``
    (each call's solved nodes of ``y_t, y_p, y_e``)."""
    total, evals, outputs = 0.0, 0, []
    for call in calls:
        args = [a.copy() if isinstance(a, np.ndarray) else a for a in call]
        if pad:
            args[_BASE] = np.empty((args[_BASE].shape[0] + pad, args[_BASE].shape[1]))
        t0 = time.perf_counter()
        status, n_evals = march(*args)
        total += time.perf_counter() - t0
        if status != 0:
            raise SystemExit(f"a segment's march ended with status {status}")
        evals += n_evals
        last = int(args[_INFO][2]) + 1
        outputs.append([args[i][:last].copy() for i in _OUTPUTS])
    return total, evals, outputs


def _difference(out_a, out_b) -> tuple[bool, float]:
    """Whether B's solved nodes are A's bits, and their largest relative difference."""
    same, worst = True, 0.0
    for seg_a, seg_b in zip(out_a, out_b):
        for a, b in zip(seg_a, seg_b):
            if a.shape != b.shape:
                return False, float("inf")
            same = same and np.array_equal(a, b)
            worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300))))
    return same, worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variant", help="an edited copy of step_kernel.py")
    ap.add_argument("--repeat", type=int, default=30, help="replays of each kernel")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        return _compare(_variant(args.variant, Path(folder)), args.repeat)


def _compare(march_b, repeat: int) -> int:
    """Replay U1's segments on both kernels and print the comparison."""
    calls, nodes = _captured_calls()
    march_a = step_kernel.march
    _, evals_a, out_a = _replay(march_a, calls, 0)     # compiled and checked once each
    _, evals_b, out_b = _replay(march_b, calls, 4)
    same, worst = _difference(out_a, out_b)
    times = {"A": [], "B": []}
    for k in range(repeat):
        for side in ("AB" if k % 2 else "BA"):
            march, pad = (march_a, 0) if side == "A" else (march_b, 4)
            times[side].append(_replay(march, calls, pad)[0])
    ratio = np.array(times["B"]) / np.array(times["A"])
    q25, q50, q75 = np.quantile(ratio, [0.25, 0.5, 0.75])
    print(f"U1's march ({nodes} nodes, {len(calls)} segments): A best "
          f"{min(times['A']) * 1e3:.3f} ms ({min(times['A']) / nodes * 1e9:.0f} ns a node), "
          f"B best {min(times['B']) * 1e3:.3f} ms; B / A median {q50:.3f} "
          f"[quartiles {q25:.3f}, {q75:.3f}] of {repeat} alternated replays")
    print(f"evaluations A {evals_a}, B {evals_b}; B the same bits: {same}; largest relative "
          f"difference {worst:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
