"""Time simulation of the reduced mechanism, ``theta'' = crank_acceleration(theta, omega, law)``.

State ``x = [theta (rad), omega (rad/s)]``.  Two integrators:

- :func:`simulate_mechanism`: scipy ``solve_ivp`` (DOP853 by default) with tight tolerances,
  the reference trajectory the rigid-body engines are compared with;
- :func:`simulate_mechanism_rk4`: classical RK4 at a fixed step, the same scheme the
  references use, for like-for-like timing.

The force law is evaluated at every stage at that stage's state.  Results are
:class:`fpem.interfaces.Trajectory` (loop gap 0: the reduced model has no loops to open).
"""

from __future__ import annotations

import math
import time as _time

import numpy as np
from scipy.integrate import solve_ivp

from fpem.definition import Engine
from fpem.interfaces import ForceLaw
from fpem.mechanism import tables
from fpem.mechanism.closed_form import crank_acceleration, kinetic_energy, potential_energy
from fpem.interfaces import Trajectory

__all__ = ["simulate_mechanism", "simulate_mechanism_rk4", "mechanism_rhs"]


def mechanism_rhs(engine: Engine, law: ForceLaw):
    """The right-hand side ``rhs(t, x) -> [omega, theta'']`` for ``x = [theta, omega]``."""
    def rhs(t, x):
        theta, omega = float(x[0]), float(x[1])
        alpha = crank_acceleration(engine, theta, omega, law.crank_torque(t, theta, omega),
                                   law.piston_forces(t, theta, omega))
        return np.array([omega, float(alpha)])
    return rhs


def simulate_mechanism(engine: Engine, law: ForceLaw, theta0: float, omega0: float,
                       t_end: float, *, t_eval=None, rtol: float = 1e-13, atol: float = 1e-13,
                       method: str = "DOP853", max_step: float = np.inf) -> Trajectory:
    """Integrate the reduced mechanism with an adaptive high-order method.

    Parameters
    ----------
    engine : Engine
    law : ForceLaw
    theta0, omega0 : float
        Initial crank angle (rad) and speed (rad/s).
    t_end : float
        Duration, s.
    t_eval : array_like, optional
        Output times (default: 1001 evenly spaced).
    rtol, atol : float
        solve_ivp tolerances.  Measured on the I4, 1 s at 3000 rpm: 1e-12 leaves 9e-10 rad
        against a 1e-14 run, 1e-13 about 1e-10 rad (the default, below Pinocchio's RK4
        error at dt = 1e-5).
    method : str
        solve_ivp method.
    max_step : float
        Largest step, s; set it below the shortest feature of a discontinuous force law.
    """
    if t_eval is None:
        t_eval = np.linspace(0.0, t_end, 1001)
    t_eval = np.asarray(t_eval, dtype=float)
    start = _time.perf_counter()
    sol = solve_ivp(mechanism_rhs(engine, law), (0.0, t_end), [theta0, omega0], method=method,
                    t_eval=t_eval, rtol=rtol, atol=atol, max_step=max_step)
    wall = _time.perf_counter() - start
    if not sol.success:
        raise RuntimeError(f"FPEM integration failed: {sol.message}")
    theta, omega = sol.y
    return Trajectory(time=sol.t, theta=theta, omega=omega, loop_gap=np.zeros_like(theta),
                      energy=kinetic_energy(engine, theta, omega) + potential_energy(engine, theta),
                      info={"integrator": method, "rtol": rtol, "atol": atol,
                            "evaluations": int(sol.nfev), "wall_time_s": wall})


