"""One run of the whole-engine integrator (:func:`fpem.engine.march.integrator.simulate_engine`):
its settings, its forcing, the compiled kernels' data, the numpy sweeps of a segment and
the nodes recorded so far (:class:`Run`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fpem.engine.air import airpath
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, ThrottleProfile
from fpem.engine.march import mean_step, segment_sweep
from fpem.engine.march.crank_grid import CrankGrid, cumint, integrating_factor, linear_solve
from fpem.engine.march.kernels.kink_kernel import throttle_kinks
from fpem.engine.params import EngineParams

if TYPE_CHECKING:                  # (annotations only: the integrator builds the forcing)
    from fpem.engine.march.cycle_forcing import GasForcing
    from fpem.engine.march.mean_forcing import MeanForcing

__all__ = ["Run"]

#: segment rows kept on a grid (:meth:`Run.rows`)
_ROWS_KEPT = 32


class Run:
    """One run of the integrator: its settings, forcing, and the nodes recorded so far."""

    #: relative step of ``P_man`` for the slope of the manifold equation
    rel_step = 1e-6
    #: the sweeps' relative change below which the slope of the manifold equation is taken
    #: once more (:meth:`converge`)
    slope_renewal = 1e-3
    #: the compiled sweeps' per-run data (:mod:`fpem.engine.march.segment_sweep`), or None: the
    #: numpy sweeps of :meth:`converge`
    compiled = None
    #: the step-by-step march (:mod:`fpem.engine.march.kernels.step_kernel`) instead of the sweeps
    step = False
    #: the step march's throttle breakpoints still in the rule's stencil (carried across
    #: segments, :func:`fpem.engine.march.kernels.step_kernel.march`)
    step_kinks = None

    def __init__(self, params: EngineParams, inputs: EngineInputs, grid: CrankGrid,
                 forcing: GasForcing | MeanForcing, t_end: float, rtol: float, max_sweeps: int,
                 min_speed: float):
        self.params, self.inputs, self.grid, self.forcing = params, inputs, grid, forcing
        self.t_end, self.rtol, self.max_sweeps, self.min_speed = t_end, rtol, max_sweeps, min_speed
        self.mvem = params.realization == "mvem"
        self.rec = {k: [] for k in ("t", "idx", "p", "w", "m", "tau", "pres", "fired", "mao",
                                    "mfo", "ti", "tp")}
        self.segment_steps: list[int] = []      # the steps of each segment marched
        # a throttle profile's breakpoints for the quadrature's correction there (numpy
        # sweeps; the compiled ones take them from their SweepData)
        self.kinks = None
        if isinstance(inputs.throttle, ThrottleProfile):
            self.kinks = (np.asarray(inputs.throttle.times, float),
                          np.asarray(inputs.throttle.angles_deg, float)) \
                + segment_sweep.positioner_table(params) \
                + (segment_sweep.air_scalars(params, self.rel_step, self.slope_renewal),)
        self._all_fired = {}        # nodes -> all-True (nodes, N) pattern

    def rows(self, i0: int, nodes: int):
        """Grid rows ``j`` of the nodes ``i0 ..`` of a segment, ``J`` there and the energy
        at ``min_speed``, read-only: kept on the grid per first row, length, ``min_speed``
        and ``J`` (the MVEM's is its mean), so segments of whole cycles share them, and so
        do the runs on the grid (each run built them anew: 50 us a segment)."""
        store = self.grid.__dict__.setdefault("_rows", {})
        key = (i0 % self.grid.n, nodes, self.min_speed, self.mvem)
        out = store.get(key)
        if out is None:
            j = (i0 + np.arange(nodes)) % self.grid.n
            inertia = self.inertia(j)
            out = (j, inertia, 0.5 * inertia * self.min_speed ** 2)
            for v in out:
                v.flags.writeable = False
            if len(store) >= _ROWS_KEPT:
                del store[next(iter(store))]            # the oldest
            store[key] = out
        return out

    def inertia(self, jj: np.ndarray) -> np.ndarray:
        """``J`` at the grid nodes ``jj`` of one cycle (the MVEM: ``J_mean``), kg m^2."""
        if self.mvem:
            return np.full(jj.size, self.params.mean_inertia)
        return self.grid.inertia[jj]

    def first_guess(self, theta, inertia, start, prev, prev_prev):
        """Initial ``(t, P_man, E)`` on a segment: the increments of the previous segment
        ``prev = (t, P_man, E)`` (with those of the one before, ``prev_prev``, extrapolated
        linearly), else constant speed; ``start = (t0, p0, e0)``."""
        t0, p0, e0 = start
        if self.compiled is not None:
            return segment_sweep.first_guess(theta, inertia, start, prev, prev_prev)
        if prev is None:
            w_g = np.sqrt(2.0 * e0 / inertia)
            y_t = t0 + (theta - theta[0]) / w_g
            y_p = np.full(theta.size, p0)
            y_e = np.full(theta.size, e0) * inertia / inertia[0]
        elif prev_prev is None:
            y_t = t0 + (prev[0] - prev[0][0])
            y_p = p0 + (prev[1] - prev[1][0])
            y_e = e0 + (prev[2] - prev[2][0])
        else:
            # the increments of the last two segments, extrapolated linearly
            y_t = t0 + 2.0 * (prev[0] - prev[0][0]) - (prev_prev[0] - prev_prev[0][0])
            y_p = p0 + 2.0 * (prev[1] - prev[1][0]) - (prev_prev[1] - prev_prev[1][0])
            y_e = e0 + 2.0 * (prev[2] - prev[2][0]) - (prev_prev[2] - prev_prev[2][0])
        if np.any(y_e <= 0) or np.any(y_p <= 0):
            y_e = np.full(theta.size, e0)
            y_p = np.full(theta.size, p0)
        return y_t, y_p, y_e

    def solve(self, seg: dict, theta, inertia, start, guess):
        """:meth:`converge`, compiled when the run allows
        (:mod:`fpem.engine.march.segment_sweep`)."""
        if self.compiled is not None:
            return segment_sweep.converge(self, self.compiled, seg, theta, inertia, start,
                                          guess)
        return self.converge(seg, theta, inertia, start, guess)

    def converge(self, seg: dict, theta, inertia, start, guess):
        """Fixed-point sweeps on one segment from ``guess = (t, P_man, E)``.

        Returns ``(t, P_man, E, omega, tau, sweeps)`` at the nodes, ``tau`` the crank-side
        torque of the last sweep.  Raises EngineStallError, or RuntimeError when the sweeps
        do not converge.
        """
        params, inputs, h = self.params, self.inputs, self.grid.h
        t0, p0, e0 = start
        y_t, y_p, y_e = guess
        e_min = seg["e_min"]                   # rows(): 0.5 J min_speed^2 at the nodes
        err = math.inf
        renewed = False                        # the slope taken anew near the fixed point
        for sweep in range(self.max_sweeps):
            w = np.sqrt(2.0 * y_e / inertia)
            thr = inputs.throttle_deg(y_t)
            r0 = airpath.manifold_pressure_rate(thr, y_p, w, params.intake, params.displacement)
            inv_w = 1.0 / w
            if sweep < 2 or (not renewed and err < self.slope_renewal):
                # slope of the manifold equation in P_man and its integrating factor
                # (quasi-Newton: kept from sweep 1, and taken once more when the sweeps
                # come within slope_renewal of the fixed point).  The exact solution does
                # not depend on the slope, the discrete one does through the quadrature's
                # error of phi and of (a - b P) / phi, fourth order only for a smooth b.
                # Sweep 1's slope is not smooth where that sweep's pressure overshot the
                # ambient one (the throttle flow's slope is singular there: -13 next to
                # -0.1 per rad on a tip-in); kept to the end it left a glitch of 2.3 kPa
                # at 2 deg in the converged pressure, first order in the step (issue 23).
                # Taken once near the fixed point, not at every sweep: at the nodes past
                # t_end, whose energy is held at min_speed, a slope renewed at each sweep
                # keeps the sweeps from converging.
                renewed = sweep >= 2
                dpp = self.rel_step * y_p
                r1 = airpath.manifold_pressure_rate(thr, y_p + dpp, w, params.intake,
                                                    params.displacement)
                b = (r1 - r0) / dpp * inv_w
                phi = integrating_factor(b, h)
            # linear_solve(r0 / w - b P, phi, p0, h), corrected at a throttle profile's
            # breakpoints (fpem.engine.march.kernels.kink_kernel: its Python original here)
            cum = cumint((r0 * inv_w - b * y_p) / phi, h)
            if self.kinks is not None:
                throttle_kinks.py_func(y_t, y_p, w, phi, h, *self.kinks, cum)
            p_new = phi * (p0 + cum)
            if not np.all(p_new > 0.0):
                k = int(np.argmin(p_new > 0.0))
                raise segment_sweep.manifold_pressure_error(float(p_new[k]), k, y_t, theta, t0)
            tau = params.crank_side_torque(inputs, y_t, w)
            gas = self.forcing.gas_term(seg, p_new, w, y_t)
            e_new = e0 + cumint(gas + tau, h)
            low = e_new <= e_min
            if np.any(low):
                k = int(np.argmax(low))
                if y_t[k] <= self.t_end:
                    raise EngineStallError(f"the engine stalled: speed below {self.min_speed} "
                                           f"rad/s at t = {y_t[k]:.4f} s, theta = "
                                           f"{theta[k]:.2f} rad", time=float(y_t[k]),
                                           min_speed=self.min_speed)
                e_new = np.maximum(e_new, e_min)       # past t_end: discarded below
            w_new = np.sqrt(2.0 * e_new / inertia)
            t_new = t0 + cumint(1.0 / w_new, h)
            err = max(float(np.max(np.abs(w_new - w) / w_new)),
                      float(np.max(np.abs(p_new - y_p) / p_new)),
                      float(np.max(np.abs(t_new - y_t))) / max(t_new[-1] - t0, 1e-300))
            y_t, y_p, y_e = t_new, p_new, e_new
            if err < self.rtol:
                return y_t, y_p, y_e, w_new, tau, sweep + 1
        raise RuntimeError(f"segment at t = {t0:.4f} s did not converge in {self.max_sweeps} "
                           f"sweeps (last relative change {err:.2e}); try a smaller "
                           "segment_deg")

    def fuel_film(self, y_p, w, m0, inject=None):
        """Fuel film on the converged states (linear in ``m_ff``, solved exactly; it does not
        feed back: :mod:`fpem.engine.params`): ``(m_ff, m_ao, m_fo)`` at the nodes.
        ``inject``: the nodes where the injector is on (None: all; the overrun fuel
        cut-off turns it off, :mod:`fpem.engine.air.fuel_cutoff`)."""
        params, h = self.params, self.grid.h
        if self.compiled is not None:
            data = self.compiled.sweep if isinstance(self.compiled, mean_step.MeanData) \
                else self.compiled
            return segment_sweep.fuel_film(data, y_p, w, m0, h, inject)
        m_ao = airpath.port_mass_flow(y_p, w, params.intake, params.displacement)
        m_fi = airpath.injected_fuel_for_air(m_ao, params.fuel)
        if inject is not None:
            m_fi = np.where(inject, m_fi, 0.0)
        dm0 = airpath.fuel_film_rate(0.0, m_fi, params.fuel)
        dm1 = airpath.fuel_film_rate(1.0, m_fi, params.fuel)
        inv_w = 1.0 / w
        y_m = linear_solve(dm0 * inv_w, integrating_factor((dm1 - dm0) * inv_w, h), m0, h)
        m_fo = airpath.fuel_into_cylinders(y_m, m_fi, params.fuel)
        return y_m, m_ao, m_fo

    def record(self, seg: dict, idx, keep: slice, y_t, y_p, w, y_m, tau, m_ao, m_fo) -> None:
        """Keep the nodes ``keep`` of a converged segment."""
        rec, params = self.rec, self.params
        rec["t"].append(y_t[keep]); rec["idx"].append(idx[keep]); rec["p"].append(y_p[keep])
        rec["w"].append(w[keep]); rec["m"].append(y_m[keep]); rec["tau"].append(tau[keep])
        rec["mao"].append(m_ao[keep]); rec["mfo"].append(m_fo[keep])
        fired = seg["fired"]
        if fired is None:
            fired = self._all_fired.get(idx.size)
            if fired is None:
                fired = self._all_fired[idx.size] = np.ones(
                    (idx.size, params.engine.n_cylinders), bool)
        if seg.get("cutn") is not None:
            fired = fired & ~seg["cutn"]          # cycles the overrun fuel cut-off left unfuelled
        rec["fired"].append(fired[keep])
        if params.realization == "b":
            pres = segment_sweep.pressures(self.forcing, seg, y_p) if seg.get("compiled") \
                else self.forcing.pressures(seg, y_p)
            rec["pres"].append(pres[keep])
        else:
            ti, tp = params.indicated_torques(self.inputs, y_p, fired, w, y_t)
            rec["ti"].append(ti[keep]); rec["tp"].append(tp[keep])
