"""``fpem wheel list`` and ``fpem wheel decode``: decode.json, teeth.csv and speed.png.

``decode.json`` holds the decoder whose teeth are in ``teeth.csv`` (``"decoder"``), its
``"syncs"`` (``{"row", "time"}``, row = data row of the synchronising tooth's edge),
``"cycle_rpm"`` (``{"time", "rpm"}``), ``"errors"`` and the capture's ``"rejected_pulses"``;
under ``"decoders"`` the summary of both decoders (first and final rpm, sync count, errors),
and under ``"disagreement"`` the edges both decoded where they give different teeth.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from fpem.measurements.wheel.analysis import cam_phase, learn_tooth_errors, ripple
from fpem.measurements.wheel.check import check_wheel, mismatch
from fpem.measurements.wheel.controller import decode_controller
from fpem.measurements.wheel.decoded import Decoded, cam_changes
from fpem.measurements.wheel.pattern import PRESETS, resolve_wheel
from fpem.measurements.wheel.readers import DEFAULT_MIN_PULSE, read_capture
from fpem.measurements.wheel.robust import decode_robust
from fpem.errors import UsageError
from fpem.outputs import make_temp_dir

__all__ = ["decode_capture", "write_decode", "run_wheel_list", "run_wheel_decode",
           "plot_speed"]


def decode_capture(path, wheel_spec: str, *, channel=None, cam_channel=None, tdc_deg=None,
                   min_pulse: float = DEFAULT_MIN_PULSE) -> tuple[Decoded, Decoded]:
    """Read a capture and decode it both ways: ``(controller, robust)``; each one's
    ``wheel_check`` says whether the capture's tooth count is the wheel's
    (:func:`fpem.measurements.wheel.check.check_wheel`)."""
    wheel = resolve_wheel(wheel_spec, tdc_deg)
    cap = read_capture(path, channel=channel, cam_channel=cam_channel, min_pulse=min_pulse)
    if wheel.needs_cam and cap.cam_rises is None:
        raise UsageError(f"{path}: the {wheel.name} crank pattern repeats every "
                         f"{360.0 * wheel.crank_period / wheel.n_teeth:g} deg, so only the cam "
                         "can number its teeth: give its channel with --cam-channel")
    verdict = check_wheel(cap.time, wheel)
    return tuple(dataclasses.replace(decode(cap, wheel), wheel_check=verdict)
                 for decode in (decode_controller, decode_robust))


def disagreement(a: Decoded, b: Decoded) -> dict:
    """Edges both decoded where the teeth differ."""
    both = a.accepted & b.accepted
    diff = np.nonzero(both & (a.tooth != b.tooth))[0]
    return {"both_decoded": int(both.sum()), "different_tooth": int(diff.size),
            "first_row": int(a.capture.row[diff[0]]) if diff.size else None,
            "only_" + a.decoder: int(np.count_nonzero(a.accepted & ~b.accepted)),
            "only_" + b.decoder: int(np.count_nonzero(b.accepted & ~a.accepted))}


def decode_json(chosen: Decoded, other: Decoded) -> dict:
    cap = chosen.capture
    out = {"decoder": chosen.decoder, "capture": cap.source, "format": cap.kind,
           "channel": cap.channel, "cam_channel": cap.cam_channel,
           "wheel": {"name": chosen.wheel.name, "teeth_deg": list(chosen.wheel.teeth_deg),
                     "tdc_deg": chosen.wheel.tdc_deg,
                     "cam_deg": None if chosen.wheel.cam_deg is None else
                     list(chosen.wheel.cam_deg)},
           "wheel_check": chosen.wheel_check,
           "syncs": chosen.syncs, "cycle_rpm": chosen.cycle_rpm, "errors": chosen.errors,
           "rejected_pulses": cap.rejected_pulses, "phase": chosen.phase,
           "decoders": {d.decoder: d.summary() for d in (chosen, other)},
           "disagreement": disagreement(chosen, other), "ripple": ripple(chosen),
           "cam_changes_deg": cam_changes(chosen.angle_deg, cap, chosen.accepted),
           "cam_phase": cam_phase(chosen)}
    try:
        out["tooth_errors"] = learn_tooth_errors(chosen)
    except ValueError as exc:
        out["tooth_errors"] = {"not_learned": str(exc)}
    # tooth errors mean something only in steady running (a cranking engine's own ripple is
    # learned as well): steady = the cycle rpm within 2 % over the capture
    rpm = [c["rpm"] for c in chosen.cycle_rpm]
    out["tooth_errors"]["steady_running"] = bool(len(rpm) >= 2 and max(rpm) < 1.02 * min(rpm))
    return out


def plot_speed(decoded: Decoded, path, other: Decoded | None = None) -> None:
    """Speed against crank angle over 720 deg, every cycle overlaid (as thesis Figure 4.12)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from fpem.measurements.wheel.analysis import speed_table
    s = speed_table(decoded)
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    if s["speed"].size:
        a = s["angle_deg"]
        base = 720.0 * np.floor(a[0] / 720.0)
        cyc = np.floor((a - base) / 720.0).astype(int)
        cmap = plt.get_cmap("viridis", max(cyc.max() + 1, 2))
        for c in np.unique(cyc):
            sel = cyc == c
            # each speed belongs to the middle of its interval
            mid = a[sel] - 0.5 * s["interval_deg"][sel] - base - 720.0 * c
            ax.plot(mid, s["speed"][sel], "-o", ms=2.5, lw=0.9, color=cmap(c),
                    label=f"cycle {c + 1}" if c < 12 else None)
    xlabel = ("crank angle theta (deg, 0 = cylinder 1 firing TDC)" if decoded.wheel.tdc_deg
              is not None else "wheel angle (deg; 720 deg phase unknown without a cam)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("crank speed over each tooth interval (rad/s)")
    ax.set_xlim(0, 720)
    ax.set_xticks(np.arange(0, 721, 90))
    name = Path(decoded.capture.source).name
    ax.set_title(f"{name}: {decoded.wheel.name} wheel, {decoded.decoder} decoder, "
                 f"{int(decoded.accepted.sum())} of {decoded.tooth.size} teeth")
    ax.grid(alpha=0.3)
    if s["speed"].size:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_teeth(decoded: Decoded, path) -> None:
    tab = decoded.teeth_table()
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["row", "time", "tooth", "angle_deg", "speed", "rpm_90"])
        for r, t, k, a, v, n in zip(tab["row"], tab["time"], tab["tooth"], tab["angle_deg"],
                                    tab["speed"], tab["rpm_90"]):
            w.writerow([int(r), f"{t:.9f}", int(k), f"{a:.4f}",
                        "" if not np.isfinite(v) else f"{v:.6g}",
                        "" if not np.isfinite(n) else f"{n:.6g}"])


