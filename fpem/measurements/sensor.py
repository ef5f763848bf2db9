"""The crank-wheel sensor: tooth edges from a crank-angle trace, edge files, synchronisation.

A wheel ``"N-M"`` (thesis Appendix A.1.2 and Figure A.3: 12-1; 36-2 and 60-2 are the other
common wheels) has N tooth positions ``360/N`` deg apart with M consecutive teeth missing
(the reference gap).  Tooth 1 is the first tooth after the gap; its edge lies at crank angle
``gap_deg`` (mod 360), tooth ``k`` at ``gap_deg + (k - 1) 360/N``.  The missing teeth are
the M positions just before tooth 1.

Edge files are CSV with the columns ``t`` (s) and ``cam``: 1 for an edge whose crank angle
lies in [0, 360) deg of the 720 deg cycle (theta = 0 being cylinder 1's firing TDC), 0
otherwise (a cam sensor with a half-moon wheel gives this signal).
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fpem.errors import UsageError
from fpem.measurements.csv_columns import edge_columns, read_rows
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["Wheel", "Edges", "SynchronisedEdges", "tooth_edges", "read_edges", "write_edges",
           "synchronise", "tooth_speed", "pattern_wheel", "from_decoded", "THESIS_WHEEL", "THESIS_GAP_DEG"]

_TWO_PI = 2.0 * math.pi

#: The thesis engine's wheel (Appendix A.1.2).
THESIS_WHEEL = "12-1"
#: Edge angle of tooth 1 used for simulated edges of the thesis wheel, deg.  The thesis
#: does not give it (Figure A.3 shows the arrangement only); 90 deg puts the gap between
#: the firing TDCs 0 and 180 deg, so no firing TDC window straddles it.
THESIS_GAP_DEG = 90.0


@dataclass(frozen=True)
class Wheel:
    """A crank wheel ``N-M`` with tooth 1 at ``gap_deg``.

    Attributes
    ----------
    positions : int
        N, tooth positions on the wheel.
    missing : int
        M, consecutive missing teeth (the gap), ``1 <= M < N``.
    gap_deg : float
        Crank angle of tooth 1's edge, deg, in [0, 360).
    """

    positions: int
    missing: int
    gap_deg: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.positions, int) and isinstance(self.missing, int)
                and self.positions > self.missing >= 1):
            raise ValueError(f"wheel: need N > M >= 1, got {self.positions}-{self.missing}")
        if self.positions - self.missing < 2:
            raise ValueError(f"wheel: {self.name} has fewer than two teeth")
        if not math.isfinite(self.gap_deg):
            raise ValueError(f"gap_deg: must be finite, got {self.gap_deg}")
        object.__setattr__(self, "gap_deg", float(self.gap_deg) % 360.0)

    @classmethod
    def parse(cls, spec: str, gap_deg: float = 0.0) -> "Wheel":
        """``Wheel.parse("60-2", gap_deg=84)``; ValueError naming the spec when malformed."""
        m = re.fullmatch(r"\s*(\d+)\s*-\s*(\d+)\s*", str(spec))
        if not m:
            raise ValueError(f"wheel: {spec!r} is not of the form N-M (e.g. 12-1, 60-2)")
        return cls(int(m.group(1)), int(m.group(2)), gap_deg)

    @property
    def name(self) -> str:
        return f"{self.positions}-{self.missing}"

    @property
    def teeth(self) -> int:
        """Teeth present, N - M."""
        return self.positions - self.missing

    @property
    def pitch(self) -> float:
        """Angle between tooth positions, rad."""
        return _TWO_PI / self.positions

    def tooth_angles(self) -> np.ndarray:
        """Edge angles of teeth 1..N-M within one revolution from tooth 1, rad, shape (N-M,)
        (``radians(gap_deg) + (k - 1) pitch``, not wrapped)."""
        return math.radians(self.gap_deg) + self.pitch * np.arange(self.teeth)


@dataclass(frozen=True)
class Edges:
    """Tooth edge times and the cam signal (the content of an edge file).

    Attributes
    ----------
    time : ndarray, shape (n,)
        s, strictly increasing.
    cam : ndarray of int, shape (n,)
        1 for edges in [0, 360) deg of the 720 deg cycle, else 0.
    source : str
        File (or run) the edges came from.
    """

    time: np.ndarray
    cam: np.ndarray
    source: str = "<edges>"


@dataclass(frozen=True)
class SynchronisedEdges:
    """Edges placed in the 720 deg cycle.

    Attributes
    ----------
    time : ndarray, shape (n,)
        s.
    angle : ndarray, shape (n,)
        Crank angle of each edge, rad, unwrapped and congruent mod 4 pi to theta of the
        engine (theta = 0 at cylinder 1's firing TDC).
    tooth : ndarray of int, shape (n,)
        Tooth number 1..N-M.
    wheel : Wheel
    source : str
    """

    time: np.ndarray
    angle: np.ndarray
    tooth: np.ndarray
    wheel: Wheel
    source: str

    def time_at(self, angle) -> np.ndarray:
        """Time at crank angle(s) ``angle`` (rad), by monotone cubic (PCHIP) interpolation of
        the edge times; ValueError outside the edges."""
        from scipy.interpolate import PchipInterpolator
        a = np.asarray(angle, dtype=float)
        if np.any(a < self.angle[0]) or np.any(a > self.angle[-1]):
            raise ValueError("angle outside the synchronised edges")
        if "_pchip" not in self.__dict__:
            object.__setattr__(self, "_pchip", PchipInterpolator(self.angle, self.time))
        return self.__dict__["_pchip"](a)


def tooth_edges(wheel: Wheel, time, theta, *, jitter: float = 0.0,
                tooth_error_deg=None, first_cylinder_angle: float = 0.0,
                rng: np.random.Generator | None = None, source: str = "<simulated>") -> Edges:
    """Tooth edges of ``wheel`` from a crank-angle trace.

    Parameters
    ----------
    wheel : Wheel
    time, theta : array_like, shape (n,)
        s and crank angle, rad (unwrapped, increasing).
    jitter : float
        Standard deviation of a Gaussian time error added to every edge, s (sensor and
        capture jitter).
    tooth_error_deg : array_like, shape (N-M,), optional
        Angle error of each tooth's edge, deg (machining and run-out), the same every turn.
    first_cylinder_angle : float
        Crank angle of cylinder 1's firing TDC, rad (``firing_angles(engine)[0]``; 0 for
        every shipped engine): the cam signal is 1 on [0, 360) deg after it.
    rng : numpy.random.Generator, optional
        For the jitter (default seed 0).
    source : str

    Returns
    -------
    Edges
    """
    from scipy.interpolate import CubicSpline
    time = np.asarray(time, dtype=float)
    theta = np.asarray(theta, dtype=float)
    if time.shape != theta.shape or time.ndim != 1 or time.size < 4:
        raise ValueError("tooth_edges: time and theta must be 1-D of equal length >= 4")
    if np.any(np.diff(theta) <= 0):
        raise ValueError("tooth_edges: theta must increase (the engine turns with omega > 0)")
    offsets = wheel.tooth_angles()
    if tooth_error_deg is not None:
        err = np.asarray(tooth_error_deg, dtype=float)
        if err.shape != offsets.shape:
            raise ValueError(f"tooth_error_deg: one value per tooth ({wheel.teeth}), got "
                             f"shape {err.shape}")
        offsets = offsets + np.radians(err)
    r0 = math.floor((theta[0] - offsets.max()) / _TWO_PI)
    r1 = math.ceil((theta[-1] - offsets.min()) / _TWO_PI)
    angles = (_TWO_PI * np.arange(r0, r1 + 1)[:, None] + offsets[None, :]).ravel()
    angles = np.sort(angles[(angles >= theta[0]) & (angles <= theta[-1])])
    t_edge = CubicSpline(theta, time)(angles)
    if jitter > 0:
        rng = np.random.default_rng(0) if rng is None else rng
        t_edge = t_edge + rng.normal(0.0, jitter, t_edge.size)
        t_edge = np.maximum.accumulate(t_edge)   # jitter far below a tooth period; keep order
    # nominal angle (without the tooth error) decides the cam level, as the cam wheel does
    nominal = (_TWO_PI * np.arange(r0, r1 + 1)[:, None] + wheel.tooth_angles()[None, :]).ravel()
    nominal = np.sort(nominal[(nominal >= theta[0]) & (nominal <= theta[-1])])
    if nominal.size != angles.size:
        nominal = angles
    cam = (np.mod(nominal - first_cylinder_angle, FOUR_PI) < _TWO_PI).astype(int)
    return Edges(time=t_edge, cam=cam, source=source)


def write_edges(path: str | Path, edges: Edges) -> None:
    """Write an edge file (CSV ``t,cam``; times with 12 significant digits)."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "cam"])
        w.writerows(zip(np.char.mod("%.12g", edges.time), edges.cam.astype(int)))


