"""Pinocchio reference, simulation: the Baumgarte correction, the right-hand side, the
recorder and the RK4 loop of :meth:`reference_sims.pinocchio_engine.PinocchioEngine.simulate`.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from fpem.interfaces import ForceLaw, is_state_independent
from fpem.interfaces import Trajectory

from .base import ReferenceError
from .pinocchio_model import BAUMGARTE_KD, BAUMGARTE_KP, SIMULATION_GAP_TOLERANCE

__all__: list[str] = []


class _PinocchioSimulate:
    """Helpers of :meth:`PinocchioEngine.simulate` (a mixin: needs the model, joints and
    frames of ``_PinocchioModel`` and ``_forward``)."""

    @contextmanager
    def _baumgarte(self):
        """The light Baumgarte correction of a simulation on every loop, restored afterwards."""
        pin = self._pin
        saved = [pin.BaumgarteCorrectorParameters(cm.m_baumgarte_parameters.Kp,
                                                  cm.m_baumgarte_parameters.Kd)
                 for cm in self.constraint_models]
        gains = pin.BaumgarteCorrectorParameters(BAUMGARTE_KP, BAUMGARTE_KD)
        for cm in self.constraint_models:
            cm.setBaumgarteCorrectorParameters(gains)
        try:
            yield
        finally:
            for cm, params in zip(self.constraint_models, saved):
                cm.setBaumgarteCorrectorParameters(params)

    def _rhs(self, law: ForceLaw):
        """``rhs(t, q, v, theta)``: the tree's acceleration under the force law's inputs."""
        nv = self.model.nv
        ic = self._crank.idx_v
        i_crank, i_pistons = self._v_index[0], self._v_index[1:]

        def inputs(t, theta, omega):
            torque, forces = self._law_inputs(law, t, theta, omega)
            tau = np.zeros(nv)
            tau[i_crank] = torque
            tau[i_pistons] = -forces
            return tau

        if is_state_independent(law):      # the same inputs at every stage: build them once
            fixed = inputs(0.0, 0.0, 0.0)

            def rhs(t, qq, vv, theta):
                return self._forward(qq, vv, fixed)
            return rhs

        def rhs(t, qq, vv, theta):
            return self._forward(qq, vv, inputs(t, theta, vv[ic]))
        return rhs

    def _recorder(self, n_rec: int):
        """``record(slot, t, theta, q, v)`` writing one row of the recorded arrays, and those."""
        pin, model = self._pin, self.model
        ic = self._crank.idx_v
        rows = {k: np.empty(n_rec) for k in ("time", "theta", "omega", "gap", "energy")}
        rec_t, rec_th, rec_om, rec_gap, rec_e = (rows[k] for k in
                                                 ("time", "theta", "omega", "gap", "energy"))

        def record(slot, t, theta, qq, vv):
            gap, _ = self.loop_gaps(qq)
            rec_t[slot] = t
            rec_th[slot] = theta
            rec_om[slot] = vv[ic]
            rec_gap[slot] = gap.max()
            rec_e[slot] = pin.computeKineticEnergy(model, self._rnea_data, qq, vv) \
                + pin.computePotentialEnergy(model, self._rnea_data, qq)   # the weights' (model.gravity)
            if not gap.max() <= SIMULATION_GAP_TOLERANCE:
                raise ReferenceError(f"{self.name}: loop gap {gap.max():.3e} m at t = {t} s "
                                     f"exceeds {SIMULATION_GAP_TOLERANCE} m")
        return record, rows

    def _rk4_steps(self, rhs, record, q, v, theta: float, n_steps: int, dt: float,
                   record_every: int) -> tuple[int, float]:
        """Classical RK4 on (q, v) with ``pin.integrate``; returns the rows recorded and the
        largest loop gap Pinocchio solved for at the recorded states."""
        model = self.model
        ic = self._crank.idx_v
        worst_gap = 0.0
        record(0, 0.0, theta, q, v)
        slot = 1
        integ = self._pin.integrate
        h = dt / 2
        for step in range(n_steps):
            t = step * dt
            a1 = rhs(t, q, v, theta)
            if step % record_every == 0:
                # loop gap of the current (recorded) state as Pinocchio solved it; reading
                # it back costs about one constraint solve, so only at the recorded states
                # (record() checks them by forward kinematics too)
                gap = self._solved_residual()[0]
                if not gap <= SIMULATION_GAP_TOLERANCE:
                    raise ReferenceError(f"{self.name}: loop gap {gap:.3e} m at t = {t} s "
                                         f"exceeds {SIMULATION_GAP_TOLERANCE} m")
                worst_gap = max(worst_gap, gap)
            v2 = v + h * a1
            a2 = rhs(t + h, integ(model, q, h * v), v2, theta + h * v[ic])
            v3 = v + h * a2
            a3 = rhs(t + h, integ(model, q, h * v2), v3, theta + h * v2[ic])
            v4 = v + dt * a3
            a4 = rhs(t + dt, integ(model, q, dt * v3), v4, theta + dt * v3[ic])
            dq = (dt / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
            q = np.array(integ(model, q, dq))
            v = v + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            theta += dq[ic]
            if not math.isfinite(sum(q.tolist()) + sum(v.tolist())):
                raise ReferenceError(f"{self.name}: NaN in the state at t = {t + dt} s")
            if (step + 1) % record_every == 0 or step + 1 == n_steps:
                record(slot, (step + 1) * dt, theta, q, v)
                slot += 1
        return slot, worst_gap

    def _trajectory(self, rows: dict, slot: int, worst_gap: float, n_steps: int, dt: float,
                    record_every: int, wall: float) -> Trajectory:
        """The first ``slot`` recorded rows as a :class:`Trajectory` with the run's settings."""
        rec_gap = rows["gap"]
        return Trajectory(
            time=rows["time"][:slot], theta=rows["theta"][:slot], omega=rows["omega"][:slot],
            loop_gap=rec_gap[:slot], energy=rows["energy"][:slot],
            info={"reference": self.name, "model": self.model_source.label,
                  "integrator": "RK4 on (q, v) with pin.integrate", "dt": dt,
                  "steps": n_steps, "record_every": record_every,
                  "proximal_settings": dict(zip(
                      ("absolute_accuracy", "relative_accuracy", "mu", "max_iter"),
                      self.proximal)),
                  "baumgarte": {"Kp": BAUMGARTE_KP, "Kd": BAUMGARTE_KD},
                  "inputs": "force law at every RK stage",
                  "max_loop_gap": float(max(rec_gap[:slot].max(), worst_gap)),
                  "wall_time_s": wall, "wall_time_per_step_s": wall / max(n_steps, 1)},
        )
