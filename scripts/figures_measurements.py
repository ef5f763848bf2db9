"""The blocks of figures of docs/measurements.md (owned by scripts/docs_figures.py)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fpem.definition import load_engine
from fpem.shipped import engines_dir

ROOT = Path(__file__).resolve().parent.parent
#: The real crank captures (rusEFI's test data; provenance in its README.md).
CAPTURE_DIR = ROOT / "tests" / "data" / "crank-captures"


def _logged(path: Path, result, params, inputs, **obd):
    """The OBD-like log of a run (:func:`fpem.measurements.simulated.obd_samples` with
    ``obd``) written to ``path`` and read back, as `fpem identify` reads it."""
    from fpem.measurements.logs import read_log, write_log_csv
    from fpem.measurements.simulated import obd_samples
    write_log_csv(path, obd_samples(result, params, inputs, **obd))
    return read_log(path)


def _bigger_manifold(engine):
    """``engine`` with a manifold 1.5 times its own (the wrong-model case of adequacy)."""
    from fpem.measurements.identification import engine_with
    return engine_with(engine, {"intake.manifold_volume":
                                1.5 * engine.section("intake")["manifold_volume"]})


#: The crank captures of docs/measurements.md (tests/data/crank-captures/), their wheels
#: and what they are.
CAPTURES = (("4b11-running.csv", "36-2-1", "4B11 running"),
            ("cranking_honda_k24a2_no_plugs.csv", "honda-k-12+1", "K24A2 cranking, no plugs"),
            ("kawasaki-8-1-without-spark-plug-re_18.teeth", "8-1",
             "Kawasaki cranking, no plug"),
            ("kawasaki-8-1-with-spark-plug-re_11.teeth", "8-1", "Kawasaki cranking, plug in"),
            ("6g75-withsparkplugs-cranking.csv", "36-2-1-1", "6G75 cranking, plugs in"),
            ("6g75-without-spark-crank.csv", "36-2-1-1", "6G75 cranking, plugs out"),
            ("nissan-HR12DDR-with-spark-plugs.csv", "nissan-hr", "HR12DDR start, plugs in"),
            ("nb2-cranking-good.csv", "miata-nb", "Miata NB2 cranking and start, with its cam"))
#: the captures whose cam the wheel needs, and its channel
CAM_CHANNELS = {"nb2-cranking-good.csv": "cam"}


def _capture_ripple() -> str:
    """The speed ripple of every crank capture (the robust decoder, `decode.json`'s
    "ripple": medians over the complete 720 deg cycles)."""
    from fpem.measurements.wheel.analysis import ripple
    from fpem.measurements.wheel.command import decode_capture
    rows = ["| capture | cycles | mean rpm | max / min over 720 deg | dips per 720 deg |",
            "|---|---|---|---|---|"]
    for name, wheel, label in CAPTURES:
        _, robust = decode_capture(CAPTURE_DIR / name, wheel,
                                   cam_channel=CAM_CHANNELS.get(name))
        r = ripple(robust)
        if not r["cycles"]:
            rows.append(f"| {label} | 0 | - | - | - |")
            continue
        rpm = float(np.median([c["mean_speed"] for c in r["per_cycle"]])) * 30.0 / np.pi
        rows.append(f"| {label} | {r['cycles']} | {rpm:.0f} | {r['max_over_min']:.2f} | "
                    f"{r['dips']:g} |")
    return "\n".join(rows)


def _identification_adequacy() -> str:
    """`fpem identify` on the square-wave scenario's log of thesis_i4 (20 s, the engine's
    own spark and load) at three logger rates, noise-free and with noise: the parameters'
    errors against the engine that wrote the log, and the manifold test of adequacy for it
    and for an engine whose manifold is 1.5 times the model's."""
    import tempfile
    from fpem.engine.commands.inputs import EngineInputs
    from fpem.engine.march.integrator import simulate_engine
    from fpem.engine.params import EngineParams
    from fpem.engine.scenarios.common import _idle_high_square_wave
    from fpem.measurements.identification import _value, identify
    i4 = load_engine(engines_dir() / "thesis_i4.toml")
    big = _bigger_manifold(i4)
    _, _, thr = _idle_high_square_wave(EngineParams.from_engine(i4), 20.0)
    inputs = EngineInputs(throttle=thr)
    names = ("intake.discharge_coefficient", "intake.idle_air_mass_flow", "friction.a0",
             "friction.a2")
    runs = {}
    for label, truth in (("same", i4), ("big", big)):
        params = EngineParams.from_engine(truth)
        runs[label] = (params, simulate_engine(params, inputs, 20.0))
    rows = ["| log | C_D / idle air / a0 / a2 off (same engine) | same engine: z, volume "
            "error, verdict | manifold x 1.5: z, volume error, verdict |",
            "|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for noise in (False, True):
            for period in (0.1, 0.05, 0.02):
                cells = []
                for label in ("same", "big"):
                    params, r = runs[label]
                    res = identify(i4, _logged(Path(tmp) / f"{label}.csv", r, params,
                                               inputs, period=period, noise=noise,
                                               rng=np.random.default_rng(0)))
                    c = res.adequacy["diagnostics"]["manifold_residual_vs_rate"]
                    verdict = "adequate" if res.adequacy["adequate"] else "not adequate"
                    if label == "same":
                        cells.append(" / ".join(
                            f"{100 * (_value(res.identified, n) / _value(i4, n) - 1):+.2f} %"
                            for n in names))
                    cells.append(f"{c['z']:+.1f}, {100 * c['volume_error']:+.2f} %, "
                                 f"{verdict}")
                rate = f"{1 / period:.0f} Hz"
                rows.append(f"| {'with noise' if noise else 'noise-free'}, {rate} | "
                            + " | ".join(cells) + " |")
    return "\n".join(rows)


def _script(name: str):
    """A module of scripts/ (not a package), imported from its file."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _misfire_detection() -> str:
    """Misfire detection rates on thesis_i4 (scripts/misfire_detection_rates.py: FPEM and
    MuJoCo edges, 12-1 and 60-2 wheels, 2 and 10 us jitter), per load, wheel, speed and
    jitter."""
    rates = _script("misfire_detection_rates")
    rows = ["| load | wheel | speed | jitter | hits / misfires | misses | false alarms / "
            "firings | largest healthy index | least misfire index |",
            "|---|---|---|---|---|---|---|---|---|"]
    for t in rates.totals(rates.detection_rows(progress=False)):
        rows.append(f"| {t[0]} | {t[1]} | {t[2]:g} rad/s | {t[3] * 1e6:g} us | {t[4]} / {t[5]} "
                    f"| {t[6]} | {t[7]} / {t[8]} | {t[9]:.2f} | {t[10]:.2f} |")
    return "\n".join(rows)


#: What rusEFI's own tests assert about each capture (its unit tests of these files; the
#: peer's numbers, quoted, not computed).
RUSEFI_ASSERTS = {
    "4b11-running.csv": "first rpm at row 30: 1436.23 +- 0.1; tooth angle error under 3 deg",
    "cranking_honda_k24a2_no_plugs.csv": "final rpm rounds to 188",
    "6g75-withsparkplugs-cranking.csv": "final rpm 143.40 +- 0.1",
    "6g75-without-spark-crank.csv": "rpm of the 720 deg before the last sync: 144.73 +- 0.1",
    "kawasaki-8-1-without-spark-plug-re_18.teeth": "first sync at row 12, 285.71 +- 1 rpm; "
                                                    "largest rpm 250-400",
    "kawasaki-8-1-with-spark-plug-re_11.teeth": "never synchronises",
    "nissan-HR12DDR-with-spark-plugs.csv": "final rpm rounds to 179 (a hard case)",
    "nb2-cranking-good.csv": "final rpm rounds to 876; VVT position 4.2627 +- 1e-4 deg",
}


def _rusefi_captures() -> str:
    """Both decoders on the eight rusEFI captures (`fpem wheel decode`'s decode.json
    figures) beside what rusEFI's tests assert about them."""
    from fpem.measurements.wheel.command import decode_capture, disagreement
    rows = ["| capture | rusEFI asserts | controller: first rpm (row), final rpm, largest "
            "rpm, tooth angle error | controller: syncs, teeth decoded | robust: final rpm, "
            "syncs, teeth decoded | robust: rpm of the 720 deg before the last sync | teeth "
            "both decoded / different | decode errors (controller / robust) | rejected "
            "pulses |", "|---|---|---|---|---|---|---|---|---|"]

    def rpm(x):
        return "-" if x is None else f"{x:.2f}"

    for name, wheel, label in CAPTURES:
        ctrl, robust = decode_capture(CAPTURE_DIR / name, wheel,
                                      cam_channel=CAM_CHANNELS.get(name))
        n = ctrl.capture.time.size
        first = ctrl.first_rpm()
        largest = float(np.nanmax(ctrl.rpm_90)) if np.isfinite(ctrl.rpm_90).any() else None
        err = ctrl.info.get("max_tooth_angle_error_deg")
        c1 = (f"{rpm(first[1])} (row {first[0]}), {rpm(ctrl.final_rpm())}, {rpm(largest)}, "
              f"{'-' if err is None else f'{err:.2f} deg'}" if first else "never")
        d = disagreement(ctrl, robust)
        syncs = [x["time"] for x in robust.syncs]
        cycle = 120.0 / (syncs[-1] - syncs[-3]) if len(syncs) >= 3 else None
        rows.append(f"| {label} | {RUSEFI_ASSERTS[name]} | {c1} | {len(ctrl.syncs)}, "
                    f"{int(ctrl.accepted.sum())} of {n} | {rpm(robust.final_rpm())}, "
                    f"{len(robust.syncs)}, {int(robust.accepted.sum())} of {n} | "
                    f"{rpm(cycle)} | "
                    f"{d['both_decoded']} / {d['different_tooth']} | {len(ctrl.errors)} / "
                    f"{len(robust.errors)} | {ctrl.capture.rejected_pulses} |")
    return "\n".join(rows)


def _tooth_errors() -> str:
    """The 4B11 capture's tooth errors learned on its first half and removed from its
    second (`decode.json`'s "tooth_errors", the robust decoder)."""
    from fpem.measurements.wheel.analysis import learn_tooth_errors
    from fpem.measurements.wheel.command import decode_capture
    _, robust = decode_capture(CAPTURE_DIR / "4b11-running.csv",
                               "36-2-1")
    e = learn_tooth_errors(robust)
    err = np.asarray(e["error_deg"])
    lo, hi = int(np.argmin(err)), int(np.argmax(err))
    return "\n".join([
        "| | figure |", "|---|---|",
        f"| spread of tooth speed about the revolution's mean (second half), before | "
        f"{e['spread_before_percent']:.2f} % |",
        f"| the same after learning | {e['spread_after_percent']:.2f} % |",
        f"| learned errors, least to largest | {err[lo]:+.2f} deg (tooth {lo + 1}) to "
        f"{err[hi]:+.2f} deg (tooth {hi + 1}): {e['error_range_deg']:.2f} deg |",
        f"| revolutions learned from / checked on | {e['revolutions_learned']:.1f} / "
        f"{e['revolutions_checked']:.1f} |"])


#: The changed engine of tests/measurements/test_identification.py (its TRUE).
RECOVERY_TRUE = {"intake.discharge_coefficient": 0.35, "intake.idle_air_mass_flow": 1.4e-4,
                 "friction.a0": 6.0e4, "friction.a2": 0.6}


def _identification_recovery() -> str:
    """`identify` on a noise-free log of a changed thesis_i4 (the test's engine and 8 s
    square wave, 10 Hz, the engine's spark map, no load), from the shipped values."""
    import tempfile
    from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
    from fpem.engine.march.integrator import simulate_engine
    from fpem.engine.params import EngineParams
    from fpem.measurements.identification import _value, engine_with, identify
    i4 = load_engine(engines_dir() / "thesis_i4.toml")
    true = engine_with(i4, RECOVERY_TRUE)
    params = EngineParams.from_engine(true)
    inputs = EngineInputs(throttle=ThrottleProfile.square_wave(7.7, 11.2, 4.0, 8.0, ramp=0.5),
                          load_torque=0.0)
    r = simulate_engine(params, inputs, 8.0, step_deg=1.0)
    with tempfile.TemporaryDirectory() as tmp:
        res = identify(i4, _logged(Path(tmp) / "clean.csv", r, params, inputs),
                       parameters=list(RECOVERY_TRUE))
    rows = ["| parameter | true | initial | identified (noise-free log) |", "|---|---|---|---|"]
    for name, x in RECOVERY_TRUE.items():
        got = _value(res.identified, name)
        rows.append(f"| {name} | {x:.6g} | {_value(i4, name):.6g} | {got:.6g} "
                    f"({100 * (got / x - 1):+.2f} %) |")
    return "\n".join(rows)


def _adequacy_seeds() -> str:
    """The step-1 diagnostics of adequacy (tests/measurements/test_adequacy.py's engines
    and throttles) over six noise seeds: the changed engine and the same with a manifold
    1.5 times the model's, on 8 s (two throttle steps) and 24 s (six) logs, 10 Hz, the
    engine's own spark map (as the test: with a fixed 25 deg, past this model's MBT, the
    bigger manifold's engine stalls at 5.8 s on the low throttle, on every grid), no
    load."""
    import tempfile
    from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
    from fpem.engine.march.integrator import simulate_engine
    from fpem.engine.params import EngineParams
    from fpem.measurements.identification import engine_with, identify
    i4 = load_engine(engines_dir() / "thesis_i4.toml")
    true = engine_with(i4, RECOVERY_TRUE)
    big = _bigger_manifold(true)
    step1 = ["intake.discharge_coefficient", "intake.idle_air_mass_flow"]
    rows = ["| log | correlation z | volume error | drift z (largest) | verdict |",
            "|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for label, engine in (("same engine", true), ("manifold x 1.5", big)):
            params = EngineParams.from_engine(engine)
            for t_end, steps in ((8.0, 2), (24.0, 6)):
                inputs = EngineInputs(throttle=ThrottleProfile.square_wave(
                    7.7, 11.2, 4.0, t_end, ramp=0.5), load_torque=0.0)
                r = simulate_engine(params, inputs, t_end, step_deg=1.0)
                z, vol, drift, ok = [], [], [], 0
                for seed in range(1, 7):
                    log = _logged(Path(tmp) / "log.csv", r, params, inputs, noise=True,
                                  rng=np.random.default_rng(seed))
                    a = identify(i4, log, parameters=step1).adequacy
                    c = a["diagnostics"]["manifold_residual_vs_rate"]
                    z.append(c["z"])
                    vol.append(100 * c["volume_error"])
                    drift.append(max(abs(d["z"]) for d in a["diagnostics"]["step1_drift"]
                                     .values()))
                    ok += bool(a["adequate"])
                rows.append(f"| {label}, {t_end:g} s ({steps} throttle steps) | "
                            f"{min(z):+.1f} .. {max(z):+.1f} | {min(vol):+.1f} .. "
                            f"{max(vol):+.1f} % | {max(drift):.1f} | adequate {ok}/6 |")
    return "\n".join(rows)


def _identification_bench() -> str:
    """scripts/bench_identification.py: a 60 s noisy tuning log and a 30 s validation log
    of a changed thesis_i4, the default parameters free, Nelder-Mead and least squares."""
    bench = _script("bench_identification")
    runs = bench.run(progress=False)
    tune = runs.pop("logs")[0]
    methods = list(runs)
    res = {m: runs[m][2] for m in methods}
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = ["| | " + " | ".join(m.replace("nelder-mead", "Nelder–Mead").replace(
        "least-squares", "least squares") for m in methods) + " |",
        "|---|" + "---|" * len(methods)]

    def row(label, fn):
        rows.append(f"| {label} | " + " | ".join(fn(m) for m in methods) + " |")

    row(f"wall time (2-core machine, load {load:.1f})", lambda m: f"{runs[m][0]:.0f} s")
    row("CPU time", lambda m: f"{runs[m][1]:.0f} s ({runs[m][1] / tune.duration:.2f} s per s "
                              "of log)")
    row("evaluations (step 1 + step 2)",
        lambda m: " + ".join(str(s.evaluations) for s in res[m].steps))
    row("final cost step 1 / step 2",
        lambda m: " / ".join(f"{s.cost:.4e}" for s in res[m].steps))
    for name in res[methods[0]].parameter_table():
        row(f"{name.split('.')[1]} (true {bench.TRUE[name]:g})",
            lambda m, n=name: "{:.4g} ± {:.2g}".format(
                res[m].parameter_table()[n]["identified"],
                res[m].parameter_table()[n].get("standard_error", float("nan"))))
    for label in ("tuning", "validation"):
        row(f"fit {label}: speed / pressure nrmse", lambda m, lab=label: " / ".join(
            f"{res[m].fits[lab][ch]['nrmse']:.4f}" for ch in ("crank_speed",
                                                            "manifold_pressure")))
    row("adequate", lambda m: "yes" if res[m].adequacy["adequate"] else "no")
    return "\n".join(rows)
