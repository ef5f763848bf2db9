"""Outputs of ``fpem cranking fit``: ``fitted.toml`` (the engine with the fitted values and an
``[identification]`` record), ``fit.json`` (each fitted value with its uncertainty, the
correlations, measured against model for every figure of
:func:`fpem.engine.cranking.metrics.cranking_metrics`) and ``fit.png``; complete or not at
all."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

from fpem.definition import load_engine
from fpem.engine.cranking.metrics import cranking_metrics, interval_speeds
from fpem.engine.cranking.command import run_cranking_simulate
from fpem.measurements.cranking_fit import (CrankingFit, capture_teeth, compare_capture,
                                            fit_cranking, progress_stderr)
from fpem.measurements.reports import _engine_file, _json_text, provenance
from fpem.measurements.identification import engine_with
from fpem.outputs import make_temp_dir, replace_folder

__all__ = ["fit_json", "plot_fit", "run_cranking_fit", "run_simulate_compare"]

NOTES = {
    "crankshaft.inertia": "identifiable: spin-up rate and ripple depth",
    "starter.pinion_inertia": "identifiable through the overrunning clutch: the armature "
                              "adds to the crank only while it drives (flat dips, sharp peaks)",
    "starter.stall_torque": "with friction_torque: the net torque line's intercept and slope "
                            "(free_speed_rpm and friction_viscous kept: not separable)",
    "cranking.friction_torque": "strongly correlated with blowby_area and stall_torque (both "
                                "take energy per cycle)",
    "cranking.blowby_area": "the effective compression (woschni_multiplier kept: its twin)",
    "cranking.wheel_tdc_deg": "the dips' phase against the wheel, modulo 720/n deg",
}


def _g(x) -> str:
    return "none" if x is None else f"{x:.4g}"


def fit_json(fit: CrankingFit, engine_path: str) -> dict:
    t = fit.teeth
    meas = cranking_metrics(t.time, t.angle_deg, fit.model.engine.n_cylinders)
    model = cranking_metrics(fit.model_time, t.angle_deg, fit.model.engine.n_cylinders)
    raw = cranking_metrics(t.all_time, t.all_angle_deg, fit.model.engine.n_cylinders)
    figures = {}
    for k in ("mean_rpm", "ripple", "dips_per_cycle", "spin_up_s"):
        m, s = meas[k], model[k]
        figures[k] = {"measured": m, "model": s,
                      "relative_error": None if m in (None, 0) or s is None else s / m - 1.0}
    figures["dip_angles_deg"] = {"measured": meas["dip_angles_deg"],
                                 "model": model["dip_angles_deg"],
                                 "note": "wheel angle mod 720 of the decoded capture; theta = "
                                         "wheel angle - wheel_tdc_deg"}
    return {"capture": t.source, "engine": engine_path, "plugs": fit.model.plugs,
            "wheel_tdc_deg": fit.tdc_deg,
            "parameters": {n: {"initial": fit.initial[n], "value": fit.values[n],
                               "sigma": fit.sigma[n], "note": NOTES[n]} for n in fit.names},
            "correlation": {"names": list(fit.names),
                            "matrix": [[float(x) for x in row] for row in fit.correlation]},
            "figures": figures,
            "measured_all_teeth": {"ripple": raw["ripple"], "dips_per_cycle":
                                   raw["dips_per_cycle"],
                                   "note": "with the first tooth after each gap kept (its "
                                           "sensor edge is displaced)"},
            "teeth_fitted": int(t.time.size), "end_time": t.end_time,
            "cost": fit.cost, "evaluations": fit.evaluations,
            "uncertainty": "formal: s^2 (J^T J)^-1 at the optimum; neighbouring teeth's "
                           "residuals are correlated, so these are lower bounds"}


def plot_fit(fit: CrankingFit, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = fit.teeth
    sm = interval_speeds(t.time, t.angle_deg)
    so = interval_speeds(fit.model_time, t.angle_deg)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 7.5), dpi=110)
    a1.plot(sm["time"], sm["speed"] * 30 / np.pi, ".-", ms=3, lw=0.8, label="measured")
    a1.plot(so["time"], so["speed"] * 30 / np.pi, ".-", ms=3, lw=0.8, label="model (fitted)")
    a1.set_xlabel("time, s")
    a1.set_ylabel("speed over each tooth interval, rpm")
    a1.legend(loc="lower right")
    a1.grid(alpha=0.3)
    a1.set_title(f"{Path(t.source).name}: cranking fit, plugs {fit.model.plugs}", fontsize=10)
    theta = (sm["angle_deg"] - fit.tdc_deg)
    steady = sm["time"] > sm["time"][0] + 0.3 * (sm["time"][-1] - sm["time"][0])
    a2.plot(theta[steady] % 720.0, sm["speed"][steady] * 30 / np.pi, ".", ms=4, alpha=0.5,
            label="measured, every steady cycle")
    order = np.argsort(theta[steady] % 720.0)
    a2.plot((theta[steady] % 720.0)[order], (so["speed"][steady] * 30 / np.pi)[order], ".",
            ms=3, alpha=0.6, label="model at the same teeth")
    a2.set_xlabel("crank angle after cylinder 1's firing TDC (mod 720), deg")
    a2.set_ylabel("rpm")
    a2.set_xlim(0, 720)
    a2.set_xticks(np.arange(0, 721, 60))
    a2.grid(alpha=0.3)
    a2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_cranking_fit(args) -> int:
    """``fpem cranking fit CAPTURE --wheel WHEEL --engine ENGINE [--plugs] --out DIR``."""
    engine = load_engine(args.engine)
    teeth = capture_teeth(args.capture, args.wheel, engine.n_cylinders, channel=args.channel)
    print(f"fpem: fitting {engine.name} to {teeth.time.size} teeth of {args.capture} ...",
          file=sys.stderr)
    fit = fit_cranking(engine, teeth, plugs=args.plugs, progress=progress_stderr)
    values = dict(fit.values)
    values["cranking.wheel_tdc_deg"] = float(fit.tdc_deg)
    values["starter.engage_time"] = 0.0
    fitted = engine_with(engine, values)
    record = provenance(args.capture, "least-squares (trf) on tooth speeds and 120 deg "
                        "times", 2.0 * fit.cost, fit.evaluations,
                        list(fit.names), args.engine)
    text = _engine_file(fitted, record, f"{engine.name} fitted by fpem cranking fit to "
                        f"{args.capture}")
    data = fit_json(fit, args.engine)
    out = Path(args.out)
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")
    try:
        (tmp / "fitted.toml").write_text(text, encoding="utf-8")
        load_engine(tmp / "fitted.toml")                 # it reads back, or nothing is moved
        (tmp / "fit.json").write_text(_json_text(data), encoding="utf-8")
        plot_fit(fit, tmp / "fit.png")
        replace_folder(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    for name in ("fitted.toml", "fit.json", "fit.png"):
        print(f"wrote {out / name}")
    for n in fit.names:
        print(f"{n} = {fit.values[n]:.4g} +- {fit.sigma[n]:.2g}")
    for k, v in data["figures"].items():
        if k != "dip_angles_deg":
            print(f"{k}: measured {_g(v['measured'])}, model {_g(v['model'])}")
    return 0


def run_simulate_compare(args) -> int:
    """``fpem cranking simulate ... --compare CAPTURE --wheel WHEEL``: the run's files and
    ``compare.json`` (:func:`fpem.measurements.cranking_fit.compare_capture`)."""
    engine = load_engine(args.engine)
    comp = compare_capture(engine, args.compare, args.wheel, args.plugs, channel=args.channel)
    code = run_cranking_simulate(args, {"compare.json": _json_text(comp)})
    for k in ("mean_rpm", "ripple", "dips_per_cycle", "spin_up_s"):
        print(f"against {args.compare}: {k} measured {_g(comp['measured'][k])}, "
              f"model {_g(comp['model'][k])}")
    return code
