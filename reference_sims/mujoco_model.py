"""MuJoCo reference, the model side: loading checks, the joint and body layout, consistent
states, loop gaps and the checked ``mj_forward`` at one state (used by
:class:`reference_sims.mujoco_engine.MujocoEngine`, which documents the method).

Also the module's process-global pieces: the lock that serialises runs and the capture of
MuJoCo's warning messages.
"""

from __future__ import annotations

import threading
import warnings as _pywarnings
from contextlib import contextmanager

import numpy as np

from .base import ReferenceError, check_model_inertias

__all__ = ["STATE_GAP_TOL", "STATE_VELOCITY_TOL", "SIM_GAP_LIMIT"]

#: Largest loop-closure gap accepted in a state built from (theta, omega), in units of
#: the crank radius.  The mapping of docs/models.md is exact; what remains is the rounding
#: of the model file's numbers to 12 significant digits (docs/models.md: gaps at q = 0
#: below 1e-12 m, i.e. ~2e-11 r).  1e-9 r leaves a factor of ~50 and still rejects any real
#: mismatch between the file and the definition (0.1 mm is 2e-3 r).
STATE_GAP_TOL = 1e-9

#: Largest relative speed (m/s) of the two ends of a loop (rod small end, piston pin) in a
#: state built from (theta, omega), as the Pinocchio adapter's STATE_VELOCITY_TOLERANCE.
#: Point speeds reach ~30 m/s at 400 rad/s; the file's 12-digit rounding (5e-13 relative)
#: leaves at most 7e-11 m/s (measured over the 10 000 validation states of every shipped
#: engine: 3e-14 m/s for thesis_i4, 7e-11 m/s for v6_60); a velocity mapping that disagrees
#: with the file is off by far more (a rod speed wrong by 1e-6 rad/s moves the end by
#: ~1e-7 m/s).
STATE_VELOCITY_TOL = 1e-9

#: Loop gap, in units of the crank radius, above which a simulation counts as diverged.
#: Measured at dt = 1e-5 with the file's solref (2e-5 s) and solimp (0.9999): about
#: 3e-9 m = 6e-8 r over 1 s at 3000 rpm, with or without gas forces.  A larger dt makes
#: MuJoCo raise the time constant to 2 dt and the gap grows about as its square (measured
#: 3e-8 m at 2e-4 s, 2e-6 m at 2e-3 s).  1e-3 r is far above all of those and far below a
#: mechanism that has come apart.
SIM_GAP_LIMIT = 1e-3

_LOCK = threading.RLock()


def _warnings(data, messages=()) -> str:
    """The warnings counted in ``data`` (names and counts) and MuJoCo's messages."""
    import mujoco
    numbers = np.asarray(data.warning.number)
    names = {int(v): k for k, v in mujoco.mjtWarning.__members__.items()}
    text = ", ".join(f"{names.get(i, i)} x{int(n)}" for i, n in enumerate(numbers) if n > 0)
    if messages:
        text += " (" + " | ".join(messages) + ")"
    return text


@contextmanager
def _captured_warnings():
    """Collect MuJoCo's warning messages instead of letting MuJoCo print them.

    Installs a ``mju_user_warning`` handler (process-global) for the duration and restores
    the previous one.  On a normal exit, messages nobody raised on (another model's
    warnings during the window) go on to the previous handler, or to Python's ``warnings``
    when there was none; on an exception they are already part of its message.
    """
    import mujoco
    with _LOCK:
        previous = mujoco.get_mju_user_warning()
        messages: list[str] = []
        mujoco.set_mju_user_warning(messages.append)
        try:
            yield messages
        except BaseException:
            mujoco.set_mju_user_warning(previous)
            raise
        mujoco.set_mju_user_warning(previous)
    for msg in messages:
        if previous is not None:
            previous(msg)
        else:
            _pywarnings.warn(f"MuJoCo: {msg}", RuntimeWarning, stacklevel=3)



