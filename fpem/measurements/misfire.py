"""Misfire detection from crank-wheel edge times, with the OBD-II per-cylinder counts.

Method (a segment-time / speed-drop monitor of the kind OBD misfire monitors use: Plapp,
Klenk and Moser, "Methods of on-board misfire detection", SAE 900232, 1990; Ribbens and
Rizzoni, "Onboard diagnosis of engine misfires", SAE 901768, 1990):

1. The edges are synchronised on the wheel's gap and the cam signal
   (:func:`fpem.measurements.sensor.synchronise`), so every edge has its crank angle.
2. For each firing TDC ``theta_k`` (cylinder ``b`` at ``phi_b + 4 pi k``) the *segment
   time* ``T_k`` of a window of ``window_deg`` centred on that TDC is read from the edge
   times (monotone cubic interpolation of t(theta) between edges), giving the speed
   ``omega_k = window / T_k`` at the start of firing ``k``.  The default window is half the
   firing interval, at most 90 deg CA: edge jitter enters the index as ``1/window``, and a
   wider window would take in the burn of firing ``k`` itself (at 150 rad/s with 10 us
   jitter the healthy index scatters by 0.4 with 30 deg, 0.2 with 90 deg; a misfire's index
   falls from ~2.7 to ~2.2).
3. The energy the crank lost over firing interval ``k`` (TDC ``k`` to TDC ``k + 1``) is
   ``dE_k = (J(theta_k) omega_k^2 - J(theta_k+1) omega_k+1^2) / 2`` with ``J`` the
   mechanism's effective inertia.  In steady running every firing returns what friction and
   load took (``dE ~ 0``); a misfire loses about the cylinder's gross indicated work.
   Energy, not speed, makes the index independent of speed (a speed drop scales as 1/omega).
4. Judged against its neighbours (as OBD monitors do): the median of ``dE`` over the
   ``n_cyl`` firings on either side is subtracted (acceleration and deceleration trends
   cancel), and the result is divided by the friction work of one firing interval at that
   speed, ``W_k = tau_fr(omega) dphi_k`` (``[friction]``; plus a load torque only when the
   caller knows it, ``load_torque_nm``).  The load is left out by default because the
   detector cannot see it: the engine's ``[load]`` is what the model assumes, not what a
   logged engine carried, and a reference that assumed the shipped accessory load made the
   index of a complete misfire at zero load 0.6-0.7, below any threshold that keeps the
   healthy firings out.  A complete misfire loses the cylinder's gross indicated work, which
   is at least the friction work plus the pumping work at any load >= 0, so its index stays
   above 1 at every load: measured (``scripts/misfire_detection_rates.py``, thesis_i4, 12-1
   and 60-2 wheels, 2 and 10 us jitter) 2.1-2.4 at zero load and 4.3-4.5 with the shipped
   accessory load, against healthy firings up to 0.66 (150 rad/s, 10 us jitter; the
   energy noise of the edge jitter grows with speed).  ``threshold`` = 1.0 by default lies
   between the two (1.5 times the largest healthy index, half the least misfire index).
5. Counts per cylinder are reported as OBD-II regulations use them: misfires per 200
   crankshaft revolutions (catalyst-damage window) and per 1000 revolutions (emissions
   window); the largest count in any window of that length and the observed rate scaled to
   it (the scaled figure is an extrapolation when the record is shorter than the window).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fpem.definition import Engine
from fpem.engine.air.airpath import FrictionParameters, displacement, friction_torque
from fpem.mechanism.closed_form import effective_inertia
from fpem.mechanism.phasing import FOUR_PI, firing_angles
from fpem.outputs import json_text, make_temp_dir, move_into
from fpem.measurements.sensor import SynchronisedEdges

__all__ = ["MisfireResult", "misfire_index", "detect_misfires", "write_misfires",
           "plot_index", "default_window_deg", "DEFAULT_THRESHOLD", "DEFAULT_WINDOW_DEG",
           "OBD_WINDOWS"]

#: Index above which a firing counts as a misfire (module docstring, step 4).
DEFAULT_THRESHOLD = 1.0
#: Largest default width of the speed window around each firing TDC, deg CA (module
#: docstring, step 2); the default is half the shortest firing interval, at most this.
DEFAULT_WINDOW_DEG = 90.0


def default_window_deg(engine: Engine) -> float:
    """Half the shortest firing interval of the engine, at most :data:`DEFAULT_WINDOW_DEG`."""
    phi = np.sort(np.degrees(firing_angles(engine)))
    gaps = np.diff(np.concatenate([phi, [phi[0] + 720.0]]))
    return float(min(DEFAULT_WINDOW_DEG, 0.5 * gaps.min()))
#: OBD-II counting windows, crankshaft revolutions.
OBD_WINDOWS = (200, 1000)


@dataclass(frozen=True)
class MisfireResult:
    """Per-firing index and detected misfires.

    Attributes
    ----------
    time : ndarray, shape (K,)
        Firing TDC time of each judged firing, s.
    cylinder : ndarray of int, shape (K,)
        Its cylinder (1-based).
    index : ndarray, shape (K,)
        Misfire index (dimensionless, module docstring).
    energy_loss : ndarray, shape (K,)
        ``dE_k``, J.
    speed : ndarray, shape (K,)
        ``omega_k`` at the firing TDC, rad/s.
    misfire : ndarray of bool, shape (K,)
    threshold : float
    revolutions : float
        Crank revolutions covered by the judged firings.
    per_cylinder : dict
        ``{"1": {"firings", "misfires", "max_in_200_revolutions", "per_200_revolutions",
        "max_in_1000_revolutions", "per_1000_revolutions"}, ...}``.
    info : dict
    """

    time: np.ndarray
    cylinder: np.ndarray
    index: np.ndarray
    energy_loss: np.ndarray
    speed: np.ndarray
    misfire: np.ndarray
    threshold: float
    revolutions: float
    per_cylinder: dict
    info: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The ``misfires.json`` content (``events``, ``per_cylinder``, ``index``, ...)."""
        events = [{"cylinder": int(c), "time": float(t), "index": float(i)}
                  for c, t, i, m in zip(self.cylinder, self.time, self.index, self.misfire)
                  if m]
        index = [{"cylinder": int(c), "time": float(t), "index": float(i),
                  "speed": float(w), "energy_loss": float(e)}
                 for c, t, i, w, e in zip(self.cylinder, self.time, self.index, self.speed,
                                          self.energy_loss)]
        return {"events": events, "per_cylinder": self.per_cylinder, "index": index,
                "threshold": self.threshold, "revolutions": self.revolutions,
                "method": self.info.get("method"), "info": self.info}


