"""The ``idle-speed-control`` scenario: linear models, the PI design and the closed loop on
the FPEM, as plots, traces and figures (``fpem simulate --scenario idle-speed-control``).

Registered with :func:`fpem.engine.scenarios.register_scenario` when :mod:`fpem.control` is
imported.  Files written: ``bode.png`` (MVEM against FPEM cycle-mean linear models at idle
and 150 rad/s), ``loop.png`` (the designed loop gain with its margins, and the linear
closed-loop load response), ``idle_speed_control.png`` (the nonlinear closed loop through a
load step and a misfire, with the fixed-throttle engine for comparison), ``traces.csv``.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from fpem.control.idle import IdleController, IdleRun, design_idle_controller, run_idle_loop
from fpem.control.linear import LinearModel, linear_model
from fpem.control.systems import INPUT_NAMES, engine_params
from fpem.definition import Engine
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, MisfirePattern
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.scenarios.common import HIGH_SPEED, IDLE_SPEED, record_run, scenario_step
from fpem.engine.scenarios.registry import Scenario, register_scenario

__all__ = ["IDLE_SCENARIO", "BANDWIDTH", "PHASE_MARGIN", "LOAD_STEP", "settling_figures"]

#: Design targets: crossover of the loop gain (rad/s) and phase margin (deg).
BANDWIDTH, PHASE_MARGIN = 4.0, 60.0
#: Accessory load switched on (an alternator), N m; when, s; run length, s.
LOAD_STEP, T_LOAD, T_END = 5.0, 0.5, 5.0
#: Cycle of cylinder 1 without burn (about t = 3.5 s at idle).
MISFIRE_CYCLE = 21
#: Settling band of the cycle-mean speed around the reference, rad/s.
SETTLING_BAND = 1.0


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
                         "font.size": 9, "legend.fontsize": 8})
    return plt


def _bode(plt, models: dict[tuple[str, float], LinearModel], path: Path) -> None:
    """Magnitude and phase of every input to mean speed, and throttle to manifold pressure."""
    import control
    channels = [(0, 0, "throttle -> mean speed", "(rad/s)/deg"),
                (0, 1, "spark advance -> mean speed", "(rad/s)/deg"),
                (0, 2, "load torque -> mean speed", "(rad/s)/(N m)"),
                (1, 0, "throttle -> manifold pressure", "kPa/deg")]
    styles = {("mvem", IDLE_SPEED): ("tab:blue", "-"), ("fpem", IDLE_SPEED): ("k", "--"),
              ("mvem", HIGH_SPEED): ("tab:red", "-"), ("fpem", HIGH_SPEED): ("tab:orange", "--")}
    fig, axes = plt.subplots(2, 4, figsize=(13, 6.2), sharex=True)
    for key, lm in models.items():
        # the FPEM model is a cycle model: plotted up to half its Nyquist frequency
        w_max = 0.5 * math.pi / lm.period if key[0] == "fpem" else 100.0
        w = np.logspace(-1, math.log10(w_max), 300)
        colour, ls = styles[key]
        label = f"{'MVEM' if key[0] == 'mvem' else 'FPEM cycle-mean'}, {key[1]:g} rad/s"
        for col, (o, i, title, unit) in enumerate(channels):
            resp = control.frequency_response(lm.system[o, i], w)
            mag = np.abs(resp.complex).ravel() * (1e-3 if o == 1 else 1.0)
            phase = np.degrees(np.unwrap(np.angle(resp.complex).ravel()))
            axes[0, col].loglog(w, mag, color=colour, ls=ls, lw=1.2, label=label)
            axes[1, col].semilogx(w, phase, color=colour, ls=ls, lw=1.2, label=label)
            axes[0, col].set_title(title)
            axes[0, col].set_ylabel(f"|G| {unit}")
            axes[1, col].set_ylabel("phase (deg)")
            axes[1, col].set_xlabel("frequency (rad/s)")
    axes[1, 0].legend(loc="lower left", framealpha=0.9)
    fig.suptitle("Linear models at zero load: MVEM (control.linearize) against the FPEM "
                 "cycle-mean linearisation")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _loop(plt, ctrl: IdleController, path: Path) -> dict:
    import control
    loop = ctrl.loop_gain()
    w = np.logspace(-1, 2, 400)
    resp = control.frequency_response(loop, w)
    mag, phase = np.abs(resp.complex).ravel(), np.degrees(np.unwrap(np.angle(resp.complex).ravel()))
    plant_load = control.ss2tf(ctrl.plant.system[0, 2])
    plant_thr = control.ss2tf(ctrl.plant.system[0, 0])
    # mean-speed response to load: G_L / (1 + C F G)
    disturbance = plant_load * control.feedback(1, ctrl.transfer_function() * plant_thr)
    t = np.linspace(0, 4.0, 801)
    step = control.step_response(disturbance * LOAD_STEP, t)
    y = np.asarray(step.outputs).ravel()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5))
    axes[0].loglog(w, mag, "k-")
    axes[0].axhline(1.0, color="tab:gray", lw=0.8)
    axes[0].axvline(ctrl.crossover, color="tab:blue", ls="--", lw=0.8)
    axes[0].set_ylabel("|L|")
    axes[0].set_title(f"loop gain L = C F G: crossover {ctrl.crossover:.2f} rad/s, gain margin "
                      f"{20 * math.log10(ctrl.gain_margin):.1f} dB at "
                      f"{ctrl.gain_crossover_phase:.1f} rad/s")
    axes[1].semilogx(w, phase, "k-")
    axes[1].axhline(-180.0, color="tab:gray", lw=0.8)
    axes[1].axvline(ctrl.crossover, color="tab:blue", ls="--", lw=0.8)
    axes[1].set_ylabel("phase of L (deg)")
    axes[1].set_xlabel("frequency (rad/s)")
    axes[1].set_title(f"phase margin {ctrl.phase_margin:.1f} deg")
    axes[2].plot(t, y, "k-")
    axes[2].set_xlabel("time after the load step (s)")
    axes[2].set_ylabel("mean speed change (rad/s)")
    axes[2].set_title(f"linear closed loop: {LOAD_STEP:g} N m load step")
    fig.suptitle(f"PI idle-speed design on the FPEM cycle-mean model at {ctrl.speed_ref:g} "
                 f"rad/s: K_p = {ctrl.gain:.4f} deg/(rad/s), T_i = {ctrl.integral_time:.3f} s, "
                 f"filter {ctrl.filter_time * 1e3:.0f} ms", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return dict(linear_dip=float(-y.min()),
                linear_settling_time=_settle(t, y, 0.0, SETTLING_BAND))


def _settle(t, y, ref, band) -> float:
    """Time of the last sample outside ``ref +- band`` (nan: never outside)."""
    out = np.nonzero(np.abs(np.asarray(y) - ref) > band)[0]
    return float(t[out[-1]]) if out.size else math.nan


def settling_figures(run: IdleRun, ref: float, t_from: float, t_to: float,
                     band: float = SETTLING_BAND) -> dict:
    """Dip (largest fall of the cycle-mean speed below ``ref``), its time and the settling
    time (last exit of ``ref +- band``) after ``t_from``, within ``[t_from, t_to)``."""
    cm = run.cycle_mean_speed()
    sel = (run.time >= t_from) & (run.time < t_to) & np.isfinite(cm)
    t, y = run.time[sel], cm[sel]
    k = int(np.argmin(y))
    last = _settle(t, y, ref, band)
    return dict(dip=float(ref - y[k]), dip_time=float(t[k] - t_from),
                settling_time=float(last - t_from) if math.isfinite(last) else 0.0,
                settled=bool(abs(y[-1] - ref) <= band))


def _open_loop(engine, ctrl, t_end):
    """The same load step with the throttle held (no controller): simulate_engine."""
    params = engine_params(engine, "b")
    load = lambda t, w: ctrl.plant.load + LOAD_STEP * np.clip((np.asarray(t) - T_LOAD) / 0.02,
                                                               0.0, 1.0)
    inputs = EngineInputs(throttle=ctrl.throttle_0, spark_advance_deg=ctrl.plant.spark_advance_deg,
                          load_torque=load, misfire=MisfirePattern.single(1, MISFIRE_CYCLE))
    try:
        return simulate_engine(params, inputs, t_end, **scenario_step({})), None
    except EngineStallError as exc:
        return None, exc.time


def _write_csv(path: Path, run: IdleRun) -> None:
    cm = run.cycle_mean_speed()
    cols = dict(time_s=run.time, crank_angle_rad=run.crank_angle, speed_rad_s=run.speed,
                cycle_mean_speed_rad_s=cm, speed_filtered_rad_s=run.speed_filtered,
                manifold_pressure_pa=run.manifold_pressure, throttle_deg=run.throttle_deg,
                load_torque_nm=run.load_torque)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(zip(*(np.char.mod("%.9g", v) for v in cols.values())))


def _closed_loop_plot(plt, run: IdleRun, open_loop, stall_time, ctrl, misfire_time, path):
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    ax = axes[0]
    ax.plot(run.time, run.speed, color="tab:gray", lw=0.4, label="crank speed (instantaneous)")
    ax.plot(run.time, run.cycle_mean_speed(), "k-", lw=1.3, label="closed loop, 720 deg mean")
    if open_loop is not None:
        t_back = np.interp(open_loop.crank_angle - 4 * np.pi, open_loop.crank_angle,
                           open_loop.time, left=np.nan)
        ax.plot(open_loop.time, 4 * np.pi / (open_loop.time - t_back), color="tab:red", lw=1.1,
                label="throttle held, 720 deg mean")
    elif stall_time is not None:
        ax.axvline(stall_time, color="tab:red", lw=1.0, label="throttle held: stalls")
    ax.axhline(ctrl.speed_ref, color="tab:blue", lw=0.8, ls=":", label="reference")
    ax.set_ylabel("crank speed (rad/s)")
    lo = ax.get_ylim()[0]
    ax.set_ylim(lo, ctrl.speed_ref + 0.8 * (ctrl.speed_ref - lo))   # room for the legend
    ax.legend(loc="upper center", framealpha=0.9, ncol=2)
    ax.set_title(f"accessory load +{LOAD_STEP:g} N m at {T_LOAD:g} s; cylinder 1 misfires in "
                 f"its cycle {MISFIRE_CYCLE} ({misfire_time:.2f} s in closed loop)")
    axes[1].plot(run.time, run.throttle_deg, "k-", lw=1.0)
    axes[1].set_ylabel("throttle (deg)")
    axes[2].plot(run.time, run.manifold_pressure / 1e3, "k-", lw=0.8, label="manifold pressure")
    axes[2].set_ylabel("manifold pressure (kPa)")
    ax2 = axes[2].twinx()
    ax2.plot(run.time, run.load_torque, color="tab:green", lw=1.0, label="load torque")
    ax2.set_ylabel("load torque (N m)", color="tab:green")
    ax2.set_ylim(-0.5, 3 * LOAD_STEP)
    ax2.grid(False)
    axes[2].set_xlabel("time (s)")
    for a in axes:
        a.axvline(misfire_time, color="tab:red", lw=0.6, ls="--")
    fig.suptitle("Idle-speed control on the nonlinear FPEM (realization b, python-control)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


@contextmanager
def _step(progress: bool, label: str):
    """``  label ...`` on stderr before a step and ``  label: 1.2 s`` after it."""
    wall = time.perf_counter()
    if progress:
        print(f"  {label} ...", file=sys.stderr, flush=True)
    yield
    if progress:
        print(f"  {label}: {time.perf_counter() - wall:.1f} s", file=sys.stderr, flush=True)


def _run(engine: Engine, folder: Path, progress: bool) -> dict:
    plt = _plt()
    with _step(progress, f"linear models (MVEM and FPEM cycle-mean) at {IDLE_SPEED:g} and "
                         f"{HIGH_SPEED:g} rad/s"):
        models = {(m, w): linear_model(engine, w, 0.0, model=m)
                  for w in (IDLE_SPEED, HIGH_SPEED) for m in ("mvem", "fpem")}
        _bode(plt, models, folder / "bode.png")
    with _step(progress, f"PI design at {IDLE_SPEED:g} rad/s"):
        ctrl = design_idle_controller(engine, IDLE_SPEED, 0.0, bandwidth=BANDWIDTH,
                                      phase_margin=PHASE_MARGIN)
        linear = _loop(plt, ctrl, folder / "loop.png")
    with _step(progress, f"closed loop on the FPEM, {T_END:g} s of engine time"):
        run = run_idle_loop(engine, ctrl, t_end=T_END, load_step=LOAD_STEP, t_load=T_LOAD,
                            misfire_cycle=MISFIRE_CYCLE, progress=progress)
    misfire_time = float(np.interp(4 * np.pi * MISFIRE_CYCLE, run.crank_angle, run.time))
    # the closed-loop run for fpem simulate's OBD-like log.csv (throttle and load as logged)
    record_run("closed loop", engine_params(engine, "b"), EngineInputs(
        throttle=lambda t: np.interp(t, run.time, run.throttle_deg),
        spark_advance_deg=ctrl.plant.spark_advance_deg,
        load_torque=lambda t, w: np.interp(t, run.time, run.load_torque)), run)
    with _step(progress, f"the same with the throttle held, {T_END:g} s of engine time"):
        open_loop, stall = _open_loop(engine, ctrl, T_END)
    _closed_loop_plot(plt, run, open_loop, stall, ctrl, misfire_time,
                      folder / "idle_speed_control.png")
    _write_csv(folder / "traces.csv", run)
    load_fig = settling_figures(run, ctrl.speed_ref, T_LOAD, misfire_time - 0.1)
    mis_fig = settling_figures(run, ctrl.speed_ref, misfire_time - 0.1, T_END)
    lin = {}
    for (m, w), lm in models.items():
        lin[f"{m}_{w:g}"] = dict(
            poles=[[float(p.real), float(p.imag)] for p in lm.poles()],
            dc_gain={f"{o}/{i}": float(lm.dc_gain()[k, j])
                     for k, o in enumerate(("crank_speed", "manifold_pressure"))
                     for j, i in enumerate(INPUT_NAMES)},
            throttle_deg=lm.throttle_deg, manifold_pressure=lm.manifold_pressure,
            period=lm.period, spark_advance_deg=lm.spark_advance_deg,
            spark=lm.spark_source)
    return dict(
        linear_models=lin,
        controller=dict(gain_deg_per_rad_s=ctrl.gain, integral_time=ctrl.integral_time,
                        filter_time=ctrl.filter_time, bandwidth_target=BANDWIDTH,
                        phase_margin_target=PHASE_MARGIN, crossover=ctrl.crossover,
                        phase_margin_deg=ctrl.phase_margin,
                        gain_margin_db=20 * math.log10(ctrl.gain_margin),
                        phase_crossover=ctrl.gain_crossover_phase, throttle_0=ctrl.throttle_0),
        linear_load_step=linear,
        load_step=dict(torque=LOAD_STEP, time=T_LOAD, **load_fig),
        misfire=dict(cycle=MISFIRE_CYCLE, time=misfire_time, **mis_fig),
        throttle_range_deg=[float(run.throttle_deg.min()), float(run.throttle_deg.max())],
        open_loop=(dict(stalled_at=stall) if open_loop is None else
                   dict(final_mean_speed=open_loop.mean_speed(T_END - 0.5))),
        settling_band=SETTLING_BAND, wall_time_closed_loop_s=run.wall_time_s,
        spark=("held at the plant's operating point, " + ctrl.plant.spark_source))


IDLE_SCENARIO = Scenario(
    "idle-speed-control", "Idle-speed control: PI on throttle, load step and misfire",
    "",                         # no figure of the thesis: a worked example beyond it
    "linear models (MVEM and FPEM cycle-mean), a PI designed on them, run on the FPEM "
    "through an accessory-load step and a single misfire", _run)
register_scenario(IDLE_SCENARIO)
