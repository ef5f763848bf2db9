"""The trapped charge of each cylinder and cycle, and the pressure it produces.

Air is conserved between the air path and the cylinders: the fresh air a cylinder traps in
one cycle is the port mass flow ``m_ao`` (eq. 3.23, with the volumetric efficiency of
eq. A.1) integrated over that cylinder's induction interval, the crank angle from the
previous inlet-valve closing (of any cylinder) to its own IVC: at every instant the port
flow fills the cylinder whose inlet valve closes next.  At steady state and even firing
that is ``eta_v V_d,i P_man / (R T_man)`` per cylinder, the charge the thesis's ``eta_v``
describes.  The fuel trapped with it is ``m_a / (lambda (A/F)_s)``.

With that charge the pressure of the analytic model (Eriksson and Andersson, thesis eqs.
4.19-4.21) is, per cylinder and cycle ``k``,

    p = A(psi) + B(psi) P_man + C(psi) X_k + D(psi) Y_k

* ``A + B P_man``: the open part (intake at ``P_man``, exhaust at ``p_exh``, the blends of the
  valve overlap and of the blow-down toward ``p_exh``);
* ``X_k = P_man`` at IVC: the compression polytrope starts from the manifold pressure, as
  the thesis and ref. [78] have it, ``C = w_bd ((1 - x_b) R_c + x_b R_c(theta_c) R_e)``
  with ``R_c = (V_ivc/V)^k_c``, ``R_e = (V_3/V)^k_e`` and ``w_bd`` the blow-down weight;
* ``Y_k = R m_f q_HV eta_f(lambda) / (c_v V_3)``: the pressure rise of the
  constant-volume burn at ``theta_c`` (``p_3 - p_2 = m R Delta T / V_3`` with
  ``m Delta T = m_f q_HV eta_f / c_v``), ``D = w_bd x_b R_e``, ``x_b`` the Wiebe
  fraction from the cycle's spark;
* with ``heat_transfer = "woschni"``, less ``E Z_k``: Woschni's wall loss taken off the
  burnt gas by the first law, ``E = w_bd (k_e - 1) V^-k_e F(theta; spark, omega)`` the
  tabulated shape and ``Z_k = r(X, omega, spark) Y_k`` the cycle's own amplitude
  (:mod:`fpem.engine.cylinder.wall_loss`); ``k_e`` is then the burnt gas's isentrope.

Where only the cycle's work counts (realization a's cycle-mean torques, the MVEM, the steady
state, the spark calibration) the loss is carried by the work-equivalent heat-release
efficiency ``eta_hr = 1 - r e / d`` (``e``, ``d`` the work integrals of ``E`` and ``D``):
``D Y eta_hr`` does the work of ``D Y - E Z``.

The burn's pressure rise therefore depends only on the fuel the cylinder trapped (so on the
air it drew) and the combustion efficiency against lambda, its wall loss on the cycle's IVC
pressure, speed and spark too.  The residual fraction ``x_r`` (fixed, or
:func:`fpem.engine.cylinder.residual_gas.fox_cheng_heywood` of the manifold and exhaust pressure and
the speed) sets the temperature at IVC, ``T_ivc = (1 - x_r) T_man + x_r T_r``, and with it the
gas temperatures ``T = T_ivc p V / (X V_ivc)`` the wall heat transfer sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from fpem.engine.cylinder import charge_tables, wall_loss
from fpem.engine.cylinder.residual_gas import fox_cheng_heywood
from fpem.mechanism import tables

__all__ = ["ChargeSettings", "ChargeModel", "SteadyCycle", "RESIDUAL_MODELS",
           "HEAT_TRANSFER_MODELS"]

RESIDUAL_MODELS = ("fixed", "fox-cheng-heywood")
HEAT_TRANSFER_MODELS = ("none", "woschni")
_TWO_PI = 2.0 * math.pi
_FOUR_PI = 4.0 * math.pi


@dataclass(frozen=True)
class ChargeSettings:
    """Residual-gas and heat-transfer settings (``[combustion]`` keys of the same names).

    Attributes
    ----------
    residual_model : {"fixed", "fox-cheng-heywood"}
    residual_overlap_coefficient : float
        ``K_ov`` of :mod:`fpem.engine.cylinder.residual_gas`, rad s^-1 Pa^-1/2.
    heat_transfer : {"none", "woschni"}
    wall_temperature : float
        ``T_wall``, K.
    woschni_multiplier : float
        ``C_w``.
    octane_number : float
        Of the fuel, for the knock limit of the calibrated spark map
        (:mod:`fpem.engine.cylinder.knock`).
    knock_margin_deg : float
        The calibrated map's retard from the knock-limited advance, deg.
    """

    residual_model: str = "fox-cheng-heywood"
    residual_overlap_coefficient: float = 0.0
    heat_transfer: str = "woschni"
    wall_temperature: float = 400.0
    woschni_multiplier: float = 1.0
    octane_number: float = 95.0
    knock_margin_deg: float = 2.0

    @classmethod
    def from_engine(cls, engine) -> "ChargeSettings":
        """The keys of the engine's ``[combustion]`` section (defaults when absent)."""
        v = engine.section("combustion") or {}
        out = {}
        for f in ("residual_model", "residual_overlap_coefficient", "heat_transfer",
                  "wall_temperature", "woschni_multiplier", "octane_number",
                  "knock_margin_deg"):
            if v.get(f) is not None:
                out[f] = v[f]
        return cls(**out)


