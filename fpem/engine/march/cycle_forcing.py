"""The gas side of the crank-angle integrator (realization b): per-cycle charges on the grid.

The pressure of every cylinder is ``A + B P_man + C X + D Y`` (:mod:`fpem.engine.cylinder.charge`).
The shape tables ``A, B, C, D`` at the grid's cycle angles are built once per run when the
spark does not vary; otherwise (or with ``forces="direct"``) ``C`` and ``D``, which depend on
the spark only through the burnt fraction ``x_b`` (``C = C_0 + x_b (C_1 - C_0)``,
``D = x_b D_1``), are evaluated at every sweep from each cycle's spark.

With ``charge="conserved"`` (the default of :func:`fpem.engine.march.integrator.simulate_engine`)
each cylinder cycle is an *event* at its IVC angle ``theta_ivc = phi_b + 4 pi k + ivc``.  At
every sweep the port mass ``M(theta) = int m_ao dt`` (fourth-order quadrature of
``m_ao / omega`` over the crank angle) is evaluated at the events by cubic Hermite
interpolation (values and slopes ``m_ao / omega`` at the grid nodes); the air a cycle traps
is ``M(theta_ivc) - M(theta_ivc of the event before it)``, so that the port flow is shared
out without loss (the induction intervals partition the crank angle).  The event also
latches ``X = P_man(theta_ivc)``, the spark at ``(t, omega, P_man)`` of IVC and the
heat-release efficiency, and the overrun fuel cut-off decides there whether the cycle gets
fuel (:mod:`fpem.engine.air.fuel_cutoff`: a cut cycle does not burn, its nodes take the misfire's
pressure shape); events before the segment keep the values of the sweep that converged.  With ``charge="quasi-steady"`` the charge is the one the current state traps at
steady state (the charge of :func:`fpem.engine.march.equations.rhs`).
"""

from __future__ import annotations

import math
from operator import itemgetter

import numpy as np

from fpem.engine.air import airpath
from fpem.engine.march import run_tables
from fpem.engine.march.crank_grid import CrankGrid, cumint
from fpem.engine.march.run_tables import clear_run_tables
from fpem.engine.air.fuel_cutoff import decide
from fpem.engine.cylinder import wall_loss
from fpem.engine.cylinder.charge_tables import frozen
from fpem.engine.commands.inputs import EngineInputs, cycle_coordinate, cycle_index
from fpem.engine.params import EngineParams
from fpem.mechanism.phasing import FOUR_PI, firing_angles

__all__ = ["GasForcing", "CHARGE_MODES", "clear_run_tables"]

CHARGE_MODES = ("conserved", "quasi-steady")

#: starts kept in a run's shared tables (:meth:`GasForcing._steady_start`)
_KEPT_STARTS = 16

#: the columns of a latched cycle that its cycle table gives (X, Y, soc, air, theta, t,
#: eta, cut, Y_gas, Z, omega); a latched cycle is ``(X, Y, soc, air, theta, t, x_r, eta, cut, Y_gas, Z,
#: omega)``: ``Y`` the work-equivalent rise ``Y_0 eta_hr``, ``Y_gas`` the rise the gas term
#: takes (the loss-free ``Y_0`` with the first-law wall loss ``Z``, else ``Y``)
_TABLE_COLUMNS = itemgetter(0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11)
#: the same columns by the names of a segment's event values (``seg["last"]``; ``theta``
#: its events' angles)
_TABLE_KEYS = ("x", "y", "soc", "air", "theta", "t", "eta", "cut", "y_gas", "z", "w")


def _slot(lat) -> tuple:
    """A latched cycle's slot in the gas term: ``(X, Y_gas, soc, cut, Z, ln omega)``."""
    return (lat[0], lat[9], lat[2], float(lat[8]), lat[10], math.log(lat[11]))


#: the slot of a cycle whose IVC lies after the segment (its open part needs no charge)
_EMPTY_SLOT = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: rows of a slot
SLOT_ROWS = 6


#: the latched values a settled start carries as ratios to the steady start's (X, Y, air,
#: eta, Y_gas, Z; the first four are what fpem.engine.march.periodic compares)
_RATIOS = (0, 1, 3, 7, 9, 10)


