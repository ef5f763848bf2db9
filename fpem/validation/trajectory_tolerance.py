"""Trajectory tolerances derived for each run from the runs themselves.

A reference's trajectory ``X(h, tau)`` (RK4 step ``h``; for MuJoCo's soft loops the loops'
time constant ``tau``) differs from the FPEM's ``F`` by three parts, each bounded by a
figure of the same run (issue 13; the ``engine-*`` checks use the same three terms)::

    X(h, tau) - F = [X(h, tau) - X*(tau)] + [X*(tau) - R] + [R - F]
                     step error S(h)        model error D    FPEM's own error

with ``X*`` the exact solution of the reference's equations and ``R`` the rigid mechanism's.
In each measure (crank angle, rad; crank speed, rad/s)::

    tol = e_fpem + 2 e_step + e_model

* ``e_fpem``: the FPEM baseline's own integration error (the tight DOP853 run against the
  same run at ten times its tolerance).  When the FPEM runs the reference's RK4 on the same
  steps instead (the gas-force run), its step error is part of ``e_step`` below and
  ``e_fpem`` is 0.
* ``e_step = max|D(h) - D(h/2)|`` of the difference ``D = X - F``, the reference (and a
  same-step FPEM) at ``h`` against ``h / 2`` over the whole run, with the constraint model
  held fixed (MuJoCo: ``tau`` stays the run's own, ``simulate(timeconst=tau)``; by default
  MuJoCo raises it to ``2 h`` of each run, and halving would compare two models).  For a
  step error ``C h^p`` of order ``p >= 1`` the run at ``h`` errs by
  ``e_step 2^p / (2^p - 1) <= 2 e_step``.  Hard constraints (Pinocchio, whose Baumgarte
  gains do not depend on the step) take the run at ``2 h`` instead, a quarter of the cost:
  ``|X(2h) - X(h)| = (2^p - 1) |S(h)|``, so the run at ``h`` errs by at most that
  ``e_step`` (factor 1).  MuJoCo cannot: it raises ``tau`` to ``2`` steps, so at ``2 h``
  the run's own ``tau = 2 h`` cannot be held.
* ``e_model``, the reference's constraint model against rigid loops.  Hard constraints
  (Pinocchio): :data:`HARD_CONSTRAINT_FLOOR` times the scale (the crank angle travelled,
  the mean speed).  Soft loops (MuJoCo): from the run with ``tau`` doubled at the same
  step, ``e_wide = max|X(h, 2 tau) - X(h, tau)|``.  The soft model's departure grows with
  ``tau`` (thesis_i4, 1 s at 3000 rpm, h = 1e-5 s: crank-angle error 4.1e-7, 1.3e-6,
  9.7e-6 rad at tau = 2e-5, 4e-5, 8e-5 s), so for an order ``q >= 1``
  ``|D(tau)| <= |D(2 tau) - D(tau)|``.  That difference is
  ``e_wide`` less the two runs' step errors, ``S(h, 2 tau) - S(h, tau)``: at ``tau = 2 h``
  the loops' own fast mode is barely resolved and dominates the step error (the speed
  error of thesis_i4's zero-input run falls from 1.0e-4 to 5.4e-6 rad/s at ``h / 2``), and
  looser loops (``2 tau``) are resolved better, ``|S(h, 2 tau)| <= |S(h, tau)| <=
  2 e_step`` (thesis_i4's free spin: the step error at 2 tau is 0.22 of that at tau in
  crank angle, 0.10 in speed; ``tests/validation/test_trajectory_tolerance.py`` measures
  it).  Hence ``e_model = e_wide + 4 e_step``.  Leaving the step errors out would be wrong:
  in that free spin ``e_wide`` is 1.0e-9 rad while the same doubling at h / 2 changes the
  crank angle by 2.2e-9 rad (the step errors' change cancels part of the model's).

The soft total is therefore ``e_fpem + 6 e_step + e_wide``.  Any measure of the run takes
its terms in that measure: the crank angle, the speed, the fluctuation amplitude of the free
spin (a functional with the same expansion in ``h`` and ``tau``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from fpem.interfaces import Trajectory
from fpem.validation.references import HARD_CONSTRAINT_FLOOR, ReferenceSpec

__all__ = ["Terms", "DerivedTolerance", "derive_tolerance", "WIDE_STEP_FACTOR",
           "STEP_FACTORS", "BASIC_MEASURES"]

#: Multiple of ``e_step`` in the soft model term: ``|S(h, tau)| + |S(h, 2 tau)|`` with each
#: bounded by ``2 e_step`` (module docstring).
WIDE_STEP_FACTOR = 4.0

#: Multiple of ``e_step`` bounding the step error of the run at ``h``, by the step of the
#: second run: ``h / 2`` (``e_step 2^p / (2^p - 1) <= 2 e_step``) or ``2 h``
#: (``|X(2h) - X(h)| = (2^p - 1) |S(h)|``, so ``|S(h)| <= e_step`` for ``p >= 1``).
STEP_FACTORS = {"half": 2.0, "double": 1.0}


@dataclass(frozen=True)
class Terms:
    """The tolerance terms of one run in one measure (rad or rad/s).

    ``e_wide`` is None for hard constraints, whose model term is ``floor``."""

    e_fpem: float
    e_step: float
    e_wide: float | None
    floor: float = 0.0
    #: multiple of ``e_step`` that bounds the run's step error: 2 when ``e_step`` halves
    #: the step, 1 when it doubles it (:data:`STEP_FACTORS`)
    step_factor: float = 2.0

    @property
    def e_model(self) -> float:
        if self.e_wide is None:
            return self.floor
        return self.e_wide + WIDE_STEP_FACTOR * self.e_step

    @property
    def tolerance(self) -> float:
        return self.e_fpem + self.step_factor * self.e_step + self.e_model

    def text(self, unit: str) -> str:
        """The sum with its figures, one clause per term."""
        fpem = (f"FPEM's own error {self.e_fpem:.2e} {unit}" if self.e_fpem > 0 else
                "FPEM on the same RK4 steps (its step error is in e_step)")
        model = (f"hard-constraint floor {self.floor:.2e}" if self.e_wide is None else
                 f"soft-loop model {self.e_model:.2e} [e_wide {self.e_wide:.2e}, time "
                 f"constant doubled, + 4 e_step: both runs' step errors]")
        if self.step_factor == 1.0:
            step = (f"step error {self.e_step:.2e} [h vs 2h; bounds the run's, "
                    f"e_step/(2^p-1), p >= 1]")
        else:
            step = (f"2 x step error {self.e_step:.2e} [h vs h/2, constraint model held; 2 "
                    f"bounds 2^p/(2^p-1), p >= 1]")
        return f"{fpem} + {step} + {model} = {self.tolerance:.2e} {unit}"

    def as_dict(self, prefix: str) -> dict:
        return {f"{prefix}_e_fpem": self.e_fpem, f"{prefix}_e_step": self.e_step,
                f"{prefix}_e_wide": self.e_wide, f"{prefix}_e_model": self.e_model,
                f"{prefix}_tolerance_derived": self.tolerance}


def _theta(traj) -> np.ndarray:
    return np.asarray(traj.theta, float)


def _omega(traj) -> np.ndarray:
    return np.asarray(traj.omega, float)


#: Measures of a trajectory every derivation covers: crank angle (rad) and speed (rad/s).
BASIC_MEASURES: dict[str, Callable] = {"theta": _theta, "omega": _omega}


@dataclass(frozen=True)
class DerivedTolerance:
    """Derived tolerance terms of one reference's run, by measure (``"theta"``, rad;
    ``"omega"``, rad/s; and any other measure the caller gave)."""

    terms: dict
    timeconst: float | None = None

    @property
    def theta(self) -> Terms:
        return self.terms["theta"]

    @property
    def omega(self) -> Terms:
        return self.terms["omega"]

    def extra(self) -> dict:
        out: dict = {}
        for name, t in self.terms.items():
            out.update(t.as_dict(name))
        if self.timeconst is not None:
            out["constraint_timeconst_s"] = self.timeconst
        return out


def _max_diff(a, b) -> float:
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    if a.shape != b.shape:
        raise ValueError(f"runs recorded {a.shape} and {b.shape} samples: cannot compare")
    return float(np.max(np.abs(a - b)))


def derive_tolerance(run, kind: str, spec: ReferenceSpec, law, omega0: float,
                     base: Trajectory, fpem: Trajectory, *, fpem_loose: Trajectory | None = None,
                     fpem_half: Trajectory | None = None,
                     measures: dict[str, Callable] | None = None) -> DerivedTolerance:
    """The tolerance terms of ``spec``'s run ``base`` in each measure (module docstring).

    Parameters
    ----------
    run : fpem.validation.state.RunState
        Its cache holds the reference's extra runs (``(kind, spec.name, "half")`` or
        ``"double"``, and ``"wide"``), computed once and reused by the sensitivity
        self-test.
    kind : str
        The run's name (``"free-spin"``, ...).
    spec : ReferenceSpec
    law : ForceLaw
    omega0 : float
        Initial speed, rad/s (every run starts at theta = 0).
    base : Trajectory
        The reference's run at ``run.sizes.dt``.
    fpem : Trajectory
        The FPEM compared with ``base`` on the same times.
    fpem_loose : Trajectory, optional
        The tight FPEM baseline at ten times its tolerance: ``e_fpem`` is the difference
        (0 when not given: a same-step RK4 FPEM, whose step error ``fpem_half`` covers).
    fpem_half : Trajectory, optional
        The same-step FPEM at ``dt / 2`` on the same record times (then ``e_step`` is the
        step-halving change of ``base - fpem``).
    measures : dict of str to callable
        Measure name to a function of a trajectory (array or scalar); default
        :data:`BASIC_MEASURES`.  The terms of each are taken in that measure.

    Returns
    -------
    DerivedTolerance
    """
    sizes = run.sizes
    dt, rec = sizes.dt, sizes.record_every
    t_end = float(fpem.time[-1])
    ref = run.ref(spec)
    tau = None
    if spec.soft_loops:
        # MuJoCo keeps tau >= 2 x step: with tau = 2 h held, only a smaller step is possible
        tau = float(base.info["constraint_timeconst_s"])
        step_run = "half"
        second = run.cached((kind, spec.name, "half"), lambda: ref.simulate(
            law, 0.0, omega0, t_end, dt=dt / 2, record_every=2 * rec, timeconst=tau))
        wide = run.cached((kind, spec.name, "wide"), lambda: ref.simulate(
            law, 0.0, omega0, t_end, dt=dt, record_every=rec, timeconst=2 * tau))
    elif fpem_half is None and rec % 2 == 0:
        # hard constraints have no time constant tied to the step (Pinocchio's Baumgarte
        # gains are fixed): the run at 2 h costs a quarter of the run at h / 2
        step_run = "double"
        second = run.cached((kind, spec.name, "double"), lambda: ref.simulate(
            law, 0.0, omega0, t_end, dt=2 * dt, record_every=rec // 2))
        wide = None
    else:
        step_run = "half"
        second = run.cached((kind, spec.name, "half"), lambda: ref.simulate(
            law, 0.0, omega0, t_end, dt=dt / 2, record_every=2 * rec))
        wide = None
    if not np.allclose(second.time, base.time, rtol=0, atol=1e-12):
        raise ValueError(f"the {step_run}-step run recorded other times than the run at dt")
    terms = {}
    for name, m in {**BASIC_MEASURES, **(measures or {})}.items():
        x, xh, f = m(base), m(second), m(fpem)
        if fpem_half is not None:
            e_step = _max_diff(np.subtract(x, f), np.subtract(xh, m(fpem_half)))
        else:
            e_step = _max_diff(x, xh)
        e_wide = _max_diff(m(wide), x) if wide is not None else None
        e_fpem = _max_diff(f, m(fpem_loose)) if fpem_loose is not None else 0.0
        if name == "theta":
            scale = float(fpem.theta[-1] - fpem.theta[0])
        else:
            scale = float(np.max(np.abs(f)))
        terms[name] = Terms(e_fpem, e_step, e_wide, HARD_CONSTRAINT_FLOOR * scale,
                            STEP_FACTORS[step_run])
    return DerivedTolerance(terms, tau)