def read_edges(path: str | Path) -> Edges:
    """Read an edge file; :class:`fpem.errors.UsageError` naming the file, row and column for
    a missing column, a value that is not a number, a cam level other than 0/1 or time
    stamps that do not increase."""
    path = Path(path)
    head, body = read_rows(path, "edge file", "a header row 't,cam'")
    t, levels, _ = edge_columns(path, head, body)
    cam = levels.astype(int)
    if t.size < 8:
        raise UsageError(f"{path}: {t.size} edges; need at least two turns of the wheel")
    return Edges(time=t, cam=cam, source=str(path))


def pattern_wheel(wheel: Wheel):
    """The ``N-M`` wheel as tooth-angle data (:mod:`fpem.measurements.wheel.pattern`): tooth 1
    is the wheel's angle 0 and cylinder 1's firing TDC lies ``gap_deg`` before it."""
    from fpem.measurements.wheel.pattern import Wheel as PatternWheel, nm_teeth
    return PatternWheel(name=wheel.name, teeth_deg=tuple(nm_teeth(wheel.positions,
                                                                  wheel.missing)),
                        tdc_deg=(-wheel.gap_deg) % 360.0)


def _gap_or_cam_error(edges: Edges, wheel: Wheel, decoded, bad_rows: list) -> UsageError:
    """A wrong ``gap_deg`` shows as the cam signal changing level at the same tooth of every
    revolution, but not where ``gap_deg`` puts crank angle 0: say so.  Otherwise name the
    first edge whose cam level disagrees with its angle."""
    ok = decoded.tooth >= 0
    cam = edges.cam
    flips = [int(decoded.tooth[i]) for i in range(1, cam.size)
             if ok[i] and ok[i - 1] and cam[i] != cam[i - 1]]
    if flips and len(set(flips)) == 1:
        k, p = flips[0], 360.0 / wheel.positions
        lo, hi = (360.0 - k * p) % 360.0, (360.0 - (k - 1) * p) % 360.0
        return UsageError(f"{edges.source}: --gap-deg {wheel.gap_deg:g} does not fit the "
                          f"edges: the cam signal changes level at tooth {k + 1} of the "
                          f"{wheel.name} wheel, which puts tooth 1 between {lo:g} and "
                          f"{hi if hi > lo else hi + 360:g} deg (is --gap-deg right?)")
    k = bad_rows[0] - 1
    angle = decoded.angle_deg[k] % 720.0
    return UsageError(f"{edges.source}: row {k + 2}, column 'cam': {cam[k]} at crank "
                      f"angle {angle:.1f} deg of the cycle (cam must be 1 on [0, 360) deg)")


