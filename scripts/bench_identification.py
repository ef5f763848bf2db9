"""Identification on a 60 s log: wall time, evaluations, cost, recovered against true values.

    python scripts/bench_identification.py [--duration 60] [--methods nelder-mead,least-squares]

A 60 s tuning log (throttle square wave between idle, ~75 rad/s, and ~150 rad/s, period 8 s,
as Appendix A's) and a 30 s validation log (staircase) are simulated from the thesis
engine with changed parameters (the truth) and written as OBD-like logs with noise on;
``fpem.measurements.identification.identify`` then starts from the shipped values.  Each
method runs on the same logs.  The figures of merit are wall and CPU time against the log
duration (the identification has no MuJoCo counterpart to time it against).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import fpem  # noqa: E402
from fpem.engine import (EngineInputs, EngineParams, ThrottleProfile, simulate_engine,  # noqa: E402
                         throttle_for_speed)
from fpem.measurements.identification import engine_with, identify  # noqa: E402
from fpem.measurements.logs import read_log, write_log_csv  # noqa: E402
from fpem.measurements.simulated import obd_samples  # noqa: E402

TRUE = {"intake.discharge_coefficient": 0.35, "intake.idle_air_mass_flow": 1.4e-4,
        "friction.a0": 6.0e4, "friction.a1": 0.0035041, "friction.a2": 0.6,
        "friction.a3": 6.6e-6, "friction.a4": 4.3e-9}


def _log(engine, throttle, t_end, path, seed):
    params = EngineParams.from_engine(engine)
    inputs = EngineInputs(throttle=throttle)
    r = simulate_engine(params, inputs, t_end, step_deg=1.0)
    write_log_csv(path, obd_samples(r, params, inputs, noise=True,
                                    rng=np.random.default_rng(seed)))
    return read_log(path)


def run(duration: float = 60.0, methods=("nelder-mead", "least-squares"),
        max_evaluations: int = 400, progress: bool = True) -> dict:
    """The logs and one identification per method: ``{"logs": (tuning, validation, lo, hi,
    folder), method: (wall s, CPU s, Identification)}``."""
    i4 = fpem.load_engine(ROOT / "models/engines/thesis_i4.toml")
    true = engine_with(i4, TRUE)
    pt = EngineParams.from_engine(true)
    base = EngineInputs(throttle=0.0)
    lo, hi = (throttle_for_speed(pt, base, w) for w in (75.0, 145.0))
    d = Path(tempfile.mkdtemp(prefix="bench_identification."))
    tune = _log(true, ThrottleProfile.square_wave(lo, hi, 8.0, duration, ramp=0.5),
                duration, d / "tuning.csv", 1)
    val = _log(true, ThrottleProfile.staircase(list(np.linspace(lo, hi, 6)), 5.0, ramp=0.5),
               30.0, d / "validation.csv", 2)
    out = {"logs": (tune, val, lo, hi, d)}
    for method in methods:
        wall, cpu = time.perf_counter(), time.process_time()
        res = identify(i4, tune, validation_log=val, method=method,
                       max_evaluations=max_evaluations, progress=progress)
        out[method] = (time.perf_counter() - wall, time.process_time() - cpu, res)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--methods", default="nelder-mead,least-squares")
    ap.add_argument("--max-evaluations", type=int, default=400)
    args = ap.parse_args(argv)
    runs = run(args.duration, args.methods.split(","), args.max_evaluations)
    tune, val, lo, hi, d = runs.pop("logs")
    print(f"logs in {d}: tuning {tune.duration:.1f} s, validation {val.duration:.1f} s "
          f"(throttle {lo:.2f}..{hi:.2f} deg)")
    for method, (wall, cpu, res) in runs.items():
        print(f"\n== {method}: {wall:.1f} s wall, {cpu:.1f} s CPU for a {tune.duration:.0f} s "
              f"log ({cpu / tune.duration:.2f} s CPU per s of log; the machine is shared: CPU "
              f"time is the figure that carries over), {res.evaluations} evaluations")
        for s in res.steps:
            print(f"   {s.name}: cost {s.initial_cost:.4e} -> {s.cost:.4e}, {s.evaluations} "
                  f"evaluations, {s.wall_time_s:.1f} s ({s.message})")
        print(f"   {'parameter':32s} {'initial':>12s} {'identified':>12s} {'true':>12s} "
              f"{'std error':>11s}")
        for name, v in res.parameter_table().items():
            print(f"   {name:32s} {v['initial']:12.5g} {v['identified']:12.5g} "
                  f"{TRUE[name]:12.5g} {v.get('standard_error', float('nan')):11.3g}")
        for label, fit in res.fits.items():
            print(f"   fit {label}: " + ", ".join(
                f"{ch} rmse {e['rmse']:.4g} nrmse {e['nrmse']:.4f}" for ch, e in fit.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
