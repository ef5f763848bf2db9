"""Engine parameters (fpem.engine.params): the cycle-work map of realizations a and MVEM."""

import numpy as np
import pytest

from fpem.engine.commands.inputs import EngineInputs


def test_mean_indicated_torque_matches_the_pressure_trace(params):
    """The cycle-work coefficients used by realization a and the MVEM reproduce the work
    of the quasi-steady pressure trace (same 2881-node trapezoid over 720 deg): exactly at a
    constant spark; with the engine's spark map (a spark that varies) linearly between the
    coefficients of a 0.5 deg spark grid (measured 2.7e-5)."""
    pm = params.pressure_model
    theta = np.linspace(0.0, 4 * np.pi, 2881)
    for inp, rel in ((EngineInputs(throttle=10.0, spark_advance_deg=20.0), 1e-9),
                     (EngineInputs(throttle=10.0), 1e-4)):
        for p_man, omega in ((2.2e4, 75.0), (5.5e4, 150.0), (9.7e4, 400.0)):
            ti, tp = params.indicated_torques(inp, p_man, np.ones(4, bool), omega)
            forces = params.piston_forces(inp, theta, np.full(theta.size, p_man), True,
                                          np.full(theta.size, omega))
            p = forces / pm.piston_area + pm.parameters.crankcase_pressure
            vol = pm.volume(theta)
            net = float((0.5 * (p[1:] + p[:-1]) * np.diff(vol, axis=0)).sum() / (4 * np.pi))
            assert ti - tp == pytest.approx(net, rel=rel)
