"""Crank wheels as data: the rising-edge angles of the teeth, presets, TOML files, and the
synchronisation rule derived from the tooth pattern.

A wheel is the list of its teeth's rising-edge angles over one crank revolution, deg,
increasing, in [0, 360); the first listed tooth is the wheel's angle 0 (a list that does not
start at 0 is shifted so that it does).  ``tdc_deg`` (optional) is the wheel angle of
cylinder 1's firing TDC; with it a decoded angle is the crank angle theta of the engine
(theta = 0 at that TDC).

The synchronisation is not written per wheel: :meth:`Wheel.sync_rule` finds it from the
pattern.  For every tooth the ratios of the intervals before it, ``r_j = T(k - j) /
T(k - j - 1)`` (``T(k)`` the interval that ends at tooth k), are what a decoder sees at
constant speed.  The sync tooth is the tooth whose first L ratios no other tooth shares within
the windows ``[(1 - d) r_j, (1 + d) r_j]`` (d = 0.25, the engine controllers' usual
deviation), with the least L; among equals the one after the largest gap.  At least two
ratios are checked (the second confirms that the gap follows a regular tooth, as controllers
do for redundancy).  For a ``N-M`` wheel this gives the window ``(M + 1) (1 +- 0.25)`` and a
regular tooth before it: rusEFI's 36-2-1, 36-2-1-1 and 8-1 windows exactly.

A wheel whose pattern repeats within a revolution (the Miata NB's 70/110/70/110 deg: it
repeats every 180 deg, :attr:`Wheel.crank_period` = 2 teeth) cannot tell its repeats apart:
teeth ``k`` and ``k + period`` look the same to any decoder.  The sync rule then finds the
tooth within one period, and the cam finds the rest: :meth:`Wheel.cam_counts` is the number
of cam rising edges in each crank interval of the 720 deg cycle, and of the ``2 n / period``
positions the crank alone allows, the cam counts must single out one (checked here, so that
a wheel file whose cam cannot do it is refused).  See :mod:`fpem.measurements.wheel.cam_sync`.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fpem.errors import UsageError

__all__ = ["Wheel", "SyncRule", "PRESETS", "resolve_wheel", "nm_teeth", "GAP_DEVIATION"]

#: Relative half-width of the gap-ratio windows (rusEFI's TRIGGER_GAP_DEVIATION).
GAP_DEVIATION = 0.25
#: Least number of interval ratios the sync check uses (module docstring).
MIN_RATIOS = 2


@dataclass(frozen=True)
class SyncRule:
    """The gap-ratio windows of a wheel's sync tooth.

    Attributes
    ----------
    tooth : int
        Index (0-based, in :attr:`Wheel.teeth_deg`) of the tooth a decoder synchronises on.
    low, high : tuple of float
        Window of ratio j (``T(k - j) / T(k - j - 1)``), exclusive bounds.
    nominal : tuple of float
        The ratios at constant speed.
    period : int
        Teeth from one sync point to the next: the wheel's teeth, or fewer for a wheel whose
        pattern repeats within a revolution (:attr:`Wheel.crank_period`).
    """

    tooth: int
    low: tuple
    high: tuple
    nominal: tuple
    period: int = 0


def nm_teeth(positions: int, missing: int) -> list[float]:
    """Tooth angles of an ``N-M`` wheel: N positions, M consecutive missing before tooth 1."""
    pitch = 360.0 / positions
    return [k * pitch for k in range(positions - missing)]


@dataclass(frozen=True)
class Wheel:
    """A crank wheel.

    Attributes
    ----------
    name : str
    teeth_deg : tuple of float
        Rising-edge angles over one revolution, deg, increasing, the first 0.
    tdc_deg : float or None
        Wheel angle of cylinder 1's firing TDC, deg, if known: mod 360 without a cam
        definition, mod 720 (in the cam's cycle) with one.
    cam_deg : tuple of float or None
        A cam signal over the 720 deg cycle: the wheel-cycle angles (0 = tooth 1 of the
        cycle's first revolution) where it rises and falls, alternately, starting with a
        rise.  It decides which revolution of the cycle each tooth is in, and, for a
        crank whose pattern repeats (:attr:`crank_period`), which of the alike teeth a tooth
        is (its rising edges, :meth:`cam_counts`).
    title : str
        One line for ``fpem wheel list``.
    """

    name: str
    teeth_deg: tuple
    tdc_deg: float | None = None
    title: str = ""
    cam_deg: tuple | None = None

    def __post_init__(self):
        a = np.asarray(self.teeth_deg, dtype=float)
        if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
            raise ValueError(f"wheel {self.name}: teeth_deg must list at least two finite angles")
        if np.any(np.diff(a) <= 0) or a[-1] - a[0] >= 360.0:
            raise ValueError(f"wheel {self.name}: teeth_deg must increase and span less than "
                             "360 deg")
        object.__setattr__(self, "teeth_deg", tuple(float(x) for x in a - a[0]))
        if self.cam_deg is not None:
            c = np.asarray(self.cam_deg, dtype=float)
            if (c.ndim != 1 or c.size < 2 or c.size % 2 or not np.all(np.isfinite(c))
                    or np.any(np.diff(c) <= 0) or c[0] < 0 or c[-1] - c[0] >= 720.0):
                raise ValueError(f"wheel {self.name}: cam_deg must list rise, fall, ... "
                                 "angles, increasing, within 720 deg")
            object.__setattr__(self, "cam_deg", tuple(float(x) for x in c))
        if self.tdc_deg is not None:
            if not math.isfinite(self.tdc_deg):
                raise ValueError(f"wheel {self.name}: tdc_deg must be finite")
            period = 360.0 if self.cam_deg is None else 720.0
            object.__setattr__(self, "tdc_deg", float(self.tdc_deg) % period)

    @property
    def n_teeth(self) -> int:
        return len(self.teeth_deg)

    @property
    def crank_period(self) -> int:
        """The fewest teeth after which the intervals repeat (a divisor of the tooth count;
        the tooth count for a wheel that does not repeat within a revolution)."""
        t = self.intervals_deg()
        n = t.size
        for p in range(1, n):
            if n % p == 0 and np.allclose(np.roll(t, -p), t, rtol=0.0, atol=1e-9):
                return p
        return n

    @property
    def needs_cam(self) -> bool:
        """True when the crank alone cannot number the teeth (its pattern repeats)."""
        return self.crank_period < self.n_teeth

    def cam_counts(self) -> np.ndarray:
        """Cam rising edges (``cam_deg[0::2]``) in each crank interval of the 720 deg cycle:
        element ``c`` counts those in (tooth c - 1, tooth c], ``c = 0 .. 2 n - 1`` the teeth
        of the cycle (tooth ``c`` at wheel-cycle angle ``teeth[c % n] + 360 (c // n)``)."""
        a = np.asarray(self.teeth_deg)
        cycle = np.concatenate([a, a + 360.0])
        rises = np.mod(np.asarray(self.cam_deg)[0::2], 720.0)
        prev = np.roll(cycle, 1)
        prev[0] -= 720.0
        out = np.zeros(cycle.size, dtype=int)
        for r in rises:
            for x in (r, r - 720.0):
                out += (x > prev) & (x <= cycle)
        return out

    def cam_level(self, cycle_deg) -> np.ndarray:
        """The cam level (0/1) at wheel-cycle angles ``cycle_deg`` (any, taken mod 720)."""
        edges = np.asarray(self.cam_deg)
        # from just before the first rise (level 0) the level is the parity of the edges
        # passed within one cycle
        x = edges[0] + np.mod(np.asarray(cycle_deg, dtype=float) - edges[0], 720.0)
        return (np.searchsorted(edges, x, side="right") % 2).astype(int)

    def cam_edges_near(self, cycle_deg, tol: float = 1e-6) -> np.ndarray:
        """True where ``cycle_deg`` lies within ``tol`` deg of a cam edge."""
        c = np.mod(np.asarray(cycle_deg, dtype=float), 720.0)[..., None]
        e = np.mod(np.asarray(self.cam_deg), 720.0)[None, :]
        return np.any(np.abs((c - e + 360.0) % 720.0 - 360.0) < tol, axis=-1)

    def intervals_deg(self) -> np.ndarray:
        """``T[k]``: the angle from the tooth before tooth k to tooth k, deg, shape (n,)."""
        a = np.asarray(self.teeth_deg)
        return np.diff(np.concatenate([[a[-1] - 360.0], a]))

    def ratios(self, k: int, count: int) -> np.ndarray:
        """The first ``count`` interval ratios before tooth ``k`` at constant speed."""
        t = self.intervals_deg()
        n = t.size
        return np.array([t[(k - j) % n] / t[(k - j - 1) % n] for j in range(count)])

    def sync_rule(self, deviation: float = GAP_DEVIATION) -> SyncRule:
        """The sync tooth and its windows (module docstring).

        Raises
        ------
        ValueError
            No tooth can be told from the others (an evenly spaced wheel, or one that repeats
            within a revolution): such a wheel needs a cam signal.
        """
        if "_rule" in self.__dict__:
            return self.__dict__["_rule"]
        n = self.n_teeth
        period = self.crank_period
        if period < n:
            self._check_cam(period)
        best = None
        for s in range(period):
            for count in range(1, n + 1):
                r = self.ratios(s, count)
                lo, hi = r * (1 - deviation), r * (1 + deviation)
                if all(np.any((q <= lo) | (q >= hi))
                       for q in (self.ratios(k, count) for k in range(n)
                                 if (k - s) % period)):
                    key = (count, -r[0], s)
                    if best is None or key < best[0]:
                        best = (key, s, count)
                    break
        if best is None:
            raise ValueError(f"wheel {self.name}: no tooth can be told from the others by its "
                             "intervals (an even or repeating wheel needs a cam signal)")
        _, s, count = best
        r = self.ratios(s, max(count, MIN_RATIOS))
        rule = SyncRule(tooth=s, low=tuple(r * (1 - deviation)), high=tuple(r * (1 + deviation)),
                        nominal=tuple(r), period=period)
        object.__setattr__(self, "_rule", rule)
        return rule

    def _check_cam(self, period: int) -> None:
        """A repeating crank needs a cam whose counts single out one of its positions."""
        n = self.n_teeth
        if self.cam_deg is None:
            raise ValueError(f"wheel {self.name}: the tooth pattern repeats every "
                             f"{360.0 * period / n:g} deg, so the crank alone cannot number "
                             "its teeth: give the cam signal's edges (cam_deg)")
        counts = self.cam_counts()
        shifts = [tuple(np.roll(counts, -j * period)) for j in range(2 * n // period)]
        if len(set(shifts)) < len(shifts):
            raise ValueError(f"wheel {self.name}: the cam edges (cam_deg) fall alike in the "
                             f"crank's {len(shifts)} repeats of {360.0 * period / n:g} deg over "
                             "720 deg: they cannot tell them apart")

    def to_toml(self) -> str:
        """The wheel as a TOML file :func:`resolve_wheel` reads back."""
        teeth = ", ".join(f"{a:.10g}" for a in self.teeth_deg)
        lines = [f'name = "{self.name}"', f"teeth_deg = [{teeth}]"]
        if self.tdc_deg is not None:
            lines.append(f"tdc_deg = {self.tdc_deg:.10g}")
        if self.cam_deg is not None:
            lines.append("cam_deg = [" + ", ".join(f"{a:.10g}" for a in self.cam_deg) + "]")
        return "\n".join(lines) + "\n"


def _preset(name, teeth, title):
    return Wheel(name=name, teeth_deg=tuple(teeth), title=title)


def _groups(*spec) -> list[float]:
    """Teeth every 10 deg: ``_groups(11, 1, 11, 1, 10, 2)`` = 11 teeth, 1 missing, ..."""
    out, pos = [], 0
    for k in range(0, len(spec), 2):
        out += [10.0 * (pos + i) for i in range(spec[k])]
        pos += spec[k] + spec[k + 1]
    return out


PRESETS = {w.name: w for w in [
    _preset("12-1", nm_teeth(12, 1), "12 positions, 1 missing (the thesis engine's wheel)"),
    _preset("36-1", nm_teeth(36, 1), "36 positions, 1 missing (Ford and many others)"),
    _preset("36-2", nm_teeth(36, 2), "36 positions, 2 missing (Toyota, Mitsubishi)"),
    _preset("60-2", nm_teeth(60, 2), "60 positions, 2 missing (Bosch: VW, BMW, GM, ...)"),
    _preset("8-1", nm_teeth(8, 1), "8 positions, 1 missing (small engines: Kawasaki)"),
    _preset("36-2-1", _groups(17, 1, 16, 2),
            "Mitsubishi 4B11: a 30 deg gap, 17 teeth every 10 deg, a 20 deg gap, 16 teeth"),
    _preset("36-2-1-1", _groups(11, 1, 11, 1, 10, 2),
            "Mitsubishi 6G75: 11, 11 and 10 teeth every 10 deg, gaps of 20, 20 and 30 deg"),
    _preset("36-2-2-2", _groups(13, 2, 16, 2, 1, 2),
            "Subaru / Mazda / Nissan 36-2-2-2: 13 and 16 teeth every 10 deg, then one tooth "
            "between two 30 deg gaps"),
    _preset("nissan-hr", _groups(10, 2, 22, 2),
            "Nissan HR 36-2-2: groups of 10 and 22 teeth every 10 deg, two 30 deg gaps"),
    _preset("honda-k-12+1", [0.0] + [20.0 + 30.0 * k for k in range(12)],
            "Honda K 12+1: 12 teeth every 30 deg and an extra tooth 20 deg before one"),
    # Mazda MX-5 / Miata NB (1999-2005, BP engine): rusEFI's TT_MIATA_VVT crank
    # (trigger_mazda.cpp initializeMazdaMiataNb2Crank: rising edges 70 deg apart, repeated
    # every 180 deg) and its VVT_MIATA_NB cam (initializeMazdaMiataVVtCamShape: rising
    # edges at 360, 679 and 720 of its 720 deg, falling at 325, 641 and 700).  The cam's
    # single tooth rises 93 deg after the second tooth of a crank pair (rusEFI: vvtOffset 98
    # deg at zero VVT plus tdcPosition 715 deg, mod 720), in the 110 deg crank interval that
    # Speeduino's decoder (triggerSetup_Miata9905) puts between its teeth at 710 and 100
    # deg ATDC; cylinder 1's firing TDC is 10 deg after that tooth (Speeduino: "tooth #1 at
    # 10 degrees BTDC"), so 80 deg after the first tooth of its pair (wheel angle 0).
    Wheel(name="miata-nb", teeth_deg=(0.0, 70.0, 180.0, 250.0), tdc_deg=80.0,
          cam_deg=(163.0, 444.0, 482.0, 503.0, 523.0, 848.0),
          title="Mazda Miata NB 4+1 (1999-2005): 4 crank teeth 70 and 110 deg apart, "
                "cam 1+2 teeth over 720 deg for the cycle (and the crank's own) phase"),
]}
#: Other names the presets go by.
ALIASES = {"miata-nb-4+1": "miata-nb", "miata-99-05": "miata-nb", "36-2-2": "nissan-hr", "nissan-hr-36-2-2": "nissan-hr", "honda-k": "honda-k-12+1",
           "12+1": "honda-k-12+1"}

_TOML_KEYS = {"name", "title", "teeth_deg", "tdc_deg", "cam_deg"}


def _read_toml(path: Path) -> Wheel:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the wheel file ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not a TOML file ({exc})") from exc
    unknown = sorted(set(data) - _TOML_KEYS)
    if unknown:
        raise UsageError(f"{path}: unknown key {unknown[0]!r} (a wheel file has "
                         f"{', '.join(sorted(_TOML_KEYS))})")
    teeth = data.get("teeth_deg")
    if not isinstance(teeth, list) or not all(isinstance(x, (int, float)) and
                                              not isinstance(x, bool) for x in teeth):
        raise UsageError(f"{path}: key 'teeth_deg': a list of numbers (the teeth's rising-edge "
                         "angles, deg) is required")
    tdc = data.get("tdc_deg")
    if tdc is not None and (isinstance(tdc, bool) or not isinstance(tdc, (int, float))):
        raise UsageError(f"{path}: key 'tdc_deg': must be a number (deg)")
    cam = data.get("cam_deg")
    if cam is not None and (not isinstance(cam, list) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in cam)):
        raise UsageError(f"{path}: key 'cam_deg': a list of numbers (deg) is required")
    try:
        return Wheel(name=str(data.get("name", path.stem)), teeth_deg=tuple(teeth),
                     tdc_deg=tdc, title=str(data.get("title", f"from {path.name}")),
                     cam_deg=None if cam is None else tuple(cam))
    except ValueError as exc:
        key = "cam_deg" if "cam_deg" in str(exc) else "teeth_deg"
        raise UsageError(f"{path}: key '{key}': {exc}") from exc


def resolve_wheel(spec: str, tdc_deg: float | None = None) -> Wheel:
    """A wheel from ``N-M``, a preset name (:data:`PRESETS`) or a TOML file.

    ``tdc_deg`` (wheel angle of cylinder 1's firing TDC) overrides the file's.

    Raises
    ------
    fpem.errors.UsageError
        Naming the spec (and the file and key for a TOML file).
    """
    spec = str(spec).strip()
    key = ALIASES.get(spec.lower(), spec.lower())
    wheel = None
    if key in PRESETS:
        wheel = PRESETS[key]
    elif re.fullmatch(r"\d+\s*-\s*\d+", spec):
        n, m = (int(x) for x in spec.split("-"))
        if not (n > m >= 1 and n - m >= 2):
            raise UsageError(f"--wheel {spec}: need N > M >= 1 and at least two teeth")
        wheel = Wheel(name=f"{n}-{m}", teeth_deg=tuple(nm_teeth(n, m)),
                      title=f"{n} positions, {m} missing")
    elif spec.lower().endswith(".toml"):
        path = Path(spec)
        if not path.exists():
            raise UsageError(f"--wheel {spec}: no such wheel file")
        wheel = _read_toml(path)
    else:
        import difflib
        near = difflib.get_close_matches(key, sorted(PRESETS) + sorted(ALIASES), n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise UsageError(f"--wheel {spec}: not N-M, a preset (fpem wheel list) or a .toml "
                         f"file{hint}")
    if tdc_deg is not None:
        wheel = Wheel(name=wheel.name, teeth_deg=wheel.teeth_deg, tdc_deg=tdc_deg,
                      title=wheel.title, cam_deg=wheel.cam_deg)
    try:
        wheel.sync_rule()
    except ValueError as exc:
        raise UsageError(f"--wheel {spec}: {exc}") from exc
    return wheel