def simulate_mechanism_rk4(engine: Engine, law: ForceLaw, theta0: float, omega0: float,
                           t_end: float, dt: float = 1e-5, record_every: int = 1,
                           compiled: bool | None = None) -> Trajectory:
    """Integrate the reduced mechanism with classical RK4 at a fixed step ``dt`` (s).

    When the law offers ``cycle_table()`` (:class:`fpem.mechanism.forcelaw.CycleTable`) the
    whole loop runs compiled (:func:`fpem.mechanism.rk4_kernel.rk4_table`, the same stages and
    updates, the law evaluated from its table); otherwise, or with ``compiled=False``, in
    Python with the one-state :func:`crank_acceleration` and the law's methods.
    ``info["loop"]`` says which ran.
    """
    n = int(round(t_end / dt))
    table = getattr(law, "cycle_table", None)
    table = table() if table is not None and compiled is not False \
        and tables.compiled_enabled() else None
    if table is not None:
        return _rk4_compiled(engine, table, theta0, omega0, n, dt, record_every)
    forces, torque = law.piston_forces, law.crank_torque

    def acc(t, th, w):   # plain floats: the one-state path of crank_acceleration
        return float(crank_acceleration(engine, th, w, torque(t, th, w), forces(t, th, w)))

    th, w = float(theta0), float(omega0)
    times, thetas, omegas = [0.0], [th], [w]
    start = _time.perf_counter()
    t = 0.0
    h2, h6 = dt / 2.0, dt / 6.0
    for k in range(1, n + 1):
        a1 = acc(t, th, w)
        w2 = w + h2 * a1
        a2 = acc(t + h2, th + h2 * w, w2)
        w3 = w + h2 * a2
        a3 = acc(t + h2, th + h2 * w2, w3)
        w4 = w + dt * a3
        a4 = acc(t + dt, th + dt * w3, w4)
        th += h6 * (w + 2.0 * w2 + 2.0 * w3 + w4)
        w += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        t = k * dt
        if not (math.isfinite(th) and math.isfinite(w)):
            raise RuntimeError(f"FPEM RK4 integration diverged at t = {t:g} s")
        if k % record_every == 0 or k == n:
            times.append(t)
            thetas.append(th)
            omegas.append(w)
    wall = _time.perf_counter() - start
    theta, omega = np.array(thetas), np.array(omegas)
    return Trajectory(time=np.array(times), theta=theta, omega=omega,
                      loop_gap=np.zeros_like(theta),
                      energy=kinetic_energy(engine, theta, omega) + potential_energy(engine, theta),
                      info={"integrator": "RK4", "dt": dt, "wall_time_s": wall,
                            "steps": n, "loop": "python"})


def _rk4_compiled(engine: Engine, law: "CycleTable", theta0, omega0, n, dt, record_every):
    from fpem.mechanism import rk4_kernel
    n_cyl = engine.n_cylinders
    if law.table.shape[2] != n_cyl:
        raise ValueError(f"cycle_table: table must have shape (n, 4, {n_cyl}), "
                         f"got {law.table.shape}")
    misfire = law.motored_table is not None
    never = np.zeros(n_cyl, dtype=np.int64)
    never[[c - 1 for c in law.never_fires]] = 1
    events = np.array([(c - 1, k) for c, k in law.misfire_events], dtype=np.int64)
    law_f = (law.table, law.motored_table if misfire else np.empty((0, 4, n_cyl)),
             law.firing_angles if misfire else np.zeros(n_cyl))
    law_i = (never, events.reshape(-1, 2))
    none = np.empty(0)
    law_t = (law.torque_poly, float(law.torque_scale), float(law.sign_speed),
             float(law.load), none if law.load_speeds is None else law.load_speeds,
             none if law.load_torques is None else law.load_torques)
    out = np.empty((3, n // record_every + 2))
    start = _time.perf_counter()
    rows = rk4_kernel.rk4_table(float(theta0), float(omega0), n, float(dt),
                                int(record_every), tables.compiled_tables(engine)["table"],
                                law_f, law_i, law_t, out)
    wall = _time.perf_counter() - start
    if rows < 0:
        raise RuntimeError(f"FPEM RK4 integration diverged at t = {-rows * dt:g} s")
    t, theta, omega = (np.array(x[:rows]) for x in out)
    return Trajectory(time=t, theta=theta, omega=omega, loop_gap=np.zeros_like(theta),
                      energy=kinetic_energy(engine, theta, omega) + potential_energy(engine, theta),
                      info={"integrator": "RK4", "dt": dt, "wall_time_s": wall,
                            "steps": n, "loop": "compiled"})
