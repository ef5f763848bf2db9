"""The cranking engine in time: the reduced FPEM mechanism (thesis eq. 4.17) driven by the
starter, the motored cylinders' gas forces and the friction at cranking speed.

    (J(theta) + ratio^2 J_pinion) theta'' + J'(theta)/2 omega^2     (clutch driving)
        = tau_starter(t, omega) - tau_friction(omega) - sum_b (p_b - p_cc) A_p s_b'(theta)

``J``, ``J'/2`` and ``s_b'`` are the mechanism's own (:func:`fpem.mechanism.control_affine`:
``J = 1/g_tau``, ``J'/2 = -f/omega^2 J``, ``s_b' = -g_b J``), tabulated over one revolution
(:data:`GRID` nodes, linear interpolation, checked against the closed form in the tests);
the cylinders' mass and temperature follow :mod:`fpem.engine.cranking.cylinder`; the starter
drives through its overrunning clutch (:mod:`fpem.engine.cranking.kernel`).  The state
``[theta, omega, m_1..m_n, T_1..T_n, omega_a]`` is marched by a compiled fixed-step RK4
(:mod:`fpem.engine.cranking.kernel`; step :data:`STEP`, checked against scipy's
``solve_ivp`` and against half the step in the tests).  The engine starts at rest, every
cylinder holding ambient air (a cylinder at rest leaks down to ambient).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from fpem.definition import Engine
from fpem.engine.cranking import kernel as _k
from fpem.engine.cranking.cylinder import FRICTION_SMOOTHING, CrankingGas
from fpem.engine.cranking.starter import StarterParameters
from fpem.mechanism.closed_form import control_affine, piston_position, dead_centre_positions
from fpem.mechanism.phasing import firing_angles

__all__ = ["GRID", "STEP", "CrankingModel", "CrankingResult", "mechanism_tables",
           "simulate_cranking"]

#: Nodes of the mechanism tables over one revolution (0.1 deg): the linear interpolation's
#: error in J is below 1e-6 relative (tests).
GRID = 3600
#: RK4 time step, s: at 30 rad/s 0.17 deg a step; halving it moves the speed by < 1e-4
#: relative (tests).
STEP = 1.0e-4


@lru_cache(maxsize=16)
def _tables_cached(engine: Engine, n_grid: int):
    theta = np.arange(n_grid) * (2.0 * np.pi / n_grid)
    ca = control_affine(engine, theta, np.ones_like(theta))
    j = 1.0 / ca.g_tau
    hdj = -ca.f * j
    sp = -(ca.g_b * j[:, None]).T
    s_tdc, _ = dead_centre_positions(engine)
    a = engine.arrays
    area = np.pi / 4.0 * a.bore ** 2
    sweep = (s_tdc - piston_position(engine, theta)).T            # (n, grid)
    return j, hdj, np.ascontiguousarray(sp), sweep, area


def mechanism_tables(engine: Engine, n_grid: int = GRID) -> dict:
    """``J``, ``J'/2`` (shape (grid,)), ``s'`` and ``s_TDC - s`` per cylinder
    (shape (n, grid)) over theta = 2 pi k / grid, and the piston areas (n,)."""
    j, hdj, sp, sweep, area = _tables_cached(engine, n_grid)
    return {"J": j, "half_dJ": hdj, "s_prime": sp, "sweep": sweep, "area": area}


@dataclass(frozen=True)
class CrankingModel:
    """An engine and what cranks it.

    Attributes
    ----------
    engine : Engine
    starter : StarterParameters
    gas : CrankingGas
    plugs : str
        ``"in"`` or ``"out"``.
    extra_inertia : float
        kg m^2 added to the crank (a fit's inertia correction; 0 for the file's).
    """

    engine: Engine
    starter: StarterParameters
    gas: CrankingGas
    plugs: str = "in"
    extra_inertia: float = 0.0

    @classmethod
    def from_engine(cls, engine: Engine, plugs: str = "in") -> "CrankingModel":
        if plugs not in ("in", "out"):
            raise ValueError(f"plugs must be 'in' or 'out', got {plugs!r}")
        return cls(engine, StarterParameters.from_engine(engine), CrankingGas.from_engine(engine),
                   plugs)

    def parameter_vector(self) -> np.ndarray:
        """The kernel's ``P`` (:mod:`fpem.engine.cranking.kernel`)."""
        t = mechanism_tables(self.engine)
        area = float(t["area"][0])
        if not np.allclose(t["area"], area):
            raise ValueError(f"{self.engine.source}: the cranking model takes one bore for "
                             "every cylinder")
        g, s = self.gas, self.starter
        P = np.zeros(_k.P_SIZE)
        P[_k.J_EXTRA] = self.extra_inertia
        P[_k.J_ARM] = s.reflected_inertia
        P[_k.RAMP] = s.ramp_time
        P[_k.STALL] = s.crank_stall_torque
        P[_k.FREE] = s.crank_free_speed
        P[_k.ENGAGE] = s.engage_time
        P[_k.T0], P[_k.VISC], P[_k.W_S] = g.friction_torque, g.friction_viscous, FRICTION_SMOOTHING
        P[_k.P_AMB], P[_k.T_AMB], P[_k.T_WALL] = (g.ambient_pressure, g.ambient_temperature,
                                                  g.wall_temperature)
        P[_k.R_GAS], P[_k.CV], P[_k.CD] = g.gas_constant, g.cv, g.discharge_coefficient
        P[_k.A_BB] = g.blowby_area
        P[_k.A_PLUG] = g.plug_hole_area if self.plugs == "out" else 0.0
        P[_k.C_W] = g.woschni_multiplier
        P[_k.BORE] = float(np.atleast_1d(self.engine.arrays.bore)[0])
        P[_k.STROKE] = 2.0 * float(self.engine.arrays.radius)
        P[_k.AREA] = area
        P[_k.IVC], P[_k.EVO] = np.radians(g.ivc_deg), np.radians(g.evo_deg)
        P[_k.P_CC] = g.ambient_pressure
        return P

    def volume_tables(self) -> np.ndarray:
        """Cylinder volumes over one revolution, m^3, shape (n, grid)."""
        t = mechanism_tables(self.engine)
        area = t["area"][:, None]
        stroke_volume = area * 2.0 * float(self.engine.arrays.radius)
        clearance = stroke_volume / (self.gas.compression_ratio - 1.0)
        return np.ascontiguousarray(clearance + area * t["sweep"])


