"""The figures of the validation report, drawn with matplotlib's Agg backend as PNG bytes.

Pointwise errors, trajectory differences, the speed fluctuation of the free spin and the rod
forces over a cycle; each figure is a function of a :class:`fpem.validation.state.ValidationResult`.
"""

from __future__ import annotations

import io
import math

import numpy as np

from fpem.engine.scenarios.plots import coincident_groups, group_label

__all__ = [
    "figures",
]


#: Colours of the references in every figure.
COLOURS = {"fpem": "#222222", "pinocchio-urdf": "#1f77b4", "pinocchio-mjcf": "#17becf",
           "mujoco-soft": "#d62728", "mujoco-exact": "#ff7f0e"}


#: References drawn in the rod-force figure (one per simulator family) and their markers.
ROD_FORCE_MARKERS = {"pinocchio-urdf": "o", "mujoco-soft": "s"}


# --------------------------------------------------------------------------- figures

def _png(fig) -> bytes:
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _tol_of(result, name: str, reference: str) -> float | None:
    for c in result.checks:
        if c.name == name and c.reference == reference and math.isfinite(c.tolerance):
            return c.tolerance
    return None


def _fig_pointwise(result):
    import matplotlib.pyplot as plt
    data = result.plots.get("pointwise")
    if not data or not data["errors"]:
        return None
    refs = list(data["errors"])
    fig, axes = plt.subplots(len(refs), 1, figsize=(9, 2.1 * len(refs)), sharex=True,
                             squeeze=False)
    deg = np.degrees(data["theta"])
    for ax, name in zip(axes[:, 0], refs):
        scale = data["scale"][name]
        rel = np.maximum(data["errors"][name] / scale, 1e-18)
        ax.semilogy(deg, rel, ".", ms=2, color=COLOURS.get(name, "k"), alpha=0.6)
        tol = _tol_of(result, "crank-acceleration", name)
        if tol:
            ax.axhline(tol / scale, color="k", ls="--", lw=1)
        ax.set_ylabel("|err| / max|θ''|")
        ax.set_title(f"{name}: max|θ''| = {scale:.3g} rad/s²" +
                     ("; dashed line: tolerance" if tol else ""), fontsize=9, loc="left")
        ax.grid(True, which="major", alpha=0.3)
    axes[-1, 0].set_xlabel("crank angle θ (deg CA)")
    axes[-1, 0].set_xlim(0, 360)
    axes[-1, 0].set_xticks(np.arange(0, 361, 45))
    fig.suptitle("Pointwise crank acceleration: error against crank angle", fontsize=11)
    fig.tight_layout()
    return _png(fig)


def _fig_trajectories(result):
    import matplotlib.pyplot as plt
    sz = result.sizes
    rows = [(k, t) for k, t in (
        ("zero_input", f"{sz.zero_input_duration:g} s from 3000 rpm, no input"),
        ("gas_force", f"{sz.gas_duration:g} s from 3000 rpm, synthetic gas force and load"))
        if result.plots.get(k)]
    if not rows:
        return None
    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 4.4 * len(rows)), squeeze=False)
    for (key, title), (ax_w, ax_e) in zip(rows, axes):
        d = result.plots[key]
        fp = d["fpem"]
        ax_w.plot(fp.time, fp.omega * 60 / (2 * np.pi), color=COLOURS["fpem"], lw=2.5,
                  label="FPEM (DOP853)")
        for name, tr in d["references"].items():
            ax_w.plot(tr.time, tr.omega * 60 / (2 * np.pi), color=COLOURS.get(name),
                      lw=0.9, ls="--", label=name)
        shown = min(float(fp.time[-1]), 0.1)
        ax_w.set_xlim(0.0, shown)
        ax_w.set_xlabel("time (s)")
        ax_w.set_ylabel("crank speed (rpm)")
        ax_w.set_title(title + (f" (first {shown:g} s)" if shown < fp.time[-1] else "") +
                       "\nreferences dashed, drawn on the FPEM line", fontsize=9, loc="left")
        _legend_below(ax_w)
        ax_w.grid(alpha=0.3)
        tolerances = {}
        dtheta = d.get("dtheta", {})
        for name, (t, err) in dtheta.items():
            ax_e.semilogy(t, np.maximum(err, 1e-16), color=COLOURS.get(name), lw=1,
                          label=_coincidence_label(name, dtheta))
            check = "trajectory-zero-input" if key == "zero_input" else "trajectory-gas-force"
            tol = _tol_of(result, check, name)
            if tol:
                tolerances[tol] = COLOURS.get(name)
        for tol, col in tolerances.items():
            ax_e.axhline(tol, color=col, ls=":", lw=1)
        ax_e.set_xlabel("time (s)")
        ax_e.set_ylabel("|θ_ref − θ_FPEM| (rad)")
        ax_e.set_title("crank-angle difference (dotted: tolerances)\n" +
                       ("against the FPEM's RK4 on the same steps" if key == "gas_force" else
                        "against the tight FPEM"), fontsize=9, loc="left")
        ax_e.grid(alpha=0.3)
        _legend_below(ax_e)
    fig.tight_layout()
    return _png(fig)


