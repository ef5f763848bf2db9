"""Plot helpers of the scenarios: matplotlib set-up, firing marks, the three-panel figure."""

from __future__ import annotations

import numpy as np

from fpem.engine.march.result import EngineResult
from fpem.engine.scenarios.common import HIGH_SPEED, IDLE_SPEED

__all__ = ["coincident_groups", "group_label"]



def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
                         "font.size": 9, "legend.fontsize": 8})
    return plt


def _mark_firings(ax, r: EngineResult, theta0: float, theta1: float):
    """Vertical lines at every firing TDC in [theta0, theta1] and the cylinder's number in a
    row just above the axes (never on the traces); a TDC without burn in red, solid.

    The axes' title is lifted to make room for the row; call after the x limits are set.
    """
    t, cyl, burnt = r.firing_events()
    th = np.interp(t, r.time, r.crank_angle)
    sel = (th >= theta0) & (th <= theta1)
    strip = ax.get_xaxis_transform()          # x in data, y in axes fractions
    for a, c, b in zip(th[sel], cyl[sel], burnt[sel]):
        x = np.degrees(a - theta0)
        colour = "tab:gray" if b else "tab:red"
        ax.axvline(x, color=colour, lw=0.8, ls="--" if b else "-", zorder=0)
        ax.text(x, 1.005, f"{c}", color="k" if b else "tab:red", ha="center", va="bottom",
                fontsize=7, fontweight="normal" if b else "bold", transform=strip,
                clip_on=False)
    ax.set_title(ax.get_title(), pad=12)


def _legend_outside(ax):
    """The legend to the right of the axes, where it cannot hide data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, framealpha=1.0)


def coincident_groups(traces: np.ndarray, tolerance: float) -> list[list[int]]:
    """Indices of the columns of ``traces`` (shape (n, k)) that coincide: every column joins
    the first earlier column within ``tolerance`` everywhere.  ``[[0, 3], [1, 2]]`` for the
    piston positions of an inline four (pistons 1 and 4, 2 and 3 move together)."""
    groups: list[list[int]] = []
    for j in range(traces.shape[1]):
        for g in groups:
            if np.max(np.abs(traces[:, j] - traces[:, g[0]])) <= tolerance:
                g.append(j)
                break
        else:
            groups.append([j])
    return groups


def group_label(noun: str, group: list[int]) -> str:
    """``"piston 2"`` or ``"pistons 1 and 4 (coincide)"`` (1-based numbers)."""
    names = [str(i + 1) for i in group]
    if len(names) == 1:
        return f"{noun} {names[0]}"
    listed = ", ".join(names[:-1]) + f" and {names[-1]}"
    return f"{noun}s {listed} (lines coincide)"


def _cut_spans(r):
    """``(start, end)`` times where no cylinder fired because of the overrun fuel cut-off
    (``r.cycles["fuel_cut"]``; a span runs from the first cut IVC to the end of the last cut
    cycle, about one cycle after its IVC)."""
    cyc = r.cycles
    if cyc is None or not np.any(cyc.get("fuel_cut", ())):
        return []
    unfired = ~r.fired.any(axis=1)
    edges = np.diff(np.concatenate([[0], unfired.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    return [(r.time[a], r.time[b]) for a, b in zip(starts, ends) if b > a]


def _three_panel(plt, runs, title, path, intake=None):
    """Throttle, manifold pressure and speed against time for one or more runs.

    With ``intake`` (IntakeParameters) the plate angle of its throttle positioner is drawn
    too (dashed) wherever it holds the plate above the input angle."""
    from fpem.engine.air.airpath import plate_angle
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    held_any = False
    for label, r, style in runs:
        axes[0].plot(r.time, r.throttle_deg, style, lw=1.0, label=label)
        if intake is not None:
            plate = plate_angle(r.throttle_deg, r.speed, intake)
            held = plate > r.throttle_deg
            if np.any(held):
                held_any = True
                axes[0].plot(r.time, np.where(held, plate, np.nan), "--", color="tab:orange",
                             lw=1.0, label="plate held by the overrun positioner")
        axes[1].plot(r.time, r.manifold_pressure / 1e3, style, lw=1.0, label=label)
        axes[2].plot(r.time, r.speed, style, lw=0.6, label=label)
        cut_label = "overrun fuel cut-off (no cylinder fired)"
        for t0, t1 in _cut_spans(r):
            axes[2].axvspan(t0, t1, color="tab:red", alpha=0.12, lw=0, label=cut_label)
            cut_label = None
    axes[0].set_ylabel("throttle angle (deg)")
    axes[1].set_ylabel("manifold pressure (kPa)")
    axes[2].set_ylabel("crank speed (rad/s)")
    axes[2].set_xlabel("time (s)")
    axes[2].axhspan(IDLE_SPEED, HIGH_SPEED, color="tab:green", alpha=0.06,
                    label="thesis range 75-150 rad/s")
    _legend_outside(axes[2])
    if len(runs) > 1 or held_any:
        _legend_outside(axes[0])
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
