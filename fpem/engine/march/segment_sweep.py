"""The compiled path of the segment sweeps (:mod:`fpem.engine.march.kernels.sweep_kernel`)
and when it
applies.

:func:`sweep_data` packs what the kernel needs from a run's parameters and inputs (the air
path, friction and load scalars, throttle, spark and heat-release tables), or returns None
when the run has a part the kernel does not evaluate; :func:`converge` runs one segment's
sweeps and leaves in the segment's dict what :class:`fpem.engine.march.cycle_forcing.GasForcing`
keeps after a numpy sweep (port mass, event values, node charges, burnt fractions), so the
recording and the latching are the same code on both paths.

The compiled path covers realization b with the conserved charge, healthy or misfiring,
with a constant or piecewise-linear (:class:`ThrottleProfile`) throttle, the spark constant,
a :class:`SparkProfile` or a :class:`SparkMap`, and the load of the engine file, a constant
or a :class:`LoadProfile`.  With the same inputs realization b's quasi-steady charge
(:func:`quasi_steady_data`) and realizations a and MVEM (:mod:`fpem.engine.march.
mean_step`) run compiled on the step march only (``march="sweeps"`` gives them the numpy
sweeps).  Python callables for throttle, spark or load run on the step march, which calls
them (:mod:`fpem.engine.march.kernels.input_calls`; :func:`input_tables` with ``callables``); the
compiled sweeps call none, so ``march="sweeps"`` with a callable runs the numpy sweeps.
``FPEM_COMPILED=0`` or :func:`fpem.mechanism.tables.numpy_path` select the numpy sweeps
for every run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fpem.engine.air import airpath
from fpem.engine.commands.inputs import (EngineStallError, LoadProfile, ManifoldPressureError,
                                         ThrottleProfile)
from fpem.engine.commands.spark import SparkMap, SparkProfile
from fpem.engine.march.kernels import input_calls
from fpem.engine.march.kernels.input_calls import InputCalls
from fpem.engine.params import spark_range
from fpem.mechanism import tables

__all__ = ["SweepData", "sweep_data", "converge", "first_guess", "fuel_film", "pressures",
           "manifold_pressure_error"]


@dataclass
class SweepData:
    """The per-run arguments of :func:`fpem.engine.march.kernels.sweep_kernel.converge`."""

    air: np.ndarray
    eta_v: np.ndarray
    fmep: np.ndarray
    throttle: tuple                  # (kind, times, angles, positioner speeds, angles)
    load: tuple
    spark: tuple
    heat: tuple
    rise_per_air: np.ndarray
    wiebe: np.ndarray
    fuel: np.ndarray
    cutoff: np.ndarray               # fpem.engine.air.fuel_cutoff.FuelCutoff.as_array()
    #: the first-law wall loss: (on, F's axes, sizes, flat table, (EVO, end of blow-down),
    #: r's axes, sizes, flat table, offsets)
    loss: tuple = ()
    #: the quasi-steady charge (step march only): ``Y`` per pascal of ``eta_v P_man`` and
    #: unit ``eta_hr`` per cylinder (:func:`rise_per_pascal`); None: the conserved charge
    quasi_steady: np.ndarray | None = None
    #: the inputs' Python callables, which the step march calls
    #: (:class:`fpem.engine.march.kernels.input_calls.InputCalls`); None: the inputs are tables
    calls: InputCalls | None = None

    @property
    def call_addresses(self) -> np.ndarray:
        """The step march's ``calls`` argument."""
        return input_calls.NONE if self.calls is None else self.calls.addresses


def _as_array(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=float).reshape(-1))


def sweep_data(params, inputs, forcing, rel_step: float, slope_renewal: float,
               callables: bool = False) -> SweepData | None:
    """The kernel's arguments for this run, or None when the numpy sweeps must run
    (``rel_step``: the relative step of ``P_man`` for the manifold equation's slope;
    ``slope_renewal``: the sweeps' relative change below which the slope is taken once
    more, :meth:`fpem.engine.march.run.Run.converge`; ``callables``: an input may
    be a Python callable, for the step march only: the compiled sweeps call none)."""
    if params.realization != "b" or getattr(forcing, "mode", None) != "conserved":
        return None
    return _gas_data(params, inputs, forcing, rel_step, slope_renewal, callables=callables)


