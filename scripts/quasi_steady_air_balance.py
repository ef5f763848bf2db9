#!/usr/bin/env python
"""Air balance of the quasi-steady charge (the rhs, FMU, python-control and MVEM path).

    python scripts/quasi_steady_air_balance.py [ENGINE ...]     (~1 min per engine)

The conserved charge (realization b's default) traps the port flow integrated over each
induction interval; the quasi-steady charge of ``fpem.engine.march.equations.rhs`` burns, at every
instant, the charge the *current* state would trap at steady state,
``eta_v(omega) V_d,i P_man / (R T_man)`` (``ChargeModel.steady_trapped_air``).  This script
runs realization b with ``charge="quasi-steady"`` and compares, for every cylinder cycle, that
charge at the cylinder's inlet-valve closing and at its firing TDC (where the burn reads it)
with the port air of its induction interval (previous IVC of any cylinder to its own, the
interval :mod:`fpem.engine.air.air_balance` uses; a cubic spline of ``m_ao / omega`` in crank
angle, integrated exactly).  Two runs per engine: steady idle (75 rad/s, 1 s, cycles after
0.3 s; also realizations a and mvem, which use the same charge) and the throttle step of
the ``engine-air-balance`` check (+6 deg after 0.2 s, 0.8 s).  Also the total air over each run: port flow against the sum of the charges.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from scipy.interpolate import CubicSpline  # noqa: E402

import fpem  # noqa: E402
from fpem.engine import EngineInputs, EngineParams, simulate_engine  # noqa: E402
from fpem.engine.commands.inputs import ThrottleProfile  # noqa: E402
from fpem.engine.operating.steady import throttle_for_speed  # noqa: E402
from fpem.mechanism.phasing import FOUR_PI  # noqa: E402


def balance(params: EngineParams, r, t_from: float) -> dict:
    """Per-cycle relative errors of the quasi-steady charge (at IVC and at firing TDC)."""
    eng, ch = params.engine, params.charge
    theta, w, p = r.crank_angle, r.speed, r.manifold_pressure
    spline = CubicSpline(theta, r.port_air_mass_flow / w)
    ivc = math.radians(params.pressure_model.parameters.ivc_deg)
    rows = []
    for b, phi in enumerate(r.firing_angles):
        k = np.arange(math.ceil((theta[0] - phi - ivc) / FOUR_PI),
                      math.floor((theta[-1] - phi - ivc) / FOUR_PI) + 1)
        for a in phi + ivc + FOUR_PI * k:
            rows.append((a, b))
    rows.sort()
    out = {"ivc": [], "tdc": [], "port": [], "qs_ivc": [], "t": []}
    for (a0, _), (a1, b) in zip(rows[:-1], rows[1:]):
        tdc = a1 - ivc                                  # the firing TDC after this IVC
        if tdc > theta[-1] or np.interp(a0, theta, r.time) < t_from:
            continue
        port = float(spline.integrate(a0, a1))
        at = lambda ang: float(ch.steady_trapped_air(np.interp(ang, theta, p),
                                                     np.interp(ang, theta, w))[b])
        q_ivc, q_tdc = at(a1), at(tdc)
        out["port"].append(port)
        out["qs_ivc"].append(q_ivc)
        out["ivc"].append(q_ivc / port - 1.0)
        out["tdc"].append(q_tdc / port - 1.0)
        out["t"].append(float(np.interp(a1, theta, r.time)))
    return {k: np.array(v) for k, v in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("engines", nargs="*", default=["thesis_i4", "thesis_lumped"])
    args = ap.parse_args(argv)
    for name in args.engines:
        params = EngineParams.from_engine(
            fpem.load_engine(ROOT / "models" / "engines" / f"{name}.toml"), "b")
        base = EngineInputs(throttle=0.0)
        thr = throttle_for_speed(params, base, 75.0)
        hi = min(thr + 6.0, params.intake.throttle_max_deg)
        runs = {"steady idle": (EngineInputs(throttle=thr), 1.0, 0.3),
                "throttle step": (EngineInputs(throttle=ThrottleProfile.steps(
                    [0.2], [thr, hi], ramp=0.05)), 0.8, 0.0)}
        print(f"{name} (idle throttle {thr:.2f} deg, step to {hi:.2f} deg at 0.2 s):")
        for label, (inputs, t_end, t_from) in runs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            r = simulate_engine(params, inputs, t_end, charge="quasi-steady")
            bal = balance(params, r, t_from)
            total = bal["qs_ivc"].sum() / bal["port"].sum() - 1.0
            print(f"  {label}: {bal['port'].size} cycles; quasi-steady charge / port air - 1 "
                  f"at IVC: mean {bal['ivc'].mean():+.2e}, max |.| {np.abs(bal['ivc']).max():.2e}; "
                  f"at firing TDC: mean {bal['tdc'].mean():+.2e}, max |.| "
                  f"{np.abs(bal['tdc']).max():.2e}; total over the run {total:+.2e} "
                  f"({time.perf_counter() - w0:.1f} s wall, {time.process_time() - c0:.1f} s CPU)",
                  flush=True)
            if label == "steady idle":
                for real in ("a", "mvem"):
                    rr = simulate_engine(params.with_realization(real), inputs, t_end)
                    bb = balance(params, rr, t_from)
                    print(f"    realization {real}: at IVC max |.| {np.abs(bb['ivc']).max():.2e}, "
                          f"at firing TDC max |.| {np.abs(bb['tdc']).max():.2e}")
            if label == "throttle step":
                late = bal["t"] > 0.6
                print(f"    cycles after 0.6 s (settled): max |.| at IVC "
                      f"{np.abs(bal['ivc'][late]).max():.2e}, at TDC "
                      f"{np.abs(bal['tdc'][late]).max():.2e}; largest error at t = "
                      f"{bal['t'][np.argmax(np.abs(bal['tdc']))]:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
