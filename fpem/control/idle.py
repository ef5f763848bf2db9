"""Idle-speed control on throttle: a PI designed on the linear model, run on the nonlinear FPEM.

Design (:func:`design_idle_controller`): the plant is the FPEM cycle-mean linear model
(:func:`fpem.control.linear.linear_model`, ``model="fpem"``) from ``throttle_deg`` to the mean
``crank_speed`` at the idle speed.  The controller is

    throttle = throttle_0 + K_p (e + z / T_i),   z' = e,   e = omega_ref - omega_f,
    omega_f' = (omega - omega_f) / tau_f

a PI on the speed filtered by a first-order low-pass (``tau_f`` removes most of the firing
ripple of the instantaneous crank speed, which the controller measures).  ``K_p`` and
``T_i`` put the crossover of the loop gain ``L = C F G`` at the requested bandwidth with the
requested phase margin (two equations, two unknowns, solved in closed form); the margins
are then measured on ``L`` with ``control.stability_margins``.  The throttle saturates at
the intake's range, with back-calculation anti-windup (tracking time ``T_i``).

Closed loop (:func:`run_idle_loop`): ``control.interconnect`` of the controller and
:func:`fpem.control.engine_system` (realization b, the FPEM with piston forces), simulated
by ``control.input_output_response`` through an accessory-load step (an alternator
switching on) and one misfire.  The scenario ``idle-speed-control`` (``fpem simulate
--scenario idle-speed-control``) writes the plots, the traces and the figures.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time as _time
import numpy as np

from fpem.control.linear import LinearModel, linear_model
from fpem.control.systems import engine_params, engine_system
from fpem.engine.commands.inputs import MisfirePattern
from fpem.mechanism.phasing import FOUR_PI

__all__ = ["IdleController", "design_idle_controller", "controller_system", "IdleRun",
           "run_idle_loop", "SOLVER"]

#: solve_ivp settings of the closed-loop runs: DOP853; tolerances per state (P_man Pa,
#: theta rad, omega rad/s, m_ff kg, then the controller's rad/s and rad); the step is bounded
#: by 2 ms so the solver cannot step over an input change (solve_ivp does not see them).
SOLVER = dict(method="DOP853", rtol=1e-7, max_step=2e-3)
_ATOL = [1e-2, 1e-7, 1e-6, 1e-13, 1e-6, 1e-6]


@dataclasses.dataclass(frozen=True)
class IdleController:
    """A PI idle-speed controller on throttle and its design figures.

    Attributes
    ----------
    gain : float
        ``K_p``, deg per rad/s.
    integral_time : float
        ``T_i``, s.
    filter_time : float
        ``tau_f`` of the speed filter, s.
    speed_ref : float
        rad/s.
    throttle_0 : float
        Throttle of the operating point, deg (the controller's offset).
    throttle_range : (float, float)
        Saturation, deg.
    bandwidth, phase_margin_target : float
        Design targets: crossover, rad/s; phase margin, deg.
    crossover, phase_margin, gain_margin, gain_crossover_phase : float
        Measured on the loop gain: crossover rad/s, phase margin deg, gain margin (ratio; inf
        when the phase never reaches -180 deg), phase crossover rad/s (nan then).
    plant : LinearModel
    """

    gain: float
    integral_time: float
    filter_time: float
    speed_ref: float
    throttle_0: float
    throttle_range: tuple[float, float]
    bandwidth: float
    phase_margin_target: float
    crossover: float
    phase_margin: float
    gain_margin: float
    gain_crossover_phase: float
    plant: LinearModel

    def transfer_function(self):
        """``C(s) F(s)``: PI times the speed filter, from speed error to throttle (linear)."""
        import control
        s = control.tf("s")
        return self.gain * (1 + 1 / (self.integral_time * s)) / (self.filter_time * s + 1)

    def loop_gain(self):
        """``L(s) = C F G`` with ``G`` the plant from throttle to mean speed."""
        import control
        g = control.ss2tf(self.plant.system[0, 0])
        return self.transfer_function() * g


def design_idle_controller(engine, speed: float = 75.0, load: float = 0.0, *,
                           bandwidth: float = 3.0, phase_margin: float = 60.0,
                           filter_time: float = 0.04, model: str = "fpem") -> IdleController:
    """PI on throttle with crossover ``bandwidth`` (rad/s) and phase margin ``phase_margin``
    (deg) on the linear model at ``speed`` (rad/s) and ``load`` (N m).

    Raises
    ------
    ValueError
        The plant's phase at the crossover leaves no room for a PI with that margin.
    """
    import control
    plant = linear_model(engine, speed, load, model=model)
    g = control.ss2tf(plant.system[0, 0])
    jw = 1j * bandwidth
    gf = complex(g(jw)) / (filter_time * jw + 1)
    # the PI adds phase -atan(1 / (w_c T_i)): choose it to leave the requested margin
    lag = math.degrees(np.angle(gf)) + 180.0 - phase_margin
    if not 0.0 < lag < 90.0:
        raise ValueError(f"bandwidth: at {bandwidth:g} rad/s the plant and filter have phase "
                         f"{math.degrees(np.angle(gf)):.1f} deg; a PI cannot give a "
                         f"{phase_margin:g} deg margin there")
    ti = 1.0 / (bandwidth * math.tan(math.radians(lag)))
    kp = 1.0 / (abs(gf) * abs(1 + 1 / (jw * ti)))
    params = engine_params(engine, "b")
    rng = (params.intake.throttle_min_deg, params.intake.throttle_max_deg)
    ctrl = IdleController(kp, ti, filter_time, float(speed), plant.throttle_deg, rng,
                          float(bandwidth), float(phase_margin), math.nan, math.nan, math.nan,
                          math.nan, plant)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(ctrl.loop_gain())
    return dataclasses.replace(ctrl, crossover=float(wgc), phase_margin=float(pm),
                               gain_margin=float(gm), gain_crossover_phase=float(wpc))


def controller_system(ctrl: IdleController, name: str = "idle_controller"):
    """The controller as a ``control.NonlinearIOSystem``: input ``crank_speed``, output
    ``throttle_deg``, states ``speed_filtered`` (rad/s) and ``error_integral`` (rad)."""
    import control
    lo, hi = ctrl.throttle_range
    kp, ti, tf = ctrl.gain, ctrl.integral_time, ctrl.filter_time

    def command(x):
        unsat = ctrl.throttle_0 + kp * ((ctrl.speed_ref - x[0]) + x[1] / ti)
        return unsat, min(max(unsat, lo), hi)

    def update(t, x, u, _p=None):
        unsat, sat = command(x)
        e = ctrl.speed_ref - x[0]
        # back-calculation with tracking time T_i: d(K_p z / T_i)/dt gains (sat - unsat) / T_i
        return np.array([(u[0] - x[0]) / tf, e + (sat - unsat) / kp])

    def output(t, x, u, _p=None):
        return np.array([command(x)[1]])

    return control.nlsys(update, output, inputs=["crank_speed"], outputs=["throttle_deg"],
                         states=["speed_filtered", "error_integral"], name=name)


@dataclasses.dataclass(frozen=True, eq=False)
class IdleRun:
    """A closed-loop run: time series at the output times (s, SI units)."""

    time: np.ndarray
    speed: np.ndarray
    crank_angle: np.ndarray
    manifold_pressure: np.ndarray
    throttle_deg: np.ndarray
    load_torque: np.ndarray
    speed_filtered: np.ndarray
    wall_time_s: float
    #: what an :class:`fpem.engine.EngineResult` keeps in ``info`` (a closed loop has none
    #: of the integrator's entries, e.g. no ``grid_error``)
    info: dict = dataclasses.field(default_factory=dict)

    def cycle_mean_speed(self) -> np.ndarray:
        """Mean speed over the 720 deg CA before each sample, rad/s (nan in the first cycle)."""
        t_back = np.interp(self.crank_angle - FOUR_PI, self.crank_angle, self.time,
                           left=np.nan)
        return FOUR_PI / (self.time - t_back)


def _load_profile(times, base, step, t_step, ramp=0.02):
    return base + step * np.clip((np.asarray(times) - t_step) / ramp, 0.0, 1.0)


def run_idle_loop(engine, ctrl: IdleController, *, t_end: float = 5.0, load_step: float = 5.0,
                  t_load: float = 0.5, misfire_cycle: int | None = 20, dt: float = 1e-3,
                  progress: bool = False) -> IdleRun:
    """The closed loop on the FPEM (realization b): the load steps by ``load_step`` N m at
    ``t_load`` (20 ms ramp), cylinder 1 misfires in its cycle ``misfire_cycle`` (None: no
    misfire).  Outputs every ``dt`` s."""
    import control
    misfire = MisfirePattern() if misfire_cycle is None else MisfirePattern.single(1, misfire_cycle)
    plant = engine_system(engine, "b", misfire=misfire)
    closed = control.interconnect(
        [plant, controller_system(ctrl)], inplist=["engine.spark_advance_deg", "engine.load_torque"],
        inputs=["spark_advance_deg", "load_torque"],
        outlist=["engine.crank_speed", "engine.manifold_pressure", "engine.crank_angle",
                 "idle_controller.throttle_deg"],
        outputs=["crank_speed", "manifold_pressure", "crank_angle", "throttle_deg"],
        name="idle_loop")
    times = np.arange(0.0, t_end + 0.5 * dt, dt)
    load = _load_profile(times, ctrl.plant.load, load_step, t_load)
    spark = np.full(times.size, ctrl.plant.spark_advance_deg)
    lm = ctrl.plant
    x0 = np.array([lm.manifold_pressure, 0.0, lm.speed, 0.0, lm.speed, 0.0])
    # the film is steady at the operating point's injection (it does not feed back)
    x0[3] = _steady_film(engine, lm)
    if progress:
        print(f"  idle loop: {t_end:g} s of engine time with python-control ...",
              file=sys.stderr, flush=True)
    wall = _time.perf_counter()
    kw = dict(SOLVER, atol=_ATOL)
    if progress:                # solve_ivp calls an event function after every step
        kw["events"] = _progress_event(t_end, wall)
    r = control.input_output_response(closed, times, [spark, load], x0, solve_ivp_kwargs=kw)
    wall = _time.perf_counter() - wall
    if progress:
        print(f"  idle loop: {wall:.1f} s wall", file=sys.stderr, flush=True)
    y, x = r.outputs, r.states
    return IdleRun(time=r.time, speed=y[0], crank_angle=y[2], manifold_pressure=y[1],
                   throttle_deg=y[3], load_torque=load, speed_filtered=x[4], wall_time_s=wall)


def _progress_event(t_end: float, wall0: float, every: float = 5.0):
    """A ``solve_ivp`` event that never fires and prints ``  idle loop: 1.2 of 5 s ...``
    on stderr at most every ``every`` s of wall time."""
    last = [wall0]

    def tick(t, x):
        now = _time.perf_counter()
        if now - last[0] >= every:
            last[0] = now
            print(f"  idle loop: {t:.2f} of {t_end:g} s of engine time, {now - wall0:.0f} s "
                  "wall", file=sys.stderr, flush=True)
        return 1.0
    return tick


def _steady_film(engine, lm: LinearModel) -> float:
    from fpem.engine.air import airpath
    p = engine_params(engine, "b")
    m_ao = float(airpath.port_mass_flow(lm.manifold_pressure, lm.speed, p.intake,
                                        p.displacement))
    return p.fuel.film_fraction * m_ao / p.fuel.air_fuel_ratio * p.fuel.film_time_constant