def synchronise(edges: Edges, wheel: Wheel) -> SynchronisedEdges:
    """Find the gap, number the teeth and place every edge in the 720 deg cycle.

    The edges go through the controller-style decoder of :mod:`fpem.measurements.wheel`
    (one decoder for every wheel): sync points where the interval ratios fit the wheel's
    windows (for ``N-M``: the gap ``(M + 1) (1 +- 0.25)`` times the interval before it, which
    is a regular one), N - M teeth between sync points, tooth 1 at ``gap_deg``.  The cam
    level decides the revolution of the cycle (cam 1: [0, 360) deg), and every edge's cam
    level must agree with its angle.  Edges before the first sync point are dropped; any
    decode error is bad input.

    Raises
    ------
    fpem.errors.UsageError
        Naming the source and the edge row (file row = index + 2): no gap, a tooth count
        that does not match the wheel, a ``gap_deg`` that does not fit the cam signal, a cam
        level against the angle.
    """
    from fpem.measurements.wheel.controller import decode_controller
    from fpem.measurements.wheel.readers import Capture
    t = np.asarray(edges.time, dtype=float)
    cap = Capture(time=t, row=np.arange(1, t.size + 1), cam=np.asarray(edges.cam, int),
                  rejected_pulses=0, source=edges.source, channel="t", cam_channel="cam",
                  kind="edge-file")
    decoded = decode_controller(cap, pattern_wheel(wheel), stop_s=math.inf)
    points = decoded.info["sync_points"]
    if not points:
        raise UsageError(f"{edges.source}: no gap of a {wheel.name} wheel found in "
                         f"{t.size} edges (is the wheel right?)")
    spacing = np.diff(points)
    wrong = np.nonzero(spacing != wheel.teeth)[0]
    if wrong.size or decoded.errors:
        j = wrong[0] if wrong.size else 0
        count = spacing[j] if wrong.size else decoded.errors[0]["teeth"]
        raise UsageError(f"{edges.source}: row {points[j] + 1}: {count} edges between two "
                         f"gaps, a {wheel.name} wheel has {wheel.teeth} (missing or extra "
                         "edges, or the wrong wheel)")
    bad = decoded.info["cam_mismatch_rows"]
    if bad:
        raise _gap_or_cam_error(edges, wheel, decoded, bad)
    ok = decoded.tooth >= 0
    return SynchronisedEdges(time=t[ok], angle=np.radians(decoded.angle_deg[ok]),
                             tooth=decoded.tooth[ok] + 1, wheel=wheel, source=edges.source)


