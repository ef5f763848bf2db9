"""The scenario runs: each ``run(engine, folder, progress)`` writes its figures and traces
into ``folder`` and returns its summary (thesis sections 3.4 and 4.4).
"""

from __future__ import annotations

import math

from pathlib import Path

import numpy as np

from fpem.definition import Engine
from fpem.engine.commands.inputs import EngineInputs, MisfirePattern, ThrottleProfile
from fpem.engine.scenarios.common import (HIGH_SPEED, IDLE_SPEED, _cylinder1_tdc_after,
                                          _deg_after, _firing_changes, _idle_high_square_wave,
                                          _params, _plateau_means, _reactions_at, _simulate,
                                          _summary_run, _throttles)
from fpem.engine.scenarios.plots import (_legend_outside, _mark_firings, _plt, _three_panel,
                                         coincident_groups, group_label)
from fpem.engine.scenarios.traces import _write_csv
from fpem.mechanism.phasing import FOUR_PI

__all__: list[str] = []


def _square_wave(engine: Engine, folder: Path, progress: bool) -> dict:
    plt = _plt()
    params = _params(engine)
    t_end = 20.0
    lo, hi, thr = _idle_high_square_wave(params, t_end)
    r = _simulate(params, EngineInputs(throttle=thr), t_end, progress, "square-wave")
    _three_panel(plt, [("FPEM (realization b)", r, "-")],
                 "Square-wave throttle (thesis Figures 3.11-3.13, 4.7)",
                 folder / "square_wave.png", params.intake)
    stride = _write_csv(folder / "traces.csv", r)
    return dict(throttle_deg=[lo, hi], plateau_mean_speeds=_plateau_means(r, thr, t_end),
                csv_stride=stride, run=_summary_run(r))


def _throttle_steps(name: str, targets: tuple[float, ...], dwell: float, title: str,
                    png: str):
    """A scenario holding the throttle of each target speed (rad/s) for ``dwell`` s."""
    def run(engine: Engine, folder: Path, progress: bool) -> dict:
        plt = _plt()
        params = _params(engine)
        levels = _throttles(params, *targets)
        thr = ThrottleProfile.staircase(levels, dwell, ramp=0.1)
        t_end = dwell * len(levels)
        r = _simulate(params, EngineInputs(throttle=thr), t_end, progress, name)
        _three_panel(plt, [("FPEM (realization b)", r, "-")], title, folder / png,
                     params.intake)
        stride = _write_csv(folder / "traces.csv", r)
        return dict(throttle_deg=levels, target_speeds=list(targets),
                    plateau_mean_speeds=_plateau_means(r, thr, t_end),
                    csv_stride=stride, run=_summary_run(r))
    return run


def _fluctuation(engine: Engine, folder: Path, progress: bool) -> dict:
    plt = _plt()
    params = _params(engine)
    (thr,) = _throttles(params, HIGH_SPEED)
    inputs = EngineInputs(throttle=thr)
    # 1 s to settle, then up to one cycle to cylinder 1's firing TDC and two cycles shown;
    # half a cycle to spare for a mean speed somewhat below the target
    t_end = 1.0 + 3.5 * FOUR_PI / HIGH_SPEED
    r = _simulate(params, inputs, t_end, progress, "fluctuation", step_deg=0.5)
    # two cycles from the first firing TDC of cylinder 1 after 1 s
    theta0 = _cylinder1_tdc_after(r, 1.0)
    theta1 = theta0 + 2 * FOUR_PI
    if theta1 > r.crank_angle[-1]:
        raise ValueError(f"fluctuation: {engine.source} runs at {r.mean_speed(1.0):.0f} rad/s, "
                         f"too slow for two whole cycles within {t_end:.2f} s")
    sel = (r.crank_angle >= theta0) & (r.crank_angle <= theta1)
    x = _deg_after(theta0, r.crank_angle[sel])
    idx = np.nonzero(sel)[0]
    reac = _reactions_at(r, idx)
    pos = r.piston_position[sel]

    _fluctuation_figure(plt, r, sel, x, reac, pos, theta0, theta1, folder)
    _pressure_figure(plt, r, sel, x, folder)
    stride = _write_csv(folder / "traces.csv", r)
    w = r.speed[sel]
    return dict(throttle_deg=thr, mean_speed=r.mean_speed(1.0),
                speed_fluctuation_peak_to_peak=float(w.max() - w.min()),
                rod1_tension_max=float(reac.rod_tension[:, 0].max()),
                rod1_axial_force_range=[float(reac.rod_axial_force[:, 0].min()),
                                        float(reac.rod_axial_force[:, 0].max())],
                piston_position_range=[float(pos.min()), float(pos.max())],
                csv_stride=stride, run=_summary_run(r))


