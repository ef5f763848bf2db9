"""Helpers shared by the scenario runs: parameters, throttles for target speeds, one
simulation with progress lines, and the numbers a summary reports.
"""

from __future__ import annotations

import contextvars
import math
import sys

import numpy as np

from fpem.definition import Engine
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.march.result import EngineResult
from fpem.engine.operating.steady import throttle_for_speed
from fpem.mechanism.closed_form import joint_reactions
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["IDLE_SPEED", "HIGH_SPEED", "record_run", "scenario_step"]

#: rad/s, the two ends of the thesis's speed range (Appendix A).
IDLE_SPEED, HIGH_SPEED = 75.0, 150.0


def _params(engine: Engine) -> EngineParams:
    return EngineParams.from_engine(engine, "b")


def _throttles(params: EngineParams, *speeds: float) -> list[float]:
    base = EngineInputs(throttle=0.0)
    out = []
    for w in speeds:
        try:
            out.append(throttle_for_speed(params, base, w))
        except ValueError as exc:
            raise ValueError(f"{params.engine.source}: cannot run the scenario: {exc}") from exc
    return out


#: The runs of the scenario being run, ``(label, params, inputs, result)``, for the
#: ``after_run`` hook of :func:`fpem.engine.scenarios.registry.run_scenario` (None: nobody
#: collects).
_RUNS: contextvars.ContextVar = contextvars.ContextVar("scenario_runs", default=None)


def record_run(label: str, params: EngineParams, inputs: EngineInputs,
               result: EngineResult) -> None:
    """Hand a scenario's simulation to the ``after_run`` hook of ``run_scenario`` (a no-op
    outside one).  :func:`_simulate` calls it; a scenario that simulates otherwise calls it
    for each run whose traces it writes."""
    runs = _RUNS.get()
    if runs is not None:
        runs.append((label, params, inputs, result))


#: The crank-angle step (deg) every grid run of the scenario being run takes instead of its
#: own (``run_scenario(..., step_deg=...)``, ``fpem simulate --step-deg``; None: its own).
_STEP: contextvars.ContextVar = contextvars.ContextVar("scenario_step", default=None)


def scenario_step(kw: dict) -> dict:
    """``simulate_engine``'s keywords ``kw`` of a scenario's crank-angle run, with the step
    asked for the scenario as a whole (:data:`_STEP`) in place of the run's own."""
    step = _STEP.get()
    return kw if step is None else dict(kw, step_deg=step)


def _simulate(params, inputs, t_end, progress, label, **kw) -> EngineResult:
    kw = scenario_step(kw)
    if progress:
        print(f"  {label}: {t_end:g} s of engine time ...", file=sys.stderr, flush=True)
    r = simulate_engine(params, inputs, t_end, progress=progress, **kw)
    if progress:
        print(f"  {label}: {r.info['wall_time_s']:.2f} s wall "
              f"({t_end / r.info['wall_time_s']:.0f}x real time)", file=sys.stderr, flush=True)
    record_run(label, params, inputs, r)
    return r


def _reactions_at(r: EngineResult, idx):
    """Joint reactions at the nodes ``idx`` only (``r.reactions`` computes all nodes)."""
    return joint_reactions(r.engine, r.crank_angle[idx], r.speed[idx], r.crank_torque[idx],
                           r.piston_force[idx])


def _deg_after(theta0: float, theta):
    """Crank angle after ``theta0``, deg CA."""
    return np.degrees(np.asarray(theta) - theta0)


def _firing_changes(r: EngineResult):
    """Speed change over every firing interval: (time, cylinder, burnt, delta omega)."""
    t, cyl, burnt = r.firing_events()
    w = np.interp(t, r.time, r.speed)
    return t[:-1], cyl[:-1], burnt[:-1], np.diff(w)


def _plateau_means(r: EngineResult, throttle: ThrottleProfile, t_end):
    """Mean speed over the last 40 % of every interval between the switching times of a
    :meth:`~fpem.engine.model.ThrottleProfile.steps` profile (each ramp's start), rad/s."""
    edges = [0.0] + list(throttle.times[1::2]) + [t_end]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        lo = a + 0.6 * (b - a)
        if b - lo > 0.05:
            out.append(round(r.mean_speed(lo, min(b, r.time[-1])), 3))
    return out


def _cylinder1_tdc_after(r: EngineResult, t: float) -> float:
    """Crank angle of the first firing TDC of cylinder 1 at or after time ``t``, rad."""
    phi1 = r.firing_angles[0]
    theta = float(np.interp(t, r.time, r.crank_angle))
    return phi1 + FOUR_PI * math.ceil((theta - phi1) / FOUR_PI)


def _idle_high_square_wave(params: EngineParams, t_end: float, period: float = 8.0):
    """``(lo, hi, profile)``: the throttles for idle and 150 rad/s and a square wave between
    them (0.1 s ramps) up to ``t_end``."""
    lo, hi = _throttles(params, IDLE_SPEED, HIGH_SPEED)
    return lo, hi, ThrottleProfile.square_wave(lo, hi, period, t_end, ramp=0.1)


def _fuel_cut_summary(cycles: dict) -> dict:
    """``fuel_cut_cycles`` (how many cylinder cycles the overrun fuel cut-off left without
    fuel) and ``fuel_cut_intervals``: ``[first, last]`` IVC times of each run of consecutive
    cut cycles, s."""
    cut = np.asarray(cycles["fuel_cut"], bool)
    t = np.asarray(cycles["ivc_time"], float)
    edges = np.diff(np.concatenate([[0], cut.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    return dict(fuel_cut_cycles=int(cut.sum()),
                fuel_cut_intervals=[[round(float(t[a]), 4), round(float(t[b]), 4)]
                                    for a, b in zip(starts, ends)])


def _summary_run(r: EngineResult) -> dict:
    out = dict(realization=r.realization, t_end=float(r.time[-1]),
               speed_min=float(r.speed.min()), speed_max=float(r.speed.max()),
               manifold_pressure_min=float(r.manifold_pressure.min()),
               manifold_pressure_max=float(r.manifold_pressure.max()),
               wall_time_s=float(r.info["wall_time_s"]),
               real_time_factor=float(r.time[-1] / r.info["wall_time_s"]),
               mean_sweeps=float(r.info["mean_sweeps"]), step_deg=r.info["step_deg"],
               march=r.info.get("march"))
    if r.info.get("evaluations_per_node") is not None:
        out["evaluations_per_node"] = float(r.info["evaluations_per_node"])
    if r.cycles is not None:
        out.update(_fuel_cut_summary(r.cycles))
    if r.cylinder_pressure is not None:
        out["peak_pressure"] = float(r.cylinder_pressure.max())
        if r.cycle_imep is not None and r.cycle_imep.size:
            out["imep_min"] = float(r.cycle_imep.min())
            out["imep_max"] = float(r.cycle_imep.max())
    return out
