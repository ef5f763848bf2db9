"""Misfire detection rates: hits, misses and false alarms per wheel, speed and jitter.

    python scripts/misfire_detection_rates.py [--seconds 6] [--jitter 2e-6,1e-5]

Edges come from FPEM whole-engine runs (realization b, step 1 deg CA) and from the MuJoCo
reference driven by the pressure-force law at the held steady manifold pressure (10
cycles per run), for healthy, single, consecutive, persistent and random misfires (MuJoCo: the first
three; with the manifold pressure held, a persistent misfire stalls the idle), at idle
(75 rad/s) and 150 rad/s, on the 12-1 and 60-2 wheels, with the engine's accessory load
(``[load]``) and with no load (the detector is told neither).  A dead cylinder at idle with
the accessory load gets the throttle of 95 rad/s (at the healthy idle throttle it stalls,
there being no idle controller).  A detection is a hit when it names
the right cylinder within 1 ms of that cylinder's misfired firing TDC.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import fpem  # noqa: E402
import reference_sims  # noqa: E402
from fpem.engine import (EngineInputs, EngineParams, MisfirePattern, PressureForceLaw,  # noqa: E402
                         simulate_engine, steady_state, throttle_for_speed)
from fpem.mechanism.phasing import FOUR_PI, firing_angles  # noqa: E402
from fpem.measurements.misfire import detect_misfires  # noqa: E402
from fpem.measurements.sensor import Wheel, synchronise, tooth_edges  # noqa: E402

WHEELS = {"12-1": 90.0, "60-2": 84.0}
#: the engine's [load] (None) and no load
LOADS = (("shipped", None), ("zero", 0.0))


def truth(engine, time, theta, pattern):
    out = []
    for b, p in enumerate(firing_angles(engine)):
        k = np.arange(math.ceil((theta[0] - p) / FOUR_PI),
                      math.floor((theta[-1] - p) / FOUR_PI) + 1)
        ang = p + FOUR_PI * k
        fired = pattern.fired(engine, ang)[:, b]
        out += [(b + 1, t) for t in np.interp(ang[~fired], theta, time)]
    return out


def score(engine, res, time, theta, pattern):
    lo, hi = res.time[0] - 1e-3, res.time[-1] + 1e-3
    tr = [(c, t) for c, t in truth(engine, time, theta, pattern) if lo <= t <= hi]
    det = list(zip(res.cylinder[res.misfire].tolist(), res.time[res.misfire].tolist()))
    hits = sum(any(c == a and abs(t - b) < 1e-3 for a, b in det) for c, t in tr)
    false = sum(not any(c == a and abs(t - b) < 1e-3 for a, b in tr) for c, t in det)
    return res.time.size, len(tr), hits, len(tr) - hits, false


def patterns(cycles: int, rng):
    rand = tuple((int(c), int(k)) for c, k in zip(rng.integers(1, 5, cycles // 3),
                                                 rng.choice(np.arange(2, cycles - 1),
                                                            cycles // 3, replace=False)))
    return {"healthy": MisfirePattern(), "single": MisfirePattern.single(1, cycles // 2),
            "consecutive": MisfirePattern.consecutive(2, cycles // 2, 2),
            "persistent": MisfirePattern.persistent_in(3), "random": MisfirePattern(events=rand)}


def detection_rows(seconds: float = 6.0, jitters=(2e-6, 1e-5), progress: bool = True):
    """One row per source, wheel, speed, jitter and pattern (module docstring): ``(source,
    wheel, speed, jitter, "pattern (load load)", firings, misfires, hits, misses, false
    alarms, largest healthy index, least misfire index)``."""
    eng = fpem.load_engine(ROOT / "models/engines/thesis_i4.toml")
    params = EngineParams.from_engine(eng)
    mj = reference_sims.MujocoEngine(eng)
    rows = []
    for (load_name, load), speed in itertools.product(LOADS, (75.0, 150.0)):
        base = EngineInputs(throttle=0.0, load_torque=load)
        thr = throttle_for_speed(params, base, speed)
        ss = steady_state(params, base, thr)
        thr_dead = throttle_for_speed(params, base, 95.0) if speed == 75.0 else thr
        cycles_fpem = int(seconds * speed / FOUR_PI)
        for source in ("fpem", "mujoco"):
            cyc = cycles_fpem if source == "fpem" else 10
            for kind, pat in patterns(cyc, np.random.default_rng(5)).items():
                if source == "mujoco" and kind in ("persistent", "random"):
                    continue   # held manifold pressure: a persistent misfire stalls the idle
                if source == "fpem":
                    a = thr_dead if (kind == "persistent" and load is None) else thr
                    r = simulate_engine(params, EngineInputs(throttle=a, misfire=pat,
                                                             load_torque=load),
                                        seconds, step_deg=1.0)
                    time, theta = r.time, r.crank_angle
                else:
                    law = PressureForceLaw(params, EngineInputs(throttle=thr, misfire=pat,
                                                                load_torque=load),
                                           ss.manifold_pressure)
                    # a whole number of 1e-4 s steps covering the cycles
                    t_end = math.ceil(cyc * FOUR_PI / ss.speed / 1e-4) * 1e-4
                    tr = mj.simulate(law, 0.0, ss.speed, t_end, dt=1e-4)
                    time, theta = tr.time, tr.theta
                for wname, gap in WHEELS.items():
                    wheel = Wheel.parse(wname, gap)
                    for jit in jitters:
                        e = tooth_edges(wheel, time, theta, jitter=jit,
                                        rng=np.random.default_rng(17))
                        res = detect_misfires(eng, synchronise(e, wheel))
                        healthy_max = float(np.max(np.abs(res.index[~res.misfire]))) \
                            if np.any(~res.misfire) else math.nan
                        mis_min = float(np.min(res.index[res.misfire])) \
                            if np.any(res.misfire) else math.nan
                        rows.append((source, wname, speed, jit, kind + f" ({load_name} load)",
                                     *score(eng, res, time, theta, pat), healthy_max, mis_min))
                if progress:
                    print(f"  {load_name} load {source} {speed:g} rad/s {kind} done",
                          file=sys.stderr, flush=True)
    return rows


def totals(rows):
    """Per load, wheel, speed and jitter: ``(load, wheel, speed, jitter, hits, misfires,
    misses, false alarms, firings, largest healthy index, least misfire index)``."""
    load_of = lambda r: r[4].split("(")[1].split()[0]  # noqa: E731
    out = []
    for k in sorted({(load_of(r), r[1], r[2], r[3]) for r in rows}):
        sel = [r for r in rows if (load_of(r), r[1], r[2], r[3]) == k]
        out.append((*k, sum(r[7] for r in sel), sum(r[6] for r in sel),
                    sum(r[8] for r in sel), sum(r[9] for r in sel), sum(r[5] for r in sel),
                    float(np.nanmax([r[10] for r in sel])),
                    float(np.nanmin([r[11] for r in sel]))))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="FPEM run length, s")
    ap.add_argument("--jitter", default="2e-6,1e-5", help="edge jitter values, s")
    args = ap.parse_args(argv)
    rows = detection_rows(args.seconds, tuple(float(x) for x in args.jitter.split(",")))
    print("| source | wheel | speed (rad/s) | jitter (us) | pattern | firings | misfires | hits "
          "| misses | false alarms | max healthy index | min misfire index |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:g} | {r[3] * 1e6:g} | {r[4]} | {r[5]} | {r[6]} | {r[7]} "
              f"| {r[8]} | {r[9]} | {r[10]:.3f} | {r[11]:.2f} |")
    print("\ntotals per load, wheel, speed and jitter (hits/misfires, false alarms/firings, "
          "largest healthy index, least misfire index):")
    for t in totals(rows):
        print(f"  {t[0]} load {t[1]} {t[2]:g} rad/s jitter {t[3] * 1e6:g} us: hits {t[4]}/"
              f"{t[5]}, misses {t[6]}, false alarms {t[7]}/{t[8]} firings, healthy <= "
              f"{t[9]:.2f}, misfires >= {t[10]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
