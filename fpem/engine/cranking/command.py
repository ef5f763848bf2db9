"""``fpem cranking simulate``: the cranking engine from rest, the starter engaged at t = 0.

Writes ``speed.csv`` (``time`` s, ``crank_angle`` rad, ``speed`` rad/s, every millisecond),
``summary.json`` (``mean_rpm``, ``ripple``, ``dips_per_cycle``, ``spin_up_s``,
``dip_angles_deg``, :mod:`fpem.engine.cranking.metrics`, measured on a virtual wheel of
:data:`VIRTUAL_TEETH` teeth, one every 10 deg from theta = 0; and the peak cylinder
pressure) and ``speed.png`` into a folder, complete or not at all.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from fpem.definition import load_engine
from fpem.engine.cranking.metrics import cranking_metrics
from fpem.engine.cranking.simulation import CrankingModel, CrankingResult, simulate_cranking
from fpem.outputs import json_text, make_temp_dir, replace_folder

__all__ = ["VIRTUAL_TEETH", "run_cranking_simulate", "summary", "plot_run"]

VIRTUAL_TEETH = 36
#: Rows of speed.csv: one every this many seconds.
CSV_EVERY = 1.0e-3


def virtual_teeth(result: CrankingResult) -> tuple[np.ndarray, np.ndarray]:
    """(time, angle_deg) of the crank passing every 10 deg after its start."""
    pitch = 360.0 / VIRTUAL_TEETH
    a0 = np.degrees(result.theta[0])
    a1 = np.degrees(np.max(result.theta))
    first = np.ceil(a0 / pitch + 1e-9) * pitch
    angles = np.arange(first, a1, pitch)
    return result.time_at(np.radians(angles)), angles


def summary(result: CrankingResult, n_cylinders: int) -> dict:
    t, a = virtual_teeth(result)
    out = cranking_metrics(t, a, n_cylinders)
    out["peak_pressure"] = float(np.max(result.pressure))
    out["plugs"] = result.info["plugs"]
    out["wheel"] = f"virtual, {VIRTUAL_TEETH} teeth every {360 // VIRTUAL_TEETH} deg from theta = 0"
    return out


def plot_run(result: CrankingResult, path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, a = virtual_teeth(result)
    ok = np.isfinite(t)
    t, a = t[ok], a[ok]
    w = np.radians(np.diff(a)) / np.diff(t)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    ax1.plot(t[1:], w * 30 / np.pi, lw=0.8)
    ax1.set_xlabel("time, s")
    ax1.set_ylabel("speed over each 10 deg, rpm")
    ax1.grid(alpha=0.3)
    lines = ax2.plot(result.time, result.pressure / 1e5, lw=0.6)
    if len(lines) > 1:          # one line per cylinder, numbered as the engine file's
        ax2.legend(lines, [f"cylinder {k + 1}" for k in range(len(lines))], fontsize=7,
                   ncol=min(6, len(lines)), loc="upper center", bbox_to_anchor=(0.5, -0.18),
                   frameon=False)
    ax2.set_xlabel("time, s")
    ax2.set_ylabel("cylinder pressure, bar")
    ax2.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_cranking_simulate(args, extra: dict | None = None) -> int:
    """``fpem cranking simulate --engine ENGINE [--plugs in|out] [--duration S] --out DIR``;
    ``extra`` = ``{file name: text}`` written into the same folder (``compare.json``)."""
    engine = load_engine(args.engine)
    model = CrankingModel.from_engine(engine, args.plugs)
    model = replace(model, starter=model.starter.with_values(engage_time=0.0))
    print(f"fpem: cranking {engine.name} for {args.duration:g} s, plugs {args.plugs} ...",
          file=sys.stderr)
    result = simulate_cranking(model, args.duration)
    summ = summary(result, engine.n_cylinders)
    out = Path(args.out)
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")
    try:
        every = max(1, int(round(CSV_EVERY / result.info["step"])))
        rows = ["time,crank_angle,speed"] + [
            f"{t:.6f},{th:.8g},{w:.8g}" for t, th, w in
            zip(result.time[::every], result.theta[::every], result.omega[::every])]
        (tmp / "speed.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
        (tmp / "summary.json").write_text(json_text(summ, indent=1) + "\n", encoding="utf-8")
        plot_run(result, tmp / "speed.png", f"{engine.name}: cranking, plugs {args.plugs}")
        for name, text in (extra or {}).items():
            (tmp / name).write_text(text, encoding="utf-8")
        replace_folder(tmp, out)
    finally:
        if tmp.exists():
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    for name in ("speed.csv", "summary.json", "speed.png") + tuple(extra or ()):
        print(f"wrote {out / name}")
    fmt = lambda v, f: "none" if v is None else format(v, f)   # noqa: E731
    print(f"mean {fmt(summ['mean_rpm'], '.1f')} rpm, ripple {fmt(summ['ripple'], '.3f')}, "
          f"{fmt(summ['dips_per_cycle'], '.0f')} dips per 720 deg, spin-up "
          f"{fmt(summ['spin_up_s'], '.3f')} s, peak pressure {summ['peak_pressure'] / 1e5:.1f} bar")
    return 0
