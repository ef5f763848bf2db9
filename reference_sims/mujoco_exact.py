"""MuJoCo reference, one state: the exact (hard-constraint KKT) solution from MuJoCo's terms,
the soft path's loop forces from ``efc_force``, and the joint reactions from Newton's
equations (:mod:`reference_sims.mujoco_engine` describes both paths).
"""

from __future__ import annotations

import numpy as np

from .base import ReferenceError, axial_component

__all__: list[str] = []


class _MujocoExact:
    """Loop Jacobians, the KKT solve, loop forces and reactions of :class:`MujocoEngine`
    (a mixin: needs the layout built by ``_MujocoModel._index``)."""

    def _point_jacobians(self, d, points, bodies):
        """Position Jacobians and their time derivatives at world points on bodies,
        shape (k, 3, nv) each."""
        import mujoco
        nv = self.model.nv
        jac = np.zeros((len(bodies), 3, nv))
        jdot = np.zeros((len(bodies), 3, nv))
        for k, (p, b) in enumerate(zip(points, bodies)):
            point = np.ascontiguousarray(p, dtype=float).reshape(3, 1)
            mujoco.mj_jac(self.model, d, jac[k], None, point, int(b))
            mujoco.mj_jacDot(self.model, d, jdot[k], None, point, int(b))
        return jac, jdot

    def _loop_jacobian(self, d):
        """``J = J(site1) - J(site2)`` and ``J' v`` (world x, y rows), shapes (2N, nv), (2N,)."""
        n = self.engine.n_cylinders
        s1, s2 = self._site1, self._site2
        pts = np.concatenate([d.site_xpos[s1], d.site_xpos[s2]])
        bodies = np.concatenate([self.model.site_bodyid[s1], self.model.site_bodyid[s2]])
        jac, jdot = self._point_jacobians(d, pts, bodies)
        j = jac[:n] - jac[n:]
        jd = (jdot[:n] - jdot[n:]) @ d.qvel
        scale = max(1.0, float(np.abs(j).max()))
        if np.abs(j[:, 2, :]).max() > 1e-12 * scale:
            raise ReferenceError(f"{self.model_source.label}: the loop Jacobian has z rows: the model "
                                 "is not planar (docs/models.md)")
        return j[:, :2, :].reshape(2 * n, -1), jd[:, :2].reshape(2 * n)

    def _exact_solution(self, d):
        """``qacc`` and the loop forces on the rods (world, (N, 2)) of the hard KKT system."""
        import mujoco
        m = self.model
        nv = m.nv
        M = np.zeros((nv, nv))
        mujoco.mj_fullM(m, d, M)
        j, jdv = self._loop_jacobian(d)
        nc = j.shape[0]
        kkt = np.zeros((nv + nc, nv + nc))
        kkt[:nv, :nv] = M
        kkt[:nv, nv:] = -j.T
        kkt[nv:, :nv] = j
        rhs = np.concatenate([d.qfrc_actuator + d.qfrc_passive + d.qfrc_applied - d.qfrc_bias,
                              -jdv])
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError as err:
            raise ReferenceError(f"singular KKT system: {err}") from err
        if not np.all(np.isfinite(sol)):
            raise ReferenceError("non-finite KKT solution")
        return sol[:nv], sol[nv:].reshape(-1, 2)

    def _soft_loop_forces(self, d):
        """Loop forces on the rods from MuJoCo's equality rows of efc_force, world (N, 2)."""
        import mujoco
        eq_type = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        efc_type = d.efc_type
        efc_id = d.efc_id
        out = np.empty((self.engine.n_cylinders, 2))
        for k, e in enumerate(self._eq):
            rows = np.flatnonzero((efc_type == eq_type) & (efc_id == e))
            if rows.size != 3:
                raise ReferenceError(f"equality loop_{k + 1} has {rows.size} constraint rows, "
                                     "expected 3 (is it active?)")
            out[k] = d.efc_force[rows[:2]]
        return out

    def _reactions_one(self, d, qacc, loop_force):
        """Reactions at one state from accelerations and loop forces on the rods."""
        n = self.engine.n_cylinders
        bodies = np.concatenate([self._rod_body, self._pis_body, [self._crank_body]])
        pts = d.xipos[bodies]
        jac, jdot = self._point_jacobians(d, pts, bodies)
        acc = (jac @ qacc + jdot @ d.qvel)[:, :2]          # CoM accelerations, world x, y
        a_rod, a_pis, a_crank = acc[:n], acc[n:2 * n], acc[2 * n]
        grav = np.asarray(self.model.opt.gravity[:2], dtype=float)   # the file's own gravity
        pin_w = -loop_force                                  # rod on piston, world
        # crank on rod (Newton on the rod: m a = crank pin + loop force + m g)
        cpin_w = self._m_rod[:, None] * (a_rod - grav) - loop_force
        to_cyl = self._to_cylinder
        pin = to_cyl(pin_w)
        a_pis_c = to_cyl(a_pis - grav)
        side = self._m_pis * a_pis_c[:, 1] - pin[:, 1]       # Newton on the piston, y
        tension = self._m_rod * np.sqrt((a_rod * a_rod).sum(axis=1))
        bearing = self._m_crank * (a_crank - grav) + cpin_w.sum(axis=0)
        axial = axial_component(loop_force, d.xanchor[self._rod_jnt, :2],
                                d.site_xpos[self._site1, :2])
        return pin, to_cyl(cpin_w), side, tension, bearing, axial
