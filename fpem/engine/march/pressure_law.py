"""The engine's gas forces at a held operating point as a force law
(:class:`PressureForceLaw`), and the FPEM mechanism driven by a force law
(:func:`simulate_law`) with the crank-angle scheme of :mod:`fpem.engine.march.integrator`.
"""

from __future__ import annotations

import array
import bisect
import math
import time as _time

import numpy as np

from fpem.definition import Engine
from fpem.engine.air import airpath
from fpem.engine.march.crank_grid import CrankGrid, cumint, segment_steps
from fpem.engine.commands.inputs import EngineInputs, EngineStallError, cycle_coordinate
from fpem.engine.params import EngineParams
from fpem.interfaces import Trajectory
from fpem.mechanism.forcelaw import CycleTable
from fpem.mechanism.phasing import FOUR_PI, firing_angles

__all__ = ["PressureForceLaw", "simulate_law"]


def _hermite_weights(u):
    """Cubic Hermite basis at ``u`` in [0, 1]: weights of (value, h slope) at the left node
    and (value, h slope) at the right node."""
    u2 = u * u
    u3 = u2 * u
    return 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2


class PressureForceLaw:
    """The engine's gas forces and crank torques as a :class:`fpem.mechanism.forcelaw.ForceLaw`.

    The operating point is held: manifold pressure ``P_man`` (and ``T_man``, spark, A/F)
    fixed, so the pressure of each cylinder is a function of the crank angle and of whether
    its current cycle burns (``inputs.misfire``, by :func:`fpem.engine.commands.inputs.cycle_index`).
    The crank torque is state dependent, ``-tau_fr(omega) - tau_L(t, omega)`` (eq. 4.23c).

    For speed at every RK stage of a reference simulator, the forces over one 720 deg cycle
    are tabulated from :meth:`CylinderPressureModel.piston_forces` at ``table_step_deg`` and
    interpolated by cubic Hermite polynomials (slopes from fourth-order central differences).
    The interpolation error against the model is measured on construction
    (:attr:`interpolation_error`, N); the FPEM side of a comparison evaluates the same law.

    Parameters
    ----------
    params : EngineParams
    inputs : EngineInputs
        Spark, A/F, load and misfire pattern (the throttle is not used).
    manifold_pressure : float
        Held ``P_man``, Pa.
    speed : float, optional
        Crank speed of the held operating point, rad/s: it sets the charge (``eta_v``), the
        spark of a map and the heat release (:meth:`EngineParams.piston_forces`); default
        the mean-value steady speed at the inputs' throttle.
    table_step_deg : float
        Table step, deg CA (must divide 720).
    """

    def __init__(self, params: EngineParams, inputs: EngineInputs, manifold_pressure: float,
                 speed: float | None = None, table_step_deg: float = 0.1):
        self.params, self.inputs = params, inputs
        self.engine = params.engine
        self.manifold_pressure = float(manifold_pressure)
        if speed is None:
            from fpem.engine.operating.steady import steady_state
            speed = steady_state(params, inputs).speed
        #: held crank speed of the charge, rad/s
        self.speed = float(speed)
        n = int(round(720.0 / table_step_deg))
        if abs(n * table_step_deg - 720.0) > 1e-9:
            raise ValueError(f"table_step_deg: {table_step_deg} must divide 720")
        self._n = n
        self._h = FOUR_PI / n
        th = self._h * np.arange(n)
        tables = []
        for fired in (True, False):
            f = params.piston_forces(inputs, th, np.full(n, self.manifold_pressure), fired,
                                     np.full(n, self.speed))
            # periodic fourth-order central slopes dF/dtheta
            d = (8.0 * (np.roll(f, -1, 0) - np.roll(f, 1, 0))
                 - (np.roll(f, -2, 0) - np.roll(f, 2, 0))) / (12.0 * self._h)
            nxt = np.roll(f, -1, 0)
            dn = np.roll(d, -1, 0)
            # rows: value, h*slope at node i; value, h*slope at node i+1 -> (n, 4, N)
            tables.append(np.stack([f, self._h * d, nxt, self._h * dn], axis=1))
        self._fired_table, self._misfired_table = tables
        # flat node-major copies, (n, N, 4) as plain doubles, for the one-state path
        self._fired_flat, self._misfired_flat = (
            array.array("d", t.transpose(0, 2, 1).ravel().tolist()) for t in tables)
        self._n_cyl = self.engine.n_cylinders
        self._healthy = inputs.misfire.is_healthy
        # measured interpolation error, off the nodes
        probe = np.random.default_rng(0).uniform(0.0, FOUR_PI, 4000)
        fired = inputs.misfire.fired(self.engine, probe) if not self._healthy else True
        exact = params.piston_forces(inputs, probe, np.full(probe.size, self.manifold_pressure),
                                     fired, np.full(probe.size, self.speed))
        #: largest |interpolated - model| force over 4000 random angles, N
        self.interpolation_error = float(np.max(np.abs(self.forces_at(probe) - exact)))
        #: largest |force| of the cycle, N
        self.peak_force = float(np.max(np.abs(self._fired_table[:, 0])))
        # scalar fast paths for the RK stages of the references (checked against the
        # vectorized functions they stand for)
        self._phi = [float(x) for x in firing_angles(self.engine)]
        self._misfire_events = set(inputs.misfire.events)
        self._misfire_persistent = set(inputs.misfire.persistent)
        self._scalar_torque = self._scalar_torque_terms(params, inputs)

    @staticmethod
    def _scalar_torque_terms(params: EngineParams, inputs: EngineInputs):
        """The terms of :meth:`crank_torque`'s scalar path, or None when the load is a
        callable of the inputs (then the vectorized function is called).

        ``(scale, fmep, xp, fp)``: friction ``tanh(omega / omega_s) scale fmep(|omega|)``
        with ``scale = V_d / (4 pi)`` and the fmep polynomial highest order first; the load
        a table ``(xp, fp)`` in speed (constant beyond it; one point for a constant load).
        Checked on construction against :meth:`EngineParams.crank_side_torque` over
        +-1.2 x the friction speed range (1e-12 relative; None if they differ).
        """
        if inputs.load_torque is not None and callable(inputs.load_torque):
            return None
        if inputs.load_torque is not None:
            xp, fp = (0.0,), (float(inputs.load_torque),)
        elif params.load.speed_points is None:
            xp, fp = (0.0,), (float(params.load.torque),)
        else:
            xp = tuple(float(x) for x in params.load.speed_points)
            fp = tuple(float(x) for x in params.load.torque_points)
        terms = (params.displacement / FOUR_PI,
                 tuple(float(c) for c in params.friction.coefficients[::-1]), xp, fp)
        top = 1.2 * params.friction.max_speed
        w = np.concatenate([np.linspace(-top, top, 401), np.asarray(xp), [0.0, 1e-3, -1e-3]])
        exact = params.crank_side_torque(inputs, 0.0, w)
        fast = np.array([_torque_from_terms(terms, float(x)) for x in w])
        if np.max(np.abs(fast - exact)) > 1e-12 * max(1.0, float(np.max(np.abs(exact)))):
            return None
        return terms

    def _row_sums(self, flat, i: int, w0: float, w1: float, w2: float, w3: float) -> list:
        """``sum_k w_k table[i, k, c]`` for each cylinder ``c`` from a flat node-major table."""
        out = []
        j = 4 * self._n_cyl * i
        for _ in range(self._n_cyl):
            out.append(w0 * flat[j] + w1 * flat[j + 1] + w2 * flat[j + 2] + w3 * flat[j + 3])
            j += 4
        return out

    def _fired_scalar(self, theta: float) -> list[bool]:
        out = []
        for b, phi in enumerate(self._phi):
            if (b + 1) in self._misfire_persistent:
                out.append(False)
                continue
            k = math.floor(cycle_coordinate(theta, phi))
            out.append((b + 1, k) not in self._misfire_events)
        return out

    def forces_at(self, theta) -> np.ndarray:
        """Interpolated gas forces, N, shape (..., N) (``theta`` any shape)."""
        theta = np.asarray(theta, dtype=float)
        x = np.mod(theta, FOUR_PI) / self._h
        i = np.minimum(x.astype(int), self._n - 1)
        wts = np.stack(_hermite_weights(x - i), axis=-1)          # (..., 4)
        val = np.einsum("...k,...kn->...n", wts, self._fired_table[i])
        if self._healthy:
            return val
        mis = np.einsum("...k,...kn->...n", wts, self._misfired_table[i])
        return np.where(self.inputs.misfire.fired(self.engine, theta), val, mis)

    def piston_forces(self, t, theta, omega):
        """Gas force on each piston, N, shape (N,) (or (..., N) for array ``theta``)."""
        if isinstance(theta, float) or np.ndim(theta) == 0:
            # one state (every RK stage of a reference): the same Hermite sum as forces_at
            # in plain floats (numpy's per-call overhead on 4 x N numbers dominates)
            x = (float(theta) % FOUR_PI) / self._h
            i = min(int(x), self._n - 1)
            w0, w1, w2, w3 = _hermite_weights(x - i)
            val = self._row_sums(self._fired_flat, i, w0, w1, w2, w3)
            if not self._healthy:
                fired = self._fired_scalar(float(theta))
                if not all(fired):
                    mis = self._row_sums(self._misfired_flat, i, w0, w1, w2, w3)
                    val = [v if f else m for v, m, f in zip(val, mis, fired)]
            return np.array(val)
        return self.forces_at(theta)

    def cycle_table(self):
        """The law as a :class:`fpem.mechanism.forcelaw.CycleTable` (the compiled RK4), or
        None when the load is a callable of the inputs.

        The fired table, and with a misfire pattern the motored one with the firing angles
        and the pattern; friction ``tanh(omega / omega_s) V_d fmep(|omega|) / (4 pi)``
        (eq. 4.23b) as the table's polynomial, scale and sign speed; the load constant or
        its speed table.  The terms are those of the one-state :meth:`crank_torque`, in its
        order of operations; the table's torque is checked against
        :meth:`EngineParams.crank_side_torque` over +-1.2 x the friction speed range and at
        the load table's points (None if they differ by more than 1e-12 relative).
        """
        params, inputs = self.params, self.inputs
        terms = self._scalar_torque
        if terms is None:
            return None
        scale, fmep_poly, xp, fp = terms
        load = dict(load=fp[0]) if len(xp) == 1 else \
            dict(load_speeds=np.array(xp), load_torques=np.array(fp))
        misfire = {} if self._healthy else dict(
            motored_table=self._misfired_table, firing_angles=np.array(self._phi),
            never_fires=tuple(sorted(self._misfire_persistent)),
            misfire_events=tuple(sorted(self._misfire_events)))
        law = CycleTable(self._fired_table, np.array(fmep_poly), torque_scale=scale,
                         sign_speed=float(airpath.FRICTION_SIGN_SPEED), **load, **misfire)
        top = 1.2 * params.friction.max_speed
        w = np.concatenate([np.linspace(-top, top, 401), np.asarray(xp), [0.0, 1e-3, -1e-3]])
        exact = params.crank_side_torque(inputs, 0.0, w)
        if np.max(np.abs(law.torque(w) - exact)) > 1e-12 * max(1.0, float(np.max(np.abs(exact)))):
            return None
        return law

    def crank_torque(self, t, theta, omega):
        """``-tau_fr(omega) - tau_L(t, omega)``, N m."""
        if self._scalar_torque is not None and (isinstance(omega, float)
                                                or np.ndim(omega) == 0):
            return _torque_from_terms(self._scalar_torque, float(omega))
        val = self.params.crank_side_torque(self.inputs, t, omega)
        return float(val) if np.ndim(val) == 0 else val


