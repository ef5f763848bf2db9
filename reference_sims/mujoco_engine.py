"""MuJoCo reference: the generated MJCF of an engine, driven by MuJoCo's own dynamics.

Two paths, both built from the same model file (docs/models.md):

``path="soft"`` (name ``"mujoco-soft"``)
    MuJoCo as it is: ``mj_forward`` with the inputs in ``ctrl``; the crank acceleration is
    ``qacc`` of the ``crank`` joint and the loop forces are the equality rows of
    ``efc_force``.  MuJoCo's constraints are soft, so this path carries MuJoCo's floor
    (0.95e-4 to 1.4e-4 of max|theta''| on the shipped engines at the stiffest legitimate
    ``solimp``; ``fpem validate`` measures it per engine against the exact path).
``path="exact"`` (name ``"mujoco-exact"``)
    The hard-constraint KKT system assembled from MuJoCo's own terms of the same file:
    ``mj_fullM`` (mass matrix), ``qfrc_bias`` (Coriolis/centrifugal), ``qfrc_actuator`` and
    ``qfrc_passive`` (inputs through the file's actuators), ``mj_jac`` of the two sites of
    each ``connect`` and ``mj_jacDot`` for the ``J' v`` term::

        [ M  -J^T ] [qacc  ]   [qfrc_actuator + qfrc_passive - qfrc_bias]
        [ J   0   ] [lambda] = [-J' v                                   ]

    with ``J = J(site1) - J(site2)`` (world x and y rows; the z rows of a planar engine are
    identically zero and are checked to be).  ``lambda`` is the force on site 1's body (the
    rod), the same sign as MuJoCo's ``efc_force``.  This checks the model file itself
    (masses, inertias, geometry, actuator gears) independently of constraint softness.

Reactions (both paths), with MuJoCo's accelerations ``a = J(p) qacc + J'(p) v`` at body
centres of mass ``p``:

- piston pin (force of rod on piston) = minus the loop force on the rod, turned into the
  cylinder frame;
- crank pin (force of crank on rod) from Newton on the rod:
  ``m_rod a_rod - (force of piston on rod)``;
- side thrust (wall on piston, cylinder y) from Newton on the piston:
  ``m_piston a_piston,y - (piston pin)_y`` (the gas force acts along the axis);
- rod tension (the thesis's "translational tension", eq. 3.27) ``m_rod |a_rod|``;
- main bearing (bearings on the crank, world x, y) from Newton on the crankshaft:
  ``m_crank a_crank + sum_i (crank pin force)_i``;
- rod axial force (tension > 0): the loop force on the rod along the rod, from the rod
  joint's anchor (crank pin, ``xanchor``) to the small-end site, as MuJoCo places them.

:meth:`MujocoEngine.simulate` always integrates MuJoCo's own (soft) dynamics with
``mj_step`` and RK4, for either path; the force law is evaluated at every RK stage through
``mujoco.set_mjcb_control``.

Process-global state: ``mjcb_control`` is global to the process.  :meth:`simulate`
installs its callback only for the duration of the run, restores the previous one in a
``finally`` clause, and hands every call that is not for its own ``MjData`` on to the
previous callback, so nested runs and other MuJoCo models keep working.  Runs in several
threads at once are serialised by a module lock.

Layout: :mod:`reference_sims.mujoco_model` (loading checks, joint mapping, consistent states,
the checked ``mj_forward``), :mod:`reference_sims.mujoco_exact` (the KKT solve, loop forces
and reactions at one state) and :mod:`reference_sims.mujoco_simulate` (the RK4 run, its
control callback and recorder); :class:`MujocoEngine` combines them.
"""

from __future__ import annotations

import time as _time
from typing import Any

import numpy as np

from fpem.definition import Engine
from fpem.interfaces import ForceLaw, is_state_independent
from fpem.interfaces import Trajectory

from .base import ReferenceEngine, ReferenceError, ReferenceReactions, model_source
from .mujoco_exact import _MujocoExact
from .mujoco_model import SIM_GAP_LIMIT, STATE_GAP_TOL, STATE_VELOCITY_TOL, _LOCK, \
    _captured_warnings, _MujocoModel
from .mujoco_simulate import _MujocoSimulate, _run_steps

__all__ = ["MujocoEngine", "STATE_GAP_TOL", "STATE_VELOCITY_TOL", "SIM_GAP_LIMIT"]


