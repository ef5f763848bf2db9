"""Pinocchio reference: the engine as a kinematic tree closed by point constraints.

The model comes from the generated URDF (``pin.buildModelFromUrdf``; the loop closures are
built here from the joint names of docs/models.md) or from the generated MJCF
(``pin.buildModelAndLegacyConstraintsFromMJCF``; the closures come from its
``<equality><connect>``).  Either way each loop is a bilateral 3-D point constraint between
the small end of ``rod_i`` and the pin of ``piston_i`` (``CONTACT_3D``,
``LOCAL_WORLD_ALIGNED``), and the constrained forward dynamics is Pinocchio's
``constraintDynamics`` with explicit proximal settings (:data:`DEFAULT_PROXIMAL`; the defaults give
NaN because the z rows of a planar point constraint vanish).

fpem is used only for geometry: :func:`fpem.modelfiles.joint_coordinates` turns
``(theta, omega)`` into a consistent tree state ``(q, v)`` (the q mapping of docs/models.md),
and that state's loop residual is checked in Pinocchio before it is used.  Every answer
(accelerations, constraint and joint forces) is Pinocchio's.

Inputs: the crank torque is the joint torque of ``crank``; a piston force ``F`` (> 0 toward
the crank) is the joint force ``-F`` of the prismatic ``piston_i``, whose axis points toward
the head.

Layout: :mod:`reference_sims.pinocchio_model` (loading, joints, loop closures, consistent
states and their checks, the tolerances) and :mod:`reference_sims.pinocchio_simulate` (the
RK4 run); :class:`PinocchioEngine` keeps the dynamics and reactions and combines them.
"""

from __future__ import annotations

import math
import time

import numpy as np

from fpem.definition import Engine
from fpem.interfaces import ForceLaw
from fpem.interfaces import Trajectory

from .base import ReferenceEngine, ReferenceError, ReferenceReactions, axial_component, \
    model_source
from .pinocchio_model import BAUMGARTE_KD, BAUMGARTE_KP, DEFAULT_PROXIMAL, \
    RNEA_CONSISTENCY_TOLERANCE, SIMULATION_GAP_TOLERANCE, STATE_GAP_TOLERANCE, \
    STATE_VELOCITY_TOLERANCE, _PinocchioModel
from .pinocchio_simulate import _PinocchioSimulate

__all__ = ["PinocchioEngine", "DEFAULT_PROXIMAL", "STATE_GAP_TOLERANCE",
           "STATE_VELOCITY_TOLERANCE", "SIMULATION_GAP_TOLERANCE", "RNEA_CONSISTENCY_TOLERANCE",
           "BAUMGARTE_KP", "BAUMGARTE_KD"]