@dataclass(frozen=True)
class SteadyCycle:
    """Figures of one cycle at a steady operating point, per cylinder (shape (N,)).

    Attributes
    ----------
    gross_work, net_work : ndarray
        ``oint p dV`` from -180 to +180 deg, resp. over 720 deg, J.
    gross_imep, net_imep, pumping_mep : ndarray
        Pa (``pumping_mep = gross - net``, > 0 when the engine pumps).
    trapped_air, trapped_fuel : ndarray
        kg per cylinder and cycle.
    fuel_heat : ndarray
        ``m_f q_HV``, J (the fuel's heating value; efficiencies are against it).
    residual_fraction, heat_release_efficiency : ndarray
        ``x_r``, ``eta_hr``.
    indicated_efficiency : ndarray
        Gross indicated work over ``m_f q_HV``.
    peak_pressure : ndarray
        Pa.
    peak_pressure_deg : ndarray
        deg after firing TDC.
    """

    gross_work: np.ndarray
    net_work: np.ndarray
    gross_imep: np.ndarray
    net_imep: np.ndarray
    pumping_mep: np.ndarray
    trapped_air: np.ndarray
    trapped_fuel: np.ndarray
    fuel_heat: np.ndarray
    residual_fraction: np.ndarray
    heat_release_efficiency: np.ndarray
    indicated_efficiency: np.ndarray
    peak_pressure: np.ndarray
    peak_pressure_deg: np.ndarray