def _fig_published(result):
    """Each published signal: the reference and fpem overlaid, and the error over time."""
    import matplotlib.pyplot as plt
    d = result.plots.get("published_results")
    if not d or not d["signals"]:
        return None
    names = list(d["signals"])
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 3.2 * len(names)), squeeze=False)
    t = d["time"]
    for name, (ax_v, ax_e) in zip(names, axes):
        s = d["signals"][name]
        ax_v.plot(t, s["reference"], color="0.3", lw=2.5, label=f"MSL {d['model']} (Dymola)")
        ax_v.plot(t, s["fpem"], color="tab:red", lw=1.0, ls="--", label="fpem")
        ax_v.set_ylabel(f"{name} ({s['unit']})")
        ax_v.set_xlabel("time (s)")
        ax_v.grid(alpha=0.3)
        ax_v.legend(fontsize=7, loc="upper left")
        ax_e.semilogy(t, np.maximum(s["error"], 1e-16), color="tab:red", lw=0.8,
                      label="|fpem − reference|")
        ax_e.axhline(s["tolerance"], color="k", ls=":", lw=1,
                     label="tolerance (reference's error + ours)")
        ax_e.set_ylabel(f"error ({s['unit']})")
        ax_e.set_xlabel("time (s)")
        ax_e.grid(alpha=0.3)
        ax_e.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Published result {d['model']}: trajectories (left) and error (right)",
                 fontsize=11)
    fig.tight_layout()
    return _png(fig)


def _legend_beside(ax):
    """The legend right of the axes, where it cannot hide data."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def _legend_below(ax):
    """The legend under the axes' x label, where it cannot hide data."""
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2,
              borderaxespad=0.0)


#: Two error curves closer than this factor everywhere draw as one line on a log axis
#: (5 % is well under a line width over the 10-16 decades these axes span).
_SAME_ON_LOG_AXIS = 0.05


def _coincidence_label(name: str, curves: dict) -> str:
    """``name``, or ``"name (under other: the lines coincide)"`` when the curve of an
    earlier reference hides it."""
    t, err = curves[name]
    err = np.maximum(np.asarray(err, float), 1e-16)
    for other, (t2, err2) in curves.items():
        if other == name:
            break
        e2 = np.interp(t, t2, np.maximum(np.asarray(err2, float), 1e-16))
        if np.all(np.abs(np.log(err / e2)) <= np.log1p(_SAME_ON_LOG_AXIS)):
            return f"{name} (coincides with {other})"
    return name


def _fig_fluctuation(result):
    import matplotlib.pyplot as plt
    d = result.plots.get("free_spin")
    if not d:
        return None
    fp = d["fpem"]
    start = d["start"]
    fig, ax = plt.subplots(figsize=(9, 3.6))
    deg = np.degrees(fp.theta)
    ax.plot(deg, fp.omega, color=COLOURS["fpem"], lw=2.5, label=f"FPEM: {d['count']} maxima")
    for name, tr in d["references"].items():
        ax.plot(np.degrees(tr.theta), tr.omega, ls="--", lw=1, color=COLOURS.get(name),
                label=f"{name}: {d['counts'].get(name, '?')} maxima")
    ax.axvspan(np.degrees(start), np.degrees(start) + 720, color="#f2e8c9", alpha=0.6,
               label="counting window, 720 deg CA")
    peaks = np.asarray(d["maxima"])
    if len(peaks):
        ax.plot(np.degrees(peaks), np.interp(peaks, fp.theta, fp.omega), "v", color="k",
                ms=7, label="counted maxima")
    ax.set_xlabel("crank angle θ (deg CA)")
    ax.set_ylabel("crank speed ω (rad/s)")
    ax.set_title(f"Free spin from ω = {d['omega0']:g} rad/s, constant torque "
                 f"{d['torque']:.3g} N m (analogue of thesis Figure 4.3)", fontsize=10,
                 loc="left")
    ax.set_xticks(np.arange(0, deg[-1] + 1, 90))
    ax.grid(alpha=0.3)
    _legend_beside(ax)
    fig.tight_layout()
    return _png(fig)


