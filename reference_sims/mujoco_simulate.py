"""MuJoCo reference, simulation: the run's private RK4 model copy, the ``mjcb_control``
callback, the recorder and the stepping loop of
:meth:`reference_sims.mujoco_engine.MujocoEngine.simulate`.
"""

from __future__ import annotations

import copy

import numpy as np

from fpem.interfaces import ForceLaw
from fpem.interfaces import Trajectory

from .base import ReferenceError
from .mujoco_model import SIM_GAP_LIMIT, STATE_GAP_TOL, _warnings

__all__: list[str] = []


class _MujocoSimulate:
    """Helpers of :meth:`MujocoEngine.simulate` (a mixin: needs the layout of
    ``_MujocoModel`` and ``_law_inputs`` of the base class)."""

    def _run_data(self, theta0: float, omega0: float, dt: float, timeconst: float | None):
        """A private RK4 copy of the model (with the run's ``solref`` time constant) and its
        data at the consistent state (theta0, omega0)."""
        import mujoco
        m = copy.copy(self.model)                   # own options; the shared model stays as is
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        m.opt.timestep = float(dt)
        if timeconst is not None:
            m.eq_solref[self._eq, 0] = float(timeconst)
        d = mujoco.MjData(m)
        qpos, qvel = self.state(float(theta0), float(omega0))
        d.qpos[:] = qpos[0]
        d.qvel[:] = qvel[0]
        d.time = 0.0
        mujoco.mj_kinematics(m, d)
        gap0 = self._gap(d)
        if gap0 > STATE_GAP_TOL * self._length_scale:
            raise ReferenceError(f"initial state not closed: loop gap {gap0:.3e} m")
        return m, d

    def _control_callback(self, law: ForceLaw, address, errors: list, chain: dict):
        """``mjcb_control`` for the run's data at ``address``; other data go to the callback
        in ``chain["previous"]``.  An exception is kept in ``errors``, never raised through C."""
        cq, cd = self._crank_qpos, self._crank_dof
        act_tau, act_f = self._act_tau, self._act_f

        def control(model, data):
            if data._address != address:
                previous = chain["previous"]
                if previous is not None:
                    previous(model, data)
                return
            if errors:
                data.ctrl[:] = 0.0
                return
            try:
                t, th, om = float(data.time), float(data.qpos[cq]), float(data.qvel[cd])
                tau, forces = self._law_inputs(law, t, th, om)
                data.ctrl[act_tau] = tau
                data.ctrl[act_f] = forces
            except BaseException as err:   # never let an exception cross MuJoCo's C stack
                errors.append(err)
                data.ctrl[:] = 0.0
        return control

    def _recorder(self, m, d, dt: float, n_rec: int):
        """``record(i, step)`` writing row ``i`` of the recorded arrays, and those arrays."""
        import mujoco
        rows = {k: np.empty(n_rec) for k in ("time", "theta", "omega", "gap", "energy")}
        time_, theta, omega, gap, energy = (rows[k] for k in
                                            ("time", "theta", "omega", "gap", "energy"))
        cq, cd = self._crank_qpos, self._crank_dof
        limit = SIM_GAP_LIMIT * self._length_scale

        def record(i, step):
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_energyPos(m, d)          # the weights' potential (0 without gravity)
            mujoco.mj_energyVel(m, d)
            time_[i] = step * dt                # d.time accumulates rounding; same to ~1e-16 s
            theta[i] = d.qpos[cq]
            omega[i] = d.qvel[cd]
            gap[i] = self._gap(d)
            energy[i] = d.energy[0] + d.energy[1]
            if gap[i] > limit:
                raise ReferenceError(f"{self.name}: loop gap {gap[i]:.3e} m at "
                                     f"t={step * dt:.6g} s exceeds {limit:.3e} m: diverged")
        return record, rows

    def _trajectory(self, rows: dict, n: int, m, dt: float, n_steps: int, record_every: int,
                    wall: float) -> Trajectory:
        """The first ``n`` recorded rows as a :class:`Trajectory` with the run's settings."""
        sl = slice(0, n)
        gap = rows["gap"]
        return Trajectory(
            time=rows["time"][sl].copy(), theta=rows["theta"][sl].copy(),
            omega=rows["omega"][sl].copy(), loop_gap=gap[sl].copy(),
            energy=rows["energy"][sl].copy(),
            info={
                "reference": self.name, "model": self.model_source.label,
                "integrator": "RK4 (mj_step)", "dt": float(dt), "steps": n_steps,
                "record_every": record_every,
                "inputs": "mjcb_control at every RK stage",
                "dynamics": "MuJoCo soft equality constraints (both paths)",
                "eq_solref": m.eq_solref[self._eq].copy().tolist(),
                "constraint_timeconst_s": max(float(m.eq_solref[self._eq[0], 0]), 2 * dt),
                "eq_solimp": self.model.eq_solimp[self._eq].copy().tolist(),
                "solver": int(m.opt.solver), "iterations": int(m.opt.iterations),
                "tolerance": float(m.opt.tolerance),
                "max_loop_gap_m": float(gap[sl].max()),
                "wall_time_s": wall, "wall_time_per_step_s": wall / n_steps,
            },
        )


def _run_steps(m, d, n_steps: int, record_every: int, dt: float, errors: list, messages,
               record, cq: int, cd: int, batched: bool = False) -> int:
    """``n_steps`` RK4 steps with the checks after each; returns the number of rows recorded.

    ``batched``: no control callback (constant ``ctrl``), so the steps up to the next record
    are one ``mj_step(m, d, nstep)`` call and the checks run after it (a warning or a
    non-finite state within the batch is still seen: MuJoCo keeps its warning counts, and
    a non-finite state stays non-finite).
    """
    import mujoco
    warning_numbers = d.warning.number          # a view into the MjData
    record(0, 0)
    i = 1
    step = 0
    while step < n_steps:
        todo = min(record_every - step % record_every, n_steps - step) if batched else 1
        mujoco.mj_step(m, d, todo)
        step += todo
        if errors:
            err = errors[0]
            if isinstance(err, (ReferenceError, KeyboardInterrupt, SystemExit)):
                raise err
            raise ReferenceError(f"force law failed at step {step}: {err!r}") from err
        if warning_numbers.any():
            text = _warnings(d, messages)
            messages.clear()
            raise ReferenceError(f"MuJoCo warnings at step {step} "
                                 f"(t={step * dt:.6g} s): " + text)
        if not (np.isfinite(d.qpos[cq]) and np.isfinite(d.qvel[cd])):
            raise ReferenceError(f"non-finite state at step {step}")
        if step % record_every == 0 or step == n_steps:
            record(i, step)
            i += 1
    return i