def _firing_tdcs(engine: Engine, a0: float, a1: float) -> tuple[np.ndarray, np.ndarray]:
    """Firing TDC angles in [a0, a1] and their cylinders, sorted by angle."""
    phi = firing_angles(engine)
    angles, cyls = [], []
    for b, p in enumerate(phi):
        k = np.arange(math.ceil((a0 - p) / FOUR_PI), math.floor((a1 - p) / FOUR_PI) + 1)
        angles.append(p + FOUR_PI * k)
        cyls.append(np.full(k.size, b + 1))
    a = np.concatenate(angles)
    order = np.argsort(a)
    return a[order], np.concatenate(cyls)[order]


def _neighbour_median(x: np.ndarray, n: int) -> np.ndarray:
    """Median of ``x`` over the ``n`` values on either side of each entry (itself left out;
    fewer at the ends)."""
    out = np.empty_like(x)
    for k in range(x.size):
        lo, hi = max(0, k - n), min(x.size, k + n + 1)
        out[k] = np.median(np.concatenate([x[lo:k], x[k + 1:hi]])) if hi - lo > 1 else 0.0
    return out


def misfire_index(engine: Engine, sync: SynchronisedEdges, *,
                  window_deg: float | None = None, load_torque_nm: float | None = None,
                  ) -> tuple[np.ndarray, ...]:
    """Per-firing ``(time, cylinder, index, energy_loss, speed)`` (module docstring).

    Parameters
    ----------
    engine : Engine
        Firing order, inertia and ``[friction]``.
    sync : SynchronisedEdges
    window_deg : float, optional
        Speed window around each firing TDC, deg CA (default :func:`default_window_deg`).
    load_torque_nm : float, optional
        Load torque the engine carried, N m, added to the friction in the work reference
        when it is known; default none (friction work alone: module docstring, step 4).
    """
    window_deg = default_window_deg(engine) if window_deg is None else float(window_deg)
    if not 0 < window_deg < 720.0 / engine.n_cylinders:
        raise ValueError(f"window_deg: must lie in (0, {720 / engine.n_cylinders:g}) deg, got "
                         f"{window_deg}")
    half = math.radians(window_deg) / 2.0
    tdc, cyl = _firing_tdcs(engine, sync.angle[0] + half, sync.angle[-1] - half)
    if tdc.size < 2 * engine.n_cylinders + 2:
        raise ValueError(f"{sync.source}: {tdc.size} firings in the record; need at least "
                         f"{2 * engine.n_cylinders + 2} (two cycles and a bit)")
    t_lo, t_hi = sync.time_at(tdc - half), sync.time_at(tdc + half)
    t_tdc = sync.time_at(tdc)
    omega = 2.0 * half / (t_hi - t_lo)
    energy = 0.5 * effective_inertia(engine, tdc) * omega ** 2
    loss = energy[:-1] - energy[1:]
    dphi = np.diff(tdc)
    mean_speed = dphi / np.diff(t_tdc)
    friction = FrictionParameters.from_engine(engine)
    tau_l = np.full(mean_speed.shape, 0.0 if load_torque_nm is None else float(load_torque_nm))
    work = (friction_torque(mean_speed, friction, displacement(engine)) + tau_l) * dphi
    work = np.maximum(work, 1e-6 * np.max(np.abs(work)) + 1e-12)
    index = (loss - _neighbour_median(loss, engine.n_cylinders)) / work
    return t_tdc[:-1], cyl[:-1], index, loss, omega[:-1]


