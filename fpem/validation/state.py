"""The state of one engine's validation while it runs, and what the run produces.

:class:`Sizes` (how much work a run does), :class:`ValidationResult` (checks, published
verdicts, plot data) and :class:`RunState`, which the check families of this package add to.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Callable

from fpem.validation.checks import CheckResult
from fpem.definition import Engine
from fpem.mechanism.forcelaw import SyntheticGasForce, TabulatedGasForce
from fpem.validation.references import ReferenceSpec
from fpem.validation.sampling import gas_force_law

__all__ = [
    "Sizes", "ValidationResult", "RunState", "Progress", "failed_check", "number_text",
]


# --------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class Sizes:
    """How much work a run does.  The defaults are the full issue-3 specification.

    Attributes
    ----------
    n_states : int
        Consistent states of the pointwise crank-acceleration check (>= 1e4 by default).
    n_reaction_states : int
        States of the joint-reaction checks.
    free_spin_revolutions : float
        Length of the free spin, revolutions.  2.5: the 4 pi counting window starts at the
        first speed minimum, so it needs a little more than two revolutions.
    zero_input_duration, gas_duration : float
        Durations of the zero-input and gas-force runs, s.
    dt : float
        Fixed step of every reference integration (RK4), s.
    record_every : int
        Keep every ``record_every``-th step of a reference trajectory.
    seed : int
        Seed of the state sampler (runs are reproducible).
    render : bool
        Try to render the MuJoCo model for the HTML report.
    whole_engine : bool
        Run :func:`fpem.validation.whole_engine.engine_cross_validation` for engines with a
        ``[combustion]`` section (default True; they are required checks).  Tests of the
        report machinery switch them off: the whole-engine checks have tests of their own.
    sensitivity : bool
        After the ordinary run, the sensitivity self-test of
        :mod:`fpem.validation.sensitivity` (``fpem validate --sensitivity``).
    """

    n_states: int = 10_000
    n_reaction_states: int = 2_000
    free_spin_revolutions: float = 2.5
    zero_input_duration: float = 1.0
    gas_duration: float = 1.0
    dt: float = 1e-5
    record_every: int = 10
    seed: int = 3
    render: bool = True
    whole_engine: bool = True
    sensitivity: bool = False

    @classmethod
    def quick(cls) -> "Sizes":
        """A few-second run for tests: fewer states, 50 ms runs, no rendering and no
        whole-engine checks."""
        return cls(n_states=600, n_reaction_states=100, zero_input_duration=0.05,
                   gas_duration=0.05, render=False, whole_engine=False)


@dataclass
class ValidationResult:
    """Everything one engine's run produced: checks, published verdicts, plot data.

    Attributes
    ----------
    engine : Engine
    source : str
        The engine file.
    checks : list of CheckResult
    published : list of dict
        :func:`fpem.mechanism.published.to_metrics` rows (``name``, ``verdict``, ``max_rel_error``,
        ``diagnosis``).
    published_csv : dict of str to str
        Model -> fpem's trajectory at a published result's time points in its CSV format
        (:mod:`fpem.validation.published_results`), written to ``published/<Model>.csv``.
    published_note : str
        Why there are no published rows, when there are none.
    plots : dict
        Data for :mod:`fpem.validation.report`'s figures.
    render_png : bytes or None
        The MuJoCo picture; ``render_note`` says why it is missing.
    engine_note : str
        Why the whole-engine checks did not run, when they did not.
    families : list of dict
        Every check family (:data:`FAMILIES`) with ``ran``, ``n_checks`` and, when it did
        not run, the ``reason``.
    models : dict of str to str
        The model files the references were built from (``"urdf"``, ``"mjcf"``), relative to
        the report folder once written (empty: generated in memory).
    wall_time_s : float
    sizes : Sizes
    sensitivity : list of dict
        Rows of the sensitivity self-test (:func:`fpem.validation.sensitivity.sensitivity_rows`):
        ``check``, ``reference``, ``perturbation``, ``detected``, ``claimed``, ...; empty
        when it did not run.
    """

    engine: Engine
    source: str
    checks: list[CheckResult] = field(default_factory=list)
    published: list[dict] = field(default_factory=list)
    published_note: str = ""
    published_csv: dict[str, str] = field(default_factory=dict)
    plots: dict[str, Any] = field(default_factory=dict)
    render_png: bytes | None = None
    render_note: str = ""
    engine_note: str = ""
    families: list[dict] = field(default_factory=list)
    models: dict[str, str] = field(default_factory=dict)
    wall_time_s: float = 0.0
    sizes: Sizes = field(default_factory=Sizes)
    sensitivity: list[dict] = field(default_factory=list)

    @property
    def required(self) -> list[CheckResult]:
        return [c for c in self.checks if c.required]

    @property
    def missed(self) -> list[dict]:
        """Sensitivity rows whose tolerance claims a detection that did not happen, or that
        break a rule of the self-test (``failed_rule``: an unmeasurable move, a pinned
        claim not made; :mod:`fpem.validation.sensitivity`)."""
        return [r for r in self.sensitivity
                if (r["claimed"] and not r["detected"]) or r.get("failed_rule")]

    @property
    def passed(self) -> bool:
        """True when every required check passed and, with the sensitivity self-test, every
        perturbation a check's tolerance claims to see was detected."""
        return all(c.passed for c in self.required) and not self.missed