def quasi_steady_data(params, inputs, forcing, rel_step: float,
                      slope_renewal: float) -> SweepData | None:
    """The step march's arguments for realization b with ``charge="quasi-steady"`` (the
    charge the node's state traps, :func:`fpem.engine.march.kernels.mean_kernel.quasi_steady_slots`;
    no wall-loss term, no cut-off, as ``GasForcing.gas_term``'s quasi-steady branch), or
    None where the numpy sweeps must run.  The compiled sweeps do not take it."""
    if params.realization != "b" or getattr(forcing, "mode", None) != "quasi-steady":
        return None
    data = _gas_data(params, inputs, forcing, rel_step, slope_renewal, loss=False,
                     callables=True)
    if data is not None:
        data.quasi_steady = rise_per_pascal(params, inputs)
    return data


def rise_per_pascal(params, inputs) -> np.ndarray:
    """``Y`` of the quasi-steady charge per pascal of ``eta_v(omega) P_man`` at unit
    ``eta_hr``, per cylinder: ``V_d,i / (R T_man)`` kg of air per pascal times the rise per
    kg of air (lambda, eta_f; :meth:`fpem.engine.params.EngineParams.quasi_steady_rise`)."""
    ch = params.charge
    n = params.engine.n_cylinders
    air_per_pa = np.asarray(ch.swept_volume, float) / (
        params.intake.gas_constant * params.intake.manifold_temperature)
    return np.ascontiguousarray(
        air_per_pa * ch.pressure_rise(np.ones(n), ch.lam(inputs.air_fuel_ratio), 1.0), float)


def _gas_data(params, inputs, forcing, rel_step, slope_renewal, loss=True, callables=False):
    """:class:`SweepData` of a realization-b run (``loss`` False: without the wall loss's
    tables, whatever the engine's heat transfer), or None: an input the kernels cannot
    take (``callables``: :func:`input_tables`)."""
    commands = input_tables(params, inputs, forcing.sched, callables)
    if commands is None:
        return None
    ch = forcing.charge_model
    heat = heat_table(ch)
    if ch.settings.heat_transfer == "none" or not loss:
        loss = (False, np.zeros((3, 3)), np.zeros(3, np.int64), np.zeros(1),
                np.zeros(2)) + heat[1:]
    else:
        lt = ch._loss_table
        # (EVO, end of blow-down): F is frozen at EVO, the loss lives on the closed part
        bounds = np.array([lt["evo"], ch.model._closed_end])
        loss = (True, lt["axes"], lt["sizes"], lt["flat"], bounds) + ch._loss_arrays
    pm = ch.model
    return common_data(params, commands, heat, rel_step, slope_renewal,
                       rise_per_air=_as_array(forcing._rise_per_air),
                       wiebe=np.array([pm._wiebe_a, pm._wiebe_total, pm._wiebe_m + 1.0]),
                       loss=loss)


def common_data(params, commands, heat, rel_step, slope_renewal, **charge) -> SweepData:
    """:class:`SweepData` of the parts every march's kernel reads (air path, friction,
    fuel film, cut-off, the input tables ``commands`` of :func:`input_tables` and the
    heat-release table ``heat``), with the charge's fields ``charge``."""
    throttle, load, spark, calls = commands
    return SweepData(air=air_scalars(params, rel_step, slope_renewal),
                     eta_v=_as_array(params.intake.volumetric_efficiency),
                     fmep=_as_array(params.friction.coefficients),
                     throttle=throttle, load=load, spark=spark, heat=heat,
                     fuel=fuel_scalars(params), cutoff=params.fuel.cutoff.as_array(),
                     calls=calls, **charge)