def _obd_counts(cylinders, misfire, angle_rev, n_cyl, revolutions) -> dict:
    out = {}
    for b in range(1, n_cyl + 1):
        sel = cylinders == b
        rev = angle_rev[sel & misfire]
        entry = {"firings": int(np.count_nonzero(sel)), "misfires": int(rev.size)}
        for w in OBD_WINDOWS:
            # largest count in any window of w revolutions (sliding, starting at a misfire)
            mx = int(max((np.count_nonzero((rev >= r) & (rev < r + w)) for r in rev),
                         default=0))
            entry[f"max_in_{w}_revolutions"] = mx
            entry[f"per_{w}_revolutions"] = float(rev.size * w / revolutions) \
                if revolutions > 0 else 0.0
        out[str(b)] = entry
    return out


def detect_misfires(engine: Engine, sync: SynchronisedEdges, *,
                    threshold: float = DEFAULT_THRESHOLD, window_deg: float | None = None,
                    load_torque_nm: float | None = None) -> MisfireResult:
    """Misfire index of every firing, the misfires above ``threshold`` and OBD counts."""
    t, cyl, index, loss, omega = misfire_index(engine, sync, window_deg=window_deg,
                                               load_torque_nm=load_torque_nm)
    mis = index > threshold
    ang = np.interp(t, sync.time, sync.angle)
    rev = (ang - ang[0]) / (2.0 * math.pi)
    revolutions = float(rev[-1] + 720.0 / engine.n_cylinders / 360.0)
    counts = _obd_counts(cyl, mis, rev, engine.n_cylinders, revolutions)
    info = dict(method="energy loss over each firing interval from segment times around "
                       "firing TDC, neighbour median removed, divided by the firing's "
                       "friction work (plus a given load's; SAE 900232, SAE 901768)",
                load_torque_nm=load_torque_nm,
                wheel=sync.wheel.name, gap_deg=getattr(sync.wheel, "gap_deg", None),
                tdc_deg=getattr(sync.wheel, "tdc_deg", None),
                window_deg=default_window_deg(engine) if window_deg is None else window_deg,
                engine=engine.name, edges=sync.source, firings=int(t.size))
    return MisfireResult(time=t, cylinder=cyl, index=index, energy_loss=loss, speed=omega,
                         misfire=mis, threshold=float(threshold), revolutions=revolutions,
                         per_cylinder=counts, info=info)


def plot_index(result: MisfireResult, path: str | Path) -> None:
    """The index per firing (coloured by cylinder) with the threshold, as a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 4), dpi=110)
    n_cyl = int(result.cylinder.max())
    for b in range(1, n_cyl + 1):
        sel = result.cylinder == b
        ax.plot(result.time[sel], result.index[sel], "o", ms=3.5, label=f"cylinder {b}")
    ax.plot(result.time[result.misfire], result.index[result.misfire], "x", color="red",
            ms=8, mew=1.5, label="misfire")
    ax.axhline(result.threshold, color="k", ls="--", lw=0.9,
               label=f"threshold {result.threshold:g}")
    ax.set_xlabel("firing TDC time (s)")
    ax.set_ylabel("misfire index (energy loss / firing work)")
    ax.set_title(f"Misfire index per firing: {int(result.misfire.sum())} misfire(s) in "
                 f"{result.time.size} firings ({result.info.get('wheel')} wheel)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_misfires(result: MisfireResult, out_dir: str | Path) -> list[Path]:
    """Write ``misfires.json`` and ``misfire_index.png`` into ``out_dir`` (through a temporary
    folder: complete or not at all).  Returns the paths written."""
    import shutil
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(20, "exists and is not a folder", str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.parent, f".{out.name}.", ".tmp")
    try:
        # every figure is finite (increasing edge times, a positive work reference)
        (tmp / "misfires.json").write_text(json_text(result.to_json(), indent=1,
                                                      allow_nan=False), encoding="utf-8")
        plot_index(result, tmp / "misfire_index.png")
        return move_into(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