def from_decoded(decoded, tooth_error_deg=None) -> SynchronisedEdges:
    """The longest run of consecutively decoded teeth of a :class:`~fpem.measurements.wheel.
    decoded.Decoded` (any wheel), as the misfire monitor takes them (theta in rad).

    ``tooth_error_deg`` (per interval, as :func:`~fpem.measurements.wheel.analysis.
    learn_tooth_errors` learns them) moves every tooth to where the learning found it."""
    ok = decoded.tooth >= 0
    idx = np.nonzero(ok)[0]
    if idx.size < 2:
        raise UsageError(f"{decoded.capture.source}: no tooth decoded")
    breaks = np.nonzero((np.diff(idx) != 1) | (np.diff(decoded.capture.time[idx]) > 1.0))[0]
    bounds = np.concatenate([[0], breaks + 1, [idx.size]])
    j = int(np.argmax(np.diff(bounds)))
    sel = idx[bounds[j]:bounds[j + 1]]
    angle = decoded.angle_deg[sel]
    if tooth_error_deg is not None:
        err = np.asarray(tooth_error_deg, dtype=float)
        position = np.concatenate([[0.0], np.cumsum(err[1:])])    # tooth k against tooth 1
        angle = angle + position[decoded.tooth[sel]]
    return SynchronisedEdges(time=decoded.capture.time[sel], angle=np.radians(angle),
                             tooth=decoded.tooth[sel] + 1, wheel=decoded.wheel,
                             source=decoded.capture.source)


def tooth_speed(sync: SynchronisedEdges) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tooth-resolved speed: ``(time, angle, omega)`` at the middle of every tooth interval
    (the gap interval spans M + 1 pitches), s, rad, rad/s."""
    da = np.diff(sync.angle)
    dt = np.diff(sync.time)
    return (0.5 * (sync.time[1:] + sync.time[:-1]), 0.5 * (sync.angle[1:] + sync.angle[:-1]),
            da / dt)