class _MujocoModel:
    """Model layout, states and the checked forward pass of :class:`MujocoEngine`
    (a mixin: needs ``engine``, ``model``, ``data``, ``_aux`` and ``model_source``)."""

    # ------------------------------------------------------------------ model layout

    def _index(self):
        import mujoco
        m = self.model
        n = self.engine.n_cylinders

        def get(kind, name):
            try:
                return getattr(m, kind)(name).id
            except KeyError:
                raise ReferenceError(f"{self.model_source.label}: no {kind} named {name!r} "
                                     "(docs/models.md)") from None

        cr = get("joint", "crank")
        self._crank_qpos = int(m.jnt_qposadr[cr])
        self._crank_dof = int(m.jnt_dofadr[cr])
        rod_j = [get("joint", f"rod_{i}") for i in range(1, n + 1)]
        pis_j = [get("joint", f"piston_{i}") for i in range(1, n + 1)]
        for j, kind in [(cr, mujoco.mjtJoint.mjJNT_HINGE)] + \
                [(j, mujoco.mjtJoint.mjJNT_HINGE) for j in rod_j] + \
                [(j, mujoco.mjtJoint.mjJNT_SLIDE) for j in pis_j]:
            if m.jnt_type[j] != kind:
                raise ReferenceError(f"{self.model_source.label}: joint {m.joint(j).name!r} has the "
                                     "wrong type (docs/models.md)")
        if m.nv != 1 + 2 * n or m.nq != m.nv:
            raise ReferenceError(f"{self.model_source.label}: expected {1 + 2 * n} degrees of freedom, "
                                 f"got nq={m.nq}, nv={m.nv}")
        self._rod_jnt = np.array(rod_j)
        self._rod_qpos = np.array([m.jnt_qposadr[j] for j in rod_j])
        self._rod_dof = np.array([m.jnt_dofadr[j] for j in rod_j])
        self._pis_qpos = np.array([m.jnt_qposadr[j] for j in pis_j])
        self._pis_dof = np.array([m.jnt_dofadr[j] for j in pis_j])
        self._crank_body = get("body", "crankshaft")
        self._rod_body = np.array([get("body", f"rod_{i}") for i in range(1, n + 1)])
        self._pis_body = np.array([get("body", f"piston_{i}") for i in range(1, n + 1)])
        self._site1 = np.array([get("site", f"rod_{i}_small_end") for i in range(1, n + 1)])
        self._site2 = np.array([get("site", f"piston_{i}_pin") for i in range(1, n + 1)])
        self._eq = np.array([get("equality", f"loop_{i}") for i in range(1, n + 1)])
        for k, e in enumerate(self._eq):
            if (m.eq_type[e] != mujoco.mjtEq.mjEQ_CONNECT
                    or m.eq_objtype[e] != mujoco.mjtObj.mjOBJ_SITE
                    or m.eq_obj1id[e] != self._site1[k] or m.eq_obj2id[e] != self._site2[k]):
                raise ReferenceError(f"{self.model_source.label}: equality loop_{k + 1} must be a site "
                                     f"connect rod_{k + 1}_small_end -> piston_{k + 1}_pin")
        self._act_tau = get("actuator", "crank_torque")
        self._act_f = np.array([get("actuator", f"piston_force_{i}") for i in range(1, n + 1)])
        if m.nu != n + 1:
            raise ReferenceError(f"{self.model_source.label}: expected {n + 1} actuators, got {m.nu}")
        self._m_rod = m.body_mass[self._rod_body].copy()
        self._m_pis = m.body_mass[self._pis_body].copy()
        self._m_crank = float(m.body_mass[self._crank_body])
        self._length_scale = float(self.engine.crankshaft.radius)

    def _check_inertias(self):
        """The file's masses, centres of mass and inertias are the definition's
        (:func:`reference_sims.base.check_model_inertias`)."""
        import mujoco
        m = self.model
        values = {}
        names = ["crankshaft"] + [f"rod_{i}" for i in range(1, self.engine.n_cylinders + 1)] \
            + [f"piston_{i}" for i in range(1, self.engine.n_cylinders + 1)]
        rot = np.empty(9)
        for name in names:
            try:
                b = m.body(name).id
            except KeyError:
                continue            # check_model_inertias names the missing body
            mujoco.mju_quat2Mat(rot, m.body_iquat[b])
            r = rot.reshape(3, 3)
            izz = float((r[2] * r[2] * m.body_inertia[b]).sum())   # (R diag(I) R^T)_zz
            values[name] = (float(m.body_mass[b]), m.body_ipos[b].copy(), izz)
        check_model_inertias(self.engine, self.model_source.label, values)

    def _check_assembled_pose(self):
        import mujoco
        d = self.data
        d.qpos[:] = 0.0
        mujoco.mj_kinematics(self.model, d)
        gap = self._gap(d)
        if gap > STATE_GAP_TOL * self._length_scale:
            raise ReferenceError(f"{self.model_source.label}: q = 0 is not the closed mechanism: loop "
                                 f"gap {gap:.3e} m (docs/models.md, assembled pose)")

    def _gap(self, d) -> float:
        diff = d.site_xpos[self._site1] - d.site_xpos[self._site2]
        return float(np.sqrt((diff * diff).sum(axis=1)).max())

    # ------------------------------------------------------------------ states

    def state(self, theta, omega):
        """Joint positions and velocities of the closed mechanism at (theta, omega).

        Parameters
        ----------
        theta, omega : array_like, shape (...)
            Crank angle (rad) and speed (rad/s), broadcast together.

        Returns
        -------
        qpos : ndarray, shape (n, nq)
        qvel : ndarray, shape (n, nv)
            ``n`` is the number of broadcast states (flattened, as
            :meth:`reference_sims.pinocchio_engine.PinocchioEngine.state`); MuJoCo's address
            order, by the mapping of docs/models.md: ``q_crank = theta``,
            ``q_rod_i = phi_i - phi_i(0) - theta``, ``q_piston_i = s_i - s_i(0)``.
        """
        joints = self._joints(theta, omega)
        size = joints.crank.size
        qpos = np.zeros((size, self.model.nq))
        qvel = np.zeros((size, self.model.nv))
        qpos[:, self._crank_qpos] = joints.crank
        qpos[:, self._rod_qpos] = joints.rod
        qpos[:, self._pis_qpos] = joints.piston
        qvel[:, self._crank_dof] = joints.crank_velocity
        qvel[:, self._rod_dof] = joints.rod_velocity
        qvel[:, self._pis_dof] = joints.piston_velocity
        return qpos, qvel

    def loop_gaps(self, qpos, qvel=None):
        """Loop-closure residuals at one joint state, from MuJoCo's kinematics.

        Parameters
        ----------
        qpos : ndarray, shape (nq,)
        qvel : ndarray, shape (nv,), optional

        Returns
        -------
        gap : ndarray, shape (n_cylinders,)
            Distance between the sites of each connect (rod small end, piston pin), m.
        velocity_gap : ndarray, shape (n_cylinders,) or None
            Speed of the small end relative to the pin, m/s (when ``qvel`` is given).
        """
        import mujoco
        m, d = self.model, self._aux
        d.qpos[:] = qpos
        d.qvel[:] = 0.0 if qvel is None else qvel
        mujoco.mj_kinematics(m, d)
        diff = d.site_xpos[self._site1] - d.site_xpos[self._site2]
        gap = np.sqrt((diff * diff).sum(axis=1))
        if qvel is None:
            return gap, None
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        vel = np.zeros(6)
        vgap = np.empty(len(gap))
        for i, (s1, s2) in enumerate(zip(self._site1, self._site2)):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, int(s1), vel, 0)
            v1 = vel[3:].copy()
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, int(s2), vel, 0)
            vgap[i] = float(np.linalg.norm(v1 - vel[3:]))
        return gap, vgap

    def piston_position(self, theta) -> np.ndarray:
        """Piston-pin distance from the crank axis along each cylinder axis, m, from
        MuJoCo's kinematics of the model file (the ``piston_i_pin`` sites) at the states
        built from ``theta`` (each state's loop gap checked first).

        Parameters
        ----------
        theta : array_like, shape (...)
            Crank angle, rad.

        Returns
        -------
        ndarray, shape (..., n_cylinders)
        """
        import mujoco
        theta = np.asarray(theta, float)
        qpos, _ = self.state(theta, 0.0)
        a = self.engine.arrays
        d = self._aux
        out = np.empty((qpos.shape[0], self.engine.n_cylinders))
        for k in range(qpos.shape[0]):
            d.qpos[:] = qpos[k]
            mujoco.mj_kinematics(self.model, d)
            gap = self._gap(d)
            if gap > STATE_GAP_TOL * self._length_scale:
                raise ReferenceError(f"state at theta={theta.reshape(-1)[k]!r} is not closed: "
                                     f"loop gap {gap:.3e} m")
            p = d.site_xpos[self._site2]
            out[k] = a.cos_bank * p[:, 0] + a.sin_bank * p[:, 1]
        return out.reshape(theta.shape + (self.engine.n_cylinders,))

    # ------------------------------------------------------------------ one state

    def _set_state(self, d, qpos, qvel, tau, forces):
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.ctrl[self._act_tau] = tau
        d.ctrl[self._act_f] = forces

    def _forward(self, qpos, qvel, tau, forces, messages):
        """``mj_forward`` at one state with checks; returns the data (not copied)."""
        import mujoco
        m, d = self.model, self.data
        self._set_state(d, qpos, qvel, tau, forces)
        mujoco.mj_forward(m, d)
        if d.warning.number.any():
            text = _warnings(d, messages)
            d.warning.number[:] = 0   # leave the data usable for the next call
            messages.clear()
            raise ReferenceError(f"MuJoCo warnings at theta={qpos[self._crank_qpos]!r}: "
                                 + text)
        ctrl_ok = (d.ctrl[self._act_tau] == tau) and np.array_equal(d.ctrl[self._act_f], forces)
        if not ctrl_ok:
            raise ReferenceError("a foreign mjcb_control callback changed ctrl during "
                                 "mj_forward; uninstall it before using MujocoEngine")
        gap = self._gap(d)
        if gap > STATE_GAP_TOL * self._length_scale:
            raise ReferenceError(f"state at theta={qpos[self._crank_qpos]!r} is not closed: "
                                 f"loop gap {gap:.3e} m")
        vgap = self._velocity_gap(d)
        if not vgap <= STATE_VELOCITY_TOL:
            raise ReferenceError(f"state at theta={qpos[self._crank_qpos]!r} is not on the "
                                 f"velocity constraint: the loop ends move apart at "
                                 f"{vgap:.3e} m/s (tolerance {STATE_VELOCITY_TOL} m/s)")
        if not np.all(np.isfinite(d.qacc)):
            raise ReferenceError("MuJoCo returned a non-finite qacc")
        return d

    def _velocity_gap(self, d) -> float:
        """Largest relative speed of the two sites of a loop, m/s, after ``mj_forward``:
        the norm of the equality rows' constraint velocity ``efc_vel = J qvel``."""
        import mujoco
        eq = np.asarray(d.efc_type) == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        vel = np.asarray(d.efc_vel)
        ids = np.asarray(d.efc_id)
        worst = 0.0
        for k, e in enumerate(self._eq):
            rows = np.flatnonzero(eq & (ids == e))
            if rows.size != 3:
                raise ReferenceError(f"equality loop_{k + 1} has {rows.size} constraint rows, "
                                     "expected 3 (is it active?)")
            worst = max(worst, float(np.sqrt(vel[rows] @ vel[rows])))
        return worst