def input_tables(params, inputs, sched, callables: bool = False) -> tuple | None:
    """The run's throttle, load and spark as the kernels take them (kind codes and tables;
    the throttle with the positioner's table) and the :class:`InputCalls` of its
    callables (None: none), or None: the compiled path is off (``FPEM_COMPILED=0``), or an
    input is a callable and ``callables`` is False (the compiled sweeps call none; the step
    march calls them: throttle kind 2, load and spark kind 3)."""
    if not tables.compiled_enabled():
        return None
    calls = {}
    thr = inputs.throttle
    if isinstance(thr, ThrottleProfile):
        throttle = (1, _as_array(thr.times), _as_array(thr.angles_deg))
    elif callable(thr):
        if not callables:
            return None
        calls["throttle"] = thr
        throttle = (2, np.zeros(1), np.zeros(1))
    else:
        throttle = (0, np.zeros(1), _as_array([float(thr)]))
    lt = inputs.load_torque
    if lt is None:
        ld = params.load
        load = (0, np.zeros(1), _as_array([ld.torque])) if ld.speed_points is None else \
            (1, _as_array(ld.speed_points), _as_array(ld.torque_points))
    elif isinstance(lt, LoadProfile):
        load = (2, _as_array(lt.times), _as_array(lt.torques))
    elif callable(lt):
        if not callables:
            return None
        calls["load"] = lt
        load = (3, np.zeros(1), np.zeros(1))
    else:
        load = (0, np.zeros(1), _as_array([float(lt)]))
    dummy = np.zeros((2, 2))
    if sched.is_constant:
        spark = (0, _as_array(sched.constant), np.zeros(1), np.zeros(1), dummy)
    elif isinstance(sched.function, SparkMap):
        s, ld_, a = sched.function._arrays
        spark = (1, np.zeros(1), _as_array(s), _as_array(ld_), np.ascontiguousarray(a, float))
    elif isinstance(sched.function, SparkProfile):
        fn = sched.function
        spark = (2, np.zeros(1), _as_array(fn.times), _as_array(fn.advance_deg), dummy)
    elif callables:
        calls["spark"] = sched.function
        spark = (3, np.zeros(1), np.zeros(1), np.zeros(1), dummy)
    else:
        return None
    intake = params.intake
    return (throttle + positioner_table(params), load, spark,
            InputCalls(**calls, throttle_range=(intake.throttle_min_deg, intake.throttle_max_deg,
                                                airpath.throttle_range_text(intake)),
                       spark_range=spark_range(params.pressure_model))
            if calls else None)


def heat_table(charge) -> tuple:
    """``(on, axes, sizes, flat, offsets)`` of the tabulated heat-release efficiency
    (:meth:`fpem.engine.cylinder.charge.ChargeModel.heat_release_efficiency`) as the
    kernels take it; ``on`` False without heat transfer (``eta_hr = 1``)."""
    if charge.settings.heat_transfer == "none":
        return (False, np.zeros((3, 3)), np.zeros(3, np.int64), np.zeros(1),
                np.zeros(16, np.int64))
    return (True,) + charge._heat_arrays


def fuel_scalars(params) -> np.ndarray:
    """``(A/F, film fraction, film time constant)`` of :func:`fuel_film`."""
    return np.array([params.fuel.air_fuel_ratio, params.fuel.film_fraction,
                     params.fuel.film_time_constant], dtype=float)


def positioner_table(params) -> tuple:
    """The throttle positioner's table ``(speeds, angles)`` as the kernels take it."""
    intake = params.intake
    return (_as_array(intake.positioner_speed_points), _as_array(intake.positioner_throttle_deg))


def air_scalars(params, rel_step: float, slope_renewal: float) -> np.ndarray:
    """The air path's scalars of :class:`SweepData` (``air``; also what the numpy sweeps
    give :func:`fpem.engine.march.kernels.kink_kernel.throttle_kinks`)."""
    intake = params.intake
    g = intake.heat_capacity_ratio
    g_prime = 2.0 * g / (g - 1.0)
    # the scalars of airpath's formulas, each computed as there
    return np.array([
        intake.ambient_temperature * intake.heat_capacity_ratio * intake.gas_constant
        / intake.manifold_volume,
        intake.discharge_coefficient * intake.ambient_pressure * math.sqrt(g_prime)
        / math.sqrt(intake.gas_constant * intake.ambient_temperature),
        0.25 * math.pi * intake.throttle_diameter ** 2,
        2.0 / g, (g + 1.0) / g, airpath.critical_pressure_ratio(g), intake.ambient_pressure,
        intake.idle_air_mass_flow, params.displacement,
        intake.gas_constant * intake.manifold_temperature * (4.0 * math.pi),
        rel_step, airpath.FRICTION_SIGN_SPEED,
        float(airpath.pressure_ratio_function(airpath.critical_pressure_ratio(g), g)),
        slope_renewal])


_EMPTY_I = np.zeros(0, np.int64)
_EMPTY_F = np.zeros(0)
_EMPTY_2 = np.zeros((1, 1))
_EMPTY_B = np.zeros((1, 1), bool)
_EMPTY_BOOL = np.zeros(1, bool)