class MujocoEngine(_MujocoModel, _MujocoExact, _MujocoSimulate, ReferenceEngine):
    """An engine as a MuJoCo model built from its generated MJCF (docs/models.md).

    Parameters
    ----------
    engine : Engine
        The engine definition; used only to name the file and to build consistent states
        (the q mapping of docs/models.md), never for the dynamics.
    path : {"soft", "exact"}
        ``"soft"``: MuJoCo's own constrained dynamics (``qacc``, ``efc_force``);
        ``"exact"``: the hard-constraint KKT system from MuJoCo's terms (module docstring).
    model_path : str or Path, optional
        An MJCF file to use instead of the model generated in memory from ``engine``; its
        masses, centres of mass and inertias must be the definition's
        (:func:`reference_sims.base.check_model_inertias`).  The file's equality settings
        (``solref``, ``solimp``) are kept as written.

    Attributes
    ----------
    name : str
        ``"mujoco-soft"`` or ``"mujoco-exact"``.
    path : str
    model_path : Path or None
        The file given, or None for a model generated in memory.
    model_source : reference_sims.base.ModelSource
        Where the model came from (``label`` names it in messages and reports).
    model : mujoco.MjModel
        As loaded; :meth:`simulate` integrates a copy with its own ``timestep``.
    data : mujoco.MjData
        Scratch data of the pointwise methods (overwritten by every call).

    Raises
    ------
    ReferenceError
        When the file is missing, fails to load, or lacks a body, joint, site, equality or
        actuator of the contract, or its ``q = 0`` pose is not the closed mechanism.
    ValueError
        For an unknown ``path``.
    """

    def __init__(self, engine: Engine, path: str = "soft", model_path=None):
        super().__init__(engine)
        import mujoco
        if path not in ("soft", "exact"):
            raise ValueError(f"path must be 'soft' or 'exact', got {path!r}")
        self.path = path
        self.name = f"mujoco-{path}"
        src = model_source(engine, "mjcf", model_path, self.name)
        self.model_source = src
        self.model_path = src.path
        try:
            self.model = mujoco.MjModel.from_xml_path(str(src.path)) if src.path is not None \
                else mujoco.MjModel.from_xml_string(src.text)
        except Exception as err:   # mujoco raises ValueError with the parser's message
            raise ReferenceError(f"{src.label}: MuJoCo cannot load it: {err}") from err
        self.data = mujoco.MjData(self.model)
        self._aux = mujoco.MjData(self.model)      # for loop_gaps, leaves self.data alone
        self._index()
        if src.path is not None:
            self._check_inertias()
        self._check_assembled_pose()

    def _states(self, theta, omega, crank_torque, piston_forces):
        """Checked, flattened inputs (:meth:`ReferenceEngine._inputs`) and their joint states."""
        shape, th, om, tq, fo = self._inputs(theta, omega, crank_torque, piston_forces)
        qpos, qvel = self.state(th, om)
        return shape, qpos, qvel, tq, fo

    # ------------------------------------------------------------------ public API

    def crank_acceleration(self, theta, omega, crank_torque, piston_forces) -> np.ndarray:
        """Crank acceleration at consistent states built from (theta, omega), rad/s^2.

        Parameters
        ----------
        theta, omega : array_like, shape (...)
            Crank angle, rad; crank speed, rad/s.
        crank_torque : array_like, shape (...)
            Torque on the crank, N m (> 0 accelerates it).
        piston_forces : array_like, shape (..., n_cylinders)
            Force on each piston, N (> 0 toward the crank).

        Returns
        -------
        ndarray, shape (...)
            ``qacc`` of the ``crank`` joint (soft path) or of the hard KKT solution (exact
            path).

        Raises
        ------
        ReferenceError
            Non-finite input or output, a MuJoCo warning, a state whose loop gap exceeds
            :data:`STATE_GAP_TOL` times the crank radius, or whose loop ends move apart
            faster than :data:`STATE_VELOCITY_TOL` (the velocity constraint ``J qvel = 0``).
        """
        shape, qpos, qvel, tau, forces = self._states(theta, omega, crank_torque, piston_forces)
        out = np.empty(len(tau))
        with _captured_warnings() as messages:
            for k in range(len(tau)):
                d = self._forward(qpos[k], qvel[k], tau[k], forces[k], messages)
                if self.path == "soft":
                    out[k] = d.qacc[self._crank_dof]
                else:
                    out[k] = self._exact_solution(d)[0][self._crank_dof]
        return out.reshape(shape)

    def joint_reactions(self, theta, omega, crank_torque, piston_forces) -> ReferenceReactions:
        """Joint reactions at consistent states, as :func:`fpem.joint_reactions` (N).

        Arguments as for :meth:`crank_acceleration`.  Loop forces from ``efc_force``
        (soft) or the KKT multipliers (exact); the other reactions from Newton's equations
        of the rod, piston and crankshaft with MuJoCo's accelerations (module docstring).

        Returns
        -------
        ReferenceReactions
            ``piston_pin`` and ``crank_pin`` (..., N, 2) in the cylinder frames,
            ``side_thrust``, ``rod_tension`` and ``rod_axial_force`` (..., N),
            ``main_bearing`` (..., 2) world.
        """
        shape, qpos, qvel, tau, forces = self._states(theta, omega, crank_torque, piston_forces)
        n = self.engine.n_cylinders
        size = len(tau)
        pin = np.empty((size, n, 2))
        cpin = np.empty((size, n, 2))
        side = np.empty((size, n))
        tension = np.empty((size, n))
        bearing = np.empty((size, 2))
        axial = np.empty((size, n))
        with _captured_warnings() as messages:
            for k in range(size):
                d = self._forward(qpos[k], qvel[k], tau[k], forces[k], messages)
                if self.path == "soft":
                    qacc, loop = d.qacc.copy(), self._soft_loop_forces(d)
                else:
                    qacc, loop = self._exact_solution(d)
                pin[k], cpin[k], side[k], tension[k], bearing[k], axial[k] = \
                    self._reactions_one(d, qacc, loop)
        return ReferenceReactions(
            piston_pin=pin.reshape(shape + (n, 2)),
            crank_pin=cpin.reshape(shape + (n, 2)),
            side_thrust=side.reshape(shape + (n,)),
            rod_tension=tension.reshape(shape + (n,)),
            main_bearing=bearing.reshape(shape + (2,)),
            rod_axial_force=axial.reshape(shape + (n,)),
        )

    def simulate(self, law: ForceLaw, theta0: float, omega0: float, t_end: float,
                 dt: float = 1e-5, record_every: int = 1, *,
                 timeconst: float | None = None) -> Trajectory:
        """Integrate MuJoCo's dynamics with RK4 from the consistent state (theta0, omega0).

        Parameters
        ----------
        law : ForceLaw
            Evaluated at every RK stage (``mjcb_control``) at that stage's time, crank angle
            and speed; a law that declares itself independent of them
            (:func:`fpem.interfaces.is_state_independent`) once, into ``ctrl``, with the
            steps between records taken by one ``mj_step`` call.
        theta0, omega0 : float
            Initial crank angle (rad) and speed (rad/s).
        t_end : float
            Duration, s: a whole number of steps ``dt``.
        dt : float
            Step, s.
        record_every : int
            Record every k-th step (the first and last state are always recorded).
        timeconst : float, optional
            Time constant of the loops' ``solref`` for this run, s (the damping ratio is
            the file's).  Default: the file's, which MuJoCo raises to ``2 dt`` when it is
            shorter; so halving ``dt`` alone also changes the constraint model.  Give the
            same value to two runs to halve the step with the constraint model held fixed
            (it must be at least ``2 dt`` of the coarser run).

        Returns
        -------
        Trajectory
            ``time``, ``theta``, ``omega``, ``loop_gap`` (largest over the cylinders, m),
            ``energy`` (kinetic plus the weights' potential, ``mj_energyVel`` + ``mj_energyPos``, J); ``info`` holds the integrator, step,
            equality settings and wall time.

        Raises
        ------
        ReferenceError
            Non-finite state or input, a force law that raises or returns the wrong shape,
            a MuJoCo warning, or a loop gap above :data:`SIM_GAP_LIMIT` times the crank
            radius.
        """
        import mujoco
        n_steps, record_every = self._run_length(theta0, omega0, t_end, dt, record_every)
        if timeconst is not None and not (np.isfinite(timeconst) and timeconst >= 2 * dt):
            raise ValueError(f"timeconst must be at least 2 dt = {2 * dt!r} s (MuJoCo raises "
                             f"a shorter one), got {timeconst!r}")
        m, d = self._run_data(theta0, omega0, dt, timeconst)
        errors: list[BaseException] = []
        chain: dict[str, Any] = {"previous": None}    # the callback this run displaces
        constant = is_state_independent(law)
        if constant:
            # inputs that depend on nothing: set once, and MuJoCo's RK4 runs the steps
            # between records in C (the callback would return the same values at every
            # stage: the same arithmetic, without a Python call per stage)
            tau, forces = self._law_inputs(law, 0.0, float(theta0), float(omega0))
            d.ctrl[self._act_tau] = tau
            d.ctrl[self._act_f] = forces
            control = None
        else:
            control = self._control_callback(law, d._address, errors, chain)
        n_rec = 1 + n_steps // record_every + (1 if n_steps % record_every else 0)
        record, rows = self._recorder(m, d, dt, n_rec)
        with _LOCK, _captured_warnings() as messages:
            chain["previous"] = previous = mujoco.get_mjcb_control()
            start = _time.perf_counter()
            mujoco.set_mjcb_control(control)
            try:
                i = _run_steps(m, d, n_steps, record_every, dt, errors, messages, record,
                               self._crank_qpos, self._crank_dof, batched=constant)
            finally:
                mujoco.set_mjcb_control(previous)
            wall = _time.perf_counter() - start
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise ReferenceError("non-finite final state")
        return self._trajectory(rows, i, m, dt, n_steps, record_every, wall)
