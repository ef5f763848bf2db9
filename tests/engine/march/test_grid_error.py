"""fpem.engine.march.grid_error: the estimate of a run's grid error from the same run on half
the step (``simulate_engine(grid_error=True)``, ``simulate_batch``, ``fpem simulate
--grid-error``)."""

import json

import numpy as np
import pytest

from fpem import cli
from fpem.engine import scenarios
from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march import grid_error
from fpem.engine.march.batch import simulate_batch
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.operating.steady import steady_state
from fpem.engine.scenarios.common import _simulate

from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def step_run(params, throttles):
    """A throttle step from 150 rad/s's throttle, 0.4 s on the 4 deg grid."""
    hi = throttles[150.0]
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, 0.1, 0.12), (hi, hi, hi + 6.0)))
    x0 = steady_state(params, inputs).state(0.0)
    return inputs, x0, simulate_engine(params, inputs, 0.4, x0=x0, step_deg=4.0,
                                       grid_error=True)


def test_estimate_is_the_half_step_run_compared(params, step_run):
    inputs, x0, run = step_run
    est = run.info["grid_error"]
    fine = simulate_engine(params, inputs, 0.4, x0=x0, step_deg=2.0)
    # the same two runs compared by the same code: the same numbers
    assert est == {**grid_error.compare(run, fine), "wall_time_s": est["wall_time_s"]}
    assert est["step_deg"] == 4.0 and est["half_step_deg"] == 2.0 and est["order"] == 2
    keep = run.time <= fine.time[-1]
    d = np.max(np.abs(run.manifold_pressure[keep]
                      - np.interp(run.time[keep], fine.time, fine.manifold_pressure)))
    assert est["manifold_pressure_difference"] == d > 0.0
    # Richardson for order 2: 4/3 of the difference (to rounding)
    assert est["manifold_pressure_error"] == pytest.approx(4.0 / 3.0 * d, rel=1e-14)
    assert est["speed_error"] == pytest.approx(4.0 / 3.0 * est["speed_difference"], rel=1e-14)
    assert "grid 4 deg: estimated error speed" in grid_error.describe(est)


def test_off_by_default_and_on_in_a_requested_block(params, step_run):
    inputs, x0, _ = step_run
    assert "grid_error" not in simulate_engine(params, inputs, 0.05, x0=x0).info
    with grid_error.requested():
        assert "grid_error" in simulate_engine(params, inputs, 0.05, x0=x0).info
        # an explicit False wins
        assert "grid_error" not in simulate_engine(params, inputs, 0.05, x0=x0,
                                                   grid_error=False).info
    assert not grid_error.is_requested()


def test_batch_members_report_theirs(params, step_run):
    inputs, x0, run = step_run
    out = simulate_batch([(params, inputs, x0)], 0.4, step_deg=4.0, grid_error=True)
    # the member is the same run as alone: the same estimate
    assert out[0].info["grid_error"]["manifold_pressure_error"] == \
        run.info["grid_error"]["manifold_pressure_error"]


def test_simulate_command_prints_and_writes_it(params, throttles, tmp_path, capsys,
                                               monkeypatch):
    def run(engine, folder, progress):
        _simulate(params, EngineInputs(throttle=throttles[150.0]), 0.1, progress, "short run")
        return {}

    fake = scenarios.Scenario("fake", "t", "-", "d", run)
    monkeypatch.setitem(scenarios.SCENARIOS, "fake", fake)
    out = tmp_path / "out"
    assert cli.main(["simulate", "--scenario", "fake", "--grid-error", "--out", str(out),
                     "--engine", str(ENGINES_DIR / "thesis_i4.toml")]) == 0
    printed = capsys.readouterr().out
    assert "short run: grid 2 deg: estimated error speed" in printed
    summary = json.loads((out / "summary.json").read_text())
    est = summary["grid_error"]["short run"]
    assert est["half_step_deg"] == 1.0 and est["manifold_pressure_error"] >= 0.0
    # without the flag: none
    assert cli.main(["simulate", "--scenario", "fake", "--out", str(out)]) == 0
    assert "grid_error" not in json.loads((out / "summary.json").read_text())


def test_settled_start_is_settled_again_on_the_half_step(params, throttles):
    """With start='settled' the half-step run finds its own periodic start (the latched
    cycles are the grid's): at steady running the estimate is then the grid's alone, tiny
    (measured 1e-6 of the speed, 5e-7 of P_man at 2 deg; the coarse run's x0 taken over
    without its latched cycles gives 3.6e-4 and 2.1e-4: a start-up transient)."""
    r = simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 0.5, start="settled",
                        grid_error=True)
    est = r.info["grid_error"]
    # 1e-5: ten times the measured values, 20x below the start-up transient's
    assert est["speed_relative_error"] < 1e-5 and est["manifold_pressure_relative_error"] < 1e-5