def _segment_arrays(forcing, seg: dict) -> tuple:
    """The segment's arrays as both kernels take them: the work ratios (varying spark:
    ``C_unburnt, C_gain, D_burnt``, with the burn window, the burnt fraction after it and
    the cycle angle; else ``C, D``), the cut cycles' shape, the slots and the events."""
    if forcing.varying:
        wa, wb, wc = seg["wr_parts"]
        burn, burnt_after, u_cyc = seg["burn_window"], seg["burnt_after"], seg["u_cycle"]
    else:
        wa, wb = seg["gc"], seg["gd"]
        wc = burnt_after = u_cyc = _EMPTY_2
        burn = _EMPTY_B
    wm = seg["wm"] if forcing.dfco else _EMPTY_2
    if forcing.loss_on:
        lw = seg["loss_parts"][1]
        u_cyc = seg["u_cycle"]
    else:
        lw = _EMPTY_2
    if "slots" in seg:
        slot_base, slot_map = seg["slots"]
    else:                                # the quasi-steady charge: a slot per cylinder
        n = forcing.n
        slot_base = np.zeros((6, n))
        slot_map = np.ascontiguousarray(np.broadcast_to(np.arange(n), (seg["j"].size, n)))
    if seg.get("events"):
        ev_q, ev_s, ev_b = seg["ev_q"], seg["ev_s"], seg["ev_b"]
    else:
        ev_q, ev_s, ev_b = _EMPTY_I, _EMPTY_F, _EMPTY_I
    return wa, wb, wc, burn, burnt_after, u_cyc, wm, lw, slot_base, slot_map, ev_q, ev_s, ev_b


def _keep_segment(forcing, seg, f, mass, ev_out, n_ev, slot_base, slot_map, xn, yn, x_b,
                  zf):
    """Leave in the segment's dict what :class:`fpem.engine.march.cycle_forcing.GasForcing`
    keeps after a numpy sweep: port flow and mass, the events' values, the cut cycles'
    nodes, the nodes' charges and burnt fractions."""
    seg["port"] = (f, mass)
    seg["last"] = dict(air=ev_out[0], x=ev_out[1], y=ev_out[2], soc=ev_out[3], t=ev_out[4],
                       w=ev_out[5], m=ev_out[6], eta=ev_out[7],
                       cut=ev_out[8] != 0.0, y_gas=ev_out[9], z=ev_out[10]) if n_ev else None
    if forcing.dfco:
        base = slot_base.copy()
        base[3, :n_ev] = ev_out[8]
        seg["cutn"] = forcing.node_cuts(base, slot_map)
    seg["xy"] = (xn, yn)
    if forcing.loss_on:
        seg["zf"] = zf
    seg["compiled"] = True
    if forcing.varying:
        seg["x_b"] = x_b


def converge(run, data: SweepData, seg: dict, theta, inertia, start, guess):
    """:meth:`fpem.engine.march.run.Run.converge` on the compiled kernel (same returns,
    same errors)."""
    from fpem.engine.march.kernels import sweep_kernel
    forcing, h = run.forcing, run.grid.h
    t0, p0, e0 = start
    # the guess is this call's own (written in place; a failed call's guess is not reused)
    y_t, y_p, y_e = (np.ascontiguousarray(v, dtype=float) for v in guess)
    m = y_t.size
    n = forcing.n
    wa, wb, wc, burn, burnt_after, u_cyc, wm, lw, slot_base, slot_map, ev_q, ev_s, ev_b = \
        _segment_arrays(forcing, seg)
    e_min = seg["e_min"]                   # the run's rows(): 0.5 J min_speed^2
    w, tau, f, mass = (np.empty(m) for _ in range(4))
    xn, yn, x_b, zf = (np.empty((m, n)) for _ in range(4))
    ev_out = np.empty((11, ev_q.size))
    info = np.zeros(2)
    th, ld, sp, ht = data.throttle, data.load, data.spark, data.heat
    status, sweeps = sweep_kernel.converge(
        float(t0), float(p0), float(e0), y_t, y_p, y_e, np.ascontiguousarray(inertia, float),
        h, e_min, float(run.t_end), float(run.rtol), int(run.max_sweeps), data.air, data.eta_v,
        data.fmep,
        th[0], th[1], th[2], th[3], th[4], ld[0], ld[1], ld[2],
        seg["g0"], seg["g1"], forcing.varying, wa, wb, wc, burn, burnt_after, u_cyc,
        data.wiebe, slot_base, slot_map,
        ev_q, ev_s, ev_b, float(forcing.port_mass0), float(forcing.last_event[1]),
        sp[0], sp[1], sp[2], sp[3], sp[4], ht[0], ht[1], ht[2], ht[3], ht[4],
        data.rise_per_air, data.cutoff, float(forcing.last_cut), wm, *_loss_args(data, lw),
        float(forcing.w_before), w, tau, f, mass, xn, yn, x_b, zf, ev_out, info)
    if status in (2, 3):
        raise _stopped(status, run, info, y_t, theta, t0)
    if status == 1:
        raise RuntimeError(f"segment at t = {t0:.4f} s did not converge in {run.max_sweeps} "
                           f"sweeps (last relative change {info[0]:.2e}); try a smaller "
                           "segment_deg")
    _keep_segment(forcing, seg, f, mass, ev_out, ev_q.size, slot_base, slot_map, xn, yn, x_b,
                  zf)
    return y_t, y_p, y_e, w, tau, int(sweeps)


