"""The ``fpem identify`` and ``fpem misfire`` commands (argument handling lives in fpem.cli).

Bad input raises :class:`fpem.errors.UsageError` (exit status 2); a fit that fails exits 1.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from fpem.definition import load_engine
from fpem.errors import UsageError
from fpem.shipped import default_engine_path

__all__ = ["run_identify", "run_misfire"]


def _out_dir(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    return out


def _edges_json_warning(edges_path: str, engine) -> str | None:
    """The warning when ``edges.json`` beside the edge file records another engine."""
    import json
    meta = Path(edges_path).with_name("edges.json")
    if not meta.exists():
        return None
    try:
        recorded = json.loads(meta.read_text(encoding="utf-8")).get("engine")
    except (OSError, ValueError, AttributeError):
        return None
    if recorded and recorded != engine.name:
        return (f"fpem: warning: {meta} records the engine {recorded!r}, --engine gives "
                f"{engine.name!r}: firing order and inertia differ, expect false misfires")
    return None


def _misfire_sync(args, engine):
    """The synchronised teeth: an fpem edge file with an N-M wheel and --gap-deg the old way,
    any other capture or wheel through the robust decoder."""
    import re
    from fpem.measurements.sensor import Wheel, from_decoded, read_edges, synchronise
    nm = re.fullmatch(r"\s*\d+\s*-\s*\d+\s*", str(args.wheel)) is not None
    header = ""
    try:
        with open(args.edges, encoding="utf-8") as fh:
            header = fh.readline()
    except OSError:
        pass
    is_edge_file = [h.strip() for h in header.split(",")][:2] == ["t", "cam"]
    if nm and is_edge_file and getattr(args, "tdc_deg", None) is None:
        if args.gap_deg is None:
            raise UsageError("--gap-deg: the crank angle of tooth 1 is needed with an N-M wheel")
        try:
            wheel = Wheel.parse(args.wheel, args.gap_deg)
        except ValueError as exc:
            raise UsageError(f"--wheel/--gap-deg: {exc}") from exc
        from fpem.measurements.wheel.check import check_wheel
        from fpem.measurements.wheel.pattern import Wheel as Pattern, nm_teeth
        edges = read_edges(args.edges)
        pattern = Pattern(name=wheel.name, teeth_deg=tuple(nm_teeth(wheel.positions,
                                                                    wheel.missing)))
        return synchronise(edges, wheel), _wheel_warning(args, check_wheel(edges.time, pattern))
    from fpem.measurements.wheel.command import decode_capture
    tdc = args.tdc_deg
    if tdc is None and args.gap_deg is not None:
        tdc = (-args.gap_deg) % 360.0
    _, robust = decode_capture(args.edges, args.wheel, channel=getattr(args, "channel", None),
                               cam_channel=getattr(args, "cam_channel", None), tdc_deg=tdc)
    if robust.wheel.tdc_deg is None:
        raise UsageError(f"--tdc-deg: {robust.wheel.name} has no TDC angle; give the wheel "
                         "angle of cylinder 1's firing TDC")
    errors = None
    if getattr(args, "learn_tooth_errors", False):
        from fpem.measurements.wheel.analysis import learn_tooth_errors
        try:
            errors = learn_tooth_errors(robust)["error_deg"]
        except ValueError as exc:
            raise UsageError(f"--learn-tooth-errors: {exc}") from exc
    notes = [_wheel_warning(args, robust.wheel_check)]
    if robust.phase != "cam":
        notes.append("fpem: warning: no cam signal: the 720 deg phase is assumed, so "
                     "cylinders whose firing TDCs are 360 deg apart may be swapped")
    return from_decoded(robust, tooth_error_deg=errors), \
        "\n".join(n for n in notes if n) or None


def _wheel_warning(args, check: dict) -> str | None:
    """The stderr line for a capture that is not the ``--wheel``'s
    (:func:`fpem.measurements.wheel.check.mismatch`), or None."""
    from fpem.measurements.wheel.check import mismatch
    wrong = mismatch(check, args.edges, args.wheel)
    return None if wrong is None else (
        f"fpem misfire: warning: {wrong}; the misfires below count the teeth of another "
        "wheel (is --wheel the capture's crank wheel?)")


def run_misfire(args) -> int:
    """``fpem misfire --engine FILE --edges CAPTURE --wheel WHEEL [--gap-deg DEG | --tdc-deg
    DEG] [--out DIR]``."""
    from fpem.measurements.misfire import DEFAULT_THRESHOLD, detect_misfires, write_misfires
    out = _out_dir(args.out)
    engine = load_engine(args.engine or default_engine_path())
    threshold = DEFAULT_THRESHOLD if args.threshold is None else args.threshold
    if not (math.isfinite(threshold) and threshold > 0):
        raise UsageError(f"--threshold: must be a positive number, got {threshold}")
    warning = _edges_json_warning(args.edges, engine)
    sync, note = _misfire_sync(args, engine)
    for line in (warning, note):
        if line:
            print(line, file=sys.stderr)
    try:
        result = detect_misfires(engine, sync, threshold=threshold)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    for path in write_misfires(result, out):
        print(f"wrote {path}")
    n = int(result.misfire.sum())
    per = ", ".join(f"cylinder {c}: {v['misfires']}" for c, v in result.per_cylinder.items())
    print(f"{n} misfire(s) in {result.time.size} firings over {result.revolutions:.0f} "
          f"revolutions ({per})")
    return 0


def run_identify(args) -> int:
    """``fpem identify --engine FILE --log TUNING [--validation-log LOG] [--method M]
    [--parameters a,b] [--volumetric-efficiency] [--out DIR]``."""
    from fpem.measurements import identification as ident
    from fpem.measurements.logs import CHANNELS, read_log
    from fpem.measurements.reports import write_eta_fit, write_identification
    out = _out_dir(args.out)
    engine = load_engine(args.engine or default_engine_path())
    from fpem.engine.air.airpath import IntakeParameters
    intake = IntakeParameters.from_engine(engine)
    rng = (intake.throttle_min_deg, intake.throttle_max_deg)
    top = intake.max_speed            # rad/s: above it a crank_speed column is really rpm
    steps = 720.0 / args.step_deg if args.step_deg > 0 else 0.0
    if not (steps >= 8 and abs(steps - round(steps)) < 1e-9):
        raise UsageError(f"--step-deg: {args.step_deg} must divide 720 deg into at least 8 "
                         "steps")
    if args.max_evaluations < 1:
        raise UsageError(f"--max-evaluations: must be at least 1, got {args.max_evaluations}")
    names = None
    if args.parameters:
        names = [n.strip() for n in args.parameters.split(",") if n.strip()]
        ident.check_parameters(engine, names)          # before the log is read
    if args.volumetric_efficiency:
        log = read_log(args.log, required=("throttle_deg", "manifold_pressure", "crank_speed"),
                       throttle_range_deg=rng, max_speed=top)
        from fpem.measurements.volumetric_fit import fit_volumetric_efficiency
        fit = fit_volumetric_efficiency(engine, log)
        coef = [float(c) for c in fit.coefficients]
        try:
            identified = ident.engine_with(engine, {"intake.volumetric_efficiency": coef})
        except Exception:
            # the cubic leaves (0, 1.5] somewhere up to max_speed: limit its range to the
            # speeds it was fitted on (plus 25 %)
            identified = ident.engine_with(engine, {"intake.volumetric_efficiency": coef,
                                                    "intake.max_speed":
                                                        1.25 * float(fit.speed.max())})
        for p in write_eta_fit(engine, fit, out, log_path=args.log, identified=identified):
            print(f"wrote {p}")
        print(f"eta_v = {coef[0]:.5g} + {coef[1]:.5g} w + {coef[2]:.5g} w^2 + {coef[3]:.5g} w^3;"
              f" RMS {fit.rms:.5f} over {fit.speed.size} steady points")
        return 0
    # the fit runs the model from the log's first sample: it needs a few seconds of log
    log = read_log(args.log, required=CHANNELS, min_duration=2.0, throttle_range_deg=rng,
                   max_speed=top)
    vlog = read_log(args.validation_log, required=CHANNELS, min_duration=2.0,
                    throttle_range_deg=rng, max_speed=top) if args.validation_log else None
    try:
        result = ident.identify(engine, log, validation_log=vlog, parameters=names,
                                method=args.method, step_deg=args.step_deg,
                                max_evaluations=args.max_evaluations, progress=True)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    for p in write_identification(result, out, log_path=args.log,
                                  validation_path=args.validation_log):
        print(f"wrote {p}")
    for name, v in result.parameter_table().items():
        se = v.get("standard_error")
        print(f"  {name}: {v['initial']:.6g} -> {v['identified']:.6g}"
              + ("" if se is None else f" (standard error {se:.2g})"))
    for label, fit in result.fits.items():
        print(f"  {label}: " + ", ".join(f"{ch} nrmse {e['nrmse']:.4f}"
                                         for ch, e in fit.items()))
    if result.adequacy and not result.adequacy["adequate"]:
        # the fit ran (exit status 0), but its parameters cannot be trusted
        print("fpem identify: the fit is not adequate (the model cannot explain the log): "
              + "; ".join(result.adequacy["why"]), file=sys.stderr)
    failed = not result.fits.get("tuning") or any(s.cost >= ident.FAILED_COST
                                                   for s in result.steps)
    if failed:
        print("fpem: the identified model does not run on the tuning log", file=sys.stderr)
        return 1
    return 0