def _fluctuation_figure(plt, r, sel, x, reac, pos, theta0: float, theta1: float,
                        folder: Path) -> None:
    """fluctuation.png: speed, crank angle against time, rod 1's forces and the piston
    positions over the two cycles ``sel`` (``x`` deg CA from ``theta0``)."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 10))
    axes[0].plot(x, r.speed[sel], "k-", lw=1.0)
    axes[0].set_ylabel("crank speed (rad/s)")
    axes[0].set_title("a) speed fluctuation; dashed: firing TDC, numbered by cylinder")
    t_ms = (r.time[sel] - r.time[sel][0]) * 1e3
    axes[1].plot(t_ms, np.degrees(np.mod(r.crank_angle[sel] - theta0, FOUR_PI)), "k-",
                 lw=1.0)
    axes[1].set_ylabel("crank angle mod 720 (deg CA)")
    axes[1].set_xlabel("time from cylinder 1's firing TDC (ms)")
    axes[1].set_title("b) crank angle position against time")
    axes[2].plot(x, reac.rod_tension[:, 0] / 1e3, "tab:blue", lw=1.0,
                 label="translational tension, rod 1")
    axes[2].plot(x, reac.rod_axial_force[:, 0] / 1e3, "tab:orange", lw=0.8, ls="--",
                 label="axial force in rod 1 (> 0 tension)")
    axes[2].set_ylabel("force (kN)")
    axes[2].set_title("c) rod 1: thesis translational tension (eq. 3.27) and axial load")
    _legend_outside(axes[2])
    # pistons on the same throw move together: one line per group, the label says so
    groups = coincident_groups(pos, 1e-9 * float(np.max(np.abs(pos))))
    styles = ["-", "--", "-.", ":"]
    for k, g in enumerate(groups):
        axes[3].plot(x, pos[:, g[0]] * 1e3, lw=1.0, ls=styles[k % 4],
                     label=group_label("piston", g))
    axes[3].set_ylabel("piston position (mm)")
    axes[3].set_title("d) distance of the piston pins from the crank axis (eq. 3.28)")
    _legend_outside(axes[3])
    for ax in (axes[0], axes[2], axes[3]):
        ax.set_xlim(0, 1440)
        ax.axvline(720, color="k", lw=1.2)
        ax.set_xlabel("crank angle from cylinder 1's firing TDC (deg CA)")
    axes[1].set_xlim(0, t_ms[-1])
    axes[1].axvline(float(np.interp(theta0 + FOUR_PI, r.crank_angle, r.time)
                          - r.time[sel][0]) * 1e3, color="k", lw=1.2)
    fig.canvas.draw()
    _mark_firings(axes[0], r, theta0, theta1)
    fig.suptitle(f"Two cycles at {r.mean_speed(1.0):.0f} rad/s (thesis Figures 4.9, 4.10; "
                 "the solid line at 720 deg CA separates the cycles)")
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.98))
    fig.savefig(folder / "fluctuation.png")
    plt.close(fig)


def _pressure_figure(plt, r, sel, x, folder: Path) -> None:
    """cylinder_pressure.png: every cylinder's pressure over the two cycles ``sel``."""
    fig, ax = plt.subplots(figsize=(8, 4))
    pressure = r.cylinder_pressure[sel] / 1e5
    for g in coincident_groups(pressure, 1e-9 * float(np.max(np.abs(pressure)))):
        ax.plot(x, pressure[:, g[0]], lw=1.0, label=group_label("cylinder", g))
    ax.set_xlabel("crank angle from cylinder 1's firing TDC (deg CA)")
    ax.set_ylabel("cylinder pressure (bar)")
    ax.set_xlim(0, 1440)
    _legend_outside(ax)
    ax.set_title("Cylinder pressures driving the pistons (realization b)")
    fig.tight_layout()
    fig.savefig(folder / "cylinder_pressure.png")
    plt.close(fig)


