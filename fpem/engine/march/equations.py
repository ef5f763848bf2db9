"""The state vector and right-hand side of the whole-engine model: air path, fuel film,
cylinder pressure and the reduced mechanism.

The engine model of the thesis (eq. 4.22 with the fuel film of section 3.3.1 and the
torques of eq. 4.23) has one state vector and one right-hand side:

    x = [P_man, theta, omega, m_ff]

    ======  ============  =====  ===================================================
    index   name          unit   equation
    ======  ============  =====  ===================================================
    0       P_man         Pa     dP_man/dt = (T_amb gamma R / V_man)(m_ai - m_ao)
                                 (eqs. 3.21-3.23, 4.22a; :mod:`fpem.engine.air.airpath`)
    1       theta         rad    dtheta/dt = omega (eq. 4.22b)
    2       omega         rad/s  domega/dt = f + g_tau tau_N + sum_b g_b F_b (4.22c)
    3       m_ff          kg     dm_ff/dt = eps m_fi - m_ff / tau_f (fuel film)
    ======  ============  =====  ===================================================

``rhs(t, x, inputs, params)`` returns ``dx/dt`` for this layout; ``params.realization``
(:mod:`fpem.engine.params`) selects the torque production.  The cylinders' charge here is
the quasi-steady one of the current state (:mod:`fpem.engine.params`); the crank-angle
integrator (:mod:`fpem.engine.march.integrator`) solves the same equations with that charge when
called with ``charge="quasi-steady"`` and, by default, with the charge each cylinder traps
from the port flow of its induction interval (air conserved).
"""

from __future__ import annotations

import numpy as np

from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.params import EngineParams
from fpem.mechanism.closed_form import crank_acceleration

__all__ = ["STATE_NAMES", "rhs"]

#: Names of the state components, in the order of the state vector (module docstring).
STATE_NAMES = ("manifold_pressure", "crank_angle", "speed", "fuel_film")


def rhs(t, x, inputs: EngineInputs, params: EngineParams) -> np.ndarray:
    """Time derivative of the engine state (layout in the module docstring).

    Parameters
    ----------
    t : float or array_like, shape (...)
        Time, s.
    x : array_like, shape (4,) or (4, ...)
        ``[P_man (Pa), theta (rad), omega (rad/s), m_ff (kg)]``.
    inputs : EngineInputs
    params : EngineParams
        Its ``realization`` selects the torque production.

    Returns
    -------
    ndarray, shape of ``x``
        ``[dP_man/dt, omega, domega/dt, dm_ff/dt]``.
    """
    x = np.asarray(x, dtype=float)
    p_man, theta, omega, m_ff = x[0], x[1], x[2], x[3]
    dp, dm, _, _ = params.air_and_fuel(inputs, t, p_man, omega, m_ff)
    tau = params.crank_side_torque(inputs, t, omega)
    fired = inputs.misfire.fired(params.engine, theta)
    if params.realization == "b":
        forces = params.piston_forces(inputs, theta, p_man, fired, omega, t)
        alpha = crank_acceleration(params.engine, theta, omega, tau, forces)
    else:
        ti, tp = params.indicated_torques(inputs, p_man, fired, omega, t)
        if params.realization == "mvem":
            alpha = (ti - tp + tau) / params.mean_inertia
        else:
            alpha = crank_acceleration(params.engine, theta, omega, ti - tp + tau,
                                       np.zeros(np.shape(theta) + (params.engine.n_cylinders,)))
    return np.stack([np.broadcast_to(dp, np.shape(theta)), np.asarray(omega, float),
                     np.asarray(alpha, float), np.broadcast_to(dm, np.shape(theta))])