def _fig_rod_forces(result):
    import matplotlib.pyplot as plt
    d = result.plots.get("rod_forces")
    if not d:
        return None
    deg = np.degrees(d["theta"])
    n = d["rod_tension"].shape[-1]
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    cmap = plt.get_cmap("viridis", max(n, 2))
    panels = (("rod_tension", "thesis rod tension (N)\nm_rod |a_CoM|, eq. 3.27"),
              ("rod_axial_force", "rod axial force (N)\ntension > 0"),
              ("piston_pin_axial", "piston-pin force along\nthe cylinder axis (N)"),
              ("side_thrust", "side thrust (N)\nwall on piston, y"))
    for ax, (key, label) in zip(axes, panels):
        values = np.asarray(d[key])
        # cylinders on the same throw carry the same force: one line, labelled so
        for g in coincident_groups(values, 1e-9 * max(float(np.abs(values).max()), 1e-300)):
            ax.plot(deg, values[:, g[0]], color=cmap(g[0]), lw=1.3,
                    label=group_label("cyl", g))
        for name, rr in d["references"].items():
            if key in rr and name in ROD_FORCE_MARKERS:
                vals = np.asarray(rr[key])
                for i in range(n):
                    ax.plot(np.degrees(rr["theta"]), vals[:, i], ROD_FORCE_MARKERS[name],
                            mfc="none", ms=4, color=COLOURS.get(name),
                            label=name if i == 0 else None)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("crank angle θ (deg CA), 3000 rpm, synthetic gas force")
    axes[-1].set_xticks(np.arange(0, 721, 90))
    axes[-1].set_xlim(0, 720)
    fig.suptitle("Rod forces against crank angle (lines: FPEM; markers: references)",
                 fontsize=11)
    fig.tight_layout()
    return _png(fig)


def figures(result) -> list[tuple[str, str, bytes]]:
    """``(title, caption, png)`` of every figure the result has data for."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    out = []
    specs = (
        (_fig_pointwise, "Crank acceleration error against crank angle",
         "Each dot is one sampled consistent state (random speed, torque and piston forces); "
         "the error is relative to the reference's largest |θ''|, the dashed line is the "
         "tolerance.  Dead centres are sampled exactly.  Pinocchio and the exact MuJoCo path "
         "sit at round-off; MuJoCo's soft constraints leave their known ~1e-4 floor."),
        (_fig_trajectories, "Trajectories",
         "Left: crank speed of the FPEM (thick) and each reference (dashed), overlaid.  "
         "Right: crank-angle difference over time on a log scale with each reference's "
         "tolerance (dotted)."),
        (_fig_fluctuation, "Speed fluctuation over 720 deg CA (thesis Figure 4.3 analogue)",
         "The crank speed of a free spin against crank angle.  Its peak-to-peak amplitude in "
         "one 720 deg window (starting at the first speed minimum) is a check of its own "
         "against each reference; the count of speed maxima there is informational (no "
         "0.1 % error changes it), and the thesis shows four for its inline four."),
        (_fig_rod_forces, "Rod forces against crank angle",
         "FPEM joint reactions over a 720 deg cycle at 3000 rpm with the synthetic gas "
         "force; markers are the references at every 10 deg (circles Pinocchio, squares "
         "MuJoCo soft).  The thesis's 'translational tension' is the magnitude of the net "
         "force on the rod (m_rod |a_CoM|), not the load the rod carries: that is the rod "
         "axial force (second panel, > 0 in tension, < 0 in compression), close to minus "
         "the piston-pin force along the cylinder axis."),
    )
    specs = specs + ((_fig_published, "Published result (Modelica Standard Library)",
                      "Left: each compared signal of the published result (grey, Dymola's "
                      "DASSL at its tolerance) with fpem's converged run (dashed) at the "
                      "reference's time points.  Right: the absolute difference over time "
                      "and the check's tolerance, the reference's own integration error "
                      "(estimated with solvers of its kind at its tolerance) plus ours."),)
    for fn, title, caption in specs:
        try:
            png = fn(result)
        except Exception as exc:  # noqa: BLE001 - a figure must not sink the report
            out.append((title, f"figure unavailable: {type(exc).__name__}: {exc}", b""))
            continue
        if png:
            out.append((title, caption, png))
    return out
