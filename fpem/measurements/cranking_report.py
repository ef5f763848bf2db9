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
from fpem.measurements.wheel.check import mismatch
from fpem.measurements.cranking_fit import (CrankingFit, capture_teeth, compare_capture,
                                            fit_cranking, progress_stderr)
from fpem.measurements.reports import _engine_file, _json_text, provenance
from fpem.measurements.identification import engine_with
from fpem.outputs import make_temp_dir, replace_folder

__all__ = ["UNDETERMINED", "RIPPLE_RATIO", "adequacy", "fit_json", "plot_fit",
           "run_cranking_fit", "run_simulate_compare"]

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


#: A fitted value whose standard error is beyond this fraction of it is not determined by the
#: capture (the correct fits of the shipped captures: at most 0.13; a wrong wheel: 0.65-4).
UNDETERMINED = 0.5
#: The model's speed ripple over the capture's (or back) beyond which the model does not
#: reproduce the capture (the correct fits: within 1.06; a wrong wheel: 3.8-5.5).
RIPPLE_RATIO = 1.5


def adequacy(data: dict) -> dict:
    """Whether the fitted model explains the capture (``fit.json``'s ``"fit"``): ``{"adequate",
    "why"}``.  Not adequate when a fitted value is not determined by the capture (its standard
    error beyond :data:`UNDETERMINED` of it), when, with the plugs in, the capture's
    compression dips per cycle are not the model's (one per cylinder: a wrong ``--wheel``
    numbers the teeth so that the cycle spans more or fewer of them), or when the model's
    speed ripple is not the capture's (beyond :data:`RIPPLE_RATIO`); the wheel angle of TDC
    is undetermined beyond a quarter of the spacing of the compressions.  Measured on the
    6G75's capture: with its 36-2-1-1 wheel every value within 13 % of its standard error,
    6 dips against 6, ripple 2.218 against 2.232 %; decoded as a 60-2 wheel five values not
    determined, 12 dips against 6, ripple 5.7 against 1.0 %; as 36-1, two not determined,
    ripple 4.1 against 1.1 %.  First of all, not adequate when the capture's tooth count is
    not the wheel's (``data["wheel_check"]``, :func:`fpem.measurements.wheel.check.
    check_wheel`)."""
    why = []
    check = data.get("wheel_check") or {}
    if check.get("fits") is False:
        why.append(f"the capture does not look like its --wheel: {check['why']}")
    n_cyl = data["cylinders"]
    for name, p in data["parameters"].items():
        value, sigma = p["value"], p["sigma"]
        if name == "cranking.wheel_tdc_deg":
            # an angle, not a size: undetermined beyond a quarter of the dips' spacing
            if not (abs(sigma) <= 0.25 * 720.0 / n_cyl):
                why.append(f"{name} = {value:.4g} +- {sigma:.2g} deg is not determined by the "
                           f"capture (its standard error beyond a quarter of the "
                           f"{720.0 / n_cyl:g} deg between compressions)")
        elif not (abs(sigma) <= UNDETERMINED * abs(value)):
            why.append(f"{name} = {value:.4g} +- {sigma:.2g} is not determined by the capture "
                       f"(its standard error beyond {UNDETERMINED:.0%} of it)")
    fig = data["figures"]
    dips = fig["dips_per_cycle"]
    if data["plugs"] == "in" and dips["measured"] is not None and dips["model"] is not None \
            and abs(dips["measured"] - dips["model"]) >= 1.0:
        why.append(f"the capture shows {dips['measured']:g} compression dips per 720 deg, the "
                   f"model {dips['model']:g}: is --wheel the capture's crank wheel, and "
                   f"--engine its engine?")
    rip = fig["ripple"]
    if rip["measured"] and rip["model"]:
        ratio = rip["measured"] / rip["model"]
        if not (1.0 / RIPPLE_RATIO <= ratio <= RIPPLE_RATIO):
            why.append(f"the model's speed ripple {rip['model']:.3g} % is not the capture's "
                       f"{rip['measured']:.3g} %")
    return {"adequate": not why, "why": why}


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
            "cylinders": fit.model.engine.n_cylinders, "wheel_tdc_deg": fit.tdc_deg,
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
            "wheel_check": t.wheel_check,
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
    wrong = mismatch(teeth.wheel_check, args.capture, args.wheel)
    if wrong:
        print(f"fpem cranking fit: {wrong}; fitting anyway (the fit will not be adequate)",
              file=sys.stderr)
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
    data["fit"] = adequacy(data)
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
    if not data["fit"]["adequate"]:
        # the fit ran (exit 0, as fpem identify): the user is told it explains nothing
        print("fpem cranking fit: the fit is not adequate (the model cannot explain the "
              "capture): " + "; ".join(data["fit"]["why"]), file=sys.stderr)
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