@dataclass(frozen=True)
class CrankingResult:
    """A cranking run, one row per RK4 step.

    Attributes
    ----------
    time : ndarray, shape (k,)
        s.
    theta : ndarray, shape (k,)
        Crank angle, rad (0 at cylinder 1's firing TDC, unwrapped).
    omega : ndarray, shape (k,)
        rad/s.
    pressure : ndarray, shape (k, n)
        Cylinder pressures, Pa.
    mass, temperature : ndarray, shape (k, n)
        Trapped mass (kg) and temperature (K) (ambient values while the valves are open).
    armature_speed : ndarray, shape (k,)
        The starter's armature speed referred to the crank, rad/s (equal to ``omega`` while
        its clutch drives).
    info : dict
    """

    time: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    pressure: np.ndarray
    mass: np.ndarray
    temperature: np.ndarray
    armature_speed: np.ndarray
    info: dict = field(default_factory=dict)

    def time_at(self, theta) -> np.ndarray:
        """Time at which the crank first reaches each ``theta`` (rad; NaN beyond the run)."""
        reach = np.maximum.accumulate(self.theta)
        keep = np.concatenate([[True], np.diff(reach) > 0])
        t = np.interp(theta, reach[keep], self.time[keep], left=np.nan, right=np.nan)
        return t


def simulate_cranking(model: CrankingModel, duration: float, theta0: float = 0.0, *,
                      step: float = STEP, omega0: float = 0.0) -> CrankingResult:
    """March the cranking engine from ``theta0`` (rad) and t = 0 for ``duration`` s, from rest
    (or at ``omega0`` rad/s, crank and armature, for the tests' energy balance)."""
    if not duration > 0.0:
        raise ValueError(f"duration must be positive, got {duration!r}")
    engine = model.engine
    t = mechanism_tables(engine)
    n = engine.n_cylinders
    P = model.parameter_vector()
    vol = model.volume_tables()
    fire = np.ascontiguousarray(firing_angles(engine), dtype=float)
    n_steps = int(np.ceil(duration / step))
    y0 = np.zeros(3 + 2 * n)
    y0[0] = theta0
    y0[1] = y0[2 + 2 * n] = omega0
    out_t = np.empty(n_steps + 1)
    out_y = np.empty((n_steps + 1, 3 + 2 * n))
    out_p = np.empty((n_steps + 1, n))
    _k.rk4(y0, 0.0, step, n_steps, P, t["J"], t["half_dJ"], t["s_prime"], vol, fire,
           out_t, out_y, out_p)
    return CrankingResult(time=out_t, theta=out_y[:, 0], omega=out_y[:, 1], pressure=out_p,
                          mass=out_y[:, 2:2 + n], temperature=out_y[:, 2 + n:2 + 2 * n],
                          armature_speed=out_y[:, 2 + 2 * n],
                          info={"integrator": "rk4", "step": step, "plugs": model.plugs,
                                "theta0": theta0})
