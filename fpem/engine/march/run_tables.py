"""The run tables of the gas forcing (:class:`fpem.engine.march.cycle_forcing.GasForcing`):
the pressure shapes, work ratios, burn window and wall-loss weights on the grid's cycle,
built once per parameters, grid, spark schedule, A/F and charge mode, and shared by value
within the process (a crank-inertia variant finds its base's).  The functions take the
forcing whose settings they read (its charge model, spark schedule, ``lambda``, mode).
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from fpem.engine.cylinder import wall_loss
from fpem.engine.cylinder.charge_tables import frozen
from fpem.mechanism import tables
from fpem.mechanism.phasing import firing_angles

__all__ = ["tables_for", "shared_key", "build_run_tables", "clear_run_tables"]

#: run tables kept per EngineParams (grids x spark schedules x A/F x charge modes): a few
#: hundred kB each at the 2 deg grid, so a long identification with a new spark at every
#: run does not pile them up
_SHARED_TABLES = 8
#: run tables kept per process for parameters of equal values (:func:`tables_for`; with the
#: rows and events kept in them, about 1 MB each at the 2 deg grid)
_PROCESS_TABLES = 8
_PROCESS_STORE: "OrderedDict[tuple, dict]" = OrderedDict()


def clear_run_tables() -> None:
    """Forget the run tables kept per process (tests, and timing a cold build)."""
    _PROCESS_STORE.clear()


def tables_for(forcing, params, grid) -> dict:
    """The run's tables on the grid's cycle (shape tables, work ratios, burn window)
    and the caches of segment rows and event structures: they depend only on the
    parameters, the grid, the spark schedule, the A/F and the charge mode, so runs
    that share these (members of a batch with the same parameters and start angle)
    share them, kept on the parameters.  Parameters of other values whose tables are
    the same values (:func:`shared_key`: a crank-inertia or load variant) find them in
    a store of the process (the :data:`_PROCESS_TABLES` most recently used).  Nothing
    writes into them but the rows and events kept for later segments."""
    store = params.__dict__.setdefault("_cache", {}).setdefault("gas tables", {})
    key = (id(grid), id(forcing.sched), forcing.mode, forcing.direct, forcing.lam,
           tables.compiled_enabled())
    hit = store.get(key)
    if hit is not None and hit[0] is grid and hit[1] is forcing.sched:
        return hit[2]
    shared = shared_key(forcing, grid)
    out = _PROCESS_STORE.get(shared) if shared is not None else None
    if out is not None:
        _PROCESS_STORE.move_to_end(shared)
    else:
        out = build_run_tables(forcing, params, grid)
        # the rows of healthy segments and the event structures, per (first row, rows)
        out["_rows_cache"], out["_events_cache"] = {}, {}
        if shared is not None:
            out["_start_cache"] = {}           # GasForcing._steady_start's, when shared by value
            if len(_PROCESS_STORE) >= _PROCESS_TABLES:
                _PROCESS_STORE.popitem(last=False)     # the least recently used
            _PROCESS_STORE[shared] = out
    if len(store) >= _SHARED_TABLES:
        del store[next(iter(store))]              # the oldest
    store[key] = (grid, forcing.sched, out)          # the objects whose ids are in the key
    return out


def shared_key(forcing, grid) -> tuple | None:
    """The values the run tables are computed from, exactly, so that parameters of other
    values that share them (a crank-inertia, mass, friction, load, fuel-film or throttle
    variant) share the tables within the process; None when the spark schedule is a
    callable (no value to compare).

    What :func:`build_run_tables` and the rows and events kept in the tables read: the
    cylinder-pressure model, the charge settings and the intake's steady charge (the
    heat table's key, :func:`fpem.engine.cylinder.charge_tables.heat_key`, which holds
    every attribute of the pressure model: geometry, firing angles, valve events, burn,
    crankcase pressure), the grid's angles and ``s'`` (from the geometry), the spark
    schedule by value, ``lambda``, the charge mode, the fuel cut-off's presence and the
    compiled switch."""
    from fpem.engine.commands.spark import SparkMap, SparkProfile
    sched = forcing.sched
    if sched.is_constant:
        spark = frozen(np.asarray(sched.constant, float))
    elif isinstance(sched.function, (SparkMap, SparkProfile)):
        spark = frozen(sched.function)          # its fields: every value it reads
    else:
        return None
    return ("run tables", forcing.charge_model._table_keys[1],
            frozen(firing_angles(forcing.params.engine)), frozen(grid.theta_cycle),
            frozen(grid.ratio), float(grid.h), spark, frozen(np.asarray(forcing.lam, float)),
            forcing.mode, forcing.direct, forcing.dfco, tables.compiled_enabled())


def build_run_tables(forcing, params, grid) -> dict:
    """:func:`tables_for` computed (a dict of the attributes)."""
    ch, pm = forcing.charge_model, params.pressure_model
    t = {}
    t["psi_cycle"] = pm.cycle_angle(grid.theta_cycle)            # (n, N)
    t["work_ratio"] = -forcing.area * grid.ratio                    # dE/dtheta per Pa, (n, N)
    # Y per kg of trapped air at eta_hr = 1, Pa/kg, (N,)
    t["_rise_per_air"] = np.asarray(ch.pressure_rise(np.ones(forcing.n), forcing.lam, 1.0))
    if not forcing.varying:
        soc = -np.radians(forcing.sched.constant)
        t["tables"] = {f: ch.shape(t["psi_cycle"], soc, f) for f in (True, False)}
    else:
        # the spark enters only through the burnt fraction x_b: C = C_c + x_b (C_e - C_c),
        # D = x_b D_e on the grid's nodes (fired cycles); A and B do not depend on it
        a_f, b_f, c_unburnt, _ = ch.shape(t["psi_cycle"], 10.0, True)   # x_b = 0
        _, _, c_burnt, d_burnt = ch.shape(t["psi_cycle"], -10.0, True)  # x_b = 1
        t["tables"] = {True: (a_f, b_f, None, None),
                       False: ch.shape(t["psi_cycle"], 0.0, False)}
        t["c_unburnt"], t["c_gain"], t["d_burnt"] = c_unburnt, c_burnt - c_unburnt, d_burnt
        t["u_cycle"] = pm._ivc + np.mod(t["psi_cycle"] - pm._ivc, 4.0 * math.pi)
        # the burn window: nodes where 0 < x_b < 1 in double precision for any spark the
        # schedule can give; before it x_b = 0, after it x_b = 1 (a x^(m+1) > 40)
        rng = forcing.sched.range_deg
        lo, hi = (-90.0, 90.0) if rng is None else rng
        soc_lo, soc_hi = -math.radians(hi), -math.radians(lo)
        full = pm._wiebe_total * (40.0 / pm._wiebe_a) ** (1.0 / (pm._wiebe_m + 1.0))
        closed = (t["c_gain"] != 0.0) | (t["d_burnt"] != 0.0)
        t["burn_window"] = closed & (t["u_cycle"] > soc_lo) & (t["u_cycle"] < soc_hi + full)
        t["burnt_after"] = closed & (t["u_cycle"] >= soc_hi + full)
        # dE/dtheta per Pa of X and Y on the grid's nodes (healthy cycles)
        t["wr_parts"] = (t["work_ratio"] * t["c_unburnt"], t["work_ratio"] * t["c_gain"],
                         t["work_ratio"] * t["d_burnt"])
    # the first-law wall loss (fpem.engine.cylinder.wall_loss): E = w_bd (k - 1) V^-k F
    # (the conserved charge's cycles: the quasi-steady charge takes the work-equivalent
    # eta_hr, fpem.engine.params.EngineParams.piston_forces)
    t["loss_on"] = ch.settings.heat_transfer != "none" and forcing.mode == "conserved"
    if t["loss_on"]:
        t["u_cycle"] = pm._ivc + np.mod(t["psi_cycle"] - pm._ivc, 4.0 * math.pi)
        t["loss_weight"] = wall_loss.loss_weight(ch, t["psi_cycle"])
        t["wr_loss"] = t["work_ratio"] * t["loss_weight"]
    wr_all = t["work_ratio"]
    t["g0_cycle"] = (wr_all * (t["tables"][True][0] - forcing.p_ck)).sum(1)
    t["g1_cycle"] = (wr_all * t["tables"][True][1]).sum(1)
    return t
