"""Linear models of the engine for controller design, and the analytic Jacobian of the FPEM.

:func:`rhs_jacobian` is the instantaneous Jacobian ``(d f/d x, d f/d u)`` of the FPEM
right-hand side (:func:`fpem.engine.rhs`, realization ``"b"``) at any state, in closed form:

* the reduced mechanism ``omega' = (tau - sum_b F_b s_b' - J'/2 omega^2) / J`` (eq. 4.17 with
  the effective inertia ``J`` of :mod:`fpem.mechanism.closed_form`), whose crank-angle
  derivative needs ``s_b''`` and ``J''``: the velocity ratios of the closed form are
  differentiated once more here (third derivatives of the crank-rod-piston kinematics);
* the cylinder-pressure model (Eriksson-Andersson, :mod:`fpem.engine.cylinder.combustion`)
  differentiated in crank angle (polytropes ``d p/d theta = -k p V'/V``, Wiebe burn rate,
  raised-cosine blends), in ``P_man`` (the model is proportional to ``P_man`` in the closed
  part) and in spark advance (the Wiebe start);
* the air path, fuel film and friction polynomials (eqs. 3.21-3.23, 4.23).

It is checked against central finite differences of :func:`fpem.engine.rhs` in the tests.

:func:`linear_model` / :func:`linearize` give a ``control.StateSpace`` from
``(throttle_deg, spark_advance_deg, load_torque)`` to ``(crank_speed, manifold_pressure)``
(both cycle means) with states ``(manifold_pressure, speed)``:

``model="mvem"``
    ``control.linearize`` of the MVEM realization (:func:`fpem.control.engine_system`) at
    its equilibrium; the crank angle and the fuel film do not feed back in the MVEM, so the
    model keeps ``P_man`` and ``omega`` (checked: their columns of ``A`` are zero).
``model="fpem"`` (cycle-mean linearisation)
    The FPEM has no equilibrium: at constant inputs it settles on a periodic orbit in the
    crank angle.  Its *cycle map* takes the state ``y = (P_man, omega)`` at crank angle
    ``theta_0 = 0`` to the state one 720 deg cycle later, and gives the cycle's duration
    ``T`` and its means ``omega_mean = 4 pi / T`` and ``P_mean = (1/T) int P_man dt``.  The
    orbit is the map's fixed point (Newton); the throttle is adjusted until its mean speed
    is the requested one.  Central differences of the map (each evaluation one cycle of
    :func:`fpem.engine.simulate_engine` on a 0.5 deg CA grid) give the per-cycle
    discrete model ``y_{k+1} = Phi y_k + Gamma u_k``, ``mean_k = C_d y_k + D_d u_k``
    (inputs held over the cycle).  Its continuous-time equivalent is
    ``A = logm(Phi) / T0``, ``B = (Phi - I)^-1 A Gamma`` (zero-order hold inverted: the
    state at the cycle ends is the map's), ``C = C_d M^-1`` with
    ``M = A^-1 (Phi - I) / T0`` and ``D = D_d - C A^-1 (A^-1 (Phi - I) - T0 I) B / T0``: for
    inputs held over each cycle the mean of its outputs over every cycle equals the map's
    cycle mean exactly, and its DC gains are the map's.  The per-cycle model itself is ``LinearModel.cycle_map``
    (discrete, ``dt = T0``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fpem.control.systems import (INPUT_NAMES, engine_params, engine_spark, engine_system,
                                  operating_point)
from fpem.engine.air import airpath
from fpem.engine.cylinder.combustion_params import combustion_efficiency, wiebe_parameters
from fpem.engine.commands.inputs import EngineInputs, MisfirePattern
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["rhs_jacobian", "kinematic_derivatives", "pressure_derivatives", "LinearModel",
           "linear_model", "linearize", "LINEAR_OUTPUTS", "LINEAR_STATES"]

#: Outputs of the linear models (cycle means).
LINEAR_OUTPUTS = ("crank_speed", "manifold_pressure")
#: States of the linear models.
LINEAR_STATES = ("manifold_pressure", "speed")
_TWO_PI = 2.0 * math.pi
_DEG = math.pi / 180.0


# --------------------------------------------------------------------------- kinematics

def kinematic_derivatives(engine, theta: float):
    """``J, J', J''`` (kg m^2 per rad^k) and ``s', s''`` per cylinder (m/rad^k) at ``theta``.

    The closed form of :mod:`fpem.mechanism.closed_form` (``u = e - r sin a``,
    ``c = sqrt(l^2 - u^2)``, ``s = r cos a + c``, ``phi = asin(u/l)``, CoM
    ``G = (r cos a + k c, r sin a + k u)``) differentiated to third order in the crank-pin
    angle ``a = theta + pin_phase``: ``c''' = -(3 u' u'' + u u''' + 3 c' c'') / c``,
    ``phi''' = (u''' - 2 phi'' c' - phi' c'') / c``.
    """
    a = engine.arrays
    r, k = float(a.radius), a.rod_com
    ang = theta + a.pin_phase
    sa, ca = np.sin(ang), np.cos(ang)
    u = a.pin_offset - r * sa
    u1, u2, u3 = -r * ca, r * sa, r * ca
    c = np.sqrt(a.rod_length ** 2 - u * u)
    c1 = -u * u1 / c
    c2 = -(u1 * u1 + u * u2 + c1 * c1) / c
    c3 = -(3.0 * u1 * u2 + u * u3 + 3.0 * c1 * c2) / c
    s1, s2, s3 = -r * sa + c1, -r * ca + c2, r * sa + c3
    p1 = u1 / c
    p2 = (u2 - p1 * c1) / c
    p3 = (u3 - 2.0 * p2 * c1 - p1 * c2) / c
    gx1, gx2, gx3 = -r * sa + k * c1, -r * ca + k * c2, r * sa + k * c3
    gy1, gy2, gy3 = (1 - k) * r * ca, -(1 - k) * r * sa, -(1 - k) * r * ca
    mp, mr, ir = a.piston_mass, a.rod_mass, a.rod_inertia
    j = engine.crankshaft.inertia + np.sum(mp * s1 ** 2 + mr * (gx1 ** 2 + gy1 ** 2)
                                           + ir * p1 ** 2)
    j1 = 2.0 * np.sum(mp * s1 * s2 + mr * (gx1 * gx2 + gy1 * gy2) + ir * p1 * p2)
    j2 = 2.0 * np.sum(mp * (s2 ** 2 + s1 * s3) + mr * (gx2 ** 2 + gx1 * gx3 + gy2 ** 2
                                                       + gy1 * gy3) + ir * (p2 ** 2 + p1 * p3))
    return float(j), float(j1), float(j2), s1, s2


# --------------------------------------------------------------------------- pressure

def pressure_derivatives(model, theta: float, manifold_pressure: float,
                         manifold_temperature: float, spark_advance_deg: float,
                         air_fuel_ratio: float | None, fired, s1, rise=None):
    """Cylinder pressure and its derivatives, each shape (N,).

    Returns ``p`` (Pa), ``dp/dtheta`` (Pa/rad), ``dp/dP_man`` (-) and
    ``dp/dspark_advance_deg`` (Pa/deg) of :class:`fpem.engine.cylinder.combustion.CylinderPressureModel`
    at one crank angle; ``s1`` is each piston's ``s'`` (so ``V' = -A_p s'``).

    With ``rise = (Y, dY/dP_man, dY/domega, dY/dspark_advance_deg)`` (each shape (N,)) the
    burn's pressure rise is the engine model's quasi-steady charge
    (:meth:`fpem.engine.params.EngineParams.quasi_steady_rise`, ``p_3 = P_man R_c + Y``)
    and a fifth array ``dp/domega`` is returned.
    """
    par = model.parameters
    p_man = float(manifold_pressure)
    fired = np.broadcast_to(np.asarray(fired, dtype=bool), (model.n_cylinders,))
    kc, ke = par.polytropic_compression, par.polytropic_expansion
    ivc, evo = par.ivc_deg * _DEG, par.evo_deg * _DEG
    ivo = (par.ivo_deg if par.ivo_deg > par.evo_deg else par.ivo_deg + 720.0) * _DEG
    evc, bd = par.evc_unwrapped_deg * _DEG, par.blowdown_deg * _DEG
    theta_c = par.combustion_angle_deg * _DEG
    wa, wm, total = wiebe_parameters(par.burn_delay_deg, par.burn_duration_deg)
    total *= _DEG
    afr = par.air_fuel_ratio if air_fuel_ratio is None else air_fuel_ratio
    lam = afr / par.stoichiometric_afr
    x_r = par.residual_fraction
    t_ivc = (1 - x_r) * manifold_temperature + x_r * par.residual_temperature
    delta_t = ((1 - x_r) * par.heating_value * combustion_efficiency(lam, par.combustion_efficiency)
               / ((lam * par.stoichiometric_afr + 1.0) * par.cv))
    soc = -spark_advance_deg * _DEG
    p_exh = par.exhaust_pressure

    psi = model.cycle_angle(theta)
    u = ivc + np.mod(psi - ivc, FOUR_PI)
    vol = model.volume(theta)
    dvol = -model.piston_area * s1
    comp_c = (model.volume_ivc / model.volume_combustion) ** kc
    t_c = t_ivc * comp_c ** ((kc - 1.0) / kc)
    if rise is None:
        p3 = p_man * comp_c * (t_c + np.where(fired, delta_t, 0.0)) / t_c
    else:
        y, dy_p, dy_w, dy_s = (np.where(fired, np.asarray(v, dtype=float), 0.0) for v in rise)
        p3 = p_man * comp_c + y
    p_c = p_man * (model.volume_ivc / vol) ** kc
    r_e = (model.volume_combustion / vol) ** ke
    p_e = p3 * r_e
    dp_c, dp_e = -kc * p_c * dvol / vol, -ke * p_e * dvol / vol
    x = np.maximum(u - soc, 0.0) / total
    ex = np.exp(-wa * x ** (wm + 1.0))
    rate = np.where(x > 0, wa * (wm + 1.0) * x ** wm * ex / total, 0.0)   # d x_b / d theta
    x_b = np.where(fired, 1.0 - ex, 0.0)      # a misfire stays on the compression polytrope
    rate = np.where(fired, rate, 0.0)
    p_cl = p_c + x_b * (p_e - p_c)
    dp_cl = dp_c + rate * (p_e - p_c) + x_b * (dp_e - dp_c)
    dp_cl_spark = rate * _DEG * (p_e - p_c)          # d soc / d advance = -pi/180
    phase_bd = np.clip((u - evo) / bd, 0.0, 1.0)
    w_bd = 0.5 * (1.0 + np.cos(np.pi * phase_bd))
    dw_bd = np.where((phase_bd > 0) & (phase_bd < 1), -0.5 * np.pi * np.sin(np.pi * phase_bd) / bd,
                     0.0)
    phase_ov = np.clip((u - ivo) / (evc - ivo), 0.0, 1.0)
    w_ov = 0.5 * (1.0 - np.cos(np.pi * phase_ov))
    dw_ov = np.where((phase_ov > 0) & (phase_ov < 1),
                     0.5 * np.pi * np.sin(np.pi * phase_ov) / (evc - ivo), 0.0)
    closed = u <= evo + bd
    p = np.where(closed, p_exh + w_bd * (p_cl - p_exh), p_exh + w_ov * (p_man - p_exh))
    dp_theta = np.where(closed, dw_bd * (p_cl - p_exh) + w_bd * dp_cl, dw_ov * (p_man - p_exh))
    if rise is None:
        dp_pman = np.where(closed, w_bd * p_cl / p_man, w_ov)
        dp_spark = np.where(closed, w_bd * dp_cl_spark, 0.0)
        return p, dp_theta, dp_pman, dp_spark
    dcl_pman = (1.0 - x_b) * p_c / p_man + x_b * (comp_c + dy_p) * r_e
    dp_pman = np.where(closed, w_bd * dcl_pman, w_ov)
    dp_spark = np.where(closed, w_bd * (dp_cl_spark + x_b * r_e * dy_s), 0.0)
    dp_omega = np.where(closed, w_bd * x_b * r_e * dy_w, 0.0)
    return p, dp_theta, dp_pman, dp_spark, dp_omega


# --------------------------------------------------------------------------- Jacobian

def rhs_jacobian(params: EngineParams, x, u, *, misfire: MisfirePattern | None = None,
                 air_fuel_ratio: float | None = None):
    """Analytic Jacobian of the FPEM right-hand side (realization b) at one state.

    Parameters
    ----------
    params : EngineParams
        Realization ``"b"``.
    x : array_like, shape (4,)
        ``[P_man (Pa), theta (rad), omega (rad/s), m_ff (kg)]``.
    u : array_like, shape (3,)
        ``[throttle_deg, spark_advance_deg, load_torque]`` (as :func:`engine_system`).
    misfire : MisfirePattern, optional
    air_fuel_ratio : float, optional

    Returns
    -------
    A : ndarray, shape (4, 4)
        ``d(dx/dt)/dx``.
    B : ndarray, shape (4, 3)
        ``d(dx/dt)/du`` (per deg for the angles, per N m for the load).
    """
    if params.realization != "b":
        raise ValueError(f"realization: the analytic Jacobian is the FPEM's (b), got "
                         f"{params.realization!r}")
    p_man, theta, omega, _ = (float(v) for v in x)
    thr, spark, load = (float(v) for v in u)
    misfire = MisfirePattern() if misfire is None else misfire
    A, B = np.zeros((4, 4)), np.zeros((4, 3))
    _air_and_fuel_rows(params, p_man, omega, thr, A, B)
    A[1, 2] = 1.0                                      # d(theta)/dt = omega
    _crank_row(params, p_man, theta, omega, spark, load, misfire, air_fuel_ratio, A, B)
    return A, B


def _air_and_fuel_rows(params: EngineParams, p_man: float, omega: float, thr: float,
                       A: np.ndarray, B: np.ndarray) -> None:
    """Rows 0 (manifold pressure) and 3 (fuel film) of the Jacobian, written into A and B."""
    intake, fuel = params.intake, params.fuel
    vd = params.displacement
    # air path: dP/dt = k (m_ai - m_ao)
    k_m = intake.ambient_temperature * intake.heat_capacity_ratio * intake.gas_constant \
        / intake.manifold_volume
    g = intake.heat_capacity_ratio
    scale = (intake.discharge_coefficient * intake.ambient_pressure
             * math.sqrt(2.0 * g / (g - 1.0))
             / math.sqrt(intake.gas_constant * intake.ambient_temperature))
    # the plate angle: the input, or the throttle positioner's angle at omega when larger
    plate = float(airpath.plate_angle(thr, omega, intake))
    dplate_dw = float(airpath.positioner_slope(thr, omega, intake))
    held = plate > thr
    beta1 = float(airpath.throttle_area(plate, intake))
    pr = p_man / intake.ambient_pressure
    beta2 = float(airpath.pressure_ratio_function(pr, g))
    if airpath.critical_pressure_ratio(g) < pr < 1.0:
        dbeta2 = ((2.0 / g) * pr ** (2.0 / g - 1.0) - ((g + 1.0) / g) * pr ** (1.0 / g)) \
            / (2.0 * beta2)
    else:
        dbeta2 = 0.0                                   # choked, or no flow above ambient
    dmai_dp = scale * beta1 * dbeta2 / intake.ambient_pressure
    dmai_dplate = scale * beta2 * 0.25 * math.pi * intake.throttle_diameter ** 2 \
        * math.sin(plate * _DEG) * _DEG
    dmai_dthr = 0.0 if held else dmai_dplate
    b = intake.volumetric_efficiency
    eta = b[0] + b[1] * omega + b[2] * omega ** 2 + b[3] * omega ** 3
    deta = b[1] + 2 * b[2] * omega + 3 * b[3] * omega ** 2
    port = vd / (intake.gas_constant * intake.manifold_temperature * FOUR_PI)
    dmao_dp = eta * omega * port
    dmao_dw = (deta * omega + eta) * port * p_man
    A[0, 0] = k_m * (dmai_dp - dmao_dp)
    A[0, 2] = k_m * (dmai_dplate * dplate_dw - dmao_dw)
    B[0, 0] = k_m * dmai_dthr
    # fuel film: dm/dt = eps m_ao / (A/F) - m / tau_f
    eps = fuel.film_fraction / fuel.air_fuel_ratio
    A[3, 0], A[3, 2], A[3, 3] = eps * dmao_dp, eps * dmao_dw, -1.0 / fuel.film_time_constant


def _crank_row(params: EngineParams, p_man: float, theta: float, omega: float, spark: float,
               load: float, misfire: MisfirePattern, air_fuel_ratio, A: np.ndarray,
               B: np.ndarray) -> None:
    """Row 2 (crank acceleration, eq. 4.17 with the cylinder pressures) of the Jacobian,
    written into A and B."""
    eng, fr = params.engine, params.friction
    vd = params.displacement
    j, j1, j2, s1, s2 = kinematic_derivatives(eng, theta)
    fired = misfire.fired(eng, theta)
    model = params.pressure_model
    rise = _rise_derivatives(params, p_man, omega, spark, air_fuel_ratio)
    p, dp_th, dp_pm, dp_sp, dp_w = pressure_derivatives(
        model, theta, p_man, params.manifold_temperature, spark, air_fuel_ratio, fired, s1,
        rise=rise)
    area = model.piston_area
    force = (p - model.parameters.crankcase_pressure) * area
    a_coef = fr.coefficients
    w = abs(omega)
    dfric = vd / FOUR_PI * (a_coef[1] + 2 * a_coef[2] * w + 3 * a_coef[3] * w ** 2
                            + 4 * a_coef[4] * w ** 3) * math.copysign(1.0, omega)
    tau = -float(airpath.friction_torque(omega, fr, vd)) - load
    alpha = (tau - float(np.sum(force * s1)) - 0.5 * j1 * omega ** 2) / j
    A[2, 0] = -float(np.sum(area * dp_pm * s1)) / j
    A[2, 1] = (-float(np.sum(area * dp_th * s1 + force * s2)) - 0.5 * j2 * omega ** 2
               - alpha * j1) / j
    A[2, 2] = (-dfric - j1 * omega - float(np.sum(area * dp_w * s1))) / j
    B[2, 1] = -float(np.sum(area * dp_sp * s1)) / j
    B[2, 2] = -1.0 / j


def _rise_derivatives(params: EngineParams, p_man: float, omega: float, spark: float,
                      air_fuel_ratio):
    """The quasi-steady pressure rise ``Y`` of the burn and its partial derivatives in
    ``P_man``, ``omega`` and the spark advance, each shape (N,), by central differences
    (``Y`` holds the heat-release efficiency, a table interpolated piecewise linearly)."""
    inputs = EngineInputs(throttle=0.0, spark_advance_deg=spark, air_fuel_ratio=air_fuel_ratio)
    n = params.engine.n_cylinders

    def y(p, w, sa):
        soc = np.full(n, -sa * _DEG)
        return np.asarray(params.quasi_steady_rise(inputs, np.asarray(p), np.asarray(w), soc),
                          dtype=float)

    hp, hw, hs = 1e-6 * p_man, 1e-6 * max(abs(omega), 1.0), 1e-6
    return (y(p_man, omega, spark),
            (y(p_man + hp, omega, spark) - y(p_man - hp, omega, spark)) / (2 * hp),
            (y(p_man, omega + hw, spark) - y(p_man, omega - hw, spark)) / (2 * hw),
            (y(p_man, omega, spark + hs) - y(p_man, omega, spark - hs)) / (2 * hs))


# --------------------------------------------------------------------------- linear models

@dataclasses.dataclass(frozen=True, eq=False)
class LinearModel:
    """A linear model at an operating point.

    Attributes
    ----------
    system : control.StateSpace
        Continuous time; inputs ``throttle_deg, spark_advance_deg, load_torque``, outputs
        ``crank_speed, manifold_pressure`` (cycle means), states ``manifold_pressure, speed``.
    model : str
        ``"mvem"`` or ``"fpem"``.
    speed : float
        Mean crank speed of the operating point, rad/s.
    load : float
        N m.
    throttle_deg, spark_advance_deg : float
        Inputs of the operating point.
    manifold_pressure : float
        Mean manifold pressure, Pa.
    period : float
        Cycle duration ``T0``, s (``4 pi / speed`` for the MVEM).
    cycle_map : control.StateSpace or None
        FPEM only: the per-cycle discrete model (``dt = period``).
    spark_source : str
        Which spark the operating point runs at: the engine's ``[spark]`` map there (the
        default, as ``fpem steady``), its constant ``combustion.spark_advance_deg``, or the
        caller's.
    """

    system: object
    model: str
    speed: float
    load: float
    throttle_deg: float
    spark_advance_deg: float
    manifold_pressure: float
    period: float
    cycle_map: object = None
    spark_source: str = "given"

    def poles(self) -> np.ndarray:
        return np.sort_complex(np.linalg.eigvals(self.system.A))

    def dc_gain(self) -> np.ndarray:
        """Steady-state gains, shape (2 outputs, 3 inputs): rad/s or Pa per deg / N m."""
        s = self.system
        return np.asarray(s.D - s.C @ np.linalg.solve(s.A, s.B))


def _names():
    return dict(inputs=list(INPUT_NAMES), outputs=list(LINEAR_OUTPUTS),
                states=list(LINEAR_STATES))


def _mvem_model(engine, speed, load, spark) -> LinearModel:
    import control
    op = operating_point(engine, speed, load, spark)
    sys = engine_system(engine, "mvem")
    lin = control.linearize(sys, op.state, op.inputs, eps=1e-6)
    keep, drop = [0, 2], [1, 3]
    if np.any(np.asarray(lin.A)[np.ix_(keep, drop)] != 0.0):
        raise RuntimeError("MVEM linearisation: crank angle or fuel film feed back (they "
                           "must not in the mean-value model)")
    a = np.asarray(lin.A)[np.ix_(keep, keep)]
    b = np.asarray(lin.B)[keep]
    c = np.array([[0.0, 1.0], [1.0, 0.0]])
    ss = control.ss(a, b, c, np.zeros((2, 3)), name=f"mvem-{speed:g}", **_names())
    return LinearModel(system=ss, model="mvem", speed=float(op.state[2]), load=float(load),
                       throttle_deg=op.throttle_deg, spark_advance_deg=float(op.inputs[1]),
                       manifold_pressure=float(op.state[0]), period=FOUR_PI / op.state[2],
                       spark_source=op.spark_source)


class _CycleMap:
    """One 720 deg cycle of the FPEM from ``theta = 0``: end state and cycle means."""

    def __init__(self, engine, step_deg: float = 0.5):
        self.params = engine_params(engine, "b")
        self.step_deg = step_deg
        self.n = int(round(720.0 / step_deg))
        self.evaluations = 0

    def __call__(self, y, u, m_ff: float):
        p0, w0 = float(y[0]), float(y[1])
        inputs = EngineInputs(throttle=float(u[0]), spark_advance_deg=float(u[1]),
                              load_torque=float(u[2]))
        # the quasi-steady charge: the state is (P_man, omega) alone, as this map assumes
        # (the conserved charge holds each cylinder's trapped air as a further state)
        r = simulate_engine(self.params, inputs, 1.5 * FOUR_PI / w0, x0=[p0, 0.0, w0, m_ff],
                            step_deg=self.step_deg, rtol=1e-12, max_sweeps=80,
                            charge="quasi-steady")
        self.evaluations += 1
        n = self.n
        if r.time.size <= n or abs(r.crank_angle[n] - FOUR_PI) > 1e-9:
            raise RuntimeError("cycle map: the run did not reach 720 deg CA")
        from scipy.integrate import simpson
        t = r.time[: n + 1]
        period = float(t[-1])
        p_mean = float(simpson(r.manifold_pressure[: n + 1] * r.speed[: n + 1] ** -1.0,
                               x=r.crank_angle[: n + 1])) / period
        end = np.array([r.manifold_pressure[n], r.speed[n]])
        return end, np.array([FOUR_PI / period, p_mean]), period


def _jacobians(cmap: _CycleMap, y, u, m_ff):
    """Central differences of the cycle map: (Phi, Gamma, C_d, D_d)."""
    steps_y = np.array([1e-3 * y[0], 1e-3 * y[1]])
    steps_u = np.array([0.01, 0.1, 0.05])             # deg, deg, N m
    cols_y, cols_m = [], []
    for i, h in enumerate(np.concatenate([steps_y, steps_u])):
        yy, uu = np.array(y, float), np.array(u, float)
        res = []
        for sign in (1.0, -1.0):
            if i < 2:
                yy2, uu2 = yy.copy(), uu
                yy2[i] += sign * h
            else:
                yy2, uu2 = yy, uu.copy()
                uu2[i - 2] += sign * h
            end, mean, _ = cmap(yy2, uu2, m_ff)
            res.append((end, mean))
        cols_y.append((res[0][0] - res[1][0]) / (2 * h))
        cols_m.append((res[0][1] - res[1][1]) / (2 * h))
    jy, jm = np.array(cols_y).T, np.array(cols_m).T
    return jy[:, :2], jy[:, 2:], jm[:, :2], jm[:, 2:]


def _periodic_orbit(cmap, y, u, m_ff, tol=1e-9, max_iter=12):
    """Fixed point of the cycle map by Newton (finite-difference monodromy)."""
    y = np.array(y, float)
    for _ in range(max_iter):
        end, mean, period = cmap(y, u, m_ff)
        miss = end - y
        if np.all(np.abs(miss) <= tol * np.abs(y)):
            return y, mean, period
        phi = np.empty((2, 2))
        for i in range(2):
            h = 1e-4 * y[i]
            yy = y.copy()
            yy[i] += h
            phi[:, i] = (cmap(yy, u, m_ff)[0] - end) / h
        y = y - np.linalg.solve(phi - np.eye(2), miss)
    raise RuntimeError(f"cycle-mean linearisation: no periodic orbit after {max_iter} Newton "
                       f"steps (last miss {miss})")


def _fpem_model(engine, speed, load, spark) -> LinearModel:
    import control
    from scipy.linalg import logm
    op = operating_point(engine, speed, load, spark)
    cmap = _CycleMap(engine)
    u = op.inputs.copy()
    m_ff = float(op.state[3])
    y = op.state[[0, 2]].copy()
    source = op.spark_source
    # throttle until the orbit's mean speed is `speed`, the spark of the map at the orbit's
    # means (a fixed point that converges linearly, about 25x a step at idle)
    for _ in range(20):
        y, mean, period = _periodic_orbit(cmap, y, u, m_ff)
        if spark is None:               # the engine's map at the orbit's cycle means
            mapped, source = engine_spark(cmap.params, mean[0], mean[1])
            if abs(mapped - u[1]) > 1e-6:
                u[1] = mapped
                continue
        if abs(mean[0] - speed) <= 1e-7 * speed:
            break
        phi, gam, cd, dd = _jacobians(cmap, y, u, m_ff)
        gain = cd @ np.linalg.solve(np.eye(2) - phi, gam) + dd          # per-cycle DC gains
        u[0] += (speed - mean[0]) / gain[0, 0]
    else:
        raise RuntimeError("cycle-mean linearisation: the throttle for the mean speed "
                           "did not converge")
    phi, gam, cd, dd = _jacobians(cmap, y, u, m_ff)
    a_log = logm(phi)
    if np.max(np.abs(np.imag(a_log))) > 1e-9 * np.max(np.abs(a_log)):
        raise RuntimeError("cycle-mean linearisation: the cycle map has eigenvalues on the "
                           "negative real axis (no real continuous-time equivalent)")
    a = np.real(a_log) / period
    b = np.linalg.solve(phi - np.eye(2), a @ gam)
    # outputs: the continuous model's mean over a cycle (inputs held) equals the map's
    eye = np.eye(2)
    mean_state = np.linalg.solve(a, phi - eye) / period         # (1/T0) A^-1 (Phi - I)
    c = cd @ np.linalg.inv(mean_state)
    d = dd - c @ np.linalg.solve(a, np.linalg.solve(a, phi - eye) - period * eye) @ b / period
    ss = control.ss(a, b, c, d, name=f"fpem-{speed:g}", **_names())
    cycle = control.ss(phi, gam, cd, dd, dt=period, name=f"fpem-cycle-{speed:g}", **_names())
    return LinearModel(system=ss, model="fpem", speed=float(mean[0]), load=float(load),
                       throttle_deg=float(u[0]), spark_advance_deg=float(u[1]),
                       manifold_pressure=float(mean[1]), period=period, cycle_map=cycle,
                       spark_source=source)


def linear_model(engine, speed: float, load: float = 0.0, *, model: str = "mvem",
                 spark_advance_deg: float | None = None) -> LinearModel:
    """Linear model at mean crank speed ``speed`` (rad/s) under load torque ``load`` (N m).

    Parameters
    ----------
    engine : Engine or path
    speed : float
        rad/s.
    load : float
        N m, the ``load_torque`` input of the operating point.
    model : {"mvem", "fpem"}
        The mean-value model by ``control.linearize``, or the FPEM by the cycle-mean
        linearisation of the module docstring.
    spark_advance_deg : float, optional
        Default the engine's own spark, as ``fpem steady`` runs it: its ``[spark]`` map at
        the operating point (for ``"fpem"`` at the periodic orbit's cycle-mean speed and
        manifold pressure), else ``combustion.spark_advance_deg``.  The model's
        ``spark_source`` says which was used.

    Raises
    ------
    ValueError
        Unknown model, or no throttle gives that speed at that load.
    """
    if model == "mvem":
        return _mvem_model(engine, speed, load, spark_advance_deg)
    if model == "fpem":
        return _fpem_model(engine, speed, load, spark_advance_deg)
    raise ValueError(f"model: 'mvem' or 'fpem', got {model!r}")


def linearize(engine, speed: float, load: float = 0.0, *, model: str = "mvem",
              spark_advance_deg: float | None = None):
    """``control.StateSpace`` of :func:`linear_model` (same arguments)."""
    return linear_model(engine, speed, load, model=model,
                        spark_advance_deg=spark_advance_deg).system