def _torque_from_terms(terms, w: float) -> float:
    """``-tau_fr(w) - tau_L(w)`` at one speed from :meth:`PressureForceLaw._scalar_torque_terms`
    (eq. 4.23b-c; the load interpolated like :func:`numpy.interp`)."""
    scale, poly, xp, fp = terms
    a = abs(w)
    fmep = 0.0
    for c in poly:
        fmep = fmep * a + c
    friction = math.tanh(w / airpath.FRICTION_SIGN_SPEED) * scale * fmep
    if w <= xp[0]:
        load = fp[0]
    elif w >= xp[-1]:
        load = fp[-1]
    else:
        j = bisect.bisect_right(xp, w) - 1
        load = fp[j] + (w - xp[j]) * (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return -friction - load


def simulate_law(engine: Engine, law, theta0: float, omega0: float, t_end: float, *,
                 step_deg: float = 0.25, segment_deg: float = 720.0, rtol: float = 1e-12,
                 max_sweeps: int = 60, min_speed: float = 2.0) -> Trajectory:
    """The FPEM mechanism driven by a force law, with the crank-angle integrator.

    The same scheme as :func:`fpem.engine.march.integrator.simulate_engine` with the states
    ``[t, E]`` only: ``dE/dtheta = tau(t, theta, omega) - sum_b F_b(t, theta, omega)
    s_b'(theta)``.  The law must accept arrays (``PressureForceLaw`` does).  Returns a
    :class:`fpem.interfaces.Trajectory` at the grid nodes (``loop_gap`` 0).

    Raises
    ------
    EngineStallError
        The speed fell below ``min_speed`` (its ``time`` says when).
    """
    wall0 = _time.perf_counter()
    grid = CrankGrid(engine, theta0, step_deg)
    seg_full = segment_steps(segment_deg, step_deg)
    seg_min = max(4, int(round(5.0 / step_deg)))     # shortest segment tried: ~5 deg CA
    h = grid.h
    t0, e0, i0 = 0.0, 0.5 * grid.inertia[0] * omega0 ** 2, 0
    out_t, out_th, out_w, out_e = [], [], [], []
    prev = None
    seg_n, halvings = seg_full, 0
    while True:
        idx = i0 + np.arange(seg_n + 1)
        theta = grid.theta(idx)
        jj = idx % grid.n
        inertia = grid.inertia[jj]
        s1 = grid.ratio[jj]
        if prev is None or prev[0].size != seg_n + 1:
            y_e = e0 * inertia / inertia[0]
            y_t = t0 + (theta - theta[0]) * np.sqrt(inertia / (2.0 * e0))
        else:
            y_t, y_e = t0 + prev[0], e0 + prev[1]
        swept = _law_sweeps(law, theta, inertia, s1, (t0, e0), (y_t, y_e), h, t_end, rtol,
                            max_sweeps, min_speed, may_stall=seg_n <= seg_min,
                            gravity=None if grid.gravity_torque is None
                            else grid.gravity_torque[jj])
        if swept is None:
            # the sweeps contract by about (d tau/d omega) * segment / (J omega): slow speeds
            # (a light engine after a misfire) need shorter segments; halve and retry
            if seg_n <= seg_min:
                raise RuntimeError(f"simulate_law: no convergence at t = {t0:.4f} s even on "
                                   f"{seg_n * step_deg:g} deg CA segments")
            seg_n = max(seg_min, seg_n // 2)
            halvings += 1
            prev = None
            continue
        y_t, y_e, w_new = swept
        done = y_t[-1] >= t_end
        keep = slice(0, int(np.searchsorted(y_t, t_end, side="right"))) if done \
            else slice(0, seg_n)
        out_t.append(y_t[keep]); out_th.append(theta[keep])
        out_w.append(w_new[keep]); out_e.append(y_e[keep])
        if done:
            break
        prev = (y_t - y_t[0], y_e - y_e[0])
        t0, e0 = y_t[-1], y_e[-1]
        i0 += seg_n
        if seg_n < seg_full:                       # try longer segments again
            seg_n = min(seg_full, 2 * seg_n)
    cat = lambda v: np.concatenate(v)
    return Trajectory(time=cat(out_t), theta=cat(out_th), omega=cat(out_w),
                      loop_gap=np.zeros(sum(a.size for a in out_t)), energy=cat(out_e),
                      info=dict(integrator="fpem crank-angle segments", step_deg=step_deg,
                                rtol=rtol, segment_halvings=halvings,
                                wall_time_s=_time.perf_counter() - wall0))


def _law_sweeps(law, theta, inertia, s1, start, guess, h, t_end, rtol, max_sweeps, min_speed,
                may_stall, gravity=None):
    """Fixed-point sweeps of :func:`simulate_law` on one segment.

    ``start = (t0, E0)``, ``guess = (t, E)`` at the nodes.  Returns the converged
    ``(t, E, omega)``, or None when the sweeps do not converge (or the speed falls below
    ``min_speed`` before ``t_end`` and ``may_stall`` is false: the caller retries shorter).
    Raises EngineStallError when it does and ``may_stall`` is true.  ``gravity``: the
    weights' generalized force at the nodes (``CrankGrid.gravity_torque``), or None.
    """
    t0, e0 = start
    y_t, y_e = guess
    e_min = 0.5 * inertia * min_speed ** 2
    for sweep in range(max_sweeps):
        # an extrapolated first guess may dip below zero energy: floor it at min_speed
        w = np.sqrt(np.maximum(2.0 * y_e / inertia, min_speed ** 2))
        f = np.asarray(law.piston_forces(y_t, theta, w), dtype=float)
        tau = np.asarray(law.crank_torque(y_t, theta, w), dtype=float)
        if gravity is not None:
            tau = tau + gravity
        e_new = e0 + cumint(tau - (f * s1).sum(1), h)
        low = e_new <= e_min
        if np.any(low):
            k = int(np.argmax(low))
            if y_t[k] <= t_end and may_stall:
                raise EngineStallError(f"the mechanism stalled: speed below {min_speed} "
                                       f"rad/s near t = {y_t[k]:.4f} s", time=float(y_t[k]),
                                       min_speed=min_speed)
            e_new = np.maximum(e_new, e_min)       # past t_end, or retried shorter
        w_new = np.sqrt(2.0 * e_new / inertia)
        t_new = t0 + cumint(1.0 / w_new, h)
        err = max(float(np.max(np.abs(w_new - w) / w_new)),
                  float(np.max(np.abs(t_new - y_t))) / (t_new[-1] - t0))
        y_t, y_e = t_new, e_new
        if err < rtol and not np.any(low & (y_t <= t_end)):
            return y_t, y_e, w_new
    return None
