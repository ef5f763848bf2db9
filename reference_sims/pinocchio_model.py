"""Pinocchio reference, the model side: loading the URDF or MJCF, the joints of
docs/models.md, the loop closures and their frames, consistent states, loop gaps and the
checks of a state (used by :class:`reference_sims.pinocchio_engine.PinocchioEngine`).

Also the adapter's tolerances and settings.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from .base import ReferenceError, check_model_inertias

__all__ = ["DEFAULT_PROXIMAL", "STATE_GAP_TOLERANCE", "STATE_VELOCITY_TOLERANCE",
           "SIMULATION_GAP_TOLERANCE", "RNEA_CONSISTENCY_TOLERANCE", "BAUMGARTE_KP",
           "BAUMGARTE_KD"]

#: ``(absolute_accuracy, relative_accuracy, mu, max_iter)`` of ``pin.ProximalSettings``.
#: mu = 1e-10 with 3 iterations.  Measured (200 random states, thesis_lumped and thesis_i4,
#: max error of the crank acceleration / max|theta''|): mu = 0 gives NaN at any iteration
#: count; one iteration leaves a bias ~0.5 mu (5e-11 at mu = 1e-10); from two iterations the
#: error is at the round-off floor (~5e-16) for mu = 1e-14 ... 1e-8, and at three for
#: mu up to 1e-6 (mu = 1e-4 needs five).  mu = 1e-10 at three iterations sits in the middle
#: of the flat region.
DEFAULT_PROXIMAL = (1e-13, 1e-13, 1e-10, 3)

#: Largest loop gap (m) accepted at a state built from (theta, omega).  The floor is the
#: files' own rounding: every number is written with 12 significant digits (5e-13 relative,
#: fpem.modelfiles), which on lengths and angles of order 0.1 m and 1 rad leaves gaps up to
#: ~1e-12 m (measured 1.04e-12 m on a random layout); round-off alone gives ~1e-16 m.
#: 1e-10 m is 100 times the floor and far below what a model file that disagrees with the
#: q mapping of docs/models.md produces (a wrong frame or offset is off by millimetres).
STATE_GAP_TOLERANCE = 1e-10

#: Largest relative-velocity mismatch (m/s) of the two ends of a loop at a consistent state;
#: point speeds reach ~30 m/s at 400 rad/s, round-off ~1e-14 m/s.
STATE_VELOCITY_TOLERANCE = 1e-9

#: Largest loop gap (m) tolerated during a simulation; with the light Baumgarte correction
#: the gap stays near 1e-13 m (docs/validation.md, trajectories), so 1e-9 m means the integration failed.
SIMULATION_GAP_TOLERANCE = 1e-9

#: Relative mismatch allowed between the applied joint forces and those RNEA recovers from
#: Pinocchio's accelerations and constraint forces (round-off is ~3e-16).
RNEA_CONSISTENCY_TOLERANCE = 1e-10

#: Baumgarte gains of the loop closures during simulation (docs/validation.md, trajectories).
BAUMGARTE_KP = 1e4
BAUMGARTE_KD = 2e2



class _PinocchioModel:
    """Model loading, layout, states and state checks of :class:`PinocchioEngine`
    (a mixin: needs ``engine``, ``name``, ``source``, ``model_source`` and ``_pin``)."""

    def _load(self, path):
        """The model of ``path`` with the engine's ``[world] gravity`` (a URDF has none of its
        own; Pinocchio's MJCF parser does not read the option), and the MJCF's loop closures
        (None for URDF)."""
        pin = self._pin
        src = self.model_source
        try:
            if self.source == "urdf":
                model = pin.buildModelFromUrdf(str(src.path)) if src.path is not None \
                    else pin.buildModelFromXML(src.text)
                loaded = None
            elif src.path is not None:
                model, loaded = pin.buildModelAndLegacyConstraintsFromMJCF(str(src.path))
            else:   # Pinocchio's MJCF parser reads files only
                with tempfile.TemporaryDirectory(prefix="fpem-mjcf-") as tmp:
                    file = Path(tmp) / f"{self.engine.name}.xml"
                    file.write_text(src.text, encoding="utf-8")
                    model, loaded = pin.buildModelAndLegacyConstraintsFromMJCF(str(file))
        except Exception as err:  # the parsers raise bare RuntimeError/ValueError
            raise ReferenceError(f"{self.name}: cannot load {path}: {err}") from err
        model.gravity.setZero()
        model.gravity.linear = np.array(self.engine.gravity, dtype=float)
        return model, loaded

    def _find_joints(self, n: int) -> None:
        """The crank, rod and piston joints of docs/models.md, checked against the file."""
        model, path = self.model, self.model_source.label
        self._crank = self._joint("crank", ("RZ", "RUBZ"))
        self._rods = [self._joint(f"rod_{i}", ("RZ", "RUBZ")) for i in range(1, n + 1)]
        self._pistons = [self._joint(f"piston_{i}", ("PX", "PY", "PZ", "PrismaticUnaligned"))
                         for i in range(1, n + 1)]
        if model.nv != 1 + 2 * n:
            raise ReferenceError(f"{self.name}: {path} has nv = {model.nv}, expected "
                                 f"{1 + 2 * n} (crank, {n} rods, {n} pistons)")
        if np.any(np.asarray(model.armature) != 0) or np.any(np.asarray(model.damping) != 0):
            raise ReferenceError(f"{self.name}: {path} gives joints armature or damping, which "
                                 "the engine definition does not have")

    def _constraint_models(self, loaded) -> list:
        """One point constraint per loop: built for a URDF, the file's own (checked) for MJCF."""
        pin, model, path = self._pin, self.model, self.model_source.label
        n = self.engine.n_cylinders
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        cms = []
        if loaded is None:
            for i, c in enumerate(self.engine.cylinders):
                cms.append(pin.RigidConstraintModel(
                    pin.ContactType.CONTACT_3D, model, self._rods[i].id,
                    pin.SE3(np.eye(3), np.array([c.rod.length, 0.0, 0.0])),
                    self._pistons[i].id, pin.SE3.Identity(), lwa))
            return cms
        by_pair = {(cm.joint1_id, cm.joint2_id): cm for cm in loaded}
        if len(loaded) != n:
            raise ReferenceError(f"{self.name}: {path} has {len(loaded)} loop closures, "
                                 f"expected {n}")
        for i in range(n):
            cm = by_pair.get((self._rods[i].id, self._pistons[i].id))
            if cm is None:
                raise ReferenceError(f"{self.name}: {path} has no connect between rod_{i + 1}"
                                     f" (site 1) and piston_{i + 1} (site 2)")
            if cm.type != pin.ContactType.CONTACT_3D:
                raise ReferenceError(f"{self.name}: loop {i + 1} of {path} is {cm.type}, "
                                     "expected a point (CONTACT_3D) constraint")
            cm.reference_frame = lwa
            cms.append(cm)
        return cms

    def _set_constraints(self, cms: list) -> None:
        """Pinocchio's constraint model and data vectors of the loops."""
        pin = self._pin
        n = self.engine.n_cylinders
        self._cms = pin.StdVec_RigidConstraintModel()
        for cm in cms:
            self._cms.append(cm)
        self.constraint_models = [self._cms[i] for i in range(n)]
        self._cds = pin.StdVec_RigidConstraintData()
        for cm in self.constraint_models:
            self._cds.append(cm.createData())

    def _add_frames(self) -> None:
        """Frames at the rods' centres of mass (rod tension) and at both ends of every loop."""
        pin, model = self._pin, self.model
        # rod centres of mass from the file's own inertias (rod tension)
        self._rod_mass = np.array([model.inertias[j.id].mass for j in self._rods])
        self._rod_com_frames = []
        for i, j in enumerate(self._rods):
            lever = np.array(model.inertias[j.id].lever)
            frame = pin.Frame(f"fpem_rod_{i + 1}_com", j.id, 0, pin.SE3(np.eye(3), lever),
                              pin.FrameType.OP_FRAME)
            self._rod_com_frames.append(model.addFrame(frame))
        # the two ends of every loop as frames (loop gaps at recorded states)
        self._end_frames = []
        for i, cm in enumerate(self.constraint_models):
            pair = []
            for label, jid, placement in (("small_end", cm.joint1_id, cm.joint1_placement),
                                          ("pin", cm.joint2_id, cm.joint2_placement)):
                frame = pin.Frame(f"fpem_loop_{i + 1}_{label}", jid, 0, pin.SE3(placement),
                                  pin.FrameType.OP_FRAME)
                pair.append(model.addFrame(frame))
            self._end_frames.append(tuple(pair))

    def _loop_levers(self) -> list:
        """Per loop: joint ids, contact-point levers as cross-product matrices, and signs."""
        loop_ends = []
        for cm in self.constraint_models:
            ends = []
            for jid, placement, sign in ((cm.joint1_id, cm.joint1_placement, 1.0),
                                         (cm.joint2_id, cm.joint2_placement, -1.0)):
                lx, ly, lz = np.array(placement.translation)
                skew = np.array([[0.0, -lz, ly], [lz, 0.0, -lx], [-ly, lx, 0.0]])
                ends.append((jid, skew, sign))
            loop_ends.append(ends)
        return loop_ends

    # ------------------------------------------------------------------ model helpers

    class _Joint:
        __slots__ = ("id", "idx_q", "idx_v", "nq")

        def __init__(self, jid, joint):
            self.id = jid
            self.idx_q = joint.idx_q
            self.idx_v = joint.idx_v
            self.nq = joint.nq

    def _joint(self, name: str, kinds: tuple[str, ...]) -> "_Joint":
        model = self.model
        if not model.existJointName(name):
            raise ReferenceError(f"{self.name}: {self.model_source.label} has no joint "
                                 f"{name!r} (docs/models.md)")
        jid = model.getJointId(name)
        joint = model.joints[jid]
        short = joint.shortname()
        if not any(short.endswith(k) for k in kinds):
            raise ReferenceError(f"{self.name}: joint {name!r} of {self.model_source.label} is "
                                 f"{short}, expected one of {kinds}")
        if joint.nv != 1:
            raise ReferenceError(f"{self.name}: joint {name!r} has nv = {joint.nv}, expected 1")
        return self._Joint(jid, joint)

    def _check_inertias(self) -> None:
        """The file's masses, centres of mass and inertias are the definition's
        (:func:`reference_sims.base.check_model_inertias`)."""
        inertias = self.model.inertias
        bodies = {"crankshaft": self._crank}
        for i, (rod, piston) in enumerate(zip(self._rods, self._pistons), start=1):
            bodies[f"rod_{i}"], bodies[f"piston_{i}"] = rod, piston
        values = {}
        for name, joint in bodies.items():
            body = inertias[joint.id]
            values[name] = (float(body.mass), np.array(body.lever),
                            float(np.array(body.inertia)[2, 2]))
        check_model_inertias(self.engine, f"{self.name}: {self.model_source.label}", values)

    def _check_assembled_pose(self) -> None:
        """The neutral configuration must close every loop (docs/models.md: q = 0 is the
        mechanism at theta = 0)."""
        q, v = self.state(0.0, 0.0)
        self._check_state(q[0], v[0], 0.0)

    # ------------------------------------------------------------------ states

    def state(self, theta, omega):
        """Consistent tree states from crank angle and speed (docs/models.md q mapping).

        Parameters
        ----------
        theta, omega : array_like, shape (...)
            rad, rad/s; broadcast together.

        Returns
        -------
        q : ndarray, shape (n, nq)
        v : ndarray, shape (n, nv)
            ``n`` is the number of broadcast states (flattened).
        """
        joints = self._joints(theta, omega)
        size = joints.crank.size
        q = np.zeros((size, self.model.nq))
        v = np.zeros((size, self.model.nv))

        def put_angle(joint, angle):
            if joint.nq == 1:
                q[:, joint.idx_q] = angle
            else:   # unbounded revolute: (cos, sin)
                q[:, joint.idx_q] = np.cos(angle)
                q[:, joint.idx_q + 1] = np.sin(angle)

        put_angle(self._crank, joints.crank)
        v[:, self._crank.idx_v] = joints.crank_velocity
        for i in range(self.engine.n_cylinders):
            put_angle(self._rods[i], joints.rod[:, i])
            v[:, self._rods[i].idx_v] = joints.rod_velocity[:, i]
            q[:, self._pistons[i].idx_q] = joints.piston[:, i]
            v[:, self._pistons[i].idx_v] = joints.piston_velocity[:, i]
        return q, v

    def loop_gaps(self, q, v=None):
        """Loop-closure residuals at one tree state, from Pinocchio's forward kinematics.

        Parameters
        ----------
        q : ndarray, shape (nq,)
        v : ndarray, shape (nv,), optional

        Returns
        -------
        gap : ndarray, shape (n_cylinders,)
            Distance between rod small end and piston pin, m.
        velocity_gap : ndarray, shape (n_cylinders,) or None
            Speed of the small end relative to the pin, m/s (when ``v`` is given).
        """
        pin = self._pin
        model, data = self.model, self._rnea_data
        if v is None:
            pin.forwardKinematics(model, data, q)
        else:
            pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        n = self.engine.n_cylinders
        gap = np.empty(n)
        vgap = np.empty(n) if v is not None else None
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        placements = data.oMf              # one binding lookup, not two per cylinder
        for i, (f1, f2) in enumerate(self._end_frames):
            d = placements[f1].translation - placements[f2].translation
            gap[i] = math.sqrt(d @ d)
            if v is not None:
                dv = (pin.getFrameVelocity(model, data, f1, lwa).linear
                      - pin.getFrameVelocity(model, data, f2, lwa).linear)
                vgap[i] = math.sqrt(dv @ dv)
        return gap, vgap

    def piston_position(self, theta) -> np.ndarray:
        """Piston-pin distance from the crank axis along each cylinder axis, m, from
        Pinocchio's forward kinematics of the model file at the states built from ``theta``
        (each state's loop closure checked first).

        Parameters
        ----------
        theta : array_like, shape (...)
            Crank angle, rad.

        Returns
        -------
        ndarray, shape (..., n_cylinders)
        """
        theta = np.asarray(theta, float)
        q, v = self.state(theta, 0.0)
        a = self.engine.arrays
        data = self._rnea_data
        out = np.empty((q.shape[0], self.engine.n_cylinders))
        for k in range(q.shape[0]):
            self._check_state(q[k], v[k], float(theta.reshape(-1)[k]))  # forward kinematics
            for i, (_, f2) in enumerate(self._end_frames):
                p = data.oMf[f2].translation
                out[k, i] = a.cos_bank[i] * p[0] + a.sin_bank[i] * p[1]
        return out.reshape(theta.shape + (self.engine.n_cylinders,))

    def _solved_residual(self):
        """Largest loop gap (m) and relative speed of the loop ends (m/s) at the state of the
        last ``constraintDynamics`` call, from Pinocchio's own constraint data."""
        gap2 = vel2 = 0.0
        for cd in self._cd_list:
            p = cd.contact_placement_error.linear.tolist()
            w = cd.contact_velocity_error.linear.tolist()
            gap2 = max(gap2, p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
            vel2 = max(vel2, w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        return math.sqrt(gap2), math.sqrt(vel2)

    def _check_closed(self, gap: float, vgap: float, theta) -> None:
        """Raise unless a state built from ``theta`` by the q mapping of docs/models.md closes
        every loop: largest gap ``gap`` (m), largest relative speed ``vgap`` (m/s)."""
        if not (gap <= STATE_GAP_TOLERANCE and vgap <= STATE_VELOCITY_TOLERANCE):
            raise ReferenceError(
                f"{self.name}: state built from theta = {theta!r} rad does not close the loops "
                f"of {self.model_source.label}: gap {gap:.3e} m (tolerance {STATE_GAP_TOLERANCE}),"
                f" velocity gap {vgap:.3e} m/s (tolerance {STATE_VELOCITY_TOLERANCE}); "
                "the model file disagrees with docs/models.md")

    def _check_solved(self, theta):
        """Raise unless the state of the last solve closes every loop."""
        self._check_closed(*self._solved_residual(), theta)

    def _check_state(self, q, v, theta):
        """Raise unless (q, v) closes every loop (Pinocchio forward kinematics)."""
        gap, vgap = self.loop_gaps(q, v)
        self._check_closed(gap.max(), vgap.max(), theta)

    # ------------------------------------------------------------------ inputs

    def _tau(self, crank_torque, forces):
        """Generalized forces: crank torque on ``crank``, ``-F_i`` on ``piston_i``.

        ``crank_torque`` shape (...) and ``forces`` shape (..., n) give shape (..., nv)."""
        crank_torque = np.asarray(crank_torque, float)
        forces = np.asarray(forces, float)
        tau = np.zeros(crank_torque.shape + (self.model.nv,))
        tau[..., self._v_index] = np.concatenate([crank_torque[..., None], -forces], axis=-1)
        return tau
