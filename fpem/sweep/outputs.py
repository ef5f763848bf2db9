"""What a sweep computes for one engine variant: the task, the outputs, one evaluation.

:func:`evaluate_variant` is the unit of work an executor runs (a plain top-level function
of picklable arguments, for process pools and Dask workers).  It never raises: a failure is
returned as the row's ``status = "failed"`` with the error, and the sweep goes on.

Steady mode (``--steady SPEED``): the throttle whose mean-value steady state runs at SPEED
(:func:`fpem.engine.operating.steady.throttle_for_speed`), that steady state, then the full model
(:func:`fpem.engine.march.integrator.simulate_engine`, realization b) from it for
:attr:`SweepTask.cycles` cycles, its throttle corrected until its own mean speed over the
settled mean speed is SPEED (:func:`steady_run`); the crank-resolved outputs are taken
over a last run of that many cycles.  The outputs
are the entries of :data:`OUTPUTS`, each a function of the run: add an entry there to add
a column (a richer steady operating point can add its own entries the same way).

Scenario mode (``--scenario NAME``): the scenario's own run
(:func:`fpem.engine.scenarios.registry.run_scenario`, its files into a temporary folder that
is deleted) and every number of its summary as a column ``summary.<dotted path>``; wall
times are left out so that the table does not depend on the machine that ran it.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time as _time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.mechanism.phasing import FOUR_PI
from fpem.sweep.design import apply_variant

__all__ = ["SweepTask", "Output", "OUTPUTS", "evaluate_variant", "steady_run"]


@dataclass(frozen=True)
class SweepTask:
    """Everything a worker needs besides the variant's values (picklable).

    Attributes
    ----------
    base : dict
        The base engine in the definition's dict form (:meth:`fpem.definition.Engine.to_dict`).
    source : str
        Where the base engine came from (named in error messages).
    mode : {"steady", "scenario"}
    speed : float or None
        Target speed of the steady mode, rad/s.
    scenario : str or None
        Scenario name of the scenario mode.
    cycles : int
        Length of the steady mode's full-model run, 720 deg cycles.
    """

    base: dict
    source: str
    mode: str
    speed: float | None = None
    scenario: str | None = None
    cycles: int = 8


@dataclass(frozen=True)
class SteadyRun:
    """A steady-mode run: the mean-value steady state and the full model's result from it."""

    steady: Any
    result: Any
    t_from: float           # start of the window the outputs are taken over, s
    target: float = math.nan   # the requested mean speed, rad/s

    @property
    def window(self) -> np.ndarray:
        return self.result.time >= self.t_from


@dataclass(frozen=True)
class Output:
    """One output column: unit, description and its function of a :class:`SteadyRun`."""

    unit: str
    description: str
    compute: Callable[[SteadyRun], float] = field(repr=False)


def _time_mean(run: "SteadyRun", values: np.ndarray) -> float:
    t, w = run.result.time, run.window
    return float(np.trapezoid(values[w], t[w]) / (t[w][-1] - t[w][0]))


def _max_norm(x: np.ndarray) -> float:
    return float(np.max(np.sqrt(np.sum(x * x, axis=-1))))


def _imep(run: SteadyRun) -> float:
    imep = run.result.cycle_imep
    return float(np.mean(imep)) if imep is not None and imep.size else math.nan


def _reaction(name: str, vector: bool):
    def compute(run: SteadyRun) -> float:
        value = getattr(run.result.reactions, name)[run.window]
        return _max_norm(value) if vector else float(np.max(np.abs(value)))
    return compute


#: The outputs of the steady mode, in column order.
OUTPUTS: dict[str, Output] = {
    "throttle_deg": Output("deg", "throttle at which the full model runs at the speed",
                           lambda r: float(r.steady.throttle_deg)),
    "manifold_pressure": Output("Pa", "time-mean manifold pressure of the full model "
                                "(window)", lambda r: _time_mean(r, r.result.manifold_pressure)),
    "mean_speed": Output("rad/s", "time-mean crank speed of the full model (window)",
                         lambda r: r.result.mean_speed(r.t_from)),
    "speed_error": Output("rad/s", "mean_speed minus the requested speed (the throttle is "
                          "corrected until the settled speed is within 1e-4 of it)",
                          lambda r: r.result.mean_speed(r.t_from) - r.target),
    "speed_fluctuation": Output("rad/s", "max - min crank speed in the window",
                                lambda r: float(np.ptp(r.result.speed[r.window]))),
    "peak_pressure": Output("Pa", "largest cylinder pressure in the window",
                            lambda r: float(np.max(r.result.cylinder_pressure[r.window]))),
    "imep": Output("Pa", "mean net IMEP of the run's complete cycles", _imep),
    "rod_tension_max": Output("N", "largest thesis translational tension (eq. 3.27)",
                              _reaction("rod_tension", False)),
    "rod_axial_force_max": Output("N", "largest |force along a rod|",
                                  _reaction("rod_axial_force", False)),
    "piston_pin_force_max": Output("N", "largest |force of a rod on its piston|",
                                   _reaction("piston_pin", True)),
    "crank_pin_force_max": Output("N", "largest |force of the crank on a rod|",
                                  _reaction("crank_pin", True)),
    "main_bearing_force_max": Output("N", "largest |total main-bearing force|",
                                     _reaction("main_bearing", True)),
    "side_thrust_max": Output("N", "largest |wall force on a piston|",
                              _reaction("side_thrust", False)),
}