class ChargeModel:
    """Per-cycle charge and the pressure decomposition of the module docstring.

    Parameters
    ----------
    pressure_model : fpem.engine.cylinder.combustion.CylinderPressureModel
        Geometry, valve events, Wiebe burn and the ``[combustion]`` constants.
    intake : fpem.engine.air.airpath.IntakeParameters
        ``eta_v`` and the manifold state (``R``, ``T_man``).
    settings : ChargeSettings
    """

    def __init__(self, pressure_model, intake, settings: ChargeSettings):
        self.model = m = pressure_model
        self.intake = intake
        self.settings = settings
        self.parameters = par = m.parameters
        self.n_cylinders = m.n_cylinders
        self.swept_volume = m.swept_volume
        self.piston_area = m.piston_area
        self.bore = np.sqrt(4.0 * m.piston_area / math.pi)
        self.stroke = m.swept_volume / m.piston_area
        self._rc_c = m._compression_at_c
        self._v3 = m.volume_combustion
        self._v_ivc = m.volume_ivc
        # Y per kg of trapped fuel at eta_f = eta_hr = 1, Pa/kg, (N,)
        self._rise_per_fuel = par.gas_constant * par.heating_value / (par.cv * self._v3)

    # ----------------------------------------------------------------- cycle scalars

    def lam(self, air_fuel_ratio=None):
        """``lambda`` of the burnt charge (default the section's A/F)."""
        return self.model._lambda(air_fuel_ratio)

    def residual_fraction(self, manifold_pressure, omega, lam=1.0):
        """``x_r`` of a cycle whose inlet valve closes at ``P_man`` and ``omega``."""
        s, par = self.settings, self.parameters
        if s.residual_model == "fixed":
            return np.full(np.broadcast_shapes(np.shape(manifold_pressure), np.shape(omega),
                                               np.shape(lam)), par.residual_fraction)
        return fox_cheng_heywood(manifold_pressure, par.exhaust_pressure, omega,
                                 par.compression_ratio, s.residual_overlap_coefficient, lam)

    def ivc_temperature(self, residual_fraction):
        """``T_ivc = (1 - x_r) T_man + x_r T_r``, K."""
        x_r = np.asarray(residual_fraction, dtype=float)
        return (1.0 - x_r) * self.intake.manifold_temperature \
            + x_r * self.parameters.residual_temperature

    def steady_trapped_air(self, manifold_pressure, omega):
        """``eta_v V_d,i P_man / (R T_man)``, kg, (..., N): the steady charge of eq. 3.23."""
        from fpem.engine.air.airpath import volumetric_efficiency
        ia = self.intake
        eta = volumetric_efficiency(omega, ia)
        p = np.asarray(manifold_pressure, dtype=float)
        return (np.asarray(eta * p, dtype=float)[..., None] * self.swept_volume
                / (ia.gas_constant * ia.manifold_temperature))

    def pressure_rise(self, trapped_air, lam, heat_release_efficiency):
        """``Y = R m_f q_HV eta_f eta_hr / (c_v V_3)``, Pa, (..., N)."""
        from fpem.engine.cylinder.combustion import combustion_efficiency
        par = self.parameters
        fuel = np.asarray(trapped_air, dtype=float) / (np.asarray(lam) * par.stoichiometric_afr)
        eta_f = combustion_efficiency(lam, par.combustion_efficiency)
        return fuel * eta_f * np.asarray(heat_release_efficiency) * self._rise_per_fuel

    # ----------------------------------------------------------------- pressure shape

    def burn_fraction(self, u, soc):
        """Wiebe mass fraction burnt at unwrapped cycle angle ``u`` (rad) for spark ``soc``
        (rad after firing TDC)."""
        m = self.model
        x = np.maximum(u - soc, 0.0) / m._wiebe_total
        return -np.expm1(-m._wiebe_a * x ** (m._wiebe_m + 1.0))

    def shape(self, psi, soc, fired=True):
        """``(A, B, C, D)`` of the module docstring at cycle angles ``psi`` (rad, (..., N)).

        ``soc`` (rad after firing TDC, broadcastable to ``psi``) is the spark of the cycle;
        ``fired`` False gives the misfire's cycle (``D = 0``, the unburnt charge on its
        compression polytrope through the whole closed part).
        """
        m = self.model
        p_exh = self.parameters.exhaust_pressure
        psi = np.asarray(psi, dtype=float)
        u = m._ivc + np.mod(psi - m._ivc, _FOUR_PI)
        closed = u <= m._closed_end
        vol = m._volume_psi(u)
        r_c = (self._v_ivc / vol) ** m._kc
        r_e = (self._v3 / vol) ** m._ke
        fired = np.asarray(fired, dtype=bool)
        # a misfired (or cut) charge never burns: it stays on the compression polytrope
        x_b = np.where(fired, self.burn_fraction(u, soc), 0.0)
        w_bd = 0.5 * (1.0 + np.cos(np.pi * np.clip((u - m._evo) / m._blowdown, 0.0, 1.0)))
        w_ov = 0.5 * (1.0 - np.cos(np.pi * np.clip((u - m._ivo) / (m._evc - m._ivo), 0.0, 1.0)))
        zero = np.zeros(np.broadcast_shapes(psi.shape, np.shape(soc), fired.shape))
        c = np.where(closed, w_bd * ((1.0 - x_b) * r_c + x_b * self._rc_c * r_e), zero)
        d = np.where(closed & fired, w_bd * x_b * r_e, zero)
        a = np.where(closed, (1.0 - w_bd) * p_exh, (1.0 - w_ov) * p_exh) + zero
        b = np.where(closed, 0.0, w_ov) + zero
        return a, b, c, d

    def pressure(self, psi, manifold_pressure, x, y, soc, fired=True, loss=None):
        """Cylinder pressure, Pa, (..., N), from the decomposition.

        ``loss``: ``(Z, omega)`` of the cycles (broadcast to ``psi``), the first-law wall
        loss ``- E Z`` (:mod:`fpem.engine.cylinder.wall_loss`) with ``y`` the loss-free
        ``Y``; None: no loss term (``y`` as given, e.g. with the work-equivalent
        ``eta_hr``)."""
        a, b, c, d = self.shape(psi, soc, fired)
        p = np.asarray(manifold_pressure, dtype=float)
        if p.ndim < np.ndim(psi):
            p = p[..., None]
        out = a + b * p + c * x + d * y
        if loss is not None and self.settings.heat_transfer != "none":
            z, omega = loss
            e = wall_loss.loss_shape(self, psi, soc, omega)
            out = out - np.where(np.asarray(fired, dtype=bool), e * z, 0.0)
        return out

    def loss_amplitude(self, x, omega, soc, y0, cylinder=None):
        """``Z = r Y`` of cycles with loss-free rise ``y0`` (:meth:`loss_ratio`)."""
        return self.loss_ratio(x, omega, soc, cylinder) * np.asarray(y0, dtype=float)

    def steady_pressure(self, psi, manifold_pressure: float, omega: float, trapped_air, soc,
                        air_fuel_ratio=None):
        """The fired cycle's pressure at a steady charge (``X = P_man``, trapped air
        ``trapped_air``, spark ``soc`` per cylinder) as the march takes it: the loss-free
        ``Y`` less the first-law wall loss of the tabulated amplitude, Pa, (..., N)."""
        n = self.n_cylinders
        p, w = float(manifold_pressure), np.full(n, float(omega))
        soc = np.broadcast_to(np.asarray(soc, dtype=float), (n,))
        y0 = np.broadcast_to(self.pressure_rise(trapped_air, self.lam(air_fuel_ratio), 1.0),
                             (n,))
        loss = None
        if self.settings.heat_transfer != "none":
            loss = (self.loss_amplitude(np.full(n, p), w, soc, y0), w)
        return self.pressure(psi, p, np.full(n, p), y0, soc, True, loss=loss)

    # ----------------------------------------------------------------- heat transfer

    def heat_release_efficiency_direct(self, x, y0, omega, soc, residual_fraction,
                                       cylinder: int = 0):
        """``eta_hr`` of cycles, computed (no table): the work-equivalent efficiency of the
        first-law wall loss, ``1 - r e / d`` (:mod:`fpem.engine.cylinder.wall_loss`).

        Parameters
        ----------
        x : array_like, shape (M,)
            ``X`` = pressure at IVC, Pa.
        y0 : array_like, shape (M,)
            ``Y`` without wall loss (``eta_hr = 1``), Pa.
        omega, soc, residual_fraction : array_like, shape (M,)
            rad/s; spark, rad after firing TDC; ``x_r``.
        cylinder : int
            Geometry of this cylinder (0-based).
        """
        if self.settings.heat_transfer == "none":
            return np.ones(np.broadcast_shapes(np.shape(x), np.shape(omega), np.shape(soc)))
        r = self.loss_ratio_direct(x, y0, omega, soc, residual_fraction, cylinder)
        soc_b, omega_b = np.broadcast_arrays(np.asarray(soc, float), np.asarray(omega, float))
        e, d = wall_loss.loss_work(self, soc_b.ravel(), omega_b.ravel(), cylinder)
        return 1.0 - r * (e / d).reshape(soc_b.shape)

    def loss_ratio_direct(self, x, y0, omega, soc, residual_fraction, cylinder: int = 0):
        """``r = Z / Y`` of cycles, computed (no table; :func:`fpem.engine.cylinder.wall_loss.
        loss_ratio_direct`): the first-law wall loss's amplitude per pascal of ``Y``."""
        if self.settings.heat_transfer == "none":
            return np.zeros(np.broadcast_shapes(np.shape(x), np.shape(omega), np.shape(soc)))
        return wall_loss.loss_ratio_direct(self, x, y0, omega, soc, residual_fraction,
                                           cylinder)

    @cached_property
    def _loss_table(self):
        """``F`` of :mod:`fpem.engine.cylinder.wall_loss` (shared as the heat table is)."""
        return charge_tables.shared(self._table_keys[1] + ("loss integral",),
                                    lambda: wall_loss.loss_table(self))

    @cached_property
    def _table_keys(self):
        """The keys of this model's tables in :mod:`fpem.engine.cylinder.charge_tables`:
        ``(work grid, heat table)``."""
        part = charge_tables.model_key(self.model)
        return charge_tables.work_key(self, part), charge_tables.heat_key(self, part)

    @cached_property
    def _heat_table(self):
        """``eta_hr`` on a grid over (ln X, ln omega, spark): (axes, values (N, a, b, c)),
        shared by every model with the same key (:mod:`fpem.engine.cylinder.charge_tables`)."""
        return charge_tables.shared(self._table_keys[1], self._build_heat_table)

    def _build_heat_table(self):
        """:attr:`_heat_table` computed: ``eta_hr`` and, apart (:attr:`_loss_ratio_table`),
        ``r = Z / Y`` on the grid."""
        return self._wall_tables[0]

    @cached_property
    def _loss_ratio_table(self):
        """``r = Z / Y`` of the first-law wall loss on the heat table's grid:
        (axes, values (N, a, b, c))."""
        return self._wall_tables[1]

    @cached_property
    def _wall_tables(self):
        """``((axes, eta_hr), (axes, r))`` on the grid, shared by the heat key."""
        return charge_tables.shared(self._table_keys[1] + ("wall tables",),
                                    self._build_wall_tables)

    def _build_wall_tables(self):
        """:attr:`_wall_tables` computed (:func:`fpem.engine.cylinder.wall_loss.wall_tables`)."""
        return wall_loss.wall_tables(self)

    def heat_release_efficiency(self, x, omega, soc, cylinder=None):
        """``eta_hr`` of cycles at IVC pressure ``x`` (Pa), speed ``omega`` and spark ``soc``
        (rad after firing TDC), each shape (..., N): the work-equivalent efficiency of the
        first-law wall loss at the steady charge (:mod:`fpem.engine.cylinder.wall_loss`),
        tabulated (9 x 11 x 21 points over ln X, ln omega, spark), linear in ln X and ln
        omega and Catmull-Rom (C1) in the spark between the points, held beyond them.
        Shape: the arguments broadcast with (N,); or, with ``cylinder`` (0-based indices),
        the broadcast of the arguments and ``cylinder``."""
        return self._table_value("heat", x, omega, soc, cylinder)

    def loss_ratio(self, x, omega, soc, cylinder=None):
        """``r = Z / Y`` of cycles (the wall loss's amplitude per pascal of the loss-free
        ``Y``), tabulated as :meth:`heat_release_efficiency` is (times ``eta_v(omega)``, taken
        off here); 0 without heat transfer."""
        out = self._table_value("loss", x, omega, soc, cylinder)
        if self.settings.heat_transfer == "none":
            return out
        from fpem.engine.air.airpath import volumetric_efficiency
        return out / volumetric_efficiency(np.asarray(omega, dtype=float), self.intake)

    def _table_value(self, which, x, omega, soc, cylinder):
        """:meth:`heat_release_efficiency` (``which`` "heat") or :meth:`loss_ratio`
        ("loss")."""
        tail = (self.n_cylinders,) if cylinder is None else np.shape(cylinder)
        shape = np.broadcast_shapes(np.shape(x), np.shape(omega), np.shape(soc), tail)
        if self.settings.heat_transfer == "none":
            return np.ones(shape) if which == "heat" else np.zeros(shape)
        if cylinder is None and tables.compiled_enabled():
            return self._table_compiled(which, x, omega, soc, shape)
        lookup = self._heat_lookup if which == "heat" else self._loss_lookup
        cyl = np.broadcast_to(np.arange(self.n_cylinders) if cylinder is None
                              else np.asarray(cylinder, dtype=np.intp), shape)
        return charge_tables.lookup_value(lookup, x, omega, soc, cyl, shape)

    def _table_compiled(self, which, x, omega, soc, shape):
        """:meth:`_table_value` (``cylinder=None``) on the compiled kernel of
        :mod:`fpem.engine.cylinder.charge_kernel`: the same expressions value by value."""
        from fpem.engine.cylinder import charge_kernel
        flat = lambda v: np.ascontiguousarray(
            np.broadcast_to(np.asarray(v, dtype=float), shape)).reshape(-1)
        out = np.empty(shape)
        axes, sizes, table, offsets = self._heat_arrays if which == "heat" \
            else self._loss_arrays
        charge_kernel.heat_release_rows(flat(x), flat(omega), flat(soc), self.n_cylinders,
                                        axes, sizes, table, offsets, out.reshape(-1))
        return out

    @cached_property
    def _heat_arrays(self):
        """:attr:`_heat_lookup` as the compiled kernel's arrays: axes (3, 3), sizes, the flat
        table, the 16 corner offsets (shared as the table is)."""
        return charge_tables.shared(self._table_keys[1] + ("kernel arrays",),
                                    lambda: self._kernel_arrays(self._heat_lookup))

    @cached_property
    def _loss_arrays(self):
        """:attr:`_loss_lookup` as the compiled kernel's arrays."""
        return charge_tables.shared(self._table_keys[1] + ("loss kernel arrays",),
                                    lambda: self._kernel_arrays(self._loss_lookup))

    @staticmethod
    def _kernel_arrays(lk):
        """A lookup's arrays for the compiled kernel."""
        return (np.array(lk["axes"], dtype=float), np.array(lk["sizes"], np.int64),
                np.ascontiguousarray(lk["flat"], float), np.asarray(lk["offsets"], np.int64))

    @cached_property
    def _heat_lookup(self):
        """The table of :attr:`_heat_table` for :meth:`heat_release_efficiency`: uniform axes
        ``(first, step, n)``, the spark axis padded with its end values, flat (shared as the
        table is)."""
        return charge_tables.shared(self._table_keys[1] + ("lookup",),
                                    lambda: self._build_lookup(self._heat_table))

    @cached_property
    def _loss_lookup(self):
        """The table of :attr:`_loss_ratio_table` for :meth:`loss_ratio`."""
        return charge_tables.shared(self._table_keys[1] + ("loss lookup",),
                                    lambda: self._build_lookup(self._loss_ratio_table))

    @staticmethod
    def _build_lookup(heat_table):
        """A lookup of a table on the heat grid."""
        (ax, aw, a_s), table = heat_table
        padded = np.concatenate([table[..., :1], table, table[..., -1:]], axis=-1)
        nx, nw, ns = padded.shape[1:]
        offsets = np.array([(dx * nw + dw) * ns + ds for dx in (0, 1) for dw in (0, 1)
                            for ds in range(4)], dtype=np.intp)
        axes = tuple((float(g[0]), float(g[1] - g[0]), g.size) for g in (ax, aw, a_s))
        for g, (lo, step, n) in zip((ax, aw, a_s), axes):
            assert np.allclose(g, lo + step * np.arange(n), rtol=0, atol=1e-9 * abs(step))
        return dict(axes=axes, sizes=(nx, nw, ns), flat=padded.ravel(), offsets=offsets)

    # ----------------------------------------------------------------- per cycle

    def cycle_values(self, p_ivc, omega, trapped_air, soc, air_fuel_ratio=None):
        """``(X, Y, x_r, eta_hr)`` of cycles (each broadcast to (..., N)).

        Parameters
        ----------
        p_ivc : array_like
            Manifold pressure at the cycle's IVC, Pa.
        omega : array_like
            Speed at IVC, rad/s.
        trapped_air : array_like
            Fresh air trapped, kg.
        soc : array_like
            Spark, rad after firing TDC.
        """
        lam = self.lam(air_fuel_ratio)
        x = np.asarray(p_ivc, dtype=float)
        x_r = self.residual_fraction(x, omega, lam)
        eta_hr = self.heat_release_efficiency(x, omega, soc)
        y = self.pressure_rise(trapped_air, lam, eta_hr)
        return x, y, x_r, eta_hr

    # ----------------------------------------------------------------- steady cycle

    def _work_coefficients(self, soc, fired):
        """Per-cylinder ``oint (A, B, C, D) dV`` gross and net, (2, 4, N), for spark ``soc``
        (rad after firing TDC, shape (N,)); kept per spark on the model and shared with
        every model of the same work key (:mod:`fpem.engine.cylinder.charge_tables`)."""
        key = (tuple(np.round(np.atleast_1d(soc), 12).tolist()), bool(fired))
        cache = self.__dict__.setdefault("_work_cache", {})
        out = cache.get(key)
        if out is None:
            out = cache[key] = charge_tables.shared(
                self._table_keys[0] + key, lambda: self._build_work_coefficients(soc, fired),
                small=True)
        return out

    def _build_work_coefficients(self, soc, fired):
        """:meth:`_work_coefficients` computed: the trapezoid rule on 2881 nodes over the
        cycle."""
        n = 2881
        psi = np.linspace(-_TWO_PI, _TWO_PI, n)[:, None] + np.zeros(self.n_cylinders)
        parts = self.shape(psi, soc, fired)
        vol = self.model._volume_psi(psi)
        dv = np.diff(vol, axis=0)
        inner = 0.5 * (psi[1:, 0] + psi[:-1, 0])
        gross_mask = (np.abs(inner) < np.pi)[:, None]
        out = np.empty((2, 4, self.n_cylinders))
        for q, part in enumerate(parts):
            steps = 0.5 * (part[1:] + part[:-1]) * dv
            out[0, q] = (steps * gross_mask).sum(0)
            out[1, q] = steps.sum(0)
        return out

    @cached_property
    def _work_grid(self):
        """Work coefficients on a 0.5 deg spark grid, for sparks that vary:
        ``(soc (S,), fired (S, 2, 4, N), misfired (2, 4, N))``, shared by every model with
        the same work key (:mod:`fpem.engine.cylinder.charge_tables`)."""
        return charge_tables.shared(self._table_keys[0], self._build_work_grid)

    def _build_work_grid(self):
        """:attr:`_work_grid` computed.  The trapezoid rule of :meth:`_work_coefficients`
        written as weights on the nodes, ``sum_i (f_i + f_i+1) dV_i / 2 = sum_k f_k w_k``;
        the spark enters the shapes only through the burnt fraction (``A``, ``B`` do not
        depend on it, ``C = C_u + x_b C_g``, ``D = x_b D_b``), so every spark's integrals
        are one product of ``x_b`` (S, nodes) with per-node weights: the same sums as the
        exact integrals at each spark, in another order (equal to round-off)."""
        soc = np.radians(np.arange(-60.0, 40.01, 0.5))
        n = 2881
        psi = np.linspace(-_TWO_PI, _TWO_PI, n)[:, None] + np.zeros(self.n_cylinders)
        vol = self.model._volume_psi(psi)
        dv = np.diff(vol, axis=0)                                     # (n-1, N)
        inner = 0.5 * (psi[1:, 0] + psi[:-1, 0])
        gross = (np.abs(inner) < np.pi)[:, None]

        def node_weights(step_weight):                               # (n-1, N) -> (n, N)
            w = np.zeros((n, self.n_cylinders))
            w[:-1] += 0.5 * step_weight
            w[1:] += 0.5 * step_weight
            return w

        weights = (node_weights(dv * gross), node_weights(dv))        # gross, net
        # the shapes at x_b = 0 and x_b = 1 (the spark far after, far before the nodes)
        a, b, c_u, _ = self.shape(psi, 100.0, True)
        _, _, c_1, d_1 = self.shape(psi, -100.0, True)
        c_g = c_1 - c_u
        m = self.model
        u = m._ivc + np.mod(psi[:, 0] - m._ivc, _FOUR_PI)              # (n,)
        x_b = self.burn_fraction(u[None, :], soc[:, None])            # (S, n)
        fired = np.empty((soc.size, 2, 4, self.n_cylinders))
        for g, w in enumerate(weights):
            fired[:, g, 0] = (a * w).sum(0)
            fired[:, g, 1] = (b * w).sum(0)
            fired[:, g, 2] = (c_u * w).sum(0) + x_b @ (c_g * w)
            fired[:, g, 3] = x_b @ (d_1 * w)
        return soc, fired, self._work_coefficients(np.zeros(self.n_cylinders), False)

    def work_coefficients(self, soc, fired=True, exact=True):
        """``oint (A, B, C, D) dV`` (gross, net), shape (..., 2, 4, N), for a spark ``soc``
        (rad after firing TDC) per cylinder, shape (..., N).  ``exact``: for one spark per
        cylinder (shape (N,)) the integrals at that spark (cached); otherwise linear between
        the coefficients of a 0.5 deg spark grid.  Misfired cycles do not depend on the
        spark."""
        soc = np.asarray(soc, dtype=float)
        if exact and soc.ndim <= 1:
            return self._work_coefficients(np.broadcast_to(soc, (self.n_cylinders,)), fired)
        grid, table, miss = self._work_grid
        soc = np.broadcast_to(soc, soc.shape[:-1] + (self.n_cylinders,)) if soc.ndim else \
            np.full(self.n_cylinders, float(soc))
        if not fired:
            return np.broadcast_to(miss, soc.shape[:-1] + miss.shape)
        if tables.compiled_enabled():
            from fpem.engine.cylinder import charge_kernel
            rows = np.ascontiguousarray(soc).reshape(-1, self.n_cylinders)
            out = np.empty((rows.shape[0],) + table.shape[1:])
            charge_kernel.work_rows(rows, float(grid[0]), float(grid[1] - grid[0]),
                                    grid.size - 1.000001, table, out)
            return out.reshape(soc.shape[:-1] + table.shape[1:])
        x = np.clip((soc - grid[0]) / (grid[1] - grid[0]), 0.0, grid.size - 1.000001)
        k = x.astype(int)
        u = x - k
        cyl = np.arange(self.n_cylinders)
        lo = table[k, ..., cyl]            # (..., N, 2, 4)
        hi = table[k + 1, ..., cyl]
        val = lo + u[..., None, None] * (hi - lo)
        return np.moveaxis(val, -3, -1)     # (..., 2, 4, N)

    def steady_cycle(self, manifold_pressure: float, omega: float, spark_advance_deg,
                     air_fuel_ratio=None, fired=True, peak: bool = True) -> SteadyCycle:
        """The cycle at a steady operating point (``X = P_man``, steady trapped air).

        Parameters
        ----------
        manifold_pressure : float
            Pa.
        omega : float
            rad/s.
        spark_advance_deg : float or shape (N,)
            deg before firing TDC.
        peak : bool
            Also find the peak pressure and its angle (a 0.05 deg trace near TDC).
        """
        n = self.n_cylinders
        soc = -np.radians(np.broadcast_to(np.asarray(spark_advance_deg, float), (n,)))
        self.model._spark(-np.degrees(soc))          # range check, raises ValueError
        p = float(manifold_pressure)
        air = self.steady_trapped_air(p, omega)
        x, y, x_r, eta_hr = self.cycle_values(p, omega, air, soc, air_fuel_ratio)
        x = np.broadcast_to(x, (n,))
        y = np.broadcast_to(y, (n,)) if fired else np.zeros(n)
        coef = self._work_coefficients(soc, fired)
        works = coef[:, 0] + coef[:, 1] * p + coef[:, 2] * x + coef[:, 3] * y   # (2, N)
        gross, net = works
        fuel = air / (self.lam(air_fuel_ratio) * self.parameters.stoichiometric_afr)
        fuel_heat = fuel * self.parameters.heating_value
        if peak:
            psi = np.radians(np.arange(-60.0, 120.0, 0.05))[:, None] + np.zeros(n)
            if fired:
                trace = self.steady_pressure(psi, p, omega, air, soc, air_fuel_ratio)
            else:
                trace = self.pressure(psi, p, x, y, soc, fired)
            k = np.argmax(trace, axis=0)
            pk = trace[k, np.arange(n)]
            pk_deg = np.degrees(psi[k, 0])
        else:
            pk = pk_deg = np.full(n, np.nan)
        sv = self.swept_volume
        vec = lambda v: np.array(np.broadcast_to(v, (n,)), dtype=float)
        return SteadyCycle(
            gross_work=vec(gross), net_work=vec(net), gross_imep=vec(gross / sv),
            net_imep=vec(net / sv), pumping_mep=vec((gross - net) / sv), trapped_air=vec(air),
            trapped_fuel=vec(fuel), fuel_heat=vec(fuel_heat), residual_fraction=vec(x_r),
            heat_release_efficiency=vec(eta_hr),
            indicated_efficiency=vec(np.where(fired, gross / fuel_heat, 0.0)),
            peak_pressure=vec(pk), peak_pressure_deg=vec(pk_deg))