def _loss_args(data: SweepData, lw) -> tuple:
    """The kernels' arguments of the first-law wall loss: ``loss_on, lw, laxes, lsizes,
    lflat, levo, raxes, rsizes, rflat, roffsets``."""
    on, laxes, lsizes, lflat, levo, raxes, rsizes, rflat, roffsets = data.loss
    return (on, lw, laxes, lsizes, lflat, levo, raxes, rsizes, rflat, roffsets)


def _stopped(status: int, run, info, y_t, theta, t0: float):
    """The error of a kernel's status 2 (a stall at node ``info[1]``) or 3 (a manifold
    pressure ``info[0]`` <= 0 there)."""
    k = int(info[1])
    if status == 2:
        return EngineStallError(f"the engine stalled: speed below {run.min_speed} rad/s at "
                                f"t = {y_t[k]:.4f} s, theta = {theta[k]:.2f} rad",
                                time=float(y_t[k]), min_speed=run.min_speed)
    return manifold_pressure_error(float(info[0]), k, y_t, theta, t0)


def manifold_pressure_error(value: float, k: int, y_t, theta, t0: float):
    """The :class:`ManifoldPressureError` of a sweep whose manifold pressure at node ``k``
    is ``value <= 0`` (``y_t``: the sweep's times, ``theta``: the nodes' angles)."""
    return ManifoldPressureError(
        f"the sweeps drove the manifold pressure to {value:.4g} Pa at t = {y_t[k]:.4f} s, "
        f"theta = {theta[k]:.2f} rad (node {k} of the segment from t = {t0:.4f} s)",
        pressure=value, time=float(y_t[k]))


def first_guess(theta, inertia, start, prev, prev_prev):
    """:meth:`fpem.engine.march.run.Run.first_guess` compiled: ``(t, P_man, E)``."""
    from fpem.engine.march.kernels import segment_kernels
    m = theta.size
    y_t, y_p, y_e = np.empty(m), np.empty(m), np.empty(m)
    mode = 0 if prev is None else 1 if prev_prev is None else 2
    a = prev if prev is not None else (_EMPTY_F,) * 3
    b = prev_prev if prev_prev is not None else (_EMPTY_F,) * 3
    segment_kernels.first_guess(theta, inertia, float(start[0]), float(start[1]),
                                float(start[2]), mode, a[0], a[1], a[2], b[0], b[1], b[2],
                                y_t, y_p, y_e)
    return y_t, y_p, y_e


def fuel_film(data: SweepData, y_p, w, m0, h, inject=None):
    """:meth:`fpem.engine.march.run.Run.fuel_film` compiled: ``(m_ff, m_ao, m_fo)``."""
    from fpem.engine.march.kernels import segment_kernels
    m = y_p.size
    y_m, m_ao, m_fo = np.empty(m), np.empty(m), np.empty(m)
    segment_kernels.fuel_film(y_p, w, float(m0), h, data.air, data.eta_v, data.fuel,
                              inject is not None, _EMPTY_BOOL if inject is None else inject,
                              y_m, m_ao, m_fo)
    return y_m, m_ao, m_fo