class GasForcing:
    """``dE/dtheta`` from the gas forces at the grid nodes, and the per-cycle charges.

    Parameters
    ----------
    params : EngineParams
    inputs : EngineInputs
    grid : CrankGrid
    charge : {"conserved", "quasi-steady"}
    x0 : ndarray, shape (4,)
        Initial state; the cycles whose IVC lies before the start trapped the steady charge
        of ``x0`` (the run starts from a steady state or is taken to).
    """

    def __init__(self, params: EngineParams, inputs: EngineInputs, grid: CrankGrid,
                 charge: str, x0: np.ndarray, direct: bool = False):
        if charge not in CHARGE_MODES:
            raise ValueError(f"charge: one of {', '.join(CHARGE_MODES)}, got {charge!r}")
        self.params, self.inputs, self.grid, self.mode = params, inputs, grid, charge
        self.direct = bool(direct)
        eng = params.engine
        self.n = eng.n_cylinders
        self.healthy = inputs.misfire.is_healthy
        self.charge_model = ch = params.charge
        self.sched = params.spark_schedule(inputs)
        self.lam = ch.lam(inputs.air_fuel_ratio)
        pm = params.pressure_model
        self.area = pm.piston_area
        self.p_ck = pm.parameters.crankcase_pressure
        self.varying = self.direct or not self.sched.is_constant
        # the overrun fuel cut-off (conserved charge only: it is decided at the IVC events)
        self.cutoff = params.fuel.cutoff
        self.dfco = self.cutoff.enabled and charge == "conserved"
        self.__dict__.update(run_tables.tables_for(self, params, grid))
        self.phi = firing_angles(eng)
        self.phi_list = self.phi.tolist()
        self.ivc = math.radians(pm.parameters.ivc_deg)
        self.last_cut = False       # the controller's state after the last latched event
        # state of the conserved charge: events passed (latched), port mass at the last one
        self.latched = {}           # (cylinder, cycle) -> (X, Y, soc, air, theta, t, x_r, eta)
        self.theta_ref = float(grid.theta0)
        self._init_start(x0)

    # ----------------------------------------------------------------- start

    def _init_start(self, x0):
        """Latch the cycles whose IVC lies before the start from the steady charge of x0."""
        self.port_mass0 = 0.0           # M at the start node (reference of M)
        # the speed at the node before the next segment's first (both marches' events in
        # a segment's first step take the quadratic through it); -1: the run's first segment
        self.w_before = -1.0
        self.latched, self.last_event, self.last_cut = self._steady_start(x0)
        # the cycles latched at the start, and each commit's as columns of the cycle table
        # (cylinder and cycle, the columns of _TABLE_COLUMNS): cycle_table stacks them
        # instead of converting the latched tuples back (0.2 ms of a 6 s run)
        self._start_keys = list(self.latched)
        self._committed = []

    def _steady_start(self, x0):
        """:meth:`_init_start`'s latched cycles, last event ``(theta, M)`` and cut-off
        state.  Kept in the run tables (when they are shared by value,
        :func:`fpem.engine.march.run_tables.shared_key`) for each start and the throttle and cut-off settings at the
        start's events: what else it reads is in the tables' key, so a crank-inertia
        variant's default start latches the same cycles (0.3-0.4 ms of a fresh variant's
        6 s run); the kept cycles are copied, later segments latch into the copy."""
        p0, th0, w0 = float(x0[0]), float(x0[1]), float(x0[2])
        # the last IVC event of each cylinder at or before the start (one cycle back too)
        events = []
        for b, phi in enumerate(self.phi_list):
            k = math.floor((th0 - phi - self.ivc) / FOUR_PI)
            for kk in (k - 1, k):
                events.append((phi + FOUR_PI * kk + self.ivc, b, kk))
        events.sort()
        t_e = (np.array([e[0] for e in events]) - th0) / w0
        throttle = np.broadcast_to(np.asarray(self.inputs.throttle_deg(t_e), dtype=float),
                                   t_e.shape)
        kept = getattr(self, "_start_cache", None)
        if kept is None:
            return self._latched_start(events, t_e, throttle, p0, th0, w0)
        key = (p0, th0, w0, throttle.tobytes(), float(self.params.displacement),
               frozen(self.cutoff) if self.dfco else None)
        hit = kept.get(key)
        if hit is None:
            if len(kept) >= _KEPT_STARTS:
                del kept[next(iter(kept))]            # the oldest
            hit = kept[key] = self._latched_start(events, t_e, throttle, p0, th0, w0)
        latched, last_event, last_cut = hit
        return dict(latched), last_event, last_cut

    def _latched_start(self, events, t_e, throttle, p0, th0, w0):
        """:meth:`_steady_start` computed: the start's ``events`` (angle, cylinder, cycle)
        at times ``t_e`` with the throttle angles ``throttle`` there."""
        par = self.params
        m_ao = float(airpath.port_mass_flow(p0, w0, par.intake, par.displacement))
        prev = None
        airs = []
        for theta_e, b, k in events:
            # trapped air: the port mass of the interval since the event before, at the
            # steady flow of x0 (the first one: the steady charge)
            if prev is None:
                air = float(self.charge_model.steady_trapped_air(p0, w0)[b])
            else:
                air = m_ao * (theta_e - prev) / w0
            prev = theta_e
            airs.append(air)
        latched = {}
        last_cut = self._latch_start(latched, events, airs, t_e, throttle, p0, w0)
        return latched, (prev, m_ao * (prev - th0) / w0), last_cut   # (theta, M) of the last

    def _latch_start(self, latched, events, airs, t_e, throttle, p0, w0):
        """Latch the start's events (all at the state of x0; times ``t_e``, throttle angles
        ``throttle``) into ``latched``, vectorized over the events; the cut-off state after
        the last."""
        ch = self.charge_model
        cyl = np.array([e[1] for e in events])
        ones = np.ones(len(events))
        adv = self.sched.events(t_e, w0 * ones, p0 * ones, cyl)
        soc = -np.radians(adv)
        rows = np.arange(len(events))
        eta = np.asarray(ch.heat_release_efficiency(p0, w0, soc[:, None]))[rows, cyl]
        air = np.array(airs)
        y0 = np.asarray(ch.pressure_rise(air[:, None], self.lam, 1.0))[rows, cyl]
        y = y0 * eta
        cuts = self._decide(throttle, w0 * ones, False)
        y, y0 = np.where(cuts, 0.0, y), np.where(cuts, 0.0, y0)
        if self.loss_on:
            z = np.asarray(ch.loss_ratio(p0, w0, soc[:, None]))[rows, cyl] * y0
            y_gas = y0
        else:
            z, y_gas = np.zeros_like(y), y
        for i, (th, b, k) in enumerate(events):
            latched[(b, k)] = (p0, float(y[i]), float(soc[i]), airs[i], th, float(t_e[i]),
                               None, float(eta[i]), bool(cuts[i]), float(y_gas[i]),
                               float(z[i]), w0)
        return bool(cuts[-1])

    def shifted_start(self, x_end, period: float) -> dict:
        """For the settled start (:mod:`fpem.engine.march.periodic`): the start-latched
        cycles of a run from ``x_end`` (the state at this run's start + 4 pi, its first cycle
        converged and committed), as this run latched them one cycle on, relative to the
        steady charge of ``x_end``: ``X``, ``Y``, air, ``eta_hr`` and the port mass at the
        last event as ratios to the steady ones, spark and time as differences; the
        cut-off's decisions as they are."""
        theta_end = float(x_end[1]) + FOUR_PI
        steady, (_, m_steady), _ = self._steady_start(np.array(
            [x_end[0], theta_end, x_end[2], 0.0]))
        shape = {}
        for bk, ref in steady.items():
            v = self.latched[bk]
            # X, Y, air, eta_hr as ratios; where the steady value is 0 (a cycle the steady
            # start's cut-off left unfuelled) the value itself
            parts = tuple((v[i] / ref[i], None) if ref[i] else (None, v[i])
                          for i in _RATIOS)
            shape[(bk[0], bk[1] - 1)] = parts + (v[2] - ref[2], v[5] - ref[5],
                                                 v[11] - ref[11], v[8])
        ratio_m = (self.last_event[1] - self.port_mass0) / m_steady
        return dict(shape=shape, port_mass=ratio_m, last_cut=self.last_cut)

    def restart(self, start: dict) -> None:
        """Start from :meth:`shifted_start`'s cycles, applied to this run's steady start
        (a run from the same start angle, before its first segment)."""
        for bk, (*parts, dsoc, dt, dw, cut) in start["shape"].items():
            v = self.latched[bk]
            x, y, air, eta, y_gas, z = (v[i] * r if r is not None else value
                                        for i, (r, value) in zip(_RATIOS, parts))
            self.latched[bk] = (x, y, v[2] + dsoc, air, v[4], v[5] + dt, v[6], eta, cut,
                                y_gas, z, v[11] + dw)
        th_e, m_e = self.last_event
        self.last_event, self.last_cut = (th_e, m_e * start["port_mass"]), start["last_cut"]

    def _decide(self, throttle_deg, omega, cut_before: bool) -> np.ndarray:
        """The cut-off decisions of consecutive events (bool, one per event)."""
        out = np.zeros(np.size(omega), bool)
        if self.dfco:
            cut = cut_before
            for e, (a, w) in enumerate(zip(np.asarray(throttle_deg).tolist(),
                                           np.asarray(omega).tolist())):
                out[e] = cut = decide(cut, a, w, self.cutoff)
        return out

    # ----------------------------------------------------------------- segments

    def segment(self, idx: np.ndarray, theta: np.ndarray, j=None) -> dict:
        """Per-segment data: fired pattern, table rows, the events of the segment (``j``:
        the grid rows of the nodes, ``idx % n``, if known)."""
        if j is None:
            j = idx % self.grid.n
        eng = self.params.engine
        fired = None
        if not self.healthy:
            fired = self.inputs.misfire.fired(eng, theta)
            if fired.all():
                fired = None
        seg = dict(j=j, fired=fired, theta=theta)
        if fired is None:
            # healthy segments of the same grid rows share their table rows (segments of
            # whole cycles: all of them)
            key = (int(j[0]), j.size)
            rows = self._rows_cache.get(key)
            if rows is None:
                rows = self._rows_cache[key] = self._table_rows(j, None)
            seg.update(rows)
        else:
            seg.update(self._table_rows(j, fired))
        if self.mode == "conserved":
            self._segment_events(seg, theta)
        return seg

    def _table_rows(self, j, fired) -> dict:
        """The rows ``j`` of the shape tables for the fired pattern (None: all fired)."""
        seg = {}
        fa, fb, fc, fd = self.tables[True]
        wr = self.work_ratio[j]
        if fired is None:
            seg["g0"], seg["g1"] = self.g0_cycle[j], self.g1_cycle[j]
            seg["ab"] = (fa[j], fb[j])
            mc = self.tables[False][2][j]
        else:
            ma, mb, mc, md = self.tables[False]
            a, b = np.where(fired, fa[j], ma[j]), np.where(fired, fb[j], mb[j])
            seg["ab"] = (a, b)
            seg["g0"] = (wr * (a - self.p_ck)).sum(1)
            seg["g1"] = (wr * b).sum(1)
            mc = self.tables[False][2][j]
        if self.dfco:
            # a cut cycle: the misfire's C (no burn), no D
            seg["cm"], seg["wm"] = mc, wr * mc
        if self.loss_on:
            lw, wl = self.loss_weight[j], self.wr_loss[j]
            if fired is not None:
                lw, wl = np.where(fired, lw, 0.0), np.where(fired, wl, 0.0)
            seg["loss_parts"] = (lw, wl)
            seg["u_cycle"] = self.u_cycle[j]
        if self.varying:
            seg["burn_window"] = self.burn_window[j]
            seg["burn_nodes"] = np.nonzero(seg["burn_window"])
            seg["burnt_after"] = self.burnt_after[j].astype(float)
            seg["u_cycle"] = self.u_cycle[j]
            cu, cg, db = self.c_unburnt[j], self.c_gain[j], self.d_burnt[j]
            if fired is not None:
                mc, md = self.tables[False][2:]
                # a misfired cycle: its own C (no burn), no gain, no rise
                cu = np.where(fired, cu, mc[j])
                cg = np.where(fired, cg, 0.0)
                db = np.where(fired, db, 0.0)
            seg["cd_parts"] = (cu, cg, db)
            if fired is None:
                seg["wr_parts"] = tuple(x[j] for x in self.wr_parts)
            else:
                seg["wr_parts"] = (wr * cu, wr * cg, wr * db)
        else:
            c, d = fc[j], fd[j]
            if fired is not None:
                mc, md = self.tables[False][2:]
                c, d = np.where(fired, c, mc[j]), np.where(fired, d, md[j])
            seg["cd"] = (c, d)
            seg["gc"], seg["gd"] = wr * c, wr * d
        return seg

    def _segment_events(self, seg, theta):
        """Events (IVC) inside the segment and the node -> cycle map.

        Segments that start on the same grid row with the same length have the same
        structure shifted by whole cycles (which cycles are events, which are latched, the
        node -> slot map): it is kept per ``(row, length)`` once the start's cycles are
        latched, and only the angles and latched values are filled in for each segment."""
        key = (int(seg["j"][0]), theta.size)
        shape = self._events_cache.get(key)
        if shape is not None and self._fill_events(seg, theta, shape):
            return
        self._segment_events_direct(seg, theta, key)

    def _fill_events(self, seg, theta, shape) -> bool:
        """Fill ``seg`` from a cached structure; False when it does not apply (a cycle it
        takes as latched is not, or an event is already latched)."""
        ev_b, ev_b_list, ev_dk, phi_ev, lat_b, lat_dk, slot_map, cyc0 = shape
        k0 = int(math.floor((float(theta[0]) - self.theta_ref) / FOUR_PI + 1e-9)) - cyc0
        latched = self.latched
        base = []
        for b, dk in zip(lat_b, lat_dk):
            lat = latched.get((b, k0 + dk))
            if lat is None:
                return False
            base.append(_slot(lat))
        ev_k = [k0 + dk for dk in ev_dk]
        for bk in zip(ev_b_list, ev_k):
            if bk in latched:
                return False
        th_e = phi_ev + FOUR_PI * np.array(ev_k, dtype=float) + self.ivc
        seg["events"] = list(zip(th_e.tolist(), ev_b_list, ev_k))
        n_ev = len(ev_k)
        arr = np.zeros((SLOT_ROWS, n_ev + len(base) + 1))
        if base:
            arr[:, n_ev:n_ev + len(base)] = np.array(base, dtype=float).T
        seg["slots"] = (arr, slot_map)
        if n_ev:
            x = (th_e - theta[0]) / self.grid.h
            q = np.minimum(x.astype(int), theta.size - 2)
            seg["ev_q"], seg["ev_s"] = q, x - q
            seg["ev_b"] = ev_b
        return True

    def _segment_events_direct(self, seg, theta, key):
        """:meth:`_segment_events` from the angles (and the structure kept for ``key``)."""
        # cycle_index(engine, theta) with the run's firing angles
        kk = np.floor(cycle_coordinate(theta[:, None], self.phi)).astype(int)   # (m, N)
        k_lo, k_hi = kk.min(0).tolist(), kk.max(0).tolist()
        th_first, th_last = float(theta[0]), float(theta[-1])
        ev = []
        for b, phi in enumerate(self.phi_list):
            for k in range(k_lo[b], k_hi[b] + 1):
                th_e = phi + FOUR_PI * k + self.ivc
                if th_first < th_e <= th_last and (b, k) not in self.latched:
                    ev.append((th_e, b, k))
        ev.sort()
        seg["events"] = ev
        # slots of the cycles present: the latched ones (values fixed for the segment), the
        # segment's events (filled at every sweep) and one empty slot for cycles whose IVC
        # lies after the segment (only their open part, which needs no charge, is here)
        slot_of = {(b, k): i for i, (_, b, k) in enumerate(ev)}
        base = [_EMPTY_SLOT] * len(ev)
        for b in range(self.n):
            for k in range(k_lo[b], k_hi[b] + 1):
                bk = (b, k)
                if bk not in slot_of:
                    lat = self.latched.get(bk)
                    if lat is None:
                        continue
                    slot_of[bk] = len(base)
                    base.append(_slot(lat))
        empty = len(base)
        base.append(_EMPTY_SLOT)
        # one lookup table over (cylinder, cycle - first cycle of the segment)
        k0 = min(k_lo)
        width = max(k_hi) - k0 + 1
        lut = np.full(self.n * width, empty, dtype=np.intp)
        for (b, k), i in slot_of.items():
            if k_lo[b] <= k <= k_hi[b]:
                lut[b * width + k - k0] = i
        slot_map = lut[(kk - k0) + width * np.arange(self.n)]
        seg["slots"] = (np.array(base, dtype=float).T.copy(), slot_map)
        # node positions of the events: interval q, fraction s
        if ev:
            th_e = np.array([e[0] for e in ev])
            x = (th_e - theta[0]) / self.grid.h
            q = np.minimum(x.astype(int), theta.size - 2)
            seg["ev_q"], seg["ev_s"] = q, x - q
            seg["ev_b"] = np.array([e[1] for e in ev])
        # the structure, relative to the segment's cycle (every slot but the events latched)
        # (kept only when every cycle here whose IVC lies in or before the segment has its
        # slot: not at the run's start, where earlier cycles may be missing)
        lat_keys = sorted(((i, bk) for bk, i in slot_of.items() if i >= len(ev)))
        if all((b, k) in slot_of for b, phi in enumerate(self.phi_list)
               for k in range(k_lo[b], k_hi[b] + 1) if phi + FOUR_PI * k + self.ivc <= th_last):
            cyc = int(math.floor((float(theta[0]) - self.theta_ref) / FOUR_PI + 1e-9))
            ev_b = np.array([e[1] for e in ev], dtype=np.intp)
            self._events_cache[key] = (
                ev_b, ev_b.tolist(), [e[2] - cyc for e in ev], self.phi[ev_b],
                [bk[0] for _, bk in lat_keys], [bk[1] - cyc for _, bk in lat_keys],
                slot_map, 0)

    def _event_values(self, seg, y_t, p, w):
        """Trapped air, X, Y, soc and the latched extras of the segment's events."""
        h = self.grid.h
        q, s = seg["ev_q"], seg["ev_s"]
        f, mass = seg["port"]
        u2, u3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + s, -2 * u3 + 3 * u2, u3 - u2
        m_e = h00 * mass[q] + h10 * h * f[q] + h01 * mass[q + 1] + h11 * h * f[q + 1]
        lin = lambda v: v[q] + s * (v[q + 1] - v[q])
        p_e, t_e = lin(p), lin(y_t)
        # the speed: the quadratic through the nodes q - 1 .. q + 1 (sweep_kernel.
        # _event_speed, the same expression; node -1 the segment before's), else (the
        # run's first step) the straight line
        w = np.asarray(w, dtype=float)
        w_b = np.where(q >= 1, w[np.maximum(q - 1, 0)], self.w_before)
        w_q, w_1 = w[q], w[q + 1]
        w_e = np.where(w_b > 0.0, w_q + s * 0.5 * (w_1 - w_b) + 0.5 * s * s
                       * (w_1 - 2.0 * w_q + w_b), w_q + s * (w_1 - w_q))
        prev_m = np.concatenate([[self.last_event[1]], m_e[:-1]])
        air = m_e - prev_m
        ch = self.charge_model
        b = seg["ev_b"]
        soc = -np.radians(self.sched.events(t_e, w_e, p_e, b))
        eta = ch.heat_release_efficiency(p_e, w_e, soc, cylinder=b)
        y0 = air * self._rise_per_air[b]
        y = y0 * eta
        cut = self._decide(self.inputs.throttle_deg(t_e), w_e, self.last_cut)
        if self.dfco:
            y, y0 = np.where(cut, 0.0, y), np.where(cut, 0.0, y0)
        if self.loss_on:
            z, y_gas = ch.loss_amplitude(p_e, w_e, soc, y0, cylinder=b), y0
        else:
            z, y_gas = np.zeros_like(y), y
        return dict(air=air, x=p_e, y=y, soc=soc, t=t_e, w=w_e, m=m_e, eta=eta, cut=cut,
                    y_gas=y_gas, z=z)

    def _node_values(self, seg, evs):
        """X, Y (the gas term's), soc, Z and ln omega at the nodes (m, N) from the latched
        and the segment's events; the cut-off's node mask in ``seg["cutn"]`` (None: no
        node of a cut cycle)."""
        base, slot_map = seg["slots"]
        if evs is not None:
            base = base.copy()
            n_ev = evs["x"].size
            base[0, :n_ev], base[1, :n_ev], base[2, :n_ev] = evs["x"], evs["y_gas"], evs["soc"]
            base[3, :n_ev] = evs["cut"]
            base[4, :n_ev], base[5, :n_ev] = evs["z"], np.log(np.maximum(evs["w"], 1.0))
        seg["cutn"] = self.node_cuts(base, slot_map)
        return tuple(base[r][slot_map] for r in (0, 1, 2, 4, 5))

    def node_cuts(self, base, slot_map):
        """The nodes (m, N) that belong to cut cycles, or None when none does."""
        if not self.dfco or not base[3].any():
            return None
        return base[3][slot_map] != 0.0

    def gas_term(self, seg: dict, p_man, omega, t) -> np.ndarray:
        """``dE/dtheta`` from the gas side at the nodes, N m (stores the sweep's charges)."""
        if self.mode == "conserved":
            par = self.params
            f = airpath.port_mass_flow(p_man, omega, par.intake, par.displacement) / omega
            seg["port"] = (f, self.port_mass0 + cumint(f, self.grid.h))
            evs = self._event_values(seg, t, p_man, omega) if seg["events"] else None
            xn, yn, socn, zn, lnwn = self._node_values(seg, evs)
            seg["last"] = evs
        else:
            xn = np.broadcast_to(p_man[:, None], (p_man.size, self.n))
            socn = self.params._soc(self.inputs, t, omega, p_man)
            # the work-equivalent eta_hr (EngineParams.piston_forces): no loss term
            yn = self.params.quasi_steady_rise(self.inputs, p_man, omega, socn)
        seg["xy"] = (xn, yn)
        if self.loss_on:
            # Z F at the nodes (the loss's pressure per unit of its weight)
            cyl = np.broadcast_to(np.arange(self.n), xn.shape)
            seg["zf"] = zn * wall_loss.loss_integral(
                self.charge_model._loss_table, seg["u_cycle"], socn, np.exp(lnwn), cyl)
        if self.varying:
            rows, cols = seg["burn_nodes"]
            x_b = seg["burnt_after"].copy()
            x_b[rows, cols] = self.charge_model.burn_fraction(
                seg["u_cycle"][rows, cols], socn[rows, cols])
            seg["x_b"] = x_b
            w_cu, w_cg, w_d = seg["wr_parts"]
            gas = w_cu * xn + x_b * (w_cg * xn + w_d * yn)
        else:
            gas = seg["gc"] * xn + seg["gd"] * yn
        if self.loss_on:
            gas = gas - seg["loss_parts"][1] * seg["zf"]
        if seg.get("cutn") is not None:
            gas = np.where(seg["cutn"], seg["wm"] * xn, gas)
        return seg["g0"] + seg["g1"] * p_man + gas.sum(1)

    def pressures(self, seg: dict, p_man) -> np.ndarray:
        """Cylinder pressures at the nodes, Pa, (m, N), of the last sweep's charges."""
        a, b = seg["ab"]
        if self.varying:
            cu, cg, db = seg["cd_parts"]
            c, d = cu + seg["x_b"] * cg, seg["x_b"] * db
        else:
            c, d = seg["cd"]
        if seg.get("cutn") is not None:
            c = np.where(seg["cutn"], seg["cm"], c)
        xn, yn = seg["xy"]
        out = a + b * p_man[:, None] + c * xn + d * yn
        if self.loss_on:
            loss = seg["loss_parts"][0] * seg["zf"]
            if seg.get("cutn") is not None:
                loss = np.where(seg["cutn"], 0.0, loss)
            out = out - loss
        return out

    def drop_events_after(self, seg: dict, node: int, due=None) -> None:
        """Forget the segment's events after its node ``node`` (the first at or past the
        run's end: the cycles that close later are not the run's).  ``due``: the node at
        which each event is solved (default: the node after it, or its own when on it)."""
        if self.mode != "conserved" or not seg.get("events"):
            return
        if due is None:
            due = np.where(seg["ev_s"] == 0.0, seg["ev_q"], seg["ev_q"] + 1)
        n_ev = int(np.count_nonzero(np.asarray(due) <= node))
        if n_ev == len(seg["events"]):
            return
        seg["events"] = seg["events"][:n_ev]
        for key in ("ev_q", "ev_s", "ev_b"):
            seg[key] = seg[key][:n_ev]
        last = seg.get("last")
        if last is not None:
            seg["last"] = {k: v[:n_ev] for k, v in last.items()} if n_ev else None

    def commit(self, seg: dict) -> None:
        """Latch the converged segment's events; the port mass at its last node becomes the
        next segment's reference."""
        if self.mode != "conserved":
            return
        evs = seg.get("last")
        seg["inject"] = None
        if evs is not None:
            events = seg["events"]
            n_ev = len(events)
            x, y, soc, air, t, eta, y_gas, z, w = (evs[k][:n_ev].tolist() for k in (
                "x", "y", "soc", "air", "t", "eta", "y_gas", "z", "w"))
            cut = np.asarray(evs["cut"], bool)
            for i, (th_e, b, k) in enumerate(events):
                self.latched[(b, k)] = (x[i], y[i], soc[i], air[i], th_e, t[i], None, eta[i],
                                        bool(cut[i]), y_gas[i], z[i], w[i])
            # the cycle table's columns of these events (_TABLE_COLUMNS' order)
            ev = np.array(events, dtype=float).reshape(-1, 3)
            columns = dict(evs, theta=ev[:, 0], cut=cut.astype(float))
            self._committed.append((ev[:, 1:].astype(np.int64), np.stack(
                [columns[k][:n_ev] for k in _TABLE_KEYS])))
            self.last_event = (events[-1][0], float(evs["m"][-1]))
            if self.last_cut or cut.any():
                # the injector follows the controller's state: from each event to the next
                state = np.concatenate([[self.last_cut], cut])
                pos = seg["ev_q"] + seg["ev_s"]
                k = np.searchsorted(pos, np.arange(seg["theta"].size), side="right")
                seg["inject"] = ~state[k]
            self.last_cut = bool(cut[-1])
        elif self.last_cut:
            seg["inject"] = np.zeros(seg["theta"].size, bool)
        self.port_mass0 = float(seg["port"][1][-1])

    def cycle_table(self):
        """The latched cycles as arrays sorted by IVC angle: dict of ``cylinder`` (1-based),
        ``cycle``, ``ivc_angle`` (rad), ``ivc_time`` (s), ``trapped_air`` (kg),
        ``ivc_pressure`` (Pa), ``pressure_rise`` (Pa), ``spark_advance_deg``,
        ``heat_release_efficiency``, ``fuel_cut`` (bool: the overrun fuel cut-off left the
        cycle without fuel), ``ivc_speed`` (rad/s), ``gas_rise`` (Pa: the ``Y`` the pressure
        takes, loss-free with the first-law wall loss) and ``wall_loss_amplitude`` (its ``Z``,
        :mod:`fpem.engine.cylinder.wall_loss`; 0 without)."""
        bk, raw = self._table_columns()
        cyl, cycle = bk[:, 0], bk[:, 1]
        order = np.lexsort((cycle, cyl, raw[4]))       # by angle, then cylinder and cycle
        col = raw[:, order]
        return dict(cylinder=cyl[order] + 1, cycle=cycle[order], ivc_angle=col[4],
                    ivc_time=col[5], trapped_air=col[3], ivc_pressure=col[0],
                    pressure_rise=col[1], spark_advance_deg=-np.degrees(col[2]),
                    heat_release_efficiency=col[6], fuel_cut=col[7] != 0.0,
                    ivc_speed=col[10], gas_rise=col[8], wall_loss_amplitude=col[9])

    def _table_columns(self):
        """The latched cycles' ``(cylinder, cycle)`` (M, 2) and the columns of
        :data:`_TABLE_COLUMNS` (11, M), in the order they were latched: the start's from
        the latched tuples (a settled start rewrites them, :meth:`restart`), each commit's
        as it kept them; from the tuples alone if the two do not add up to them (a cycle
        latched twice)."""
        start = [self.latched[bk] for bk in self._start_keys if bk in self.latched]
        blocks = self._committed
        if len(start) + sum(k.shape[0] for k, _ in blocks) != len(self.latched) \
                or len(start) != len(self._start_keys):
            keys, start, blocks = list(self.latched), list(self.latched.values()), []
        else:
            keys = self._start_keys
        bk = np.array(keys, dtype=np.int64).reshape(-1, 2)
        raw = np.array(list(map(_TABLE_COLUMNS, start)), dtype=float).reshape(-1, 11).T
        if blocks:
            bk = np.concatenate([bk] + [k for k, _ in blocks])
            raw = np.concatenate([raw] + [c for _, c in blocks], axis=1)
        return bk, raw