def write_decode(chosen: Decoded, other: Decoded, out_dir) -> list[Path]:
    """Write decode.json, teeth.csv and speed.png (complete or not at all)."""
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")
    try:
        (tmp / "decode.json").write_text(json.dumps(decode_json(chosen, other), indent=1,
                                                    allow_nan=False), encoding="utf-8")
        write_teeth(chosen, tmp / "teeth.csv")
        plot_speed(chosen, tmp / "speed.png")
        out.mkdir(exist_ok=True)
        written = []
        for f in sorted(tmp.iterdir()):
            f.replace(out / f.name)
            written.append(out / f.name)
        return written
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_wheel_list(args) -> int:
    """``fpem wheel list``: every preset, its teeth and its derived sync windows."""
    width = max(map(len, PRESETS))
    for name, w in PRESETS.items():
        rule = w.sync_rule()
        windows = ", ".join(f"{lo:.3g}-{hi:.3g}" for lo, hi in zip(rule.low, rule.high))
        cam = ""
        if w.needs_cam:
            counts = w.cam_counts()
            cam = (" + cam: " + ", ".join(f"{c} edge{'s' if c > 1 else ''} before tooth "
                                          f"{k % w.n_teeth + 1} of turn {k // w.n_teeth + 1}"
                                          for k, c in enumerate(counts) if c) + ";")
        print(f"{name:<{width}}  {w.n_teeth:>2} teeth  sync on tooth {rule.tooth + 1} "
              f"(ratios {windows}){cam}  {w.title}")
    return 0


def run_wheel_decode(args) -> int:
    """``fpem wheel decode CAPTURE --wheel WHEEL [--channel NAME] [--cam-channel NAME]
    [--tdc-deg DEG] [--decoder robust|controller] --out DIR``."""
    ctrl, rob = decode_capture(args.capture, args.wheel, channel=args.channel,
                               cam_channel=args.cam_channel, tdc_deg=args.tdc_deg,
                               min_pulse=args.min_pulse_us * 1e-6)
    chosen, other = (rob, ctrl) if args.decoder == "robust" else (ctrl, rob)
    for p in write_decode(chosen, other, args.out):
        print(f"wrote {p}")
    for d in (ctrl, rob):
        s = d.summary()
        first = s["first_rpm"]
        print(f"{d.decoder}: {s['teeth_decoded']} of {s['edges']} teeth, {s['sync_count']} "
              f"syncs, {s['error_count']} decode errors; first rpm "
              + (f"{first['rpm']:.2f} at row {first['row']}" if first else "none")
              + (f", final rpm {s['final_rpm']:.2f}" if s["final_rpm"] else ""))
    dis = disagreement(ctrl, rob)
    print(f"rejected pulses: {ctrl.capture.rejected_pulses}; the decoders give different "
          f"teeth on {dis['different_tooth']} of {dis['both_decoded']} edges both decoded")
    wrong = mismatch(rob.wheel_check, args.capture, rob.wheel.name)
    if wrong:
        print(f"fpem wheel decode: {wrong}; the teeth numbered here are not its teeth (is "
              "--wheel the capture's crank wheel?)", file=sys.stderr)
    return 0
