"""The optimiser of an identification step (:mod:`fpem.measurements.identification`).

Parameters are optimised in scaled units ``u = x / scale`` within bounds: Nelder-Mead (the
thesis's method, ``scipy.optimize.minimize``, initial simplex 0.05 in ``u`` along each
axis) or bounded least squares (``scipy.optimize.least_squares``, trust-region reflective,
finite-difference Jacobian with step 1e-3 in ``u``: the simulations converge to 1e-7, so a
smaller step would difference solver noise).  A parameter set whose run fails costs
:data:`FAILED_COST`.

Where the method allows, the evaluations that do not depend on each other go to the step's
``residual_many`` in one call (the whole-engine step runs them as one
:func:`fpem.engine.simulate_batch`): the finite-difference Jacobian of least squares (scipy's
``workers`` hook, one map over its columns) and the Gauss-Newton standard errors.
Nelder-Mead's evaluations each depend on the one before.  A batch gives each member the
run it gets alone, so the optimisation takes the same path either way.
"""

from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass

import numpy as np

from fpem.definition import EngineDefinitionError
from fpem.engine.commands.inputs import EngineStallError
from fpem.errors import UsageError

__all__ = ["FAILED_COST", "FAILURES", "StepResult", "optimise"]

#: Cost returned for a parameter set whose run stalls or fails (far above any fit).
FAILED_COST = 1.0e3
#: The failures of a parameter set that cost :data:`FAILED_COST` (anything else raises).
FAILURES = (EngineStallError, RuntimeError, ValueError, EngineDefinitionError)


@dataclass
class StepResult:
    """One identification step."""

    name: str
    parameters: list
    initial: np.ndarray
    identified: np.ndarray
    initial_cost: float
    cost: float
    evaluations: int
    history: list
    wall_time_s: float
    message: str
    standard_error: np.ndarray | None = None     # Gauss-Newton, SI units (same order)
    #: Gauss-Newton covariance of the parameters, SI units, shape (p, p)
    covariance: np.ndarray | None = None
    #: d(residual)/d(parameter) at the optimum, SI units, shape (n, p)
    jacobian: np.ndarray | None = None
    #: the residuals at the optimum, shape (n,)
    residual: np.ndarray | None = None


class _Evaluations:
    """A step's residual evaluations in ``u``: each recorded in the cost history, a failed
    one replaced by the residual of :data:`FAILED_COST`, progress on stderr."""

    def __init__(self, step, residual_fn, residual_many, lo, hi, scale, progress):
        self.step, self.fn, self.many = step, residual_fn, residual_many
        self.lo, self.hi, self.scale, self.progress = lo, hi, scale, progress
        self.n_res = 0
        self.history: list[float] = []
        self.last = _time.perf_counter()

    def _record(self, r):
        if r is None:
            r = np.full(self.n_res or 1, math.sqrt(FAILED_COST / max(self.n_res, 1)))
        self.n_res = self.n_res or r.size
        self.history.append(float(r @ r))
        if self.progress and _time.perf_counter() - self.last > 2.0:
            self.last = _time.perf_counter()
            print(f"  {self.step}: {len(self.history)} evaluations, cost "
                  f"{min(self.history):.4e}", file=sys.stderr, flush=True)
        return r

    def one(self, u):
        try:
            r = self.fn(np.clip(u, self.lo, self.hi) * self.scale)
        except FAILURES:
            r = None
        return self._record(r)

    def several(self, us) -> list:
        """The residuals at the points ``us``, in order (one ``residual_many`` call)."""
        us = list(us)
        if self.many is None:
            return [self.one(u) for u in us]
        rs = self.many([np.clip(u, self.lo, self.hi) * self.scale for u in us])
        return [self._record(r) for r in rs]


def optimise(step: str, specs, residual_fn, method: str, max_evaluations: int,
             progress: bool, residual_many=None) -> StepResult:
    """Optimise one step's parameters ``specs`` (ParameterSpec).

    ``residual_fn(x)``: the residuals at the SI values ``x`` (it raises one of
    :data:`FAILURES` for a set that fails); ``residual_many(xs)``: optional, the residuals
    of several sets in one call, ``None`` for one that fails.
    """
    from scipy.optimize import least_squares, minimize

    scale = np.array([s.scale for s in specs])
    lo = np.array([s.lower for s in specs]) / scale
    hi = np.array([s.upper for s in specs]) / scale
    u0 = np.clip(np.array([s.initial for s in specs]) / scale, lo, hi)
    ev = _Evaluations(step, residual_fn, residual_many, lo, hi, scale, progress)
    wall0 = _time.perf_counter()
    r0 = ev.one(u0)
    initial_cost = float(r0 @ r0)
    if method == "nelder-mead":
        simplex = np.vstack([u0] + [u0 + 0.05 * np.eye(u0.size)[i] * np.where(
            u0[i] + 0.05 > hi[i], -1.0, 1.0) for i in range(u0.size)])
        res = minimize(lambda u: float(np.sum(ev.one(u) ** 2)), u0, method="Nelder-Mead",
                       bounds=list(zip(lo, hi)),
                       options=dict(initial_simplex=simplex, maxfev=max_evaluations,
                                    xatol=1e-4, fatol=1e-12 + 1e-6 * initial_cost))
    elif method == "least-squares":
        # scipy maps its function over the Jacobian's columns with ``workers(fun, points)``;
        # ``fun`` is ``ev.one`` wrapped, so the batch of the same points gives its values
        res = least_squares(ev.one, u0, bounds=(lo, hi), diff_step=1e-3, method="trf",
                            max_nfev=max(1, max_evaluations // (u0.size + 1)),
                            xtol=1e-6, ftol=1e-8,
                            workers=lambda fun, points: ev.several(points))
    else:
        raise UsageError(f"--method: {method!r} is not nelder-mead or least-squares")
    u_best = np.clip(res.x, lo, hi)
    r = ev.one(u_best)
    jac, cov = _gauss_newton(ev, u_best, r, lo, hi)
    return StepResult(name=step, parameters=[s.name for s in specs],
                      initial=np.array([s.initial for s in specs]),
                      identified=u_best * scale, initial_cost=initial_cost,
                      cost=float(r @ r), evaluations=len(ev.history), history=ev.history,
                      wall_time_s=_time.perf_counter() - wall0, message=str(res.message),
                      standard_error=np.sqrt(np.maximum(np.diag(cov), 0.0)) * scale,
                      covariance=cov * np.outer(scale, scale), jacobian=jac / scale,
                      residual=r)


def _gauss_newton(ev: _Evaluations, u, r, lo, hi, step: float = 1e-3):
    """``(J, C)`` at the optimum, in u: the Jacobian ``J`` by one-sided differences of
    ``step`` (away from a bound), its columns evaluated together, and the Gauss-Newton
    covariance ``C = s^2 (J^T J)^-1`` with ``s^2 = r.r / (n - p)`` (the residual variance,
    each channel weighted by its nrmse scale).  ``C`` is NaN when ``J^T J`` is singular (a
    parameter the log does not determine)."""
    steps = np.array([step if u[i] + step <= hi[i] else -step for i in range(u.size)])
    points = [u + np.eye(u.size)[i] * steps[i] for i in range(u.size)]
    cols = [(ri - r) / h for ri, h in zip(ev.several(points), steps)]
    jac = np.stack(cols, axis=1)
    dof = max(r.size - u.size, 1)
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((u.size, u.size), np.nan)
    return jac, cov
