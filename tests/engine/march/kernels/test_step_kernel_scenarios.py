"""fpem.engine.march.kernels.step_kernel on what users run: every scenario's runs and a batch,
each against the fine-grid reference.

Each ``simulate_engine`` call a scenario makes (``fpem simulate --scenario NAME``, recorded
as it runs) is run again twice with the same arguments: on the fixed-point sweeps at the
same step, and on the sweeps at a quarter of the step (the reference: its error is about
4^4 = 256 times below either's).  The step march's largest speed and manifold-pressure
differences to the reference must not exceed :data:`test_step_kernel.WORSE` times the
sweeps' (that module's docstring gives the reason for 4).  Measured on thesis_i4 (24 Dec):
0.97-1.21 times, at speed errors of 4.2e-5 (the fluctuation, 0.5 deg) to 2.6e-2 rad/s (the
large steps, 20 s on 2 deg) and manifold-pressure errors of 0.0022-0.81 Pa.  A scenario
whose runs all fell back to the sweeps would fail here, not pass with nothing checked.
"""

import numpy as np
import pytest

from fpem.definition import load_engine
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march.batch import BatchMember, simulate_batch
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams
from fpem.engine.scenarios import common, registry
from shipped_paths import ENGINES_DIR
from test_step_kernel import WORSE, _errors

#: the scenarios of fpem.engine (fpem.control's idle-speed-control integrates its closed
#: loop with python-control's system; its one simulate_engine run, the throttle held
#: through a load step of (t, omega), is :func:`test_idle_speed_controls_open_loop_against_
#: the_fine_grid`'s)
SCENARIOS = [n for n, s in registry.SCENARIOS.items() if s.run.__module__.startswith(
    "fpem.engine.")]


def _recording(monkeypatch, module) -> list:
    """``module.simulate_engine`` replaced by one that records each call and its result
    into the list returned: ``(params, inputs, t_end, keywords, result)``."""
    calls = []

    def recording(params, inputs, t_end, **kw):
        r = simulate_engine(params, inputs, t_end, **kw)
        calls.append((params, inputs, t_end, kw, r))
        return r
    monkeypatch.setattr(module, "simulate_engine", recording)
    return calls


def _recorded_calls(monkeypatch, name, tmp_path):
    calls = _recording(monkeypatch, common)
    registry.run_scenario(name, None, tmp_path / "out", progress=False)
    return calls


def _against_the_fine_grid(params, inputs, t_end, kw, run):
    kw = {k: v for k, v in kw.items() if k not in ("progress", "march", "step_deg")}
    step = run.info["step_deg"]
    ref = simulate_engine(params, inputs, t_end, step_deg=step / 4.0, march="sweeps", **kw)
    sweeps = simulate_engine(params, inputs, t_end, step_deg=step, march="sweeps", **kw)
    return _errors(run, ref), _errors(sweeps, ref)


def test_the_scenarios_are_the_engines():
    assert len(SCENARIOS) >= 9 and "square-wave" in SCENARIOS


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_run_against_the_fine_grid(monkeypatch, tmp_path, name):
    calls = _recorded_calls(monkeypatch, name, tmp_path)
    step_runs = [c for c in calls if c[4].info["march"] == "step"]
    others = [c[4].realization for c in calls if c[4].info["march"] != "step"]
    # every run is the step march's (fpem-vs-mvem's realization a and MVEM too, since
    # fpem/engine/march/mean_step.py)
    assert step_runs and not others, others
    for params, inputs, t_end, kw, run in step_runs:
        (ew, ep), (sw, sp) = _against_the_fine_grid(params, inputs, t_end, kw, run)
        assert ew <= WORSE * sw and ep <= WORSE * sp, (name, ew, sw, ep, sp)


def test_idle_speed_controls_open_loop_against_the_fine_grid(monkeypatch):
    """idle-speed-control's one ``simulate_engine`` run (``fpem.control.scenario._open_loop``:
    the designed controller's throttle held, a load step of ``(t, omega)`` as a Python
    callable, a misfire; 5 s at idle) takes the step march since the march calls the
    callables (fpem/engine/march/kernels/input_calls.py), and is held to the fine grid as
    the other scenarios' runs are.  Measured (25 Dec): the step march 0.0027 rad/s and
    0.149 Pa from the 0.5 deg sweeps, the 2 deg sweeps 0.0033 rad/s and 0.171 Pa."""
    from fpem.control import scenario as idle_scenario
    from fpem.control.idle import design_idle_controller
    engine = load_engine(ENGINES_DIR / "thesis_i4.toml")
    ctrl = design_idle_controller(engine, idle_scenario.IDLE_SPEED, 0.0,
                                  bandwidth=idle_scenario.BANDWIDTH,
                                  phase_margin=idle_scenario.PHASE_MARGIN)
    calls = _recording(monkeypatch, idle_scenario)
    run, stall = idle_scenario._open_loop(engine, ctrl, idle_scenario.T_END)
    assert stall is None and len(calls) == 1
    params, inputs, t_end, kw, run = calls[0]
    assert callable(inputs.load_torque) and run.info["march"] == "step"
    (ew, ep), (sw, sp) = _against_the_fine_grid(params, inputs, t_end, kw, run)
    assert ew <= WORSE * sw and ep <= WORSE * sp, (ew, sw, ep, sp)


def test_a_batch_against_the_fine_grid(params, throttles):
    """Three crank-inertia variants on a square wave through simulate_batch: each member's
    grid error as the step march's alone (the batch runs the same march)."""
    thr = ThrottleProfile.square_wave(throttles[75.0], throttles[150.0], 1.0, 1.5)
    inputs = EngineInputs(throttle=thr)
    variants = [EngineParams.from_engine(params.engine.with_changes(
        crankshaft={"inertia": j})) for j in (0.09, 0.10, 0.11)]
    results = simulate_batch([BatchMember(p, inputs) for p in variants], 1.5)
    for p, run in zip(variants, results):
        assert run.info["march"] == "step"
        (ew, ep), (sw, sp) = _against_the_fine_grid(p, inputs, 1.5, {}, run)
        assert ew <= WORSE * sw and ep <= WORSE * sp, (ew, sw, ep, sp)
        assert np.all(np.isfinite(run.speed))
