"""The light flywheel that stalls on overrun: physical or numerical (issue 23, item 6).

thesis_i4 at 250 rad/s (its steady throttle), the throttle closed back to the 75 rad/s
(idle) throttle in 10 ms at 0.3 s, 2 s.  For each crank inertia: does the engine stall, and
when; for 0.04 kg m^2 the same run on finer grids, at a tighter sweep tolerance and on
shorter segments (a numerical stall would move or vanish), and with the overrun fuel
cut-off off (the mechanism).  Writes ``overrun_stall.png`` (speed, manifold pressure and
the cut cycles against time) into ``--out`` and prints the table of docs/plausibility.md.

    python scripts/overrun_stall.py --out reports/overrun_stall
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import fpem
from fpem.engine import EngineInputs, EngineParams, EngineStallError, ThrottleProfile
from fpem.engine import simulate_engine, steady_state, throttle_for_speed

ROOT = Path(__file__).resolve().parents[1]
T_CLOSE, T_END = 0.3, 2.0


def _run(engine, **kw):
    """``(result or None, stall time or None, params, inputs)`` of the overrun."""
    par = EngineParams.from_engine(engine, "b")
    base = EngineInputs(throttle=0.0)
    hi, idle = (throttle_for_speed(par, base, w) for w in (250.0, 75.0))
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, T_CLOSE, T_CLOSE + 0.01, T_END),
                                                   (hi, hi, idle, idle)))
    x0 = steady_state(par, inputs).state(0.0)
    try:
        return simulate_engine(par, inputs, T_END, x0=x0, **kw), None, idle
    except EngineStallError as exc:
        # the run up to the stall, for the figure: stop shortly before it (the last
        # segment's sweeps, which run past the end, may not converge that close to it)
        for before in (0.002, 0.01, 0.03, 0.1):
            try:
                return simulate_engine(par, inputs, exc.time - before, x0=x0, **kw), \
                    exc.time, idle
            except RuntimeError:
                continue
        raise


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="reports/overrun_stall", help="folder for the figure")
    args = ap.parse_args(argv)
    base = fpem.load_engine(ROOT / "models" / "engines" / "thesis_i4.toml")
    rows, runs = [], {}
    for inertia in (0.04, 0.05, 0.06, 0.08, 0.10):
        eng = base.with_changes(crankshaft={"inertia": inertia})
        r, stall, idle = _run(eng)
        runs[inertia] = (r, stall)
        low = float(r.speed[r.time > T_CLOSE].min())
        rows.append((f"J = {inertia:g} kg m^2, 2 deg", stall, low, r))
        print(f"J = {inertia:4.2f}: " + (f"stalls at t = {stall:.4f} s" if stall else
                                         f"runs, lowest speed {low:.1f} rad/s"), flush=True)
    light = base.with_changes(crankshaft={"inertia": 0.04})
    for label, kw in (("0.5 deg", dict(step_deg=0.5)), ("1 deg", dict(step_deg=1.0)),
                      ("4 deg", dict(step_deg=4.0)), ("rtol 1e-10", dict(rtol=1e-10)),
                      ("one-cycle segments", dict(segment_deg=720.0))):
        _, stall, _ = _run(light, **kw)
        print(f"J = 0.04, {label}: " + (f"stalls at t = {stall:.4f} s" if stall else "runs"),
              flush=True)
    no_cut = light.with_changes(fuel={"cutoff_speed": 1e4})
    r_nc, stall_nc, _ = _run(no_cut)
    print("J = 0.04, no fuel cut-off: " + (f"stalls at t = {stall_nc:.4f} s" if stall_nc else
          f"runs, lowest speed {r_nc.speed[r_nc.time > T_CLOSE].min():.1f} rad/s"), flush=True)
    _figure(Path(args.out), runs, (r_nc, stall_nc), idle)
    return 0


def _figure(out: Path, runs, no_cut, idle) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    fig, (ax_w, ax_p) = plt.subplots(2, 1, figsize=(8.0, 6.4), sharex=True)
    for inertia, (r, stall) in runs.items():
        lab = f"J = {inertia:g} kg m$^2$" + (f" (stalls at {stall:.2f} s)" if stall else "")
        line, = ax_w.plot(r.time, r.speed, lw=0.8, label=lab)
        ax_p.plot(r.time, r.manifold_pressure / 1e3, lw=0.8, color=line.get_color())
        cyc = r.cycles
        if inertia == 0.04 and cyc is not None and cyc["fuel_cut"].any():
            t_cut = cyc["ivc_time"][cyc["fuel_cut"]]
            ax_w.plot(t_cut, np.interp(t_cut, r.time, r.speed), "|", color="k", ms=6,
                      label="J = 0.04: cycles the fuel cut-off left unfuelled")
    r_nc, stall_nc = no_cut
    ax_w.plot(r_nc.time, r_nc.speed, "--", lw=0.8, color="grey",
              label="J = 0.04, no fuel cut-off" + (f" (stalls at {stall_nc:.2f} s)"
                                                    if stall_nc else ""))
    ax_p.plot(r_nc.time, r_nc.manifold_pressure / 1e3, "--", lw=0.8, color="grey")
    ax_w.axhline(126.0, color="k", lw=0.5, ls=":")
    ax_w.text(1.98, 128.0, "fuel resumes below 126 rad/s", ha="right", fontsize=8)
    ax_w.set_ylabel("crank speed, rad/s")
    ax_w.set_title(f"thesis_i4: throttle back to the idle throttle ({idle:.1f} deg) at "
                   f"{T_CLOSE} s from 250 rad/s", fontsize=10)
    ax_w.legend(fontsize=7, loc="upper right")
    ax_p.set_ylabel("manifold pressure, kPa")
    ax_p.set_xlabel("time, s")
    for ax in (ax_w, ax_p):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "overrun_stall.png", dpi=110)
    print(f"wrote {out / 'overrun_stall.png'}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
