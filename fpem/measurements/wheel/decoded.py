"""The result both crank-wheel decoders return, and what follows from it: tooth speed, the
instant speed over the last 90 deg, the cycle speed, the cycle phase from a cam signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fpem.measurements.wheel.pattern import Wheel
from fpem.measurements.wheel.readers import Capture

__all__ = ["Decoded", "instant_rpm", "INSTANT_WINDOW_DEG"]

#: The "instant" speed is taken over the last tooth at least this far back (engine
#: controllers' choice: rusEFI's instant RPM).
INSTANT_WINDOW_DEG = 90.0


def instant_rpm(time: np.ndarray, angle_deg: np.ndarray,
                window_deg: float = INSTANT_WINDOW_DEG) -> np.ndarray:
    """rpm at each tooth over the angle back to the last tooth at least ``window_deg``
    earlier (NaN where the record does not reach back that far).

    ``time`` (s) and ``angle_deg`` (unwrapped, increasing) of consecutive teeth.
    """
    out = np.full(time.size, np.nan)
    if time.size == 0:
        return out
    j = np.searchsorted(angle_deg, angle_deg - window_deg + 1e-9, side="right") - 1
    ok = j >= 0
    da = angle_deg[ok] - angle_deg[j[ok]]
    dt = time[ok] - time[j[ok]]
    out[ok] = np.where(dt > 0, da / 360.0 * 60.0 / np.where(dt > 0, dt, 1.0), np.nan)
    return out


@dataclass(frozen=True)
class Decoded:
    """Every capture edge with the tooth and crank angle a decoder gave it.

    Attributes
    ----------
    decoder : str
        ``"controller"`` or ``"robust"``.
    wheel : Wheel
    capture : Capture
    tooth : ndarray of int, shape (n,)
        0-based index into ``wheel.teeth_deg`` of each capture edge; -1 where not decoded.
    angle_deg : ndarray, shape (n,)
        Unwrapped crank angle of each edge, deg (NaN where not decoded); with the wheel's
        ``tdc_deg`` it is theta (0 at cylinder 1's firing TDC), else the wheel angle.
    rpm_90 : ndarray, shape (n,)
        Instant rpm over the last >= 90 deg (NaN where not available).
    syncs : list of dict
        ``{"row", "time"}`` of every synchronising tooth.
    errors : list of dict
        ``{"row", "time", "kind", "message"}``.
    cycle_rpm : list of dict
        ``{"time", "rpm"}``: 720 deg over the time between every second synchronisation.
    phase : str
        How the 720 deg cycle phase was found (``"cam"``, or ``"unknown"``).
    info : dict
    wheel_check : dict or None
        Whether the capture's tooth count is the wheel's
        (:func:`fpem.measurements.wheel.check.check_wheel`; set by
        :func:`fpem.measurements.wheel.command.decode_capture`).
    """

    decoder: str
    wheel: Wheel
    capture: Capture
    tooth: np.ndarray
    angle_deg: np.ndarray
    rpm_90: np.ndarray
    syncs: list
    errors: list
    cycle_rpm: list
    phase: str = "unknown"
    info: dict = field(default_factory=dict)
    wheel_check: dict | None = None

    @property
    def accepted(self) -> np.ndarray:
        return self.tooth >= 0

    def teeth_table(self) -> dict:
        """The accepted teeth: ``row``, ``time`` (s), ``tooth`` (1-based), ``angle_deg``,
        ``speed`` (rad/s over the interval ending at the tooth; NaN for the first of a run)
        and ``rpm_90``."""
        ok = self.accepted
        t, a = self.capture.time[ok], self.angle_deg[ok]
        speed = np.full(t.size, np.nan)
        if t.size > 1:
            da, dt = np.diff(a), np.diff(t)
            # only between teeth that follow each other on the wheel (not across a lost sync)
            next_ok = (np.diff(np.nonzero(ok)[0]) == 1) & (dt <= 1.0)   # not across a stop
            speed[1:] = np.where(next_ok & (dt > 0), np.radians(da) / np.where(dt > 0, dt, 1),
                                 np.nan)
        return {"row": self.capture.row[ok], "time": t, "tooth": self.tooth[ok] + 1,
                "angle_deg": a, "speed": speed, "rpm_90": self.rpm_90[ok]}

    def first_rpm(self) -> tuple[int, float] | None:
        """(data row, rpm) of the first tooth with an instant rpm: what a controller shows
        first."""
        k = np.nonzero(np.isfinite(self.rpm_90))[0]
        return (int(self.capture.row[k[0]]), float(self.rpm_90[k[0]])) if k.size else None

    def final_rpm(self) -> float | None:
        """The last instant rpm (a controller keeps showing it to the end of the record)."""
        k = np.nonzero(np.isfinite(self.rpm_90))[0]
        return float(self.rpm_90[k[-1]]) if k.size else None

    def summary(self) -> dict:
        """The numbers decode.json reports about this decoder's run."""
        first = self.first_rpm()
        finite = self.rpm_90[np.isfinite(self.rpm_90)]
        return {"decoder": self.decoder, "teeth_decoded": int(self.accepted.sum()),
                "edges": int(self.tooth.size), "sync_count": len(self.syncs),
                "first_rpm": None if first is None else {"row": first[0], "rpm": first[1]},
                "final_rpm": self.final_rpm(),
                "max_rpm_90": float(finite.max()) if finite.size else None,
                "error_count": len(self.errors), "phase": self.phase, **self.info}


def cycle_rpm(time: np.ndarray, sync_index: list[int], clean: list[bool]) -> list[dict]:
    """720 deg over the time between every second synchronisation (rpm = 120 / T), where the
    two revolutions between them decoded without an error (``clean[k]``: sync k closed a
    revolution without one)."""
    out = []
    for k in range(2, len(sync_index), 2):
        if clean[k] and clean[k - 1]:
            dt = time[sync_index[k]] - time[sync_index[k - 2]]
            if dt > 0:
                out.append({"time": float(time[sync_index[k]]), "rpm": 120.0 / dt})
    return out


def _cam_model(wheel: Wheel, capture: Capture) -> Wheel | None:
    """The cam definition that decides the revolution: the wheel's ``cam_deg``; for fpem's
    edge files (cam 1 on theta in [0, 360)) the one ``tdc_deg`` implies."""
    if wheel.cam_deg is not None:
        return wheel
    if capture.kind == "edge-file" and wheel.tdc_deg is not None:
        return Wheel(name=wheel.name, teeth_deg=wheel.teeth_deg,
                     cam_deg=(wheel.tdc_deg, wheel.tdc_deg + 360.0))
    return None


def place_in_cycle(wheel: Wheel, capture: Capture, angle_wheel: np.ndarray,
                   ok: np.ndarray) -> tuple[np.ndarray, str, list]:
    """Crank angle of each decoded edge from its unwrapped wheel angle: the revolution of the
    720 deg cycle that the cam levels say (:func:`_cam_model`), less ``tdc_deg`` (theta:
    0 at cylinder 1's firing TDC).  Returns ``(angle, phase, mismatches)``: phase ``"cam"``
    or ``"unknown"``; mismatches are the edges whose cam level disagrees with the chosen
    revolution.  The first decoded edge lands in [0, 720)."""
    tdc = 0.0 if wheel.tdc_deg is None else wheel.tdc_deg
    model = _cam_model(wheel, capture)
    if capture.cam is None or model is None or not np.any(ok):
        angle = angle_wheel - tdc if wheel.tdc_deg is not None else angle_wheel
        return angle, "unknown", []
    best = None
    for shift in (0.0, 360.0):
        cycle = angle_wheel[ok] + shift
        # an edge within 1e-6 deg of a cam change may carry either level
        bad = np.nonzero((model.cam_level(cycle) != capture.cam[ok])
                         & ~model.cam_edges_near(cycle))[0]
        if best is None or bad.size < best[1].size:
            best = (shift, bad)
    shift, bad = best
    theta = angle_wheel + shift - tdc
    theta -= 720.0 * np.floor(theta[ok][0] / 720.0)
    return theta, "cam", [int(r) for r in np.nonzero(ok)[0][bad]]


def cam_changes(decoded_angle_wheel: np.ndarray, capture: Capture, ok: np.ndarray) -> list:
    """Where the cam level changes, as ``[cycle angle mod 720, new level]`` of the first
    tooth after each change (angles of the decoded phase), distinct values to 0.1 deg: what
    a wheel file's ``cam_deg`` is read from."""
    if capture.cam is None:
        return []
    idx = np.nonzero(ok)[0]
    out = set()
    for i0, i1 in zip(idx[:-1], idx[1:]):
        if i1 == i0 + 1 and capture.cam[i1] != capture.cam[i0]:
            out.add((round(float(decoded_angle_wheel[i1] % 720.0), 1), int(capture.cam[i1])))
    return [list(x) for x in sorted(out)]


def tooth_phase_breaks(time: np.ndarray, stop_s: float = 1.0) -> list[int]:
    """Edge indices where a new run starts after a stop longer than ``stop_s`` (the engine
    stood still: controllers drop synchronisation there)."""
    return [int(k) + 1 for k in np.nonzero(np.diff(time) > stop_s)[0]]


def nan_array(n: int) -> np.ndarray:
    return np.full(n, math.nan)
