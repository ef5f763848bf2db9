"""Cylinder pressure of a four-stroke spark-ignition engine: the analytic model of Eriksson
and Andersson (SAE 2002-01-0371, thesis ref. [78]; thesis sections 3.2 and 4.2), per cylinder.

The model joins the asymptotes of the four strokes (thesis eqs. 3.19-3.20, 4.19-4.21):

* intake at manifold pressure ``p_man`` (from EVC to IVC);
* polytropic compression from IVC, ``p_c = p_ivc (V_ivc / V)^k_c``,
  ``T_c = T_ivc (V_ivc / V)^(k_c - 1)``, ``p_ivc = p_man``,
  ``T_ivc = (1 - x_r) T_man + x_r T_r``;
* combustion as a constant-volume temperature rise at the combustion angle ``theta_c``
  (default TDC): ``Delta T = (1 - x_r) q_HV eta_f(lambda) / ((lambda (A/F)_s + 1) c_v)``,
  ``eta_f = eta_max min(1, 1.2 lambda - 0.2)``, ``T_3 = T_c(theta_c) + Delta T``,
  ``p_3 = p_c(theta_c) T_3 / T_c(theta_c)``, ``V_3 = V(theta_c)``;
* polytropic expansion ``p_e = p_3 (V_3 / V)^k_e``, ``T_e = T_3 (V_3 / V)^(k_e - 1)``;
* the two polytropes blended by the Wiebe mass fraction burnt from the spark (start of
  combustion): ``p = (1 - x_b) p_c + x_b p_e`` (eq. 4.21 for ``x_b``);
* blow-down after EVO: ``p = p_exh + w (p_closed - p_exh)`` with the raised-cosine weight
  ``w = (1 + cos(pi (theta - theta_EVO) / Delta theta_bd)) / 2`` falling from 1 to 0 over
  ``blowdown_deg``;
* exhaust stroke at ``p_exh``; during the valve overlap (IVO to EVC) the same raised-cosine
  weight takes the pressure from ``p_exh`` to ``p_man``; then intake again.

Every join is continuous in pressure (the compression polytrope starts from ``p_man`` at IVC;
the cosine blends have zero slope at both ends), so the piston forces contain no jumps that
would stall a step-size controlled ODE solver.  The only kinks (continuous value, jump in
slope) are at IVC.

A misfire (thesis section 4.4.2) replaces the burn by nothing: intake, the compression
polytrope, which the unburnt charge follows back down on the expansion stroke (``k_e`` is
the burnt gas's exponent: with the wall loss taken apart, ``heat_transfer = "woschni"``,
its isentrope; a misfired charge expanding on it would give back more work than its
compression took), blow-down and exhaust as in a fired cycle.

The trapped charge is a per-cycle quantity; as the thesis does, it is taken quasi-steady from
the current manifold pressure and temperature: ``m = p_ivc V_ivc / (R T_ivc)``, of which
``(1 - x_r)`` is fresh mixture of air and fuel in the ratio ``lambda (A/F)_s``.

Crank angles inside this module are each cylinder's angle after its own firing TDC, from
:func:`fpem.mechanism.phasing.cycle_angle`; the keys of the ``[combustion]`` section that end in
``_deg`` are in degrees after firing TDC (the gas-exchange TDC is at +-360 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fpem.definition import Engine
from fpem.engine.cylinder.combustion_params import (CombustionParameters, combustion_efficiency,
                                           wiebe_parameters)
from fpem.mechanism.closed_form import dead_centre_positions
from fpem.mechanism.phasing import firing_angles, tdc_angles

__all__ = ["CycleMetrics", "CylinderPressureModel"]

_TWO_PI = 2.0 * math.pi
_FOUR_PI = 4.0 * math.pi


# --------------------------------------------------------------------------- metrics

@dataclass(frozen=True)
class CycleMetrics:
    """Per-cylinder figures of one quasi-steady cycle; every field has shape (n_cylinders,).

    Attributes
    ----------
    gross_imep, net_imep : ndarray
        Indicated mean effective pressure, Pa: work over the compression and expansion strokes
        (-180 to +180 deg), resp. over the whole 720 deg, divided by the swept volume.
    pumping_mep : ndarray
        ``net_imep - gross_imep``, Pa (negative when the engine pumps).
    gross_work, indicated_work : ndarray
        ``oint p dV`` over the strokes above, J (``indicated_work`` is the net one).
    heat_released : ndarray
        ``m_f q_HV eta_f = m c_v Delta T``, J (0 for a misfire).
    heat_rejected_compression, heat_rejected_expansion : ndarray
        Heat leaving the gas along the compression polytrope (IVC to ``theta_c``) and the
        expansion polytrope (``theta_c`` to EVO), J, from the first law with ``U = pV/(gamma-1)``:
        ``Q_out = (p_2 V_2 - p_1 V_1) (1/(k - 1) - 1/(gamma - 1))`` (thesis section 4.4.4).
    exhaust_energy : ndarray
        Internal energy at EVO on the expansion polytrope above that at IVC,
        ``(p_EVO V_EVO - p_ivc V_ivc) / (gamma - 1)``, J: what blow-down and exhaust carry off.
    asymptote_work : ndarray
        Work of the asymptotic cycle (compression polytrope, constant-volume burn at
        ``theta_c``, expansion polytrope) from IVC to EVO, J.  By the first law
        ``asymptote_work = heat_released - heat_rejected_compression - heat_rejected_expansion
        - exhaust_energy``.
    peak_pressure : ndarray
        Pa.
    peak_pressure_angle_deg : ndarray
        deg after firing TDC.
    trapped_mass, trapped_air_mass, trapped_fuel_mass : ndarray
        kg per cylinder and cycle.
    """

    gross_imep: np.ndarray
    net_imep: np.ndarray
    pumping_mep: np.ndarray
    gross_work: np.ndarray
    indicated_work: np.ndarray
    heat_released: np.ndarray
    heat_rejected_compression: np.ndarray
    heat_rejected_expansion: np.ndarray
    exhaust_energy: np.ndarray
    asymptote_work: np.ndarray
    peak_pressure: np.ndarray
    peak_pressure_angle_deg: np.ndarray
    trapped_mass: np.ndarray
    trapped_air_mass: np.ndarray
    trapped_fuel_mass: np.ndarray


# --------------------------------------------------------------------------- model

class CylinderPressureModel:
    """Pressure, temperature and piston force of every cylinder as functions of crank angle.

    Parameters
    ----------
    engine : Engine
        Geometry (bore, crank radius, rod length, pin offset), phasing (firing order) and,
        unless ``parameters`` is given, the ``[combustion]`` section.
    parameters : CombustionParameters, optional
        Overrides the engine's section.

    Notes
    -----
    Every per-state method takes ``theta`` (crank angle, rad, shape ``(...)``),
    ``manifold_pressure`` (Pa) and ``manifold_temperature`` (K) broadcastable to ``(...)``,
    and keyword arguments broadcastable to ``(..., N)`` (per cylinder):
    ``spark_advance_deg`` (deg before firing TDC, default the section's), ``air_fuel_ratio``
    (default the section's) and ``fired`` (bool, ``False`` = misfire).  Results have shape
    ``(..., N)``.
    """

    def __init__(self, engine: Engine, parameters: CombustionParameters | None = None):
        self.engine = engine
        self.parameters = p = parameters or CombustionParameters.from_engine(engine)
        a = engine.arrays
        self.n_cylinders = engine.n_cylinders
        self._radius = float(a.radius)
        self._length_sq = np.asarray(a.rod_length) ** 2
        self._offset = np.asarray(a.pin_offset, dtype=float)
        self._pin_phase = np.asarray(a.pin_phase, dtype=float)
        #: piston crown area A_p per cylinder, m^2, shape (N,)
        self.piston_area = np.asarray(a.piston_area, dtype=float)
        s_top, s_bottom = dead_centre_positions(engine)
        self._s_top = s_top
        #: swept volume per cylinder, m^3, shape (N,)
        self.swept_volume = self.piston_area * (s_top - s_bottom)
        #: clearance volume per cylinder V_c = V_d,i / (r_c - 1), m^3, shape (N,)
        self.clearance_volume = self.swept_volume / (p.compression_ratio - 1.0)
        self._firing = firing_angles(engine)
        # crank-pin angle from the cylinder axis at firing TDC: a = a_tdc + psi
        self._a_tdc = np.mod(tdc_angles(engine) + self._pin_phase, _TWO_PI)

        rad = math.radians
        self._ivc = rad(p.ivc_deg)
        self._evo = rad(p.evo_deg)
        self._ivo = rad(p.ivo_deg if p.ivo_deg > p.evo_deg else p.ivo_deg + 720.0)
        self._evc = rad(p.evc_unwrapped_deg)
        self._blowdown = rad(p.blowdown_deg)
        self._theta_c = rad(p.combustion_angle_deg)
        self._wiebe_a, self._wiebe_m, total = wiebe_parameters(p.burn_delay_deg,
                                                               p.burn_duration_deg)
        self._wiebe_total = rad(total)
        self._kc = p.polytropic_compression
        self._ke = p.polytropic_expansion
        self._gamma = p.heat_capacity_ratio
        self.volume_ivc = self._volume_psi(self._ivc)
        self.volume_combustion = self._volume_psi(self._theta_c)
        self.volume_evo = self._volume_psi(self._evo)
        self._closed_end = self._evo + self._blowdown      # end of blow-down, rad
        self._volume_blowdown_end = self._volume_psi(self._closed_end)
        self._compression_at_c = (self.volume_ivc / self.volume_combustion) ** self._kc
        # per-cylinder constants as Python floats for the scalar fast path
        self._scalar = tuple(zip(*(np.asarray(x, dtype=float).tolist() for x in (
            self._firing, self._a_tdc, self.clearance_volume, self.piston_area, self._s_top,
            self._length_sq, self._offset, self.volume_ivc, self.volume_combustion,
            self._compression_at_c))))

    # ----------------------------------------------------------------- geometry

    def _volume_from_pin_angle(self, pin_angle, cylinder=slice(None)):
        r = self._radius
        u = self._offset[cylinder] - r * np.sin(pin_angle)
        s = r * np.cos(pin_angle) + np.sqrt(self._length_sq[cylinder] - u * u)
        return self.clearance_volume[cylinder] + self.piston_area[cylinder] * (
            self._s_top[cylinder] - s)

    def _volume_psi(self, psi, cylinder=None):
        """Volume at cycle angle ``psi`` (rad after each cylinder's firing TDC), m^3; with
        ``cylinder`` (0-based) that cylinder's alone (the same expressions)."""
        if cylinder is None:
            return self._volume_from_pin_angle(self._a_tdc + psi)
        return self._volume_from_pin_angle(self._a_tdc[cylinder] + psi, cylinder)

    def volume(self, theta) -> np.ndarray:
        """Cylinder volumes, m^3, shape (..., N).

        ``V = V_c + A_p (s_TDC - s(theta))`` with ``s`` of docs/conventions.md (eq. 1.1 with pin
        offset) and ``V_c = V_d,i / (r_c - 1)``.

        Parameters
        ----------
        theta : array_like, shape (...)
            Crank angle, rad.
        """
        theta = np.asarray(theta, dtype=float)[..., None]
        return self._volume_from_pin_angle(theta + self._pin_phase)

    def cycle_angle(self, theta) -> np.ndarray:
        """Each cylinder's angle after its firing TDC in [-2 pi, 2 pi), rad, shape (..., N)."""
        theta = np.asarray(theta, dtype=float)[..., None]
        return np.mod(theta - self._firing + _TWO_PI, _FOUR_PI) - _TWO_PI

    # ----------------------------------------------------------------- charge

    def _lambda(self, air_fuel_ratio):
        p = self.parameters
        afr = p.air_fuel_ratio if air_fuel_ratio is None else air_fuel_ratio
        lam = np.asarray(afr, dtype=float) / p.stoichiometric_afr
        if np.any(~(lam > 1.0 / 6.0)):
            raise ValueError(f"air_fuel_ratio: {afr!r} gives lambda <= 1/6 (no combustion "
                             f"efficiency; {self.engine.source})")
        return lam

    def _spark(self, spark_advance_deg):
        adv = self.parameters.spark_advance_deg if spark_advance_deg is None else spark_advance_deg
        soc = -np.radians(np.asarray(adv, dtype=float))
        if np.any(~((soc > self._ivc) & (soc < self._evo))):
            raise ValueError(
                f"spark_advance_deg: {adv!r} puts the spark outside the closed part of the cycle "
                f"(IVC {self.parameters.ivc_deg:g} to EVO {self.parameters.evo_deg:g} deg after "
                f"firing TDC; {self.engine.source}: combustion)")
        return soc

    def _ivc_temperature(self, manifold_temperature):
        p = self.parameters
        t_man = np.asarray(manifold_temperature, dtype=float)
        if np.any(~(t_man > 0)):
            raise ValueError("manifold_temperature: must be positive, got "
                             f"{manifold_temperature!r}")
        return (1.0 - p.residual_fraction) * t_man + p.residual_fraction * p.residual_temperature

    def _temperature_rise(self, lam):
        """Constant-volume temperature rise Delta T of a fired charge, K."""
        p = self.parameters
        eta = combustion_efficiency(lam, p.combustion_efficiency)
        return ((1.0 - p.residual_fraction) * p.heating_value * eta
                / ((lam * p.stoichiometric_afr + 1.0) * p.cv))

    def trapped_mass(self, manifold_pressure, manifold_temperature, *, air_fuel_ratio=None):
        """Trapped charge per cylinder and cycle, kg: ``(total, air, fuel)``, each (..., N).

        ``m = p_man V_ivc / (R T_ivc)``; fresh mixture ``(1 - x_r) m`` split as
        ``lambda (A/F)_s : 1``.
        """
        p = self.parameters
        p_man = self._manifold(manifold_pressure)
        t_ivc = self._ivc_temperature(manifold_temperature)[..., None]
        lam = self._lambda(air_fuel_ratio)
        total = p_man * self.volume_ivc / (p.gas_constant * t_ivc)
        fresh = (1.0 - p.residual_fraction) * total
        fuel = fresh / (lam * p.stoichiometric_afr + 1.0)
        return total, fresh - fuel, fuel

    @staticmethod
    def _manifold(manifold_pressure):
        p_man = np.asarray(manifold_pressure, dtype=float)
        if np.any(~(p_man > 0)):
            raise ValueError(f"manifold_pressure: must be positive, got {manifold_pressure!r}")
        return p_man[..., None]

    # ----------------------------------------------------------------- scalar fast path

    def _pressure_scalar(self, theta, p_man, t_man, spark_advance_deg, air_fuel_ratio, fired):
        """:meth:`pressure` for one crank angle with math-module arithmetic, shape (N,).

        The same formulas as :meth:`_state`, evaluated only for the phase each cylinder is
        in; the ODE right-hand side calls this at every stage.
        """
        par = self.parameters
        n = self.n_cylinders
        if not p_man > 0.0:
            raise ValueError(f"manifold_pressure: must be positive, got {p_man!r}")
        if not t_man > 0.0:
            raise ValueError(f"manifold_temperature: must be positive, got {t_man!r}")

        def per_cylinder(value, default):
            if value is None:
                return [default] * n
            if isinstance(value, (int, float)) or np.ndim(value) == 0:
                return [float(value)] * n
            return [float(x) for x in np.broadcast_to(value, (n,))]

        advances = per_cylinder(spark_advance_deg, par.spark_advance_deg)
        afrs = per_cylinder(air_fuel_ratio, par.air_fuel_ratio)
        if isinstance(fired, (bool, np.bool_)):
            fires = [bool(fired)] * n
        else:
            fires = [bool(x) for x in np.broadcast_to(np.asarray(fired, dtype=bool), (n,))]
        ivc_, evo_ = self._ivc, self._evo
        for adv in advances:
            if not ivc_ < -math.radians(adv) < evo_:
                self._spark(adv)                        # raises with the message
        for afr in afrs:
            if not afr / par.stoichiometric_afr > 1.0 / 6.0:
                self._lambda(afr)                       # raises with the message
        x_r = par.residual_fraction
        t_ivc = (1.0 - x_r) * t_man + x_r * par.residual_temperature
        kc, ke = self._kc, self._ke
        ivc, evo, ivo, evc = self._ivc, self._evo, self._ivo, self._evc
        closed_end, blowdown, theta_c = self._closed_end, self._blowdown, self._theta_c
        p_exh = par.exhaust_pressure
        r = self._radius
        out = np.empty(n)
        for i, (firing, a_tdc, v_c, area, s_top, l_sq, e, v_ivc, v3, comp_c) in \
                enumerate(self._scalar):
            psi = (theta - firing + _TWO_PI) % _FOUR_PI - _TWO_PI
            u = ivc + (psi - ivc) % _FOUR_PI
            if u <= closed_end:
                soc = -math.radians(advances[i])
                a = a_tdc + u
                w = e - r * math.sin(a)
                vol = v_c + area * (s_top - r * math.cos(a) - math.sqrt(l_sq - w * w))
                p_c = p_man * (v_ivc / vol) ** kc
                if fires[i]:
                    lam = afrs[i] / par.stoichiometric_afr
                    eta = par.combustion_efficiency * min(1.0, max(0.0, 1.2 * lam - 0.2))
                    delta_t = ((1.0 - x_r) * par.heating_value * eta
                               / ((lam * par.stoichiometric_afr + 1.0) * par.cv))
                    x = max(u - soc, 0.0) / self._wiebe_total
                    x_b = -math.expm1(-self._wiebe_a * x ** (self._wiebe_m + 1.0))
                else:
                    delta_t = 0.0
                    x_b = 0.0              # unburnt: the compression polytrope
                if x_b > 0.0:
                    t_c = t_ivc * comp_c ** ((kc - 1.0) / kc)
                    p_e = p_man * comp_c * (t_c + delta_t) / t_c * (v3 / vol) ** ke
                    p_closed = p_c + x_b * (p_e - p_c)
                else:
                    p_closed = p_c
                if u > evo:
                    weight = 0.5 * (1.0 + math.cos(math.pi * (u - evo) / blowdown))
                    out[i] = p_exh + weight * (p_closed - p_exh)
                else:
                    out[i] = p_closed
            elif u <= ivo:
                out[i] = p_exh
            elif u <= evc:
                weight = 0.5 * (1.0 - math.cos(math.pi * (u - ivo) / (evc - ivo)))
                out[i] = p_exh + weight * (p_man - p_exh)
            else:
                out[i] = p_man
        return out

    def _is_scalar_call(self, theta, manifold_pressure, manifold_temperature, *rest):
        scalar = (float, int, np.floating)
        for x in (theta, manifold_pressure, manifold_temperature):
            if not (isinstance(x, scalar) or np.ndim(x) == 0):
                return False
        return all(x is None or isinstance(x, (bool, float, int, np.generic)) or np.ndim(x) == 0
                   or np.shape(x) == (self.n_cylinders,) for x in rest)

    # ----------------------------------------------------------------- traces

    def _state(self, psi, manifold_pressure, manifold_temperature, spark_advance_deg,
               air_fuel_ratio, fired, want_temperature):
        """Pressure (and temperature) at cycle angles ``psi`` (rad, (..., N))."""
        par = self.parameters
        p_man = self._manifold(manifold_pressure)
        t_ivc = self._ivc_temperature(manifold_temperature)[..., None]
        lam = self._lambda(air_fuel_ratio)
        soc = self._spark(spark_advance_deg)
        fired = np.asarray(fired, dtype=bool)
        p_exh = par.exhaust_pressure
        kc, ke = self._kc, self._ke

        ivc, evo = self._ivc, self._evo
        u = ivc + np.mod(psi - ivc, _FOUR_PI)              # unwrapped: [ivc, ivc + 4 pi)
        closed_region = u <= self._closed_end            # here u == psi
        vol = self._volume_psi(u)

        ratio_c = self.volume_ivc / vol
        p_c = p_man * ratio_c ** kc
        delta_t = np.where(fired, self._temperature_rise(lam), 0.0)
        t_c_at_c = t_ivc * self._compression_at_c ** ((kc - 1.0) / kc)
        t3 = t_c_at_c + delta_t
        p3 = p_man * self._compression_at_c * (t3 / t_c_at_c)
        ratio_e = self.volume_combustion / vol
        p_e = p3 * ratio_e ** ke
        x = np.maximum(u - soc, 0.0) / self._wiebe_total
        x_b = -np.expm1(-self._wiebe_a * x ** (self._wiebe_m + 1.0))
        x_b = np.where(fired, x_b, 0.0)        # a misfire stays on the compression polytrope
        p_closed = p_c + x_b * (p_e - p_c)

        # blow-down weight: 1 up to EVO, raised cosine to 0 at EVO + blowdown
        phase_bd = np.clip((u - evo) / self._blowdown, 0.0, 1.0)
        w_bd = 0.5 * (1.0 + np.cos(np.pi * phase_bd))
        # overlap weight: 0 (exhaust) at IVO to 1 (manifold) at EVC
        phase_ov = np.clip((u - self._ivo) / (self._evc - self._ivo), 0.0, 1.0)
        w_ov = 0.5 * (1.0 - np.cos(np.pi * phase_ov))
        p_open = p_exh + w_ov * (p_man - p_exh)
        pressure = np.where(closed_region, p_exh + w_bd * (p_closed - p_exh), p_open)
        if not want_temperature:
            return pressure, None

        n_exp = np.where(fired, (ke - 1.0) / ke, (kc - 1.0) / kc)
        t_closed = (t_ivc * ratio_c ** (kc - 1.0)) * (1.0 - x_b) \
            + x_b * (t3 * ratio_e ** (ke - 1.0))
        t_blow = t_closed * (pressure / p_closed) ** n_exp
        # temperature at the end of blow-down, then held on the exhaust stroke
        v_end = self._volume_blowdown_end
        p_e_end = p3 * (self.volume_combustion / v_end) ** ke
        p_c_end = p_man * (self.volume_ivc / v_end) ** kc
        x_end = np.maximum(self._closed_end - soc, 0.0) / self._wiebe_total
        xb_end = np.where(fired, -np.expm1(-self._wiebe_a * x_end ** (self._wiebe_m + 1.0)), 0.0)
        p_closed_end = p_c_end + xb_end * (p_e_end - p_c_end)
        t_closed_end = (t_ivc * (self.volume_ivc / v_end) ** (kc - 1.0)) * (1.0 - xb_end) \
            + xb_end * t3 * (self.volume_combustion / v_end) ** (ke - 1.0)
        t_exhaust = t_closed_end * (p_exh / p_closed_end) ** n_exp
        t_open = t_exhaust + w_ov * (t_ivc - t_exhaust)
        temperature = np.where(closed_region, t_blow, t_open)
        return pressure, temperature

    def pressure(self, theta, manifold_pressure, manifold_temperature, *,
                 spark_advance_deg=None, air_fuel_ratio=None, fired=True) -> np.ndarray:
        """Cylinder pressures, Pa, shape (..., N).

        Parameters
        ----------
        theta : array_like, shape (...)
            Crank angle, rad (docs/conventions.md).
        manifold_pressure : array_like, broadcastable to (...)
            ``P_man``, Pa; taken as ``p_ivc`` (quasi-steady).
        manifold_temperature : array_like, broadcastable to (...)
            ``T_man``, K.
        spark_advance_deg : array_like, broadcastable to (..., N), optional
            deg before firing TDC; default ``combustion.spark_advance_deg``.
        air_fuel_ratio : array_like, broadcastable to (..., N), optional
            A/F of the trapped charge; default ``combustion.air_fuel_ratio``.
        fired : bool or array_like of bool, broadcastable to (..., N)
            ``False`` is a misfire.

        Raises
        ------
        ValueError
            Naming the argument, for a spark outside IVC..EVO, lambda <= 1/6 or a non-positive
            manifold pressure or temperature.
        """
        if self._is_scalar_call(theta, manifold_pressure, manifold_temperature,
                                spark_advance_deg, air_fuel_ratio, fired):
            return self._pressure_scalar(float(theta), float(manifold_pressure),
                                         float(manifold_temperature), spark_advance_deg,
                                         air_fuel_ratio, fired)
        psi = self.cycle_angle(theta)
        return self._state(psi, manifold_pressure, manifold_temperature, spark_advance_deg,
                           air_fuel_ratio, fired, False)[0]

    def temperature(self, theta, manifold_pressure, manifold_temperature, *,
                    spark_advance_deg=None, air_fuel_ratio=None, fired=True) -> np.ndarray:
        """Cylinder gas temperatures, K, shape (..., N); arguments as :meth:`pressure`.

        Closed part: ``(1 - x_b) T_c + x_b T_e``; blow-down: isentropic with ``k_e`` from the
        closed-cylinder state to the blended pressure; exhaust stroke: the temperature at the
        end of blow-down; overlap: raised-cosine blend to ``T_ivc``; intake: ``T_ivc``.
        """
        psi = self.cycle_angle(theta)
        return self._state(psi, manifold_pressure, manifold_temperature, spark_advance_deg,
                           air_fuel_ratio, fired, True)[1]

    def piston_forces(self, theta, manifold_pressure, manifold_temperature, *,
                      spark_advance_deg=None, air_fuel_ratio=None, fired=True) -> np.ndarray:
        """Gas force on each piston ``F = (p - p_ck) A_p``, N, shape (..., N), > 0 toward the
        crank (thesis eq. 4.18); arguments as :meth:`pressure`."""
        p = self.pressure(theta, manifold_pressure, manifold_temperature,
                          spark_advance_deg=spark_advance_deg, air_fuel_ratio=air_fuel_ratio,
                          fired=fired)
        return (p - self.parameters.crankcase_pressure) * self.piston_area

    # ----------------------------------------------------------------- cycle figures

    def cycle(self, manifold_pressure: float, manifold_temperature: float, *,
              spark_advance_deg=None, air_fuel_ratio=None, fired=True,
              n: int = 2881) -> CycleMetrics:
        """Figures of one cycle per cylinder at a fixed operating point.

        Parameters
        ----------
        manifold_pressure, manifold_temperature : float
            Pa, K.
        spark_advance_deg, air_fuel_ratio, fired : scalar or shape (N,)
            As :meth:`pressure`.
        n : int
            Points of the 720 deg grid the work integrals use (trapezoidal rule).

        Returns
        -------
        CycleMetrics
        """
        psi = np.linspace(-_TWO_PI, _TWO_PI, int(n))[:, None] + np.zeros(self.n_cylinders)
        p_trace, _ = self._state(psi, manifold_pressure, manifold_temperature,
                                 spark_advance_deg, air_fuel_ratio, fired, False)
        vol = self._volume_psi(psi)
        dv = np.diff(vol, axis=0)
        p_mid = 0.5 * (p_trace[1:] + p_trace[:-1])
        work_steps = p_mid * dv
        net = work_steps.sum(axis=0)
        inner = (psi[1:, 0] + psi[:-1, 0]) * 0.5
        gross_mask = np.abs(inner) < np.pi
        gross = work_steps[gross_mask].sum(axis=0)

        k = np.argmax(p_trace, axis=0)
        k = np.clip(k, 1, len(psi) - 2)
        cols = np.arange(self.n_cylinders)
        y0, y1, y2 = p_trace[k - 1, cols], p_trace[k, cols], p_trace[k + 1, cols]
        denom = y0 - 2.0 * y1 + y2
        shift = np.where(denom != 0.0, 0.5 * (y0 - y2) / np.where(denom != 0, denom, 1.0), 0.0)
        step = psi[1, 0] - psi[0, 0]
        peak_angle = np.degrees(psi[k, 0] + shift * step)
        peak = y1 - 0.25 * (y0 - y2) * shift

        par = self.parameters
        total, air, fuel = self.trapped_mass(manifold_pressure, manifold_temperature,
                                             air_fuel_ratio=air_fuel_ratio)
        lam = self._lambda(air_fuel_ratio)
        fired_arr = np.broadcast_to(np.asarray(fired, dtype=bool), (self.n_cylinders,))
        eta = combustion_efficiency(lam, par.combustion_efficiency)
        heat = np.where(fired_arr, fuel * par.heating_value * eta, 0.0)

        p_man = float(manifold_pressure)
        t_ivc = float(self._ivc_temperature(manifold_temperature))
        gamma, kc, ke = self._gamma, self._kc, self._ke
        p2 = p_man * self._compression_at_c
        v1, v3, v4 = self.volume_ivc, self.volume_combustion, self.volume_evo
        t2 = t_ivc * self._compression_at_c ** ((kc - 1.0) / kc)
        delta_t = np.where(fired_arr, self._temperature_rise(lam), 0.0)
        p3 = p2 * (t2 + delta_t) / t2
        ke = np.where(fired_arr, ke, kc)           # a misfire expands on k_c
        p4 = p3 * (v3 / v4) ** ke
        q_rej_c = (p2 * v3 - p_man * v1) * (1.0 / (kc - 1.0) - 1.0 / (gamma - 1.0))
        q_rej_e = (p4 * v4 - p3 * v3) * (1.0 / (ke - 1.0) - 1.0 / (gamma - 1.0))
        exhaust_energy = (p4 * v4 - p_man * v1) / (gamma - 1.0)
        asym_work = (p_man * v1 - p2 * v3) / (kc - 1.0) + (p3 * v3 - p4 * v4) / (ke - 1.0)
        swept = self.swept_volume

        def vec(x):
            return np.array(np.broadcast_to(x, (self.n_cylinders,)), dtype=float)

        return CycleMetrics(
            gross_imep=vec(gross / swept), net_imep=vec(net / swept),
            pumping_mep=vec((net - gross) / swept), gross_work=vec(gross),
            indicated_work=vec(net), heat_released=vec(heat),
            heat_rejected_compression=vec(q_rej_c), heat_rejected_expansion=vec(q_rej_e),
            exhaust_energy=vec(exhaust_energy), asymptote_work=vec(asym_work),
            peak_pressure=vec(peak), peak_pressure_angle_deg=vec(peak_angle),
            trapped_mass=vec(total), trapped_air_mass=vec(air), trapped_fuel_mass=vec(fuel))

    def mean_indicated_torque(self, manifold_pressure: float, manifold_temperature: float, *,
                              spark_advance_deg=None, air_fuel_ratio=None, fired=True,
                              n: int = 1441) -> float:
        """Cycle-mean indicated torque of all cylinders, N m: ``sum_i W_net,i / (4 pi)``.

        The mean-value baseline of the gas forces (thesis realization 1, Figure 3.10);
        arguments as :meth:`cycle`.
        """
        m = self.cycle(manifold_pressure, manifold_temperature,
                       spark_advance_deg=spark_advance_deg, air_fuel_ratio=air_fuel_ratio,
                       fired=fired, n=n)
        return float(m.indicated_work.sum() / _FOUR_PI)
