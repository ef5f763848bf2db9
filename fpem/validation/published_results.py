"""Published-result family: a result someone else computed, on a model someone else wrote.

For an engine whose ``[drive] reference`` names a published result of the Modelica
Standard Library's examples (``models/published/msl/<Model>/``: the CSV, its
``comparisonSignals.txt`` and ``creation.txt``, docs/validation.md), the example is
simulated as MSL defines it (:func:`fpem.mechanism.drive.simulate_drive`) over the
reference's stop time at the reference's own time points, and each compared signal becomes
one required check ``published-<signal>``.

Each tolerance is derived, not chosen: the reference's own integration error plus ours.

* The reference was made with DASSL (variable-order, orders 1-5, backward differentiation
  formulas) at the tolerance its ``creation.txt`` states.  Its error is estimated by
  integrating our model with three codes of that family at that tolerance (relative and
  absolute, as Dymola applies it): scipy's ``BDF`` (the numerical differentiation formulas
  of ode15s, smaller error constants than DASSL's), :class:`PureBDF` (the same code with
  the NDF terms removed: DASSL's formulas) and ``LSODA`` (BDF when stiff, Adams
  otherwise), each with its own step and order control; the largest deviation of any from
  our converged solution is what a solver of the reference's kind at its setting leaves.
* Ours is the largest change of our solution between ``DOP853`` at 1e-12 and at 1e-11
  (both stop exactly at every dead centre, where GasForce2 switches branch).

The checks compare the largest absolute deviation over the run with that sum; the
relative figures are relative to the signal's largest magnitude.  fpem's trajectory at the
reference's time points is kept for ``<out>/published/<Model>.csv`` in the reference's
columns and number format, so MAP-LIB's csv-compare can read it.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.integrate import BDF

from fpem.mechanism.drive import DriveLoad, DriveResult, simulate_drive
from fpem.shipped import published_dir
from fpem.validation.checks import CheckResult
from fpem.validation.state import RunState

__all__ = ["PublishedResult", "PureBDF", "read_published", "published_result_checks",
           "signal_of", "csv_text", "TIGHT", "LOOSER", "REFERENCE_KIND"]

#: Our converged solution and the one that measures its error.
TIGHT = dict(method="DOP853", rtol=1e-12, atol=1e-12)
LOOSER = dict(method="DOP853", rtol=1e-11, atol=1e-11)


class PureBDF(BDF):
    """scipy's variable-order BDF with the NDF modification removed (``kappa = 0``): the
    backward differentiation formulas themselves, as DASSL uses them, with their error
    constants ``1/(k + 1)`` (scipy's ``alpha = (1 - kappa) gamma`` and
    ``error_const = kappa gamma + 1/(k + 1)`` at ``kappa = 0``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.alpha = self.gamma.copy()
        self.error_const = 1.0 / np.arange(1, self.error_const.size + 1)


#: Solvers of the reference's kind (DASSL: variable-order BDF), by name.
REFERENCE_KIND = {"scipy-BDF (NDF)": "BDF", "pure BDF": PureBDF, "LSODA": "LSODA"}


@dataclass(frozen=True)
class PublishedResult:
    """A published result: its columns, the compared signals, solver settings."""

    model: str
    columns: tuple[str, ...]
    data: np.ndarray                 # (rows, columns)
    signals: tuple[str, ...]         # comparisonSignals.txt without "time"
    method: str
    tolerance: float
    stop_time: float
    folder: Path

    @property
    def time(self) -> np.ndarray:
        return self.data[:, 0]

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


def read_published(model: str, folder: Path | None = None) -> PublishedResult:
    """The published result ``models/published/msl/<model>/`` (ValueError when it is
    missing or its files disagree)."""
    folder = Path(folder) if folder is not None else published_dir() / model
    csv = folder / f"{model}.csv"
    if not csv.is_file():
        raise ValueError(f"{csv}: no published result {model!r} (drive.reference)")
    with csv.open(encoding="utf-8") as fh:
        header = fh.readline().strip()
    columns = tuple(c.strip().strip('"') for c in header.split(","))
    data = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
    signals = tuple(s.strip() for s in (folder / "comparisonSignals.txt").read_text(
        encoding="utf-8").splitlines() if s.strip() and s.strip() != "time")
    creation = (folder / "creation.txt").read_text(encoding="utf-8")

    def setting(key):
        m = re.search(rf'^{key}\s*=\s*"?([^"\s/]+)', creation, flags=re.M)
        if m is None:
            raise ValueError(f"{folder / 'creation.txt'}: no {key}")
        return m.group(1)
    method = re.search(r'method="([^"]+)"', creation)
    missing = [s for s in signals if s not in columns]
    if missing:
        raise ValueError(f"{csv}: compared signals {missing} are not columns")
    return PublishedResult(model, columns, data, signals,
                           method.group(1) if method else "unknown",
                           float(setting("Tolerance")), float(setting("StopTime")), folder)


def signal_of(result: DriveResult, name: str) -> np.ndarray:
    """The drive result's values of a published signal name: ``<inertia>.phi`` the crank
    angle, ``<inertia>.w`` the speed (the load and its inertia turn with the crank), and
    ``filter.x[k]`` the k-th state of the torque filter."""
    m = re.fullmatch(r"filter\.x\[(\d+)\]", name)
    if m:
        return result.filter[int(m.group(1)) - 1]
    if name.endswith(".phi"):
        return result.theta
    if name.endswith(".w"):
        return result.omega
    raise ValueError(f"no fpem signal for the published signal {name!r}")


def csv_text(pub: PublishedResult, result: DriveResult) -> str:
    """fpem's trajectory at the reference's time points, in the reference's columns
    (those fpem computes) and number format (17 significant digits, quoted header)."""
    names = ["time"] + [c for c in pub.columns[1:] if _has(c)]
    cols = [result.time] + [signal_of(result, c) for c in names[1:]]
    lines = [",".join(f'"{n}"' for n in names)]
    for row in zip(*cols):
        lines.append(",".join(format(float(v), ".17g") for v in row))
    return "\n".join(lines) + "\n"


def _has(name: str) -> bool:
    return bool(re.fullmatch(r"filter\.x\[\d+\]", name)) or name.endswith((".phi", ".w"))


def published_result_checks(run: RunState) -> None:
    """One check per compared signal of the engine's published result (none without one)."""
    engine = run.engine
    model = DriveLoad.from_engine(engine).reference if engine.section("drive") else ""
    if not model:
        return
    t0 = time.perf_counter()
    pub = read_published(model)
    t = pub.time
    reference_kind = {k: run.cached(("published", model, k), lambda m=m: simulate_drive(
        engine, t, method=m, rtol=pub.tolerance, atol=pub.tolerance))
        for k, m in REFERENCE_KIND.items()}
    looser = run.cached(("published", model, "looser"),
                        lambda: simulate_drive(engine, t, **LOOSER))
    converged = run.cached(("published", model, "tight"),
                           lambda: simulate_drive(engine, t, **TIGHT))
    # the FPEM compared: the same run, or the sensitivity self-test's perturbed engine
    tight = converged if run.fpem_engine is engine else \
        simulate_drive(run.fpem_engine, t, **TIGHT)
    if run.informational:
        run.result.published_csv[model] = csv_text(pub, tight)
        run.result.plots["published_results"] = {"model": model, "time": t, "signals": {}}
    setting = (f"{pub.model}: {t.size} rows to {pub.stop_time:g} s; reference "
               f"{pub.method} at tolerance {pub.tolerance:g} (creation.txt)")
    for name in pub.signals:
        ref = pub.column(name)
        ours = signal_of(tight, name)
        scale = float(np.abs(ref).max())
        err = np.abs(ours - ref)
        truth = signal_of(converged, name)          # the true engine's converged run
        kinds = {k: float(np.abs(signal_of(r, name) - truth).max())
                 for k, r in reference_kind.items()}
        kind = max(kinds.values())
        own = float(np.abs(signal_of(looser, name) - truth).max())
        tol = kind + own
        check = CheckResult(
            name=f"published-{name}", reference=f"msl-{model}",
            passed=bool(err.max() <= tol), max_abs_error=float(err.max()),
            max_rel_error=float(err.max() / scale), tolerance=tol,
            unit=_unit(name), scale=scale,
            tolerance_reason=(
                f"the reference's own integration error, estimated as the largest deviation "
                f"of three BDF codes (DASSL's kind: scipy's BDF, pure BDF, LSODA) at "
                f"rtol = atol = {pub.tolerance:g} from our converged run "
                f"({kind / scale:.2e} of max|signal|), plus ours, DOP853 1e-11 against "
                f"1e-12 ({own / scale:.1e})"),
            detail=(f"{setting}; relative error at the end {err[-1] / scale:.2e}; our "
                    f"solution {tight.info['events']} dead-centre events, "
                    f"{tight.info['evaluations']} evaluations"),
            extra={"relative_error_at_end": float(err[-1] / scale),
                   "reference_kind_error": kind, "fpem_integration_error": own,
                   "reference_kind_errors": kinds,
                   "reference_solver": pub.method, "reference_tolerance": pub.tolerance})
        run.add(check, t0)
        if run.informational:
            run.result.plots["published_results"]["signals"][name] = {
                "reference": ref, "fpem": ours, "error": err, "tolerance": tol,
                "unit": _unit(name)}
    run.log(f"published result {model}: {len(pub.signals)} signals "
            f"({time.perf_counter() - t0:.1f} s)")


def _unit(name: str) -> str:
    if name.endswith(".phi"):
        return "rad"
    if name.endswith(".w"):
        return "rad/s"
    return "N m"
