"""The cranking fit on a synthetic capture with known parameters: the 6G75 simulated with
chosen values, its 36-2-1-1 wheel's edges written as a logic-analyzer export, decoded by the
robust decoder and fitted from the file's values: the chosen values come back."""

import math

import numpy as np
import pytest

import fpem
from fpem.engine.cranking.simulation import CrankingModel, simulate_cranking
from fpem.measurements.cranking_fit import capture_teeth, fit_cranking
from fpem.measurements.identification import engine_with
from fpem.measurements.wheel.pattern import resolve_wheel
from shipped_paths import ENGINES_DIR

TRUE = {"crankshaft.inertia": 0.15, "starter.pinion_inertia": 4.0e-3,
        "starter.stall_torque": 13.5,
        "cranking.friction_torque": 22.0, "cranking.blowby_area": 1.2e-6}
TDC = 50.0                     # wheel angle of cylinder 1's firing TDC, deg (in [0, 120))
REST = 265.0                   # wheel angle at rest: half a tooth before the tooth at 270


def write_capture(path, engine, duration=4.0):
    """Rising edges at the wheel's teeth, each pulse 30 % of its interval."""
    run = simulate_cranking(CrankingModel.from_engine(engine), duration,
                            theta0=math.radians(REST - TDC))
    wheel = resolve_wheel("36-2-1-1")
    teeth = np.asarray(wheel.teeth_deg)
    revs = np.arange(0, 20)[:, None] * 360.0
    angles = np.sort((teeth[None, :] + revs).ravel())
    angles = angles[angles > REST]
    t = run.time_at(np.radians(angles - TDC)) + 1.0      # the record starts 1 s before
    t = t[np.isfinite(t)]
    rows = ["Time[s], Channel 0", "0.000000000, 0"]
    for k in range(t.size - 1):
        rows.append(f"{t[k]:.9f}, 1")
        rows.append(f"{t[k] + 0.3 * (t[k + 1] - t[k]):.9f}, 0")
    path.write_text("\n".join(rows) + "\n")
    return t


@pytest.mark.slow
def test_the_fit_recovers_known_parameters(tmp_path):
    base = fpem.load_engine(ENGINES_DIR / "mitsubishi_6g75.toml")
    true = engine_with(base, TRUE)
    capture = tmp_path / "synthetic.csv"
    write_capture(capture, true)
    teeth = capture_teeth(capture, "36-2-1-1", 6)
    fit = fit_cranking(base, teeth)
    # the phase: first from the dips on a 0.5 deg grid, then fitted (measured 0.003 deg off)
    assert fit.tdc_deg == pytest.approx(TDC, abs=0.1)
    for name, value in TRUE.items():
        # a noise-free capture of the same model from other starting values: the optimiser's
        # stop (xtol 1e-6 in ln) leaves < 0.1 %; measured worst 0.5 % (friction, correlated
        # 0.97 with the blow-by area); 2 % leaves room for another platform's roundings
        assert fit.values[name] == pytest.approx(value, rel=0.02), name
