"""The steady operating point at a crank speed: what ``fpem steady`` prints.

:func:`operating_point` finds the throttle whose mean-value equilibrium runs at the speed
(:func:`fpem.engine.operating.steady.throttle_for_speed`, load and spark as given), evaluates the
cycle there (:meth:`fpem.engine.cylinder.charge.ChargeModel.steady_cycle`: trapped air and fuel, work,
pumping, peak pressure), and runs the full model (realization b, conserved charge) from that
equilibrium until the speed pattern repeats, to read where in the firing interval the crank
is slowest and fastest.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from fpem.engine.air import airpath
from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.mechanism.phasing import FOUR_PI, firing_angles

__all__ = ["OperatingPoint", "NoOperatingPoint", "operating_point", "TABLE_COLUMNS"]


class NoOperatingPoint(RuntimeError):
    """No steady state exists at the requested speed (the message says why)."""


@dataclass(frozen=True)
class OperatingPoint:
    """One steady operating point (SI; ``_deg`` in degrees).

    Attributes
    ----------
    speed : float
        Requested crank speed, rad/s.
    load_torque : float
        N m at that speed.
    spark_advance_deg : float
        deg before firing TDC (cylinder 1).
    throttle_deg : float
    manifold_pressure : float
        Pa.
    air_mass_flow, fuel_mass_flow : float
        kg/s (port air, eq. 3.23; fuel at the injection's A/F).
    imep_gross, imep_net, pmep, fmep : float
        Pa, mean over the cylinders (``pmep = imep_gross - imep_net``, > 0 when pumping).
    indicated_efficiency : float
        Gross indicated work over the fuel's heating value, 0-1.
    residual_fraction, heat_release_efficiency : float
        ``x_r``, ``eta_hr`` (cylinder 1).
    peak_pressure : float
        Pa.
    peak_pressure_deg : float
        deg after firing TDC.
    speed_min_deg, speed_max_deg : float
        Crank angle after cylinder 1's firing TDC, within the firing interval, where the
        speed is lowest and highest (full model, last simulated cycle).
    speed_fluctuation : float
        Peak-to-peak speed over that cycle, rad/s.
    simulated_mean_speed : float
        Mean speed of the full model over that cycle, rad/s.
    """

    speed: float
    load_torque: float
    spark_advance_deg: float
    throttle_deg: float
    manifold_pressure: float
    air_mass_flow: float
    fuel_mass_flow: float
    imep_gross: float
    imep_net: float
    pmep: float
    fmep: float
    indicated_efficiency: float
    residual_fraction: float
    heat_release_efficiency: float
    peak_pressure: float
    peak_pressure_deg: float
    speed_min_deg: float
    speed_max_deg: float
    speed_fluctuation: float
    simulated_mean_speed: float

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}


#: Columns of ``fpem steady --table``: (key, header, scale, format).
TABLE_COLUMNS = (
    ("speed", "speed rad/s", 1.0, "{:.1f}"),
    ("throttle_deg", "throttle deg", 1.0, "{:.2f}"),
    ("manifold_pressure", "P_man kPa", 1e-3, "{:.1f}"),
    ("air_mass_flow", "air g/s", 1e3, "{:.2f}"),
    ("spark_advance_deg", "spark degBTDC", 1.0, "{:.1f}"),
    ("imep_gross", "imep_g kPa", 1e-3, "{:.0f}"),
    ("pmep", "pmep kPa", 1e-3, "{:.0f}"),
    ("fmep", "fmep kPa", 1e-3, "{:.0f}"),
    ("indicated_efficiency", "eta_i,g %", 100.0, "{:.1f}"),
    ("residual_fraction", "x_r %", 100.0, "{:.1f}"),
    ("peak_pressure", "p_max bar", 1e-5, "{:.1f}"),
    ("peak_pressure_deg", "p_max degATDC", 1.0, "{:.1f}"),
    ("speed_min_deg", "w_min deg", 1.0, "{:.0f}"),
    ("speed_max_deg", "w_max deg", 1.0, "{:.0f}"),
    ("speed_fluctuation", "dw rad/s", 1.0, "{:.2f}"),
)


def operating_point(params: EngineParams, speed: float, *, load_torque: float | None = None,
                    spark_advance_deg: float | None = None,
                    settle_time: float = 1.5) -> OperatingPoint:
    """The steady operating point of the engine at ``speed``.

    Parameters
    ----------
    params : EngineParams
    speed : float
        rad/s, > 0.
    load_torque : float, optional
        N m; default the engine's ``[load]`` section.
    spark_advance_deg : float, optional
        deg before firing TDC; default the engine's spark (its ``[spark]`` map, else
        ``combustion.spark_advance_deg``).
    settle_time : float
        s of the full-model run from the mean-value equilibrium before the last cycle is
        read.

    Raises
    ------
    ValueError
        Bad arguments (naming them): a speed that is not positive, a spark outside the
        closed part of the cycle.
    NoOperatingPoint
        No throttle holds the engine at that speed (the reason is in the message).
    """
    from fpem.engine.march.integrator import simulate_engine

    if not (math.isfinite(speed) and speed > 0.0):
        raise ValueError(f"speed: must be a positive number of rad/s, got {speed!r}")
    inputs = EngineInputs(throttle=0.0, spark_advance_deg=spark_advance_deg,
                          load_torque=load_torque)
    sched = params.spark_schedule(inputs)            # ValueError for a bad spark
    try:
        thr = throttle_for_speed(params, inputs, speed)
    except ValueError as exc:
        raise NoOperatingPoint(f"no steady state at {speed:g} rad/s: {exc}") from None
    cut = params.fuel.cutoff
    if cut.enabled and thr <= cut.cutoff_throttle_deg and speed > cut.cutoff_speed:
        # fpem.engine.air.fuel_cutoff: a closed throttle above the cut-off speed gets no fuel
        raise NoOperatingPoint(
            f"no steady state at {speed:g} rad/s: its throttle, {thr:.2f} deg, is closed for "
            f"the overrun fuel cut-off (fuel.cutoff_throttle_deg = "
            f"{cut.cutoff_throttle_deg:g} deg) above fuel.cutoff_speed = "
            f"{cut.cutoff_speed:g} rad/s, so the engine gets no fuel there")
    inputs = EngineInputs(throttle=thr, spark_advance_deg=spark_advance_deg,
                          load_torque=load_torque)
    ss = steady_state(params, inputs, thr)
    p = ss.manifold_pressure
    w = ss.speed
    adv = sched.advance_deg(0.0, w, p)
    cyc = params.charge.steady_cycle(p, w, adv, inputs.air_fuel_ratio)
    m_ao = float(airpath.port_mass_flow(p, w, params.intake, params.displacement))
    m_f = float(airpath.injected_fuel_for_air(m_ao, params.fuel))
    fmep = float(airpath.friction_mean_effective_pressure(w, params.friction))
    fluct = _speed_pattern(params, inputs, ss, settle_time, simulate_engine)
    return OperatingPoint(
        speed=float(speed), load_torque=float(ss.load_torque),
        spark_advance_deg=float(np.atleast_1d(adv)[0]), throttle_deg=float(thr),
        manifold_pressure=float(p), air_mass_flow=m_ao, fuel_mass_flow=m_f,
        imep_gross=float(cyc.gross_imep.mean()), imep_net=float(cyc.net_imep.mean()),
        pmep=float(cyc.pumping_mep.mean()), fmep=fmep,
        indicated_efficiency=float(cyc.indicated_efficiency.mean()),
        residual_fraction=float(cyc.residual_fraction[0]),
        heat_release_efficiency=float(cyc.heat_release_efficiency[0]),
        peak_pressure=float(cyc.peak_pressure.max()),
        peak_pressure_deg=float(cyc.peak_pressure_deg[int(np.argmax(cyc.peak_pressure))]),
        **fluct)


def _speed_pattern(params, inputs, ss, settle_time, simulate_engine) -> dict:
    """Angles of the lowest and highest speed in the firing interval, from the full model."""
    eng = params.engine
    period = FOUR_PI / ss.speed
    t_end = settle_time + 2.0 * period
    try:
        r = simulate_engine(params.with_realization("b"), inputs, t_end, x0=ss.state(0.0))
    except (RuntimeError, ArithmeticError) as exc:   # a stall, a segment that fails
        raise NoOperatingPoint(f"no steady state at {ss.speed:g} rad/s: the full model "
                               f"does not hold it ({exc})") from None
    phi1 = float(firing_angles(eng)[0])
    th = r.crank_angle
    # the last complete cycle of cylinder 1: from one of its firing TDCs to the next
    k = math.floor((th[-1] - phi1) / FOUR_PI)
    start, end = phi1 + FOUR_PI * (k - 1), phi1 + FOUR_PI * k
    sel = (th >= start) & (th < end)
    w = r.speed[sel]
    after = np.degrees(th[sel] - start)
    interval = 720.0 / eng.n_cylinders
    return dict(speed_min_deg=float(after[np.argmin(w)] % interval),
                speed_max_deg=float(after[np.argmax(w)] % interval),
                speed_fluctuation=float(w.max() - w.min()),
                simulated_mean_speed=float(np.degrees(end - start) / 180.0 * math.pi
                                           / (np.interp(end, th, r.time)
                                              - np.interp(start, th, r.time))))


def run_steady(engine_file, speeds, *, load_torque=None, spark_advance_deg=None,
               table: bool = False, out=None, err=None) -> int:
    """``fpem steady``: print the operating point(s) of an engine file.

    One speed without ``table``: one JSON object (the keys of :class:`OperatingPoint`, SI).
    With ``table``: one text row per speed.  Returns 0, or 1 when a speed has no steady state
    (the reason on ``err``).

    Raises
    ------
    fpem.errors.UsageError
        Bad arguments (exit 2 in the CLI); :class:`fpem.definition.EngineDefinitionError` for
        a bad engine file.
    """
    import sys

    from fpem.definition import load_engine
    from fpem.errors import UsageError
    from fpem.outputs import json_text

    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    speeds = [float(w) for w in speeds]
    for w in speeds:
        if not (math.isfinite(w) and w > 0.0):
            raise UsageError(f"--speed: must be a positive number of rad/s, got {w:g}")
    if len(speeds) > 1 and not table:
        raise UsageError("several --speed values need --table (one JSON object per call)")
    for name, value in (("--load", load_torque), ("--spark-advance-deg", spark_advance_deg)):
        if value is not None and not math.isfinite(value):
            raise UsageError(f"{name}: must be a finite number, got {value:g}")
    engine = load_engine(engine_file)
    params = EngineParams.from_engine(engine)
    try:
        params.spark_schedule(EngineInputs(throttle=0.0, spark_advance_deg=spark_advance_deg))
    except ValueError as exc:
        raise UsageError(f"--spark-advance-deg: {exc}") from None
    rows, failed = [], []
    for w in speeds:
        print(f"fpem steady: {engine.name} at {w:g} rad/s ...", file=err, flush=True)
        try:
            rows.append(operating_point(params, w, load_torque=load_torque,
                                        spark_advance_deg=spark_advance_deg))
        except NoOperatingPoint as exc:
            failed.append(w)
            rows.append(None)
            print(f"fpem steady: {exc}", file=err, flush=True)
    if not table:
        if rows[0] is not None:
            print(json_text(rows[0].as_dict(), indent=2), file=out)
    else:
        head = [c[1] for c in TABLE_COLUMNS]
        cells = [[c[3].format(getattr(r, c[0]) * c[2]) for c in TABLE_COLUMNS] if r is not None
                 else [f"{w:.1f}"] + ["no steady state"] + [""] * (len(head) - 2)
                 for w, r in zip(speeds, rows)]
        widths = [max(len(h), *(len(c[k]) for c in cells)) for k, h in enumerate(head)]
        print("  ".join(h.rjust(n) for h, n in zip(head, widths)), file=out)
        for c in cells:
            print("  ".join(x.rjust(n) for x, n in zip(c, widths)), file=out)
    return 1 if failed else 0