def pressures(forcing, seg: dict, p_man) -> np.ndarray:
    """``GasForcing.pressures`` of a compiled segment, Pa, (m, N)."""
    from fpem.engine.march.kernels import segment_kernels
    a, b = seg["ab"]
    xn, yn = seg["xy"]
    if forcing.varying:
        cu, cg, db = seg["cd_parts"]
        x_b = seg["x_b"]
    else:
        (cu, db), cg, x_b = seg["cd"], _EMPTY_2, _EMPTY_2
    out = np.empty(xn.shape)
    cutn = seg.get("cutn")
    cut_on = cutn is not None
    loss_on = forcing.loss_on
    segment_kernels.pressures(a, b, cu, cg, db, x_b, xn, yn,
                              np.ascontiguousarray(p_man, float), forcing.varying, cut_on,
                              cutn if cut_on else _EMPTY_B, seg["cm"] if cut_on else _EMPTY_2,
                              loss_on, seg["loss_parts"][0] if loss_on else _EMPTY_2,
                              seg["zf"] if loss_on else _EMPTY_2, out)
    return out


def march(run, data: SweepData, seg: dict, theta, inertia, start, hist, kinks):
    """One segment of the step-by-step march (:mod:`fpem.engine.march.kernels.step_kernel`) on the
    kernel's data: ``(t, P_man, E, omega, tau, evaluations, derivatives)``, the
    segment's dict filled as :func:`converge` fills it.  ``hist``: the derivatives and torques at the
    four nodes before the segment and its first (None: the run's start); ``kinks``: the throttle
    breakpoints in the rule's stencil (:func:`fpem.engine.march.kernels.step_kernel.march`; updated
    in place).  Nodes after the last one solved
    (the first at or past ``t_end``) repeat its state one second later (they are past the
    end, and the run discards them); its events after that node are dropped."""
    from fpem.engine.march.kernels import step_kernel
    forcing, h = run.forcing, run.grid.h
    t0, p0, e0 = start
    m = theta.size
    n = forcing.n
    wa, wb, wc, burn, burnt_after, u_cyc, wm, lw, slot_base, slot_map, ev_q, ev_s, ev_b = \
        _segment_arrays(forcing, seg)
    y_t, y_p, y_e, w, tau, f, mass = (np.empty(m) for _ in range(7))
    xn, yn = np.empty((m, n)), np.empty((m, n))
    x_b = np.zeros((m, n))
    zf = np.zeros((m, n)) if forcing.loss_on else _EMPTY_2
    ev_out = np.zeros((11, ev_q.size))
    der = np.empty((4, m))
    info = np.zeros(3)
    th, ld, sp, ht = data.throttle, data.load, data.spark, data.heat
    hist_arr = _EMPTY_HIST if hist is None else hist
    due = step_kernel._due(ev_q, ev_s, ev_b, forcing.varying, wa, wb, wc, wm)
    status, evals = step_kernel.march(
        float(t0), float(p0), float(e0), hist_arr, 0 if hist is None else 5,
        -1.0 if hist is None else float(forcing.w_before), kinks, y_t, y_p, y_e,
        np.ascontiguousarray(inertia, float), h, seg["e_min"], float(run.t_end),
        float(run.rtol), int(run.max_sweeps), data.air, data.eta_v, data.fmep,
        th[0], th[1], th[2], th[3], th[4], ld[0], ld[1], ld[2],
        seg["g0"], seg["g1"], forcing.varying, wa, wb, wc, burn, burnt_after, u_cyc,
        data.wiebe, slot_base, slot_map,
        ev_q, ev_s, ev_b, due, float(forcing.port_mass0), float(forcing.last_event[1]),
        sp[0], sp[1], sp[2], sp[3], sp[4], ht[0], ht[1], ht[2], ht[3], ht[4],
        data.rise_per_air, data.cutoff, float(forcing.last_cut), wm, *_loss_args(data, lw),
        *_mode_args(data, n), data.call_addresses,
        np.empty((step_kernel.BASE_ROWS, slot_base.shape[1])), np.empty(n),
        np.empty((3, 4)),
        w, tau, f, mass, xn, yn, x_b, zf, ev_out, der, info)
    finish_march(run, status, info, theta, t0, y_t, y_p, y_e, w, tau, f, mass, evals, der,
                 data.calls)
    last = int(info[2])
    if last < m - 1:
        rest = slice(last + 1, m)
        xn[rest], yn[rest], x_b[rest] = xn[last], yn[last], x_b[last]
        if forcing.loss_on:
            zf[rest] = zf[last]
    _keep_segment(forcing, seg, f, mass, ev_out, ev_q.size, slot_base, slot_map, xn, yn, x_b,
                  zf)
    if last < m - 1:                     # the events the march did not reach
        forcing.drop_events_after(seg, last, due)
    return y_t, y_p, y_e, w, tau, int(evals), der


