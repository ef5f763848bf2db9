#!/usr/bin/env python
"""The plausibility table of docs/plausibility.md, measured.

For each engine (default: thesis_i4 and thesis_lumped) prints the operating points of
``fpem steady`` at idle (75 rad/s) and 150 rad/s (:func:`fpem.engine.operating_point.operating_point`)
and the lowest manifold pressure on overrun in the ``large-steps`` throttle staircase
(75 -> 250 -> 75 -> 300 -> 75 rad/s, 4 s per level; the throttle closes from 300 rad/s).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fpem.definition import load_engine  # noqa: E402
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, ThrottleProfile  # noqa: E402
from fpem.engine.march.integrator import simulate_engine  # noqa: E402
from fpem.engine.operating_point import operating_point  # noqa: E402
from fpem.engine.params import EngineParams  # noqa: E402
from fpem.engine.operating.steady import throttle_for_speed  # noqa: E402


def overrun_pressure(params: EngineParams) -> str:
    """Lowest manifold pressure of the large-steps staircase after the throttle closes."""
    base = EngineInputs(throttle=0.0)
    levels = [throttle_for_speed(params, base, w) for w in (75.0, 250.0, 75.0, 300.0, 75.0)]
    thr = ThrottleProfile.staircase(levels, 4.0, ramp=0.1)
    try:
        r = simulate_engine(params, EngineInputs(throttle=thr), 20.0)
    except EngineStallError as exc:
        return f"the engine stalls at t = {exc.time:.2f} s"
    return f"{r.manifold_pressure[r.time > 4.0].min() / 1e3:.1f} kPa"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("engines", nargs="*", default=["thesis_i4", "thesis_lumped"])
    args = ap.parse_args(argv)
    for name in args.engines:
        t0 = time.perf_counter()
        params = EngineParams.from_engine(load_engine(ROOT / "models" / "engines" / f"{name}.toml"))
        idle, part = (operating_point(params, w) for w in (75.0, 150.0))
        low = overrun_pressure(params)
        print(f"{name}:")
        print(f"  manifold pressure idle / 150 rad/s: {idle.manifold_pressure / 1e3:.1f} / "
              f"{part.manifold_pressure / 1e3:.1f} kPa")
        print(f"  air flow at idle: {idle.air_mass_flow * 1e3:.2f} g/s")
        print(f"  gross indicated efficiency idle / 150 rad/s: {100 * idle.indicated_efficiency:.1f}"
              f" / {100 * part.indicated_efficiency:.1f} %")
        print(f"  peak cylinder pressure idle: {idle.peak_pressure / 1e5:.1f} bar at "
              f"{idle.peak_pressure_deg:.1f} deg ATDC (150 rad/s: {part.peak_pressure / 1e5:.1f} bar "
              f"at {part.peak_pressure_deg:.1f} deg)")
        print(f"  manifold pressure on overrun (large-steps): {low}")
        print(f"  idle speed: min {idle.speed_min_deg:.0f} deg, max {idle.speed_max_deg:.0f} deg "
              f"ATDC, {idle.speed_fluctuation:.2f} rad/s peak to peak")
        print(f"  spark idle / 150: {idle.spark_advance_deg:.1f} / {part.spark_advance_deg:.1f} "
              f"deg BTDC; residual fraction {100 * idle.residual_fraction:.1f} / "
              f"{100 * part.residual_fraction:.1f} %; load {idle.load_torque:.1f} / "
              f"{part.load_torque:.1f} N m ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