# --------------------------------------------------------------------------- the run

def number_text(x, digits: int = 1) -> str:
    """A figure for a console line, ``1.4e-16``; ``not measured`` for None, NaN or inf."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "not measured"
    return f"{x:.{digits}e}" if math.isfinite(x) else "not measured"


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class Progress:
    """One line per check with the elapsed time, to ``sink`` (default: stderr)."""

    def __init__(self, label: str, sink: Callable[[str], None] | None = None):
        self.label = label
        self.sink = sink or _to_stderr
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        self.sink(f"[{self.label} {time.perf_counter() - self.t0:7.1f} s] {msg.rstrip()}")

    def check(self, c: CheckResult, wall: float) -> None:
        self(f"{c.name:<34} {c.reference:<16} {c.max_abs_error:10.3e} {c.unit:<8} "
             f"tol {c.tolerance:9.3e}  {c.verdict}  ({wall:.1f} s)")


def failed_check(name: str, reference: str, unit: str, reason: str, exc: BaseException,
            required: bool = True) -> CheckResult:
    """A check that could not run: failed, with the error as its detail."""
    msg = f"{type(exc).__name__}: {exc}".strip()
    return CheckResult(name=name, reference=reference, passed=False,
                       max_abs_error=float("nan"), max_rel_error=float("nan"),
                       tolerance=float("nan"), unit=unit, tolerance_reason=reason,
                       required=required, detail=f"could not run: {msg.splitlines()[0]}",
                       extra={"error": msg})


class RunState:
    """State of one engine's validation while it runs.

    Attributes
    ----------
    engine : Engine
        The true engine: the references are built from it, and the sample states and force
        laws come from it.
    fpem_engine : Engine
        The engine the FPEM side of every check evaluates: ``engine``, except in the
        sensitivity self-test (:meth:`perturbed`).
    cache : dict
        Reference outputs by check (:meth:`cached`), shared with :meth:`perturbed` runs.
    """

    def __init__(self, engine: Engine, source: str, sizes: Sizes, references, progress,
                 model_files: dict | None = None, *, fpem_engine: Engine | None = None,
                 cache: dict | None = None):
        self.engine = engine
        self.model_files = dict(model_files or {})
        self.fpem_engine = engine if fpem_engine is None else fpem_engine
        self.sizes = sizes
        self.specs = references
        self.log = progress
        self.result = ValidationResult(engine=engine, source=source, sizes=sizes)
        self.sim_specs = [s for s in references if s.simulate]
        self.refs: dict[str, Any] = {}
        self.ref_errors: dict[str, BaseException] = {}
        self.cache: dict = {} if cache is None else cache
        #: no progress lines of its own (a :meth:`perturbed` run)
        self.quiet = False
        #: compute the figures no verdict depends on (the gas-force run's DOP853 FPEM);
        #: off in a :meth:`perturbed` run, whose checks are rows of the self-test
        self.informational = True

    def cached(self, key, compute: Callable[[], Any]):
        """``compute()`` once per ``key`` (a reference's output for one check): the
        references keep the true engine, so a :meth:`perturbed` run reuses them."""
        if key not in self.cache:
            self.cache[key] = compute()
        return self.cache[key]

    def perturbed(self, fpem_engine: Engine, extra_spec=None, extra_ref=None,
                  label: str = "") -> "RunState":
        """A run of the same references (and cache) with the FPEM given ``fpem_engine``;
        ``extra_spec``/``extra_ref`` add one more reference (the sensitivity self-test's
        ``fpem-true``).  It runs quietly (:attr:`quiet`): its checks are rows of the
        self-test, not lines of the run."""
        specs = tuple(self.specs) + ((extra_spec,) if extra_spec is not None else ())
        sizes = replace(self.sizes, render=False)
        sub = RunState(self.engine, self.result.source, sizes, specs,
                       Progress(label or self.engine.name, lambda line: None),
                       self.model_files, fpem_engine=fpem_engine, cache=self.cache)
        sub.quiet = True
        sub.informational = False
        sub.refs = dict(self.refs)
        sub.ref_errors = dict(self.ref_errors)
        if extra_spec is not None:
            sub.refs[extra_spec.name] = extra_ref
        sub.gas_law = self.gas_law          # the same law object: its outputs are cached
        return sub

    @cached_property
    def peak_force(self) -> float:
        """Peak synthetic gas force, N: the piston-force range of the pointwise checks."""
        return SyntheticGasForce(self.engine).peak_force()

    @cached_property
    def gas_law(self) -> TabulatedGasForce:
        """The law of the gas-force run and the rod-force plot (:func:`gas_force_law`)."""
        return gas_force_law(self.engine)

    # ---------------------------------------------------------------- helpers
    def add(self, check: CheckResult, t0: float) -> None:
        wall = time.perf_counter() - t0
        check = replace(check, extra={**check.extra, "wall_time_s": round(wall, 3)})
        self.result.checks.append(check)
        self.log.check(check, wall)

    def guarded(self, name: str, reference: str, unit: str, reason: str,
                fn: Callable[[], list[CheckResult]], required: bool = True) -> None:
        """Run ``fn``; an exception turns into one failed check (the run goes on)."""
        t0 = time.perf_counter()
        try:
            checks = fn()
        except Exception as exc:  # noqa: BLE001 - any failure of a reference is a finding
            self.add(failed_check(name, reference, unit, reason, exc, required), t0)
            self.log(f"  {name} {reference}: {type(exc).__name__}: {exc}")
            return
        for c in checks:
            self.add(c, t0)
            t0 = time.perf_counter()

    def build_references(self) -> None:
        for spec in self.specs:
            t0 = time.perf_counter()
            try:
                self.refs[spec.name] = spec.build(self.engine, self.model_files)
                self.log(f"built {spec.name} ({time.perf_counter() - t0:.1f} s)")
            except Exception as exc:  # noqa: BLE001
                self.ref_errors[spec.name] = exc
                self.log(f"could not build {spec.name}: {type(exc).__name__}: {exc}")

    def ref(self, spec: ReferenceSpec):
        if spec.name in self.refs:
            return self.refs[spec.name]
        exc = self.ref_errors.get(spec.name, RuntimeError("not built"))
        raise RuntimeError(f"reference {spec.name} unavailable: {type(exc).__name__}: {exc}")
