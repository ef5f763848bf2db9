"""An independent cylinder: a 0-D first-law single zone on Cantera's ideal-gas mixtures.

The FPEM's cylinder pressure (the analytic model of Eriksson and Andersson) replaces the
closed part of the cycle by two polytropes of constant exponent and a constant-volume burn
blended by the Wiebe fraction.  This reference integrates the first law instead, with the
variable properties of real mixtures:

    m c_v(T, x_b) dT/dtheta = dQ_fuel/dtheta - p dV/dtheta - dQ_wall/dtheta
                              - m (u_b(T) - u_u(T)) dx_b/dtheta,      p = m R(x_b) T / V

from inlet-valve closing to exhaust-valve opening, in crank angle at constant speed.

* The gas is a single zone of unburnt mixture (air, fuel vapour and the residual burnt
  gas) and burnt gas in the proportion ``x_b``.  Air is Cantera's ``nasa_gas.yaml`` N2, O2,
  Ar and CO2 in dry-air proportions; the fuel vapour is iso-octane (C8H18) in the mass ratio
  ``lambda (A/F)_s`` of the definition; the burnt gas is the products of that mixture
  (CO2, H2O, N2, O2, Ar, CO, H2 at the water-gas-shift equilibrium of 1700 K, frozen).
  ``u_u``, ``u_b`` are Cantera's sensible internal energies (from 298.15 K) of the two,
  ``c_v`` their blend, tabulated every 2 K from 200 to 4000 K.
* The heat release is a prescribed source: ``Q_fuel = m_f q_HV eta_f(lambda)`` of the
  definition (``eta_f = eta_max min(1, 1.2 lambda - 0.2)``), released along the Wiebe curve
  that burns 10 % after ``burn_delay_deg`` and 85 % after ``burn_delay_deg +
  burn_duration_deg`` from the spark.
* The wall heat transfer is Woschni's correlation (Woschni 1967; Heywood, *Internal
  Combustion Engine Fundamentals*, section 12.4) with the definition's multiplier and wall
  temperature over the closed part (during the burn, from the spark to 99 % burnt, only when
  the definition's ``heat_transfer`` is ``"woschni"``: with ``"none"`` the definition's
  burn loses nothing): ``w = 2.28 S_p`` on compression, plus
  ``3.24e-3 V_d T_ivc / (p_ivc V_ivc) (p - p_mot)`` from the spark, ``p_mot`` this
  reference's own motored run; the wall is the flat head and crown and the liner above the
  piston.
* The geometry is the definition's: bore, crank radius, rod length, pin offset (``s = r cos
  a + sqrt(l^2 - (e - r sin a)^2)``, TDC and BDC where crank and rod are collinear) and the
  clearance volume ``V_d / (r_c - 1)``.

After EVO the burnt gas leaves the cylinder; the gas left at the gas-exchange TDC expands
isentropically (Cantera's entropy of the burnt gas) from the EVO state to the exhaust
pressure, so the residual mass is ``p_exh V_TDC / (R_b T_exh)`` and the residual fraction
that mass over the trapped charge (the clearance estimate; no back-flow over the overlap).

This module imports the definition only, never the FPEM's equations: every formula above
is written here again from its source.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fpem.definition import Engine

__all__ = ["CanteraCylinder", "CylinderRun", "OperatingPoint"]

#: Dry air by mole (N2, O2, Ar, CO2), the composition of the US Standard Atmosphere.
_AIR = {"N2": 0.78084, "O2": 0.209476, "Ar": 0.00934, "CO2": 0.000314}
_FUEL = "C8H18,isooctane"
_T_REF = 298.15
_T_GRID = np.arange(200.0, 4000.01, 2.0)


@dataclass(frozen=True)
class OperatingPoint:
    """One steady cycle of the reference.

    Attributes
    ----------
    manifold_pressure : float
        Pa, the pressure at IVC (the model's boundary condition; the charge is taken at it).
    manifold_temperature : float
        K.
    omega : float
        Crank speed, rad/s (constant over the cycle).
    spark_advance_deg : float
        deg before firing TDC (start of the burn).
    trapped_fuel : float
        kg of fuel burnt in the cycle (the prescribed heat release is its ``q_HV eta_f``).
    residual_fraction : float
        Mass fraction of burnt gas in the charge at IVC.
    ivc_temperature : float
        K, the charge at IVC.
    fired : bool
        False: no heat release (the motored cycle).
    """

    manifold_pressure: float
    manifold_temperature: float
    omega: float
    spark_advance_deg: float
    trapped_fuel: float
    residual_fraction: float
    ivc_temperature: float
    fired: bool = True


@dataclass(frozen=True)
class CylinderRun:
    """A reference cycle from IVC to EVO.

    Attributes
    ----------
    angle_deg : ndarray
        deg after firing TDC, on the integration grid.
    pressure, temperature, volume, burnt_fraction : ndarray
        Pa, K, m^3, ``x_b`` on that grid.
    heat_to_wall : float
        J, IVC to EVO.
    heat_released : float
        J, the prescribed source.
    work : float
        ``int p dV`` IVC to EVO, J.
    residual_fraction : float
        The clearance estimate of the module docstring.
    exhaust_temperature : float
        K, after the isentropic blow-down to the exhaust pressure.
    mass : float
        kg, the trapped charge.
    """

    angle_deg: np.ndarray
    pressure: np.ndarray
    temperature: np.ndarray
    volume: np.ndarray
    burnt_fraction: np.ndarray
    heat_to_wall: float
    heat_released: float
    work: float
    residual_fraction: float
    exhaust_temperature: float
    mass: float


@lru_cache(maxsize=8)
def _mixtures(afr: float):
    """Property tables of the unburnt mixture (air and fuel in mass ratio ``afr``) and of
    its products: ``(R_u, R_b, u_u(T), u_b(T), cv_u(T), cv_b(T), s_b(T) at 1 bar)``."""
    import cantera as ct
    names = ["N2", "O2", "Ar", "CO2", "H2O", "CO", "H2", _FUEL]
    species = {s.name: s for s in ct.Species.list_from_file("nasa_gas.yaml")}
    gas = ct.Solution(thermo="ideal-gas", species=[species[n] for n in names])
    air = ct.Quantity(gas, constant="TP")
    air.TPX = 300.0, ct.one_atm, _AIR
    fuel = ct.Quantity(gas, constant="TP")
    fuel.TPX = 300.0, ct.one_atm, {_FUEL: 1.0}
    air.mass, fuel.mass = afr, 1.0
    mix = air + fuel
    y_u = mix.Y
    # products: every carbon and hydrogen burnt, then the water-gas shift held at 1700 K
    burn = ct.Solution(thermo="ideal-gas", species=[species[n] for n in names[:-1]])
    el = {e: mix.elemental_mass_fraction(e) / gas.atomic_weight(e) for e in ("C", "H", "O",
                                                                           "N", "Ar")}
    x = {"N2": el["N"] / 2, "Ar": el["Ar"], "CO2": el["C"], "H2O": el["H"] / 2,
         "O2": el["O"] / 2 - el["C"] - el["H"] / 4}
    if x["O2"] < 0:        # rich: the deficit as CO and H2
        x["CO"], x["O2"] = -2.0 * x["O2"], 0.0
        x["CO2"] -= x["CO"]
    burn.TPX = 1700.0, ct.one_atm, x
    burn.equilibrate("TP")
    y_b = burn.Y
    tables = []
    for sol, y in ((gas, y_u), (burn, y_b)):
        sol.TPY = _T_REF, ct.one_atm, y
        u0 = sol.int_energy_mass
        u, cv, s = [], [], []
        for t in _T_GRID:
            sol.TPY = t, ct.one_atm, y
            u.append(sol.int_energy_mass - u0)
            cv.append(sol.cv_mass)
            s.append(sol.entropy_mass)
        tables.append((ct.gas_constant / sol.mean_molecular_weight, np.array(u),
                       np.array(cv), np.array(s)))
    (r_u, u_u, cv_u, _), (r_b, u_b, cv_b, s_b) = tables
    return r_u, r_b, u_u, u_b, cv_u, cv_b, s_b


class CanteraCylinder:
    """The reference cylinder of one engine definition (module docstring).

    Parameters
    ----------
    engine : Engine
        Needs ``[combustion]`` (and the section's defaults, filled in by the definition).
    cylinder : int
        0-based; its bore, rod and pin offset.
    step_deg : float
        Crank-angle step of the RK4 integration.
    wall_until_deg : float, optional
        The wall takes no heat after this angle (deg after firing TDC): the burnt gas's
        own expansion, with the same burn and the same state before it (the Cantera
        family's box of the burnt gas's isentrope).
    """

    def __init__(self, engine: Engine, cylinder: int = 0, step_deg: float = 0.1,
                 wall_until_deg: float | None = None):
        self.wall_until = math.inf if wall_until_deg is None else math.radians(wall_until_deg)
        c = engine.section("combustion")
        if not c:
            raise ValueError(f"{engine.source}: the Cantera cylinder needs a [combustion] "
                             "section")
        self.engine = engine
        self.combustion = c
        cyl = engine.cylinders[cylinder]
        self.radius = r = float(engine.crankshaft.radius)
        self.rod_length = l = float(cyl.rod.length)
        self.pin_offset = e = float(cyl.piston.pin_offset)
        self.bore = float(cyl.piston.bore)
        self.piston_area = math.pi * self.bore ** 2 / 4.0
        s_top = math.sqrt((l + r) ** 2 - e ** 2)
        s_bottom = math.sqrt((l - r) ** 2 - e ** 2)
        self._s_top = s_top
        self._a_tdc = math.asin(e / (l + r))
        self.stroke = s_top - s_bottom
        self.swept_volume = self.piston_area * self.stroke
        self.clearance_volume = self.swept_volume / (c["compression_ratio"] - 1.0)
        self.step_deg = float(step_deg)
        d, b = c["burn_delay_deg"], c["burn_duration_deg"]
        # x_b = 1 - exp(-k (theta - theta_s)^n): 10 % after d, 85 % after d + b
        self._wiebe_n = math.log(math.log(0.15) / math.log(0.9)) / math.log((d + b) / d)
        self._wiebe_k = -math.log(0.9) / math.radians(d) ** self._wiebe_n
        self.lam = c["relative_air_fuel_ratio"]

    # ------------------------------------------------------------------ geometry

    def volume(self, angle):
        """Volume at ``angle`` (rad after firing TDC), m^3."""
        a = self._a_tdc + np.asarray(angle, dtype=float)
        r, l, e = self.radius, self.rod_length, self.pin_offset
        s = r * np.cos(a) + np.sqrt(l * l - (e - r * np.sin(a)) ** 2)
        return self.clearance_volume + self.piston_area * (self._s_top - s)

    def burnt_fraction(self, angle, spark):
        """Wiebe mass fraction burnt at ``angle`` for the spark at ``spark`` (rad)."""
        x = np.maximum(np.asarray(angle, dtype=float) - spark, 0.0)
        return -np.expm1(-self._wiebe_k * x ** self._wiebe_n)

    def fuel_heat(self, trapped_fuel: float) -> float:
        """``m_f q_HV eta_f(lambda)``, J."""
        c = self.combustion
        eta = c["combustion_efficiency"] * min(1.0, max(0.0, 1.2 * self.lam - 0.2))
        return trapped_fuel * c["heating_value"] * eta

    def volume_rate(self, angle):
        """``dV/dtheta`` at ``angle`` (rad after firing TDC), m^3/rad."""
        a = self._a_tdc + np.asarray(angle, dtype=float)
        r, l, e = self.radius, self.rod_length, self.pin_offset
        w = e - r * np.sin(a)
        return -self.piston_area * (-r * np.sin(a) + w * r * np.cos(a) / np.sqrt(l * l - w * w))

    def adiabat(self, p_start: float, start_deg: float, end_deg: float, gamma: float,
                step_deg: float | None = None):
        """A closed, adiabatic charge of an ideal gas of constant ``gamma`` from
        ``p_start`` (Pa) at ``start_deg`` to ``end_deg`` (deg after firing TDC): the first
        law ``m c_v dT = -p dV`` with ``c_v = R/(gamma - 1)``, i.e. ``d ln T/dtheta =
        -(gamma - 1) (dV/dtheta)/V``, integrated by RK4 in crank angle (no property tables,
        no heat release, no wall).  Returns ``(angle_deg, pressure)`` on the grid of
        ``step_deg`` (default the cylinder's) that ends exactly at ``end_deg``."""
        step = self.step_deg if step_deg is None else float(step_deg)
        n = max(1, int(math.ceil(abs(end_deg - start_deg) / step)))
        grid = np.radians(np.linspace(start_deg, end_deg, n + 1))
        h = grid[1] - grid[0]

        def f(a):
            return -(gamma - 1.0) * float(self.volume_rate(a)) / float(self.volume(a))
        y = np.zeros(n + 1)                          # ln(T / T_start)
        for i in range(n):
            a = grid[i]
            k1, k2, k4 = f(a), f(a + h / 2), f(a + h)
            y[i + 1] = y[i] + h / 6 * (k1 + 4 * k2 + k4)     # RK4 of y' = f(theta)
        vol = self.volume(grid)
        return np.degrees(grid), p_start * (vol[0] / vol) * np.exp(y)

    # ------------------------------------------------------------------ the cycle

    def run(self, op: OperatingPoint, motored: "CylinderRun | None" = None) -> CylinderRun:
        """The cycle from IVC to EVO at ``op``; ``motored`` (a run of the same point with
        ``fired=False``) gives the motored pressure of Woschni's combustion term (it is
        run first when not given and the cycle is fired)."""
        if op.fired and motored is None:
            motored = self.run(_motored(op))
        c = self.combustion
        r_u, r_b, *_ = _mixtures(self.lam * c["stoichiometric_afr"])
        x_r = op.residual_fraction
        ivc, evo = math.radians(c["ivc_deg"]), math.radians(c["evo_deg"])
        n = int(math.ceil((c["evo_deg"] - c["ivc_deg"]) / self.step_deg))
        grid = np.linspace(ivc, evo, n + 1)
        v_ivc = float(self.volume(ivc))
        # unburnt = fresh mixture and residual: R and the tables blended by mass
        mass = op.manifold_pressure * v_ivc / (((1.0 - x_r) * r_u + x_r * r_b)
                                               * op.ivc_temperature)
        q_fuel = self.fuel_heat(op.trapped_fuel) if op.fired else 0.0
        if motored is not None and motored.pressure.size != n + 1:
            raise ValueError("the motored run is on another grid")
        rhs = self._rhs(op, mass, q_fuel, v_ivc)
        temps, press, xbs, q_wall = _rk4(rhs, grid, op.ivc_temperature,
                                         None if motored is None else motored.pressure)
        vols = self.volume(grid)
        work = float(np.sum(0.5 * (press[1:] + press[:-1]) * np.diff(vols)))
        x_r_ref, t_exh = self._clearance_residual(temps[-1], press[-1], xbs[-1], x_r, mass)
        return CylinderRun(
            angle_deg=np.degrees(grid), pressure=press, temperature=temps, volume=vols,
            burnt_fraction=xbs, heat_to_wall=float(q_wall), heat_released=q_fuel, work=work,
            residual_fraction=x_r_ref, exhaust_temperature=t_exh, mass=float(mass))

    def _clearance_residual(self, t_evo, p_evo, xb_evo, x_r, mass):
        """Blow-down: the burnt gas expands isentropically (Cantera's entropy) from the EVO
        state to the exhaust pressure; the clearance volume holds ``p_exh V_c / (R T)``.
        Returns ``(residual fraction, T_exh)``."""
        r_u, r_b, *_, s_b = _mixtures(self.lam * self.combustion["stoichiometric_afr"])
        p_exh = self.combustion["exhaust_pressure"]
        xb_end = x_r + (1.0 - x_r) * xb_evo
        r_end = (1.0 - xb_end) * r_u + xb_end * r_b
        s_evo = np.interp(t_evo, _T_GRID, s_b) - r_b * math.log(p_evo / 101325.0)
        t_exh = float(np.interp(s_evo, s_b - r_b * math.log(p_exh / 101325.0), _T_GRID))
        m_res = p_exh * self.clearance_volume / (r_end * t_exh)
        return float(m_res / (m_res + (1.0 - x_r) * mass)), t_exh

    def _rhs(self, op: OperatingPoint, mass: float, q_fuel: float, v_ivc: float):
        """``rhs(angle, T, p_motored) -> (dT/dtheta, p, dQ_wall/dtheta, x_b)`` of the first
        law of the module docstring at ``op`` (pure Python on the hot path)."""
        c = self.combustion
        r_u, r_b, u_u, u_b, cv_u, cv_b, _ = _mixtures(self.lam * c["stoichiometric_afr"])
        x_r, omega = op.residual_fraction, op.omega
        spark = -math.radians(op.spark_advance_deg)
        sp = self.stroke * omega / math.pi                     # mean piston speed
        t_wall, c_w = c["wall_temperature"], c["woschni_multiplier"]
        bore, area_p = self.bore, self.piston_area
        gas_term = 3.24e-3 * self.swept_volume * op.ivc_temperature / (
            op.manifold_pressure * v_ivc)
        # the definition's burn loses heat to the walls only with heat_transfer = "woschni";
        # its polytropes stand for the loss on compression and expansion either way
        burn_lossless = op.fired and c["heat_transfer"] == "none"
        wk, wn = self._wiebe_k, self._wiebe_n
        end_of_burn = spark + (-math.log(1.0 - 0.99) / wk) ** (1.0 / wn)
        t0_grid, dt_grid, n_grid = float(_T_GRID[0]), float(_T_GRID[1] - _T_GRID[0]), \
            _T_GRID.size
        cols = [list(map(float, a)) for a in (cv_u, cv_b, u_b - u_u)]
        r_, l_, e_, a_tdc = self.radius, self.rod_length, self.pin_offset, self._a_tdc
        v_c, s_top = self.clearance_volume, self._s_top
        fired = op.fired
        wall_until = self.wall_until

        def rhs(angle, temp, p_motored):
            a = a_tdc + angle                          # geometry: volume and dV/dtheta
            sa, ca = math.sin(a), math.cos(a)
            w_ = e_ - r_ * sa
            root = math.sqrt(l_ * l_ - w_ * w_)
            vol = v_c + area_p * (s_top - r_ * ca - root)
            dvol = -area_p * (-r_ * sa + w_ * r_ * ca / root)
            x = angle - spark                          # Wiebe fraction and its rate
            if fired and x > 0.0:
                ex = math.exp(-wk * x ** wn)
                xb, dxb = 1.0 - ex, wk * wn * x ** (wn - 1.0) * ex
            else:
                xb = dxb = 0.0
            # tables linear between their 2 K points; the residual is burnt gas already,
            # the burn turns the fresh part only
            pos = min(max((temp - t0_grid) / dt_grid, 0.0), n_grid - 1.000001)
            k = int(pos)
            f = pos - k
            cu, cb, du = (col[k] + f * (col[k + 1] - col[k]) for col in cols)
            xb_all = x_r + (1.0 - x_r) * xb
            cv = (1.0 - xb_all) * cu + xb_all * cb
            p = mass * ((1.0 - xb_all) * r_u + xb_all * r_b) * temp / vol
            release = (q_fuel - mass * (1.0 - x_r) * du) * dxb
            if (burn_lossless and spark < angle < end_of_burn) or angle > wall_until:
                return (release - p * dvol) / (mass * cv), p, 0.0, xb
            w = 2.28 * sp + (gas_term * max(p - p_motored, 0.0)
                             if fired and angle > spark else 0.0)
            hc = c_w * 3.26 * bore ** -0.2 * (p * 1e-3) ** 0.8 * temp ** -0.55 * w ** 0.8
            wall = hc * (2.0 * area_p + 4.0 * vol / bore) * (temp - t_wall) / omega
            return (release - p * dvol - wall) / (mass * cv), p, wall, xb
        return rhs


def _rk4(rhs, grid, t_start, p_motored):
    """Classical RK4 of ``rhs`` over ``grid`` from ``T = t_start``; the motored pressure
    (``None``: zero) at the nodes and, for the half steps, the mean of its two nodes.
    Returns ``(T, p, x_b, Q_wall)``."""
    n = grid.size - 1
    h = grid[1] - grid[0]
    temps, press, xbs = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    temps[0] = t_start
    pm = np.zeros(n + 1) if p_motored is None else np.asarray(p_motored, dtype=float)
    q_wall = 0.0
    for i in range(n):
        a, t = grid[i], temps[i]
        mid = 0.5 * (pm[i] + pm[i + 1])
        k1, press[i], w1, xbs[i] = rhs(a, t, pm[i])
        k2, _, w2, _ = rhs(a + h / 2, t + h / 2 * k1, mid)
        k3, _, w3, _ = rhs(a + h / 2, t + h / 2 * k2, mid)
        k4, _, w4, _ = rhs(a + h, t + h * k3, pm[i + 1])
        temps[i + 1] = t + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q_wall += h / 6 * (w1 + 2 * w2 + 2 * w3 + w4)
    _, press[n], _, xbs[n] = rhs(grid[n], temps[n], pm[n])
    return temps, press, xbs, q_wall


def _motored(op: OperatingPoint) -> OperatingPoint:
    from dataclasses import replace
    return replace(op, fired=False)


def mixture_properties(cylinder: CanteraCylinder, temperature, burnt_fraction,
                       residual_fraction: float):
    """``c_v / R`` of the zone at ``temperature`` (K) with ``burnt_fraction`` of the fresh
    charge burnt and ``residual_fraction`` burnt gas in the charge (the run's blend)."""
    c = cylinder.combustion
    r_u, r_b, _, _, cv_u, cv_b, _ = _mixtures(cylinder.lam * c["stoichiometric_afr"])
    xb = residual_fraction + (1.0 - residual_fraction) * np.asarray(burnt_fraction, float)
    t = np.asarray(temperature, dtype=float)
    cv = (1.0 - xb) * np.interp(t, _T_GRID, cv_u) + xb * np.interp(t, _T_GRID, cv_b)
    return cv / ((1.0 - xb) * r_u + xb * r_b)
