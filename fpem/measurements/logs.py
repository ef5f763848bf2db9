"""Engine logs: reading CSV and ASAM MDF 4, aligning channels, writing simulated logs.

Channels (thesis Appendix A.1.1: the OBD-II logger's five variables), SI units:

=====================  =====  ==========================================================
name                   unit   meaning
=====================  =====  ==========================================================
``throttle_deg``       deg    throttle plate angle alpha
``manifold_pressure``  Pa     intake manifold pressure (``manifold_pressure_kpa``: kPa)
``crank_speed``        rad/s  crank speed, the logger's mean (``crank_speed_rpm``: rpm)
``load_torque``        N m    load torque on the crank (> 0 brakes)
``spark_advance_deg``  deg    spark advance before firing TDC
=====================  =====  ==========================================================

A CSV log has one header row and either one time column ``t`` (s) shared by all channels,
or one time column per channel, ``t_<channel>`` (as OBD loggers write: each variable is
polled in turn and carries its own time stamp; columns may end early, shorter columns
are left empty).  An MDF 4 file (``.mf4``) holds the channels under the same names, each
with its own time stamps (asammdf's ``Signal``); a channel's unit ``kPa`` or ``rpm`` (or the
name suffix) is converted.  Channels are aligned onto one time base by linear
interpolation between consecutive samples (A.1.1): the union of all time stamps inside the
interval every channel covers.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fpem.errors import UsageError
from fpem.measurements.csv_columns import check_increasing, number_column, read_rows

__all__ = ["CHANNELS", "UNITS", "EngineLog", "read_log", "write_log_csv", "write_log_mdf",
           "align", "PLAUSIBLE"]

CHANNELS = ("throttle_deg", "manifold_pressure", "crank_speed", "load_torque",
            "spark_advance_deg")
UNITS = {"throttle_deg": "deg", "manifold_pressure": "Pa", "crank_speed": "rad/s",
         "load_torque": "N m", "spark_advance_deg": "deg"}
#: Name suffixes converted on reading: suffix -> (channel, factor to SI).
_SUFFIXES = {"manifold_pressure_kpa": ("manifold_pressure", 1e3),
             "crank_speed_rpm": ("crank_speed", math.pi / 30.0)}
_MDF_UNITS = {"kpa": 1e3, "rpm": math.pi / 30.0}
#: Plausible range of each channel in SI units; values outside mean a wrong unit or a broken
#: sensor (the bounds are wide: a naturally aspirated gasoline engine; 1000 Pa of manifold
#: pressure is below any running engine and is what a kPa column read as Pa would give).
PLAUSIBLE = {"throttle_deg": (0.0, 90.0), "manifold_pressure": (1.0e3, 3.0e5),
             "crank_speed": (0.0, 1200.0), "load_torque": (-1000.0, 2000.0),
             "spark_advance_deg": (-30.0, 70.0)}


@dataclass(frozen=True)
class EngineLog:
    """Logged channels aligned on one time base.

    Attributes
    ----------
    time : ndarray, shape (n,)
        s, strictly increasing.
    channels : dict of str -> ndarray, shape (n,)
        SI values (names of :data:`CHANNELS`).
    samples : dict of str -> (ndarray, ndarray)
        Each channel's own time stamps and values as read (SI), before alignment.
    source : str
        The file.
    """

    time: np.ndarray
    channels: dict
    samples: dict = field(default_factory=dict)
    source: str = "<log>"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    def at(self, name: str, t) -> np.ndarray:
        """Channel ``name`` at time(s) ``t``, linear between samples (held beyond)."""
        ts, v = self.samples.get(name, (self.time, self.channels[name]))
        return np.interp(t, ts, v)


def _fail(source, where, problem):
    raise UsageError(f"{source}: {where}: {problem}")


def _check_channel(source, name, t, v, rows=None):
    """Strictly increasing time stamps, plausible values (rows: file row of each sample)."""
    rows = np.arange(t.size) + 2 if rows is None else rows
    check_increasing(source, t, rows, f"channel {name}")
    lo, hi = PLAUSIBLE[name]
    out = np.nonzero((v < lo) | (v > hi))[0]
    if out.size:
        k = out[0]
        hint = {"manifold_pressure": " (Pa expected; name a kPa column manifold_pressure_kpa)",
                "crank_speed": " (rad/s expected; name an rpm column crank_speed_rpm)"}
        _fail(source, f"row {rows[k]}, channel {name}",
              f"{v[k]:.6g} {UNITS[name]} is outside the plausible range [{lo:g}, {hi:g}]"
              f"{hint.get(name, '')}")


def align(samples: dict, source: str = "<log>") -> tuple[np.ndarray, dict]:
    """One time base for all channels: every time stamp inside the interval all channels
    cover; each channel linearly interpolated onto it (Appendix A.1.1)."""
    t0 = max(t[0] for t, _ in samples.values())
    t1 = min(t[-1] for t, _ in samples.values())
    if not t1 > t0:
        raise UsageError(f"{source}: the channels do not overlap in time")
    base = np.unique(np.concatenate([t for t, _ in samples.values()]))
    base = base[(base >= t0) & (base <= t1)]
    return base, {k: np.interp(base, t, v) for k, (t, v) in samples.items()}


def _did_you_mean(path: Path, missing: list[str]) -> str:
    """`` (did you mean ...)`` for a missing channel that a header of the file resembles."""
    import difflib
    if path.suffix.lower() != ".csv":
        return ""
    try:
        head, _ = read_rows(path, "log", "a header row")
    except UsageError:
        return ""
    unknown = [h for h in head if h and h != "t" and not h.startswith("t_")
               and _canonical(h) is None]
    hints = []
    for name in missing:
        near = difflib.get_close_matches(name, unknown, n=1, cutoff=0.6)
        if near:
            hints.append(f"'{near[0]}' for {name}")
    return f"; did you mean {', '.join(hints)}?" if hints else ""


def _canonical(name: str) -> tuple[str, float] | None:
    name = name.strip()
    if name in CHANNELS:
        return name, 1.0
    return _SUFFIXES.get(name)


def _read_csv(path: Path) -> dict:
    head, body = read_rows(path, "log", "a header row")

    def column(j, label):          # per-channel columns may end early: empty cells skipped
        return number_column(path, body, j, label, skip_empty=True)

    samples = {}
    shared = "t" in head
    if shared:
        t_all, t_rows = column(head.index("t"), "t")
        if t_all.size != len(body):
            missing = sorted(set(range(2, len(body) + 2)) - set(t_rows.tolist()))
            _fail(path, f"row {missing[0]}, column t", "empty time stamp")
    for j, h in enumerate(head):
        canon = _canonical(h)
        if canon is None or h == "t":
            continue
        name, factor = canon
        if name in samples:
            _fail(path, f"column {h}", f"channel {name} given twice")
        v, rows_v = column(j, h)
        if shared:
            t = t_all[rows_v - 2]
        else:
            tcol = f"t_{h}" if f"t_{h}" in head else f"t_{name}"
            if tcol not in head:
                _fail(path, f"column {h}", f"no time column: give 't' or '{tcol}'")
            t, rows_t = column(head.index(tcol), tcol)
            if rows_t.size != rows_v.size or np.any(rows_t != rows_v):
                bad = sorted(set(rows_t.tolist()) ^ set(rows_v.tolist()))[0]
                _fail(path, f"row {bad}, columns {tcol}/{h}", "a time stamp without a value "
                      "or a value without a time stamp")
        samples[name] = (t, v * factor, rows_v)
    return samples


def _read_mdf(path: Path) -> dict:
    from asammdf import MDF
    try:
        mdf = MDF(str(path))
    except Exception as exc:                     # asammdf raises several kinds
        raise UsageError(f"{path}: not a readable MDF file ({exc})") from exc
    samples = {}
    with mdf:
        names = set(mdf.channels_db)
        for raw in sorted(names):
            canon = _canonical(raw)
            if canon is None:
                continue
            name, factor = canon
            sig = mdf.get(raw)
            unit = (sig.unit or "").strip().lower()
            if factor == 1.0 and unit in _MDF_UNITS:
                factor = _MDF_UNITS[unit]
            t = np.asarray(sig.timestamps, dtype=float)
            try:
                v = np.asarray(sig.samples, dtype=float)
            except (TypeError, ValueError):
                _fail(path, f"channel {raw}", "samples are not numbers")
            bad = np.nonzero(~np.isfinite(v))[0]
            if bad.size:
                _fail(path, f"sample {bad[0] + 1}, channel {raw}", "not a finite number")
            samples[name] = (t, v * factor, np.arange(t.size) + 1)
    return samples


def read_log(path: str | Path, *, required=CHANNELS, min_duration: float | None = None,
             throttle_range_deg: tuple[float, float] | None = None,
             max_speed: float | None = None) -> EngineLog:
    """Read and align a CSV or MDF 4 log.

    Parameters
    ----------
    path : path
        ``.csv`` or ``.mf4`` (``.mdf``).
    required : sequence of str
        Channels that must be present.
    min_duration : float, optional
        s; a shorter log is an error (the fit needs that much).
    throttle_range_deg : (float, float), optional
        The engine's throttle range (``[intake]``); default the plausible 0..90 deg.
    max_speed : float, optional
        rad/s, the engine's highest plausible speed (``[intake] max_speed``): a
        ``crank_speed`` above it is an rpm column named as rad/s (an idle of 750 rpm read as
        rad/s lies below the generic 1200 rad/s bound but far above any engine's range).

    Raises
    ------
    fpem.errors.UsageError
        Naming the file, channel and row (MDF: sample number): missing channel,
        non-increasing time stamps, NaN or text in a number column, an implausible value
        (a wrong unit), a log too short.
    """
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{path}: no such log file")
    ext = path.suffix.lower()
    if ext == ".csv":
        samples = _read_csv(path)
        row_word = "row"
    elif ext in (".mf4", ".mdf"):
        samples = _read_mdf(path)
        row_word = "sample"
    else:
        raise UsageError(f"{path}: unknown log format {ext!r} (.csv or .mf4)")
    missing = [c for c in required if c not in samples]
    if missing:
        raise UsageError(f"{path}: missing channel(s) {', '.join(missing)} (found: "
                         f"{', '.join(sorted(samples)) or 'none'}){_did_you_mean(path, missing)}")
    out = {}
    for name, (t, v, rows) in samples.items():
        if t.size < 2:
            _fail(path, f"channel {name}", f"{t.size} sample(s); need at least 2")
        try:
            _check_channel(path, name, t, v, rows)
        except UsageError as exc:
            raise UsageError(str(exc).replace(" row ", f" {row_word} ", 1)) from None
        if name == "throttle_deg" and throttle_range_deg is not None:
            lo, hi = throttle_range_deg
            bad = np.nonzero((v < lo) | (v > hi))[0]
            if bad.size:
                _fail(path, f"{row_word} {rows[bad[0]]}, channel throttle_deg",
                      f"{v[bad[0]]:g} deg outside the engine's throttle range [{lo:g}, {hi:g}]")
        if name == "crank_speed" and max_speed is not None and np.any(v > max_speed):
            k = int(np.argmax(v > max_speed))
            _fail(path, f"{row_word} {rows[k]}, channel crank_speed",
                  f"{v[k]:.6g} rad/s is above the engine's highest speed {max_speed:g} rad/s: "
                  "is it an rpm column? (name it crank_speed_rpm)")
        out[name] = (t, v)
    time, aligned = align(out, str(path))
    log = EngineLog(time=time, channels=aligned, samples=out, source=str(path))
    if min_duration is not None and log.duration < min_duration:
        raise UsageError(f"{path}: the log covers {log.duration:.3g} s (all channels); the fit "
                         f"needs at least {min_duration:g} s")
    return log


def write_log_csv(path: str | Path, samples: dict) -> None:
    """Write per-channel samples as a CSV log with ``t_<channel>`` columns.

    ``samples``: channel -> (times s, values SI).  Shorter columns end with empty cells.
    """
    names = [c for c in CHANNELS if c in samples]
    n = max(samples[c][0].size for c in names)
    cols = []
    for c in names:
        t, v = samples[c]
        cols.append(list(np.char.mod("%.6f", t)) + [""] * (n - t.size))
        cols.append(list(np.char.mod("%.8g", v)) + [""] * (n - v.size))
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow([h for c in names for h in (f"t_{c}", c)])
        w.writerows(zip(*cols))


def write_log_mdf(path: str | Path, samples: dict, comment: str = "fpem") -> None:
    """Write per-channel samples as an MDF 4 file (one group per channel, SI units)."""
    from asammdf import MDF, Signal
    mdf = MDF(version="4.10")
    for c in CHANNELS:
        if c in samples:
            t, v = samples[c]
            mdf.append([Signal(np.asarray(v, float), np.asarray(t, float), name=c,
                               unit=UNITS[c])], comment=comment)
    mdf.save(str(path), overwrite=True)
    mdf.close()