def _design_variation(engine: Engine, folder: Path, progress: bool) -> dict:
    plt = _plt()
    params = _params(engine)
    a = engine.arrays
    rod, radius = float(a.rod_length[0]), float(a.radius)
    bore = float(engine.cylinders[0].piston.bore)
    # the shorter stroke with a wider bore: the displacement stays (thesis Figure 3.16 shows
    # the mechanism's effect, not a smaller engine's)
    bore_c = bore / math.sqrt(0.9)
    changed = engine.with_changes(rod={"length": round(1.15 * rod, 6)},
                                  crankshaft={"radius": round(0.9 * radius, 6)},
                                  piston={"bore": round(bore_c, 7)})
    params_c = _params(changed)
    t_end = 12.0
    lo, hi, thr = _idle_high_square_wave(params, t_end)
    inputs = EngineInputs(throttle=thr)
    r0 = _simulate(params, inputs, t_end, progress, "design-variation (baseline)")
    r1 = _simulate(params_c, inputs, t_end, progress, "design-variation (changed)")
    lab0 = f"baseline: rod {rod * 1e3:.1f} mm, crank radius {radius * 1e3:.1f} mm"
    lab1 = (f"changed: rod {1.15 * rod * 1e3:.1f} mm (+15 %), crank radius "
            f"{0.9 * radius * 1e3:.1f} mm (-10 %), bore {bore_c * 1e3:.1f} mm (same V_d)")
    fig, axes = plt.subplots(2, 1, figsize=(8, 8))
    axes[0].plot(r0.time, r0.speed, "k-", lw=0.6, label=lab0)
    axes[0].plot(r1.time, r1.speed, "tab:red", lw=0.6, label=lab1)
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("crank speed (rad/s)")
    axes[0].legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=1)
    axes[0].set_title("Same throttle input (square wave), speed profiles")
    t_zoom = 7.5
    for r, style, lab in ((r0, "k-", "baseline"), (r1, "tab:red", "changed")):
        th0 = _cylinder1_tdc_after(r, t_zoom)
        sel = (r.crank_angle >= th0) & (r.crank_angle <= th0 + FOUR_PI)
        axes[1].plot(_deg_after(th0, r.crank_angle[sel]), r.speed[sel], style, lw=1.0,
                     label=f"{lab} ({r.mean_speed(t_zoom - 0.5, t_zoom + 0.5):.1f} rad/s mean)")
    axes[1].set_xlabel("crank angle from cylinder 1's firing TDC (deg CA)")
    axes[1].set_ylabel("crank speed (rad/s)")
    axes[1].set_xlim(0, 720)
    axes[1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
    axes[1].set_title(f"One cycle at t = {t_zoom:g} s (high-speed plateau), magnified")
    fig.suptitle("Design variation of the slider-crank (thesis Figure 3.16)")
    fig.tight_layout()
    fig.savefig(folder / "design_variation.png")
    plt.close(fig)
    s0 = _write_csv(folder / "traces_baseline.csv", r0)
    s1 = _write_csv(folder / "traces_changed.csv", r1)
    return dict(throttle_deg=[lo, hi], rod_length=[rod, 1.15 * rod],
                crank_radius=[radius, 0.9 * radius], bore=[bore, bore_c],
                displacement=[params.displacement, params_c.displacement],
                plateau_mean_speeds_baseline=_plateau_means(r0, thr, t_end),
                plateau_mean_speeds_changed=_plateau_means(r1, thr, t_end),
                csv_stride=[s0, s1], baseline=_summary_run(r0), changed=_summary_run(r1))


#: rad/s whose healthy throttle the ``misfire-persistent`` scenario holds (see ``_misfire``).
PERSISTENT_MISFIRE_SPEED = 95.0
#: rad/s: the engine has recovered from a misfire once its 720 deg mean speed stays this
#: close to its level before the misfire (thesis_i4, inline3, v6_60: back by 3.2-3.9 s,
#: 1.9-2.6 s after the misfire at 1.3 s, thesis_i4 with a 3.9 rad/s overshoot on the way).
RECOVERY_BAND = 0.5
#: s of engine time of the misfire scenarios: persistent (a level, no recovery), and the
#: single and consecutive misfires at 1.3 s with the recovery after them.
MISFIRE_T_END = {"persistent": 2.4, "single": 5.0, "consecutive": 5.0}


def _cycle_means(r, phi1: float):
    """``(t, mean speed)`` per 720 deg cycle of cylinder 1 (``t`` its end), rad/s."""
    n = int((r.crank_angle[-1] - phi1) // FOUR_PI)
    tk = np.interp(phi1 + FOUR_PI * np.arange(n + 1), r.crank_angle, r.time)
    return tk[1:], FOUR_PI / np.diff(tk)


def _recovery(t_cyc, w_cyc, t_misfire: float, ref: float) -> float | None:
    """End of the last cycle after ``t_misfire`` whose mean is outside ``ref`` +-
    :data:`RECOVERY_BAND` (None: still outside at the end of the run)."""
    after = t_cyc > t_misfire
    out = np.nonzero(after & (np.abs(w_cyc - ref) > RECOVERY_BAND))[0]
    if not out.size:
        return float(t_misfire)
    k = int(out[-1])
    return float(t_cyc[k + 1]) if k + 1 < t_cyc.size else None


def _recovery_axes(ax, r, phi1: float, t_misfire: float, ref: float, recovered,
                   what: str = "misfire") -> None:
    """The whole run's 720 deg mean speed, the (first) misfire and the recovery marked."""
    t_cyc, w_cyc = _cycle_means(r, phi1)
    ax.plot(t_cyc, w_cyc, "k.-", lw=0.9, ms=4, label="mean speed of each 720 deg cycle")
    ax.axhspan(ref - RECOVERY_BAND, ref + RECOVERY_BAND, color="tab:green", alpha=0.15,
               label=f"level before the misfire +- {RECOVERY_BAND:g} rad/s")
    ax.axvline(t_misfire, color="tab:red", lw=1.0, label=what)
    if recovered is not None:
        ax.axvline(recovered, color="tab:green", lw=1.0, ls="--",
                   label=f"recovered at {recovered:.2f} s")
    ax.set_xlim(0.0, float(r.time[-1]))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cycle-mean speed (rad/s)")
    if recovered is not None:
        ax.set_title(f"recovery: back within {RECOVERY_BAND:g} rad/s "
                     f"{recovered - t_misfire:.2f} s after the {what}")
    else:
        ax.set_title(f"recovery: not back within {RECOVERY_BAND:g} rad/s by the end")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)


def _misfire(kind: str):
    def run(engine: Engine, folder: Path, progress: bool) -> dict:
        plt = _plt()
        params = _params(engine)
        if kind == "persistent" and engine.n_cylinders == 1:
            raise ValueError(f"misfire-persistent: {engine.source} has one cylinder; with it "
                             "misfiring in every cycle nothing burns and the engine stops")
        # a dead cylinder at idle stalls an engine carrying its accessory load at the healthy
        # idle throttle (there is no idle controller here): it gets the throttle of
        # PERSISTENT_MISFIRE_SPEED, the air an idle controller would add
        (thr,) = _throttles(params, PERSISTENT_MISFIRE_SPEED if kind == "persistent"
                            else IDLE_SPEED)
        if kind == "persistent":
            pattern = MisfirePattern.persistent_in(1)
            title = "Cylinder 1 misfiring in every cycle (thesis Figure 4.12)"
        elif kind == "single":
            pattern = MisfirePattern.single(1, 8)
            title = "A single intermittent misfire of cylinder 1 (thesis Figures 3.19, 4.13a)"
        else:
            pattern = MisfirePattern.consecutive(1, 8, 2)
            title = "Two consecutive misfires of cylinder 1 (thesis Figure 4.13b)"
        t_end = MISFIRE_T_END[kind]
        r = _simulate(params, EngineInputs(throttle=thr, misfire=pattern), t_end, progress,
                      f"misfire-{kind}", step_deg=1.0)
        # window: 6 cycles from cylinder 1's firing TDC of cycle 6, two cycles before the
        # (first) misfire in cycle 8
        phi1 = r.firing_angles[0]
        theta0 = phi1 + FOUR_PI * 6
        theta1 = min(theta0 + 6 * FOUR_PI, r.crank_angle[-1])
        sel = (r.crank_angle >= theta0) & (r.crank_angle <= theta1)
        recovers = kind != "persistent"
        fig, axes = plt.subplots(3 if recovers else 2, 1,
                                 figsize=(9, 9.5 if recovers else 6.5))
        axes[0].plot(_deg_after(theta0, r.crank_angle[sel]), r.speed[sel], "k-", lw=0.9)
        axes[0].set_xlabel("crank angle from cylinder 1's firing TDC two cycles before the "
                           "misfire (deg CA)")
        axes[0].set_ylabel("crank speed (rad/s)")
        axes[0].set_xlim(0, np.degrees(theta1 - theta0))
        axes[0].set_title("speed; dashed grey: firing TDC with burn, solid red: TDC without "
                          "burn (misfire); numbers: cylinder")
        _mark_firings(axes[0], r, theta0, theta1)
        t, cyl, burnt, dw = _firing_changes(r)
        th = np.interp(t, r.time, r.crank_angle)
        ws = (th >= theta0) & (th < theta1)
        colors = np.where(burnt[ws], "tab:gray", "tab:red")
        pos = np.arange(np.count_nonzero(ws))
        axes[1].bar(pos, dw[ws], color=colors)
        axes[1].set_xticks(pos, [f"{c}" for c in cyl[ws]])
        axes[1].set_xlabel("firing in order (label: cylinder; red: misfire)")
        axes[1].set_ylabel("speed change to next TDC (rad/s)")
        axes[1].set_title("speed change over each firing interval (firing TDC to the next)")
        extra = {}
        if recovers:
            t_mis = float(t[~burnt][0])
            t_cyc, w_cyc = _cycle_means(r, phi1)
            ref = float(w_cyc[(t_cyc > t_mis - 2 * FOUR_PI / w_cyc[0]) & (t_cyc <= t_mis)][-1])
            back = _recovery(t_cyc, w_cyc, t_mis, ref)
            _recovery_axes(axes[2], r, phi1, t_mis, ref, back,
                           "misfire" if kind == "single" else "first misfire")
            extra = dict(misfire_time=t_mis, speed_before=ref, recovered_at=back,
                         recovery_time=None if back is None else back - t_mis,
                         recovery_band=RECOVERY_BAND,
                         overshoot=float(np.max(w_cyc[t_cyc > t_mis]) - ref),
                         cycle_mean_dip=float(ref - np.min(w_cyc[t_cyc > t_mis])))
        fig.suptitle(f"{title}, {r.mean_speed(0.2, 0.8):.0f} rad/s")
        fig.tight_layout()
        fig.savefig(folder / f"misfire_{kind}.png")
        plt.close(fig)
        stride = _write_csv(folder / "traces.csv", r)
        mis = ~burnt
        return dict(throttle_deg=thr, misfire_events=int(np.count_nonzero(mis)), **extra,
                    speed_drop_per_misfire=[float(-x) for x in dw[mis]],
                    largest_other_change=float(np.max(np.abs(dw[~mis]))) if np.any(~mis)
                    else None,
                    csv_stride=stride, run=_summary_run(r))
    return run


def _fpem_vs_mvem(engine: Engine, folder: Path, progress: bool) -> dict:
    plt = _plt()
    params = _params(engine)
    t_end = 12.0
    lo, hi, thr = _idle_high_square_wave(params, t_end)
    inputs = EngineInputs(throttle=thr)
    runs = {real: _simulate(params.with_realization(real), inputs, t_end, progress,
                            f"fpem-vs-mvem ({real})") for real in ("b", "a", "mvem")}
    labels = {"b": "FPEM, realization b (piston forces)",
              "a": "FPEM, realization a (torques on the crank)",
              "mvem": "MVEM (J omega' = tau_i - tau_f - tau_p - tau_L)"}
    styles = {"b": "k-", "a": "tab:blue", "mvem": "tab:red"}
    fig, axes = plt.subplots(3, 1, figsize=(11, 9))
    for real, r in runs.items():
        axes[0].plot(r.time, r.speed, styles[real], lw=0.6, label=labels[real])
        axes[1].plot(r.time, r.manifold_pressure / 1e3, styles[real], lw=0.8,
                     label=labels[real])
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("crank speed (rad/s)")
    _legend_outside(axes[0])
    axes[1].set_xlabel("time (s)")
    axes[1].set_ylabel("manifold pressure (kPa)")
    grid = runs["mvem"].time
    spread = max(float(np.max(np.abs(np.interp(grid, r.time, r.manifold_pressure)
                                      - runs["mvem"].manifold_pressure))) for r in runs.values())
    axes[1].set_title(f"manifold pressure: the three lines lie within {spread / 1e3:.2g} kPa "
                      "of each other (MVEM, red, drawn last)")
    t_zoom = 3.5
    rb = runs["b"]
    th0 = _cylinder1_tdc_after(rb, t_zoom)
    for real, r in runs.items():
        sel = (r.crank_angle >= th0) & (r.crank_angle <= th0 + FOUR_PI)
        axes[2].plot(_deg_after(th0, r.crank_angle[sel]), r.speed[sel], styles[real],
                     lw=1.0, label=labels[real])
    axes[2].set_xlim(0, 720)
    axes[2].set_xlabel(f"crank angle from cylinder 1's firing TDC near t = {t_zoom:g} s "
                       "(deg CA)")
    axes[2].set_ylabel("crank speed (rad/s)")
    _legend_outside(axes[2])
    _mark_firings(axes[2], rb, th0, th0 + FOUR_PI)
    fig.suptitle("FPEM against the mean-value model on the same throttle input")
    fig.tight_layout()
    fig.savefig(folder / "fpem_vs_mvem.png")
    plt.close(fig)
    strides = {real: _write_csv(folder / f"traces_{real}.csv", r) for real, r in runs.items()}
    out = dict(throttle_deg=[lo, hi], csv_stride=strides)
    for real, r in runs.items():
        out[real] = dict(_summary_run(r),
                         plateau_mean_speeds=_plateau_means(r, thr, t_end))
    return out
