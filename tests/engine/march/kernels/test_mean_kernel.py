"""fpem.engine.march.kernels.mean_kernel: the quasi-steady charge on the step march against
the fine grid.

Three runs take the charge the node's own state traps: realizations a and MVEM (their
cycle-mean torque, :func:`fpem.engine.march.kernels.mean_kernel.mean_gas`, through
:mod:`fpem.engine.march.mean_step`) and realization b with ``charge="quasi-steady"`` (its
gas forces of that charge, :func:`fpem.engine.march.kernels.mean_kernel.quasi_steady_slots`).

The step march and the numpy sweeps integrate the same right-hand sides on the
same grid with two fourth-order rules (Adams-Moulton, error constant 19/720; the centred
four-point rule, 11/720), and the sweeps on a 0.5 deg grid are the reference (their grid
error about 4^4 = 256 times below either's at 2 deg).  The step march must not be worse
than ``WORSE`` times the sweeps' grid error on any case: 1.7 from the error constants;
measured at 2 deg up to 1.94 (realization a's misfire, ``P_man``; 1.79 the largest of the
MVEM's where the grid error is above the floor below; realization b's quasi-steady
charge 0.31-1.87), so 2.5.  A gas term of the wrong size is far worse: a fired cycle's
work scaled by 1.001 in ``mean_gas`` fails every case of a and MVEM, at 5 to 5e5 times
the bound (5-15 on the single misfire with a load, whose grid error is the largest);
``Y`` scaled by 1.001 in ``quasi_steady_slots`` fails every case of b, at 77 to 1200
times the bound.

Where the grid error vanishes (the MVEM at a steady state: no fluctuation to integrate)
both marches are left with their convergence (each node, or each sweep, corrected until
its relative change is below rtol = 1e-7): measured 1.1e-5 Pa (2e-10 of ``P_man``) and
6e-9 rad/s between the two on the 0.5 deg grid, the same at 2 and 6 deg.  ``FLOOR`` adds
1e-9 of each field's largest value to the bound for it, a hundredth of rtol.
"""

import numpy as np
import pytest

from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.integrator import simulate_engine
from fpem.mechanism.tables import numpy_path
from test_step_kernel import CASES, _inputs

#: the step march's grid error against the sweeps' on the same grid (module docstring)
WORSE = 2.5
#: both marches' convergence, relative to each field's largest value (module docstring)
FLOOR = 1e-9


def _errors(run, ref):
    """Largest speed and ``P_man`` differences to the reference, and each field's floor."""
    keep = run.time <= ref.time[-1]
    t = run.time[keep]
    out = []
    for name in ("speed", "manifold_pressure"):
        r = getattr(ref, name)
        out.append(float(np.max(np.abs(getattr(run, name)[keep] - np.interp(t, ref.time, r)))))
        out.append(FLOOR * float(np.max(np.abs(r))))
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_quasi_steady_step_march_against_the_fine_grid(mean_engine, case):
    params, throttles, charge = mean_engine
    inputs, x0 = _inputs(params, throttles, case)
    ref = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=0.5, march="sweeps",
                          charge=charge)
    step = simulate_engine(params, inputs, 0.6, x0=x0, segment_deg=2880.0, charge=charge)
    sweeps = simulate_engine(params, inputs, 0.6, x0=x0, march="sweeps", charge=charge)
    assert step.info["charge"] == "quasi-steady"
    assert step.info["march"] == "step" and step.info["sweeps_compiled"]
    assert sweeps.info["march"] == "sweeps" and not sweeps.info["sweeps_compiled"]
    (ew, fw, ep, fp), (sw, _, sp, _) = _errors(step, ref), _errors(sweeps, ref)
    assert ew <= WORSE * sw + fw and ep <= WORSE * sp + fp, (ew, sw, ep, sp)
    np.testing.assert_array_equal(step.crank_angle, sweeps.crank_angle)
    np.testing.assert_array_equal(step.fired, sweeps.fired)
    assert step.cycles is None and sweeps.cycles is None   # no charges latched: cycle means


def test_quasi_steady_step_march_only_where_compiled(mean_engine):
    """A callable input runs the step march too; the numpy path runs the numpy sweeps, as
    for realization b."""
    params, throttles, charge = mean_engine
    thr = throttles[150.0]
    inputs = EngineInputs(throttle=lambda t: thr + 0.0 * np.asarray(t))
    assert simulate_engine(params, inputs, 0.05, charge=charge).info["march"] == "step"
    with numpy_path():
        assert simulate_engine(params, inputs, 0.05, charge=charge).info["march"] == "sweeps"
        with pytest.raises(ValueError, match="march='step' needs the compiled kernels"):
            simulate_engine(params, inputs, 0.05, march="step", charge=charge)