class PinocchioEngine(_PinocchioModel, _PinocchioSimulate, ReferenceEngine):
    """An engine in Pinocchio, built from its generated URDF or MJCF (docs/models.md).

    Parameters
    ----------
    engine : Engine
        The definition the model file was generated from; used for the cylinder frames and
        to build consistent states, never for the dynamics.
    source : {"urdf", "mjcf"}
        Which generated file to build from.
    model_path : str or Path, optional
        A model file to use instead of the model generated in memory from ``engine``; its
        masses, centres of mass and inertias must be the definition's
        (:func:`reference_sims.base.check_model_inertias`) and its ``q = 0`` pose the
        closed mechanism.
    proximal : tuple, optional
        ``(absolute_accuracy, relative_accuracy, mu, max_iter)`` for ``pin.ProximalSettings``;
        default :data:`DEFAULT_PROXIMAL`.

    Attributes
    ----------
    name : str
        ``"pinocchio-urdf"`` or ``"pinocchio-mjcf"``.
    model_path : Path or None
        The file given, or None for a model generated in memory.
    model_source : reference_sims.base.ModelSource
        Where the model came from (``label`` names it in messages and reports).
    model : pinocchio.Model
        Gravity zeroed.
    constraint_models : list of pinocchio.RigidConstraintModel
        One per cylinder, cylinder order, rod joint first.

    Raises
    ------
    ReferenceError
        The file is missing or not made from ``engine``, a joint of docs/models.md is missing
        or of the wrong kind, or the loop closures do not match the cylinders.
    """

    def __init__(self, engine: Engine, source: str = "urdf", model_path=None,
                 proximal: tuple | None = None):
        super().__init__(engine)
        import pinocchio as pin  # noqa: PLC0415 - heavy import inside the adapter
        self._pin = pin
        if source not in ("urdf", "mjcf"):
            raise ValueError(f"source must be 'urdf' or 'mjcf', got {source!r}")
        self.source = source
        self.name = f"pinocchio-{source}"
        src = model_source(engine, source, model_path, self.name)
        self.model_source = src
        self.model_path = src.path
        path = src.label
        n = engine.n_cylinders
        model, loaded = self._load(path)
        self.model = model
        self._find_joints(n)
        self._set_constraints(self._constraint_models(loaded))
        self.proximal = tuple(DEFAULT_PROXIMAL if proximal is None else proximal)
        self._settings = pin.ProximalSettings(*self.proximal)
        self._add_frames()
        self._cd_list = [self._cds[i] for i in range(n)]
        self._data = model.createData()
        self._rnea_data = model.createData()
        pin.initConstraintDynamics(model, self._data, self._cms, self._cds)
        self._loop_ends = self._loop_levers()
        self._v_index = np.array([self._crank.idx_v] + [j.idx_v for j in self._pistons])
        if src.path is not None:
            self._check_inertias()
        self._check_assembled_pose()

    # ------------------------------------------------------------------ dynamics

    def _forward(self, q, v, tau):
        """Constrained forward dynamics at one state; returns a copy of ddq."""
        ddq = self._pin.constraintDynamics(self.model, self._data, q, v, tau, self._cms,
                                           self._cds, self._settings)
        ddq = np.array(ddq)
        # a NaN or inf anywhere makes the sum non-finite (a Python sum: a numpy reduction
        # costs more than the rest of this check on ~20 numbers)
        if not math.isfinite(sum(ddq.tolist())):
            raise ReferenceError(f"{self.name}: constraintDynamics returned NaN at q = {q}, "
                                 f"v = {v} (settings {self.proximal})")
        return ddq

    def crank_acceleration(self, theta, omega, crank_torque, piston_forces) -> np.ndarray:
        """Crank acceleration at consistent states built from (theta, omega), rad/s^2.

        Parameters
        ----------
        theta, omega, crank_torque : array_like, shape (...)
            rad, rad/s, N m.
        piston_forces : array_like, shape (..., n_cylinders)
            N, > 0 toward the crank.

        Returns
        -------
        ndarray, shape (...)

        Raises
        ------
        ReferenceError
            A non-finite input, a state whose loops do not close, or a NaN from Pinocchio.
        """
        shape, th, om, tq, fo = self._inputs(theta, omega, crank_torque, piston_forces)
        q, v = self.state(th, om)
        tau = self._tau(tq, fo)
        out = np.empty(th.size)
        ic = self._crank.idx_v
        for k in range(th.size):
            ddq = self._forward(q[k], v[k], tau[k])
            self._check_solved(th[k])     # the loop residual of this very state
            out[k] = ddq[ic]
        return out.reshape(shape)

    def _reactions_one(self, q, v, tau, theta):
        """Loop forces (world, on the rod), Pinocchio RNEA joint forces (world), rod CoM
        accelerations and each rod's axial force (tension > 0) at one state."""
        pin = self._pin
        model = self.model
        ddq = self._forward(q, v, tau)
        self._check_solved(theta)
        lam = [np.array(cd.contact_force.linear) for cd in self._cd_list]  # on the rod, world
        rd = self._rnea_data
        pin.forwardKinematics(model, rd, q, v, ddq)
        wrench = np.zeros((model.njoints, 6))    # fext per joint, local frame (linear, angular)
        for ends, f_rod in zip(self._loop_ends, lam):
            for jid, skew, sign in ends:
                f_local = rd.oMi[jid].rotation.T @ (sign * f_rod)
                wrench[jid, :3] += f_local
                wrench[jid, 3:] += skew @ f_local
        fext = pin.StdVec_Force()
        for row in wrench:
            fext.append(pin.Force(row))
        tau_id = np.array(pin.rnea(model, rd, q, v, ddq, fext))
        # Guard: RNEA with the constraint forces must give back the applied joint forces.
        # A wrong sign or frame of fext leaves a mismatch of the order of the pin forces;
        # measured round-off is below 3e-16 of max(|tau|, |lambda|) on the shipped engines.
        scale = max(np.abs(tau).max(), max(np.abs(f).max() for f in lam), 1.0)
        if np.abs(tau_id - tau).max() > RNEA_CONSISTENCY_TOLERANCE * scale:
            raise ReferenceError(f"{self.name}: RNEA with the constraint forces does not "
                                 f"reproduce the applied joint forces ({tau_id} vs {tau})")
        f_joint = {}
        for j in [self._crank, *self._rods, *self._pistons]:
            f_joint[j.id] = rd.oMi[j.id].rotation @ np.array(rd.f[j.id].linear)   # world
        pin.updateFramePlacements(model, rd)
        a_com = np.array([pin.getFrameClassicalAcceleration(
            model, rd, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
            for fid in self._rod_com_frames])
        # the rod's own direction in Pinocchio's pose: rod joint (crank pin) to small end
        axial = np.array([axial_component(f_rod, rd.oMi[j.id].translation,
                                          rd.oMf[ends[0]].translation)
                          for f_rod, j, ends in zip(lam, self._rods, self._end_frames)])
        return lam, f_joint, a_com, axial

    def joint_reactions(self, theta, omega, crank_torque, piston_forces) -> ReferenceReactions:
        """Joint reactions at consistent states, from Pinocchio's constraint and joint forces.

        - piston pin: minus the loop-closure force (``contact_force``, which acts on the rod),
          in the cylinder frame;
        - crank pin: ``data.f`` of the rod joint from ``pin.rnea`` with the loop-closure forces
          as ``fext`` (the force the crank transmits to the rod);
        - side thrust: the y component (cylinder frame) of ``data.f`` of the prismatic piston
          joint from the same RNEA (the wall's constraint force on the piston);
        - rod tension: rod mass times the classical acceleration of the rod CoM computed by
          Pinocchio (``getFrameClassicalAcceleration`` at the file's CoM);
        - main bearing: ``data.f`` of the crank joint (world frame);
        - rod axial force (tension > 0): the loop-closure force on the rod along the rod,
          from the rod joint's origin (crank pin) to the small-end frame, both as Pinocchio
          places them.

        Arguments as for :meth:`crank_acceleration`.

        Returns
        -------
        ReferenceReactions
        """
        shape, th, om, tq, fo = self._inputs(theta, omega, crank_torque, piston_forces)
        n = self.engine.n_cylinders
        q, v = self.state(th, om)
        size = th.size
        pin_w = np.empty((size, n, 2))
        crank_w = np.empty((size, n, 2))
        wall_w = np.empty((size, n, 2))
        tension = np.empty((size, n))
        bearing = np.empty((size, 2))
        axial = np.empty((size, n))
        tau = self._tau(tq, fo)
        for k in range(size):
            lam, f_joint, a_com, axial[k] = self._reactions_one(q[k], v[k], tau[k], th[k])
            for i in range(n):
                pin_w[k, i] = -lam[i][:2]
                crank_w[k, i] = f_joint[self._rods[i].id][:2]
                wall_w[k, i] = f_joint[self._pistons[i].id][:2]
            tension[k] = self._rod_mass * np.linalg.norm(a_com, axis=1)
            bearing[k] = f_joint[self._crank.id][:2]
        to_cyl = self._to_cylinder
        return ReferenceReactions(
            piston_pin=to_cyl(pin_w).reshape(shape + (n, 2)),
            crank_pin=to_cyl(crank_w).reshape(shape + (n, 2)),
            side_thrust=to_cyl(wall_w)[..., 1].reshape(shape + (n,)),
            rod_tension=tension.reshape(shape + (n,)),
            main_bearing=bearing.reshape(shape + (2,)),
            rod_axial_force=axial.reshape(shape + (n,)),
        )

    # ------------------------------------------------------------------ simulation

    def simulate(self, law: ForceLaw, theta0: float, omega0: float, t_end: float,
                 dt: float = 1e-5, record_every: int = 1) -> Trajectory:
        """Integrate the constrained tree with classical RK4 on (q, v), ``pin.integrate``.

        The force law is evaluated at every RK stage at that stage's time, crank angle
        (``q_crank``, unwrapped) and crank speed (``v_crank``).  The loop closures carry a
        light Baumgarte correction (Kp = 1e4 1/s^2, Kd = 2e2 1/s) during the simulation.

        Parameters
        ----------
        law : ForceLaw
        theta0, omega0 : float
            Initial crank angle (rad) and speed (rad/s); the initial tree state is built
            from them by the q mapping of docs/models.md and checked.
        t_end : float
            s, > 0: a whole number of steps ``dt``.
        dt : float
            Fixed step, s.
        record_every : int
            Record every this many steps (the first and the last state are always recorded).

        Returns
        -------
        Trajectory
            ``loop_gap`` is the largest loop gap over the cylinders (m), ``energy`` the kinetic
            plus potential energy (``pin.computeKineticEnergy`` + ``computePotentialEnergy``, J); ``info`` holds the integrator, dt,
            proximal settings, Baumgarte gains, largest gap of the run and wall time.

        Raises
        ------
        ReferenceError
            NaN anywhere, or a loop gap above :data:`SIMULATION_GAP_TOLERANCE`.
        """
        n_steps, record_every = self._run_length(theta0, omega0, t_end, dt, record_every)
        q_all, v_all = self.state(theta0, omega0)
        q, v = q_all[0].copy(), v_all[0].copy()
        self._check_state(q, v, theta0)
        rhs = self._rhs(law)
        n_rec = n_steps // record_every + 1 + (1 if n_steps % record_every else 0)
        record, rows = self._recorder(n_rec)
        start = time.perf_counter()
        with self._baumgarte():
            slot, worst_gap = self._rk4_steps(rhs, record, q, v, float(theta0), n_steps, dt,
                                              record_every)
        wall = time.perf_counter() - start
        return self._trajectory(rows, slot, worst_gap, n_steps, dt, record_every, wall)
