#!/usr/bin/env python
"""A synthetic logic-analyzer capture of any crank wheel (and its cam, if it has one).

Writes ``Time[s],crank,cam``: one row per level change, the crank's teeth as pulses of
``--pulse-us`` from each rising edge at the wheel's tooth angles, the cam's levels from the
wheel's ``cam_deg``.  The crank turns at a mean ``--speed`` with a ripple of
``--ripple`` twice a revolution (``dx/dt = w (1 + ripple sin(2 x + 1))``, x the wheel-cycle
angle), as compression makes it; it starts at wheel-cycle angle ``--start-deg``.  With it
`fpem wheel decode` can be tried on a wheel without a real capture (docs/measurements.md)::

    python scripts/synthetic_capture.py --wheel miata-nb --out nb.csv
    fpem wheel decode nb.csv --wheel miata-nb --cam-channel cam --out nb
"""

from __future__ import annotations

import argparse
import csv
import math

import numpy as np

from fpem.measurements.wheel.pattern import resolve_wheel


def edge_times(wheel, speed, ripple, start_deg, cycles):
    """Crank rising-edge times, and cam (time, level) changes, s."""
    x = np.radians(np.linspace(start_deg, start_deg + 720.0 * cycles, 20001 * cycles))
    dtdx = 1.0 / (speed * (1.0 + ripple * np.sin(2.0 * x + 1.0)))
    t = np.concatenate([[0.0], np.cumsum(0.5 * (dtdx[1:] + dtdx[:-1]) * np.diff(x))])
    x = np.degrees(x)

    def at(angles, period):
        k = np.arange(-1, int(x[-1] // period) + 2)
        a = (period * k[:, None] + np.asarray(angles, float)[None, :]).ravel()
        a = np.sort(a[(a > x[0]) & (a < x[-1])])
        return a, np.interp(a, x, t)

    _, crank = at(wheel.teeth_deg, 360.0)
    cam = []
    if wheel.cam_deg is not None:
        edges = np.asarray(wheel.cam_deg)
        a, tc = at(edges, 720.0)
        rises = np.mod(edges[0::2], 720.0)
        level = np.any(np.isclose(np.mod(a, 720.0)[:, None], rises[None, :], atol=1e-9), 1)
        cam = list(zip(tc, level.astype(int)))
    return crank, cam


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--wheel", required=True, help="N-M, a preset or a wheel TOML file")
    p.add_argument("--speed", type=float, default=30.0, help="mean crank speed, rad/s")
    p.add_argument("--ripple", type=float, default=0.05, help="relative speed ripple")
    p.add_argument("--start-deg", type=float, default=190.0, help="wheel-cycle angle at t 0")
    p.add_argument("--cycles", type=int, default=6, help="720 deg cycles")
    p.add_argument("--pulse-us", type=float, default=200.0, help="crank tooth pulse, us")
    p.add_argument("--out", required=True, help="CSV file to write")
    args = p.parse_args(argv)
    wheel = resolve_wheel(args.wheel)
    crank, cam = edge_times(wheel, args.speed, args.ripple, args.start_deg, args.cycles)
    width = args.pulse_us * 1e-6
    events = sorted([(c, 0, 1) for c in crank] + [(c + width, 0, 0) for c in crank]
                    + [(c, 1, level) for c, level in cam])
    levels = [0, 0]
    with open(args.out, "w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(["Time[s]", "crank", "cam"])
        for time, channel, level in events:
            levels[channel] = level
            out.writerow([f"{time:.9f}", *levels])
    print(f"wrote {args.out}: {len(crank)} crank teeth, {len(cam)} cam edges over "
          f"{args.cycles} cycles (cycle mean {args.speed * math.sqrt(1 - args.ripple ** 2):.4g}"
          f" rad/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