def finish_march(run, status: int, info, theta, t0: float, y_t, y_p, y_e, w, tau, f, mass,
                 evals, der, calls: InputCalls | None):
    """After :func:`fpem.engine.march.kernels.step_kernel.march`: the exception of an input's
    callable (``calls``) raised (status 4, or a failure after the march's last check), its
    status 1-3 raised as the error it stands for; the nodes after the last one solved
    filled with its state, their times one second later.  Returns the march's outputs as
    :func:`march` does."""
    if calls is not None:
        calls.raise_pending()
    if status in (2, 3):
        raise _stopped(status, run, info, y_t, theta, t0)
    if status == 1:
        k = int(info[1])
        if _crawling_to_a_stall(w, k, run.min_speed):
            # the crank nearly stops between nodes (the step's time h / omega grows without
            # bound): the corrections cannot follow the speed below, and the engine stalls
            raise EngineStallError(
                f"the engine stalled: speed falling through {w[k - 1]:.2f} rad/s at "
                f"t = {y_t[k - 1]:.4f} s, theta = {theta[k - 1]:.2f} rad (toward "
                f"{run.min_speed} rad/s; the march cannot resolve it below)",
                time=float(y_t[k - 1]), min_speed=run.min_speed)
        after = float(y_t[k - 1]) if k >= 1 else t0
        raise RuntimeError(f"the step march did not converge after t = {after:.4f} s (node {k} "
                           f"of the segment from t = {t0:.4f} s, theta = {theta[k]:.2f} rad) in "
                           f"{run.max_sweeps} corrections (last relative change "
                           f"{info[0]:.2e}, rtol {run.rtol:g}): raise max_sweeps (now "
                           f"{run.max_sweeps}: the corrections of a node), or try a finer "
                           f"step_deg (now {math.degrees(run.grid.h):g})")
    last = int(info[2])
    if last < y_t.size - 1:
        rest = slice(last + 1, y_t.size)
        for v in (y_p, y_e, w, tau, f, mass):
            v[rest] = v[last]
        y_t[rest] = y_t[last] + 1.0
    return y_t, y_p, y_e, w, tau, int(evals), der


_EMPTY_HIST = np.zeros((5, 5))


def _mode_args(data: SweepData, n: int) -> tuple:
    """The step march's ``mode`` and the mean march's arguments (:func:`fpem.engine.march.
    kernels.step_kernel.march`): 0 for the conserved charge, 2 with the quasi-steady charge's
    ``rise``."""
    if data.quasi_steady is None:
        return (0,) + _NOT_MEAN[n]
    return (2,) + _NOT_MEAN[n][:5] + (data.quasi_steady,)


class _NotMean(dict):
    """The step march's arguments of the mean-torque realizations
    (:mod:`fpem.engine.march.mean_step`) that realization b does not read, per number of
    cylinders (the same types: one compiled march)."""

    def __missing__(self, n: int):
        out = self[n] = (np.ones((1, 1), bool), np.zeros((2, 4, n)), np.zeros((2, 4, n)),
                         np.zeros((2, 2, 4, n)), np.zeros(3), np.zeros(n))
        return out


_NOT_MEAN = _NotMean()

#: the speed, in units of ``min_speed``, below which a falling speed whose node the step
#: march cannot converge is a stall (thesis_i4 with a 0.04 kg m^2 flywheel on overrun: on
#: the 2 deg grid the corrections stop converging after 15.1, 12.2 and 8.6 rad/s, 6 ms
#: before the 4, 1 and 0.5 deg grids and the sweeps report the stall at 2 rad/s)
CRAWL_SPEEDS = 10.0


def _crawling_to_a_stall(w, k: int, min_speed: float) -> bool:
    """Whether node ``k``'s failed corrections follow a speed falling toward ``min_speed``:
    the last three solved speeds falling, the last below :data:`CRAWL_SPEEDS` of it."""
    if k < 3:
        return False
    a, b, c = float(w[k - 3]), float(w[k - 2]), float(w[k - 1])
    return a > b > c and c < CRAWL_SPEEDS * min_speed