#: Relative tolerance on the full model's mean speed in the steady mode: the throttle is
#: corrected until the settled full model's mean speed is within it of the requested one.
SPEED_TOLERANCE = 1e-4
#: Throttle corrections at most (each one more settling run).
MAX_CORRECTIONS = 4
#: Engine time each settling run lasts, s: five time constants of the slowest mean-value
#: pole of the shipped engines (-1.5 1/s at 150 rad/s on thesis_i4, docs/control.md), so a
#: throttle change has settled to e^-5 = 0.7 % of its effect.
SETTLE_TIME = 3.3


def _mvem_gain(params: EngineParams, throttle: float) -> float:
    """d(speed)/d(throttle) of the mean-value steady state at ``throttle``, (rad/s)/deg."""
    h = 1e-3 * max(abs(throttle), 1.0)
    w = [steady_state(params, EngineInputs(throttle=throttle + d)).speed for d in (-h, h)]
    return (w[1] - w[0]) / (2.0 * h)


def _cycle_mean(result, speed: float, cycles: int = 2) -> float:
    """Mean speed over the last ``cycles`` 720 deg cycles of a run, rad/s."""
    return result.mean_speed(float(result.time[-1]) - cycles * FOUR_PI / speed)


def steady_run(engine, speed: float, cycles: int = 8) -> SteadyRun:
    """The steady-mode run of one engine at ``speed`` (rad/s).

    The mean-value throttle for ``speed`` and its steady state start the full model, whose
    cycle-resolved mean speed settles a few tenths of a rad/s away (the speed ripple's
    effect on the pumping, friction and charge terms).  The throttle is corrected by the
    mean-value gain after each settling run of :data:`SETTLE_TIME` s, each run starting
    where the last ended, until the settled mean speed is within :data:`SPEED_TOLERANCE`
    of ``speed``; the outputs come from a last run of ``cycles`` cycles at that throttle
    (the ``speed_error`` column says how close its mean came).
    """
    params = EngineParams.from_engine(engine, "b")
    throttle = throttle_for_speed(params, EngineInputs(throttle=0.0), speed)
    ss = steady_state(params, EngineInputs(throttle=throttle))
    gain = _mvem_gain(params, throttle)
    x0 = ss.state(0.0)
    for _ in range(MAX_CORRECTIONS + 1):
        settle = simulate_engine(params, EngineInputs(throttle=throttle), SETTLE_TIME, x0=x0)
        x0 = settle.state[:, -1]
        miss = speed - _cycle_mean(settle, speed)
        if abs(miss) <= SPEED_TOLERANCE * speed:
            break
        throttle += miss / gain
    t_end = cycles * FOUR_PI / speed
    result = simulate_engine(params, EngineInputs(throttle=throttle), t_end, x0=x0)
    return SteadyRun(dataclasses.replace(ss, throttle_deg=throttle), result,
                     t_from=0.0, target=float(speed))


def _flatten(prefix: str, value, out: dict) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            if any(s in str(k) for s in ("wall_time", "real_time_factor")):
                continue          # machine-dependent: the table must not depend on who ran it
            _flatten(f"{prefix}.{k}", v, out)
    elif isinstance(value, (list, tuple)) and 0 < len(value) <= 16:
        for i, v in enumerate(value):
            _flatten(f"{prefix}.{i}", v, out)
    elif isinstance(value, bool):
        out[prefix] = float(value)
    elif isinstance(value, (int, float, np.integer, np.floating)):
        out[prefix] = float(value)


def _scenario_outputs(engine, name: str) -> dict[str, float]:
    from fpem.engine.scenarios.registry import run_scenario
    with tempfile.TemporaryDirectory(prefix="fpem-sweep-") as tmp:
        summary = run_scenario(name, engine, f"{tmp}/run", progress=False)
    out: dict[str, float] = {}
    _flatten("summary", summary, out)
    return out


def evaluate_variant(task: SweepTask, index: int, values: Mapping[str, float]) -> dict:
    """One row of the sweep table: ``variant``, the values, the outputs, ``status``, ``error``.

    Never raises (a failure is the row's ``status = "failed"`` and ``error``, the exception's
    type and message); ``eval_time_s`` is the wall time of the evaluation (informative only:
    it is left out when tables are compared).
    """
    row: dict[str, Any] = {"variant": int(index), **{k: float(v) for k, v in values.items()}}
    start = _time.perf_counter()
    try:
        engine = apply_variant(task.base, values, source=f"{task.source} (variant {index})")
        if task.mode == "steady":
            run = steady_run(engine, float(task.speed), task.cycles)
            row.update({name: out.compute(run) for name, out in OUTPUTS.items()})
        elif task.mode == "scenario":
            row.update(_scenario_outputs(engine, task.scenario))
        else:
            raise ValueError(f"unknown sweep mode {task.mode!r}")
        row["status"], row["error"] = "ok", ""
    except Exception as exc:                      # recorded, never lost: the sweep goes on
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}".strip()
        if not str(exc):
            row["error"] += " " + traceback.format_exc(limit=1).splitlines()[-1]
    row["eval_time_s"] = _time.perf_counter() - start
    return row
