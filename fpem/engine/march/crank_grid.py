"""The fixed crank-angle grid of a run and the fourth-order quadrature on it, shared by the
engine integrator (:mod:`fpem.engine.march.integrator`) and the force-law simulation
(:mod:`fpem.engine.march.pressure_law`).
"""

from __future__ import annotations

import math

import numpy as np

from fpem.definition import Engine
from fpem.mechanism import tables
from fpem.mechanism.closed_form import control_affine, kinematics
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["CrankGrid", "MIN_STEP_DEG", "grid_steps", "segment_steps", "cumint",
           "integrating_factor", "linear_solve"]


class CrankGrid:
    """The fixed crank-angle grid of a run and the per-node tables on one cycle of it."""

    def __init__(self, engine: Engine, theta0: float, step_deg: float):
        n = grid_steps(step_deg)
        self.n = n
        self.h = FOUR_PI / n
        self.theta0 = float(theta0)
        theta = self.theta0 + self.h * np.arange(n)
        ca = control_affine(engine, theta, 0.0)
        self.inertia = 1.0 / ca.g_tau                     # J, (n,)
        # s'_b = ds_b/dtheta, (n, N): the piston velocity at omega = 1 (kinematics alone, so
        # the same bits for every mass and inertia; it is -g_b / g_tau of the control-affine
        # form to rounding, tests/engine/march/test_crank_grid.py); kept per mechanism and
        # grid, so a variant of masses or inertias takes it from the last such engine
        self.ratio = _piston_ratio(engine, theta, self.theta0, n)
        self.theta_cycle = theta
        # [world] gravity: the weights' generalized force on theta (f J at omega = 0), a
        # term of dE/dtheta at every node; None without gravity (the thesis's model)
        self.gravity_torque = ca.f * self.inertia if engine.has_gravity else None

    def theta(self, idx):
        return self.theta0 + self.h * idx


#: :func:`_piston_ratio`'s arrays by mechanism (``tables.mechanism_key``), start and steps
_RATIOS: dict = {}
_RATIOS_MAX = 32


def _piston_ratio(engine: Engine, theta, theta0: float, n: int) -> np.ndarray:
    """``kinematics(engine, theta, 1.0).piston_velocity`` on the grid's cycle, computed once
    per mechanism, start angle and steps (every grid of them shares it: nothing writes into
    a grid's tables)."""
    key = (tables.mechanism_key(engine), theta0, n, tables.compiled_enabled())
    ratio = _RATIOS.get(key)
    if ratio is None:
        ratio = kinematics(engine, theta, 1.0).piston_velocity
        if len(_RATIOS) >= _RATIOS_MAX:
            del _RATIOS[next(iter(_RATIOS))]        # the oldest
        _RATIOS[key] = ratio
    return ratio


#: the finest grid a run takes, deg CA (0.01 deg: 72 000 nodes a cycle)
MIN_STEP_DEG = 0.01


def grid_steps(step_deg: float) -> int:
    """Nodes of one cycle (720 deg) of the grid ``step_deg``; ValueError naming
    ``step_deg`` unless it is a number from :data:`MIN_STEP_DEG` to 90 that divides 720."""
    if isinstance(step_deg, (bool, np.bool_)) or not isinstance(step_deg, (int, float,
                                                                          np.number)):
        raise ValueError(f"step_deg: a number of degrees that divides 720, got "
                         f"{step_deg!r}")
    step = float(step_deg)
    if not (math.isfinite(step) and MIN_STEP_DEG <= step <= 90.0):
        raise ValueError(f"step_deg: {step_deg!r} must divide 720 deg into at least 8 steps, "
                         f"and be at least {MIN_STEP_DEG:g} deg (the default is 2)")
    n = int(round(720.0 / step))
    if abs(n * step - 720.0) > 1e-9:
        raise ValueError(f"step_deg: {step_deg} must divide 720 deg into at least 8 steps "
                         f"(for instance 0.5, 1, 2, 3, 4 or 6)")
    return n


def segment_steps(segment_deg: float, step_deg: float) -> int:
    """Grid steps of one iteration segment; ValueError unless a multiple (>= 4) of the step."""
    grid_steps(step_deg)
    n = int(round(segment_deg / step_deg))
    if n < 4 or abs(n * step_deg - segment_deg) > 1e-9:
        raise ValueError(f"segment_deg: {segment_deg} must be a multiple (>= 4) of step_deg")
    return n


def cumint(f: np.ndarray, h: float) -> np.ndarray:
    """Fourth-order cumulative integral of nodal values on a uniform grid (last axis).

    Interval ``[x_k, x_k+1]``: ``h/24 (-f_k-1 + 13 f_k + 13 f_k+1 - f_k+2)``; the first and
    last intervals use the one-sided cubic rules ``h/24 (9, 19, -5, 1)``.  Needs >= 4 nodes.
    Returns the integral from the first node, same shape as ``f``.
    """
    if tables.compiled_enabled() and f.shape[-1] >= 4:
        # the same rule in the same order of operations, compiled (the same numbers)
        rows = np.ascontiguousarray(np.asarray(f, dtype=float).reshape(-1, f.shape[-1]))
        out = np.empty(rows.shape)
        tables.kernels().cumint_rows(rows, float(h), out)
        return out.reshape(f.shape)
    m = f.shape[-1] - 1
    inc = np.empty(f.shape[:-1] + (m + 1,))
    inc[..., 0] = 0.0
    inc[..., 2:m] = 13.0 * (f[..., 1:-2] + f[..., 2:-1]) - (f[..., :-3] + f[..., 3:])
    inc[..., 1] = 9.0 * f[..., 0] + 19.0 * f[..., 1] - 5.0 * f[..., 2] + f[..., 3]
    inc[..., m] = f[..., -4] - 5.0 * f[..., -3] + 19.0 * f[..., -2] + 9.0 * f[..., -1]
    out = np.cumsum(inc, axis=-1)
    out *= h / 24.0
    return out


def integrating_factor(b: np.ndarray, h: float) -> np.ndarray:
    """``exp(int b)`` from the first node, for :func:`linear_solve`."""
    return np.exp(cumint(b, h))


def linear_solve(a: np.ndarray, phi: np.ndarray, y0: float, h: float) -> np.ndarray:
    """Solution on the grid of ``dy/dx = a(x) + b(x) y``, ``y(x_0) = y0``, given the
    integrating factor ``phi = exp(int b)`` (:func:`integrating_factor`)."""
    return phi * (y0 + cumint(a / phi, h))
