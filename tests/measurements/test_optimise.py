"""fpem.measurements.optimise: evaluations in batches take the optimisation's own path.

Least squares hands the columns of its finite-difference Jacobian to ``residual_many`` in
one call (scipy's ``workers`` map), and the standard errors their columns; with a
``residual_many`` that returns each set's own residuals the step is the one of plain
sequential calls, value for value.  A whole-engine step in the identification runs its
batches through :func:`fpem.engine.simulate_batch` (spied on here) and identifies the same
parameters as the same step run one simulation at a time.
"""

import numpy as np
import pytest

import fpem
from fpem.engine import EngineInputs, EngineParams, ThrottleProfile, simulate_engine
from fpem.measurements import identification as ident
from fpem.measurements.identification import engine_with, identify
from fpem.measurements.input_noise import DRAWS
from fpem.measurements.logs import read_log, write_log_csv
from fpem.measurements.optimise import FAILED_COST, optimise
from fpem.measurements.simulated import obd_samples
from fpem.shipped import default_engine_path


def _specs():
    from fpem.measurements.identification import ParameterSpec
    return [ParameterSpec("a", 0.5, 0.0, 3.0, 1.0), ParameterSpec("b", 2.0, 0.5, 4.0, 2.0)]


def _rosenbrock(x):
    a, b = x
    if a > 2.5:
        raise RuntimeError("diverged")             # a failed set: FAILED_COST
    return np.array([10.0 * (b - a * a), 1.0 - a, 0.1 * a * b])


def test_least_squares_batches_its_jacobian():
    calls = []

    def many(xs):
        calls.append(len(xs))
        return [_rosenbrock(x) if x[0] <= 2.5 else None for x in xs]

    seq = optimise("toy", _specs(), _rosenbrock, "least-squares", 200, False)
    bat = optimise("toy", _specs(), _rosenbrock, "least-squares", 200, False,
                   residual_many=many)
    assert bat.history == seq.history                       # the same points, in order
    np.testing.assert_array_equal(bat.identified, seq.identified)
    np.testing.assert_array_equal(bat.standard_error, seq.standard_error)
    assert calls and all(c == 2 for c in calls)             # two columns a Jacobian
    # the last call: the standard errors' columns; the others: least squares' Jacobians
    assert len(calls) >= 2 and seq.cost < 0.1


def test_the_sequential_path_is_scipys_own():
    """Without a batch, the step is scipy's least squares with its '2-point' Jacobian."""
    from scipy.optimize import least_squares
    res = optimise("toy", _specs(), _rosenbrock, "least-squares", 200, False)
    ref = least_squares(lambda u: _rosenbrock(u * [1.0, 2.0]), [0.5, 1.0],
                        bounds=([0.0, 0.25], [3.0, 2.0]), diff_step=1e-3, method="trf",
                        max_nfev=200 // 3, xtol=1e-6, ftol=1e-8)
    np.testing.assert_array_equal(res.identified, ref.x * [1.0, 2.0])


def test_a_failed_set_in_a_batch_costs_failed_cost():
    res = optimise("toy", _specs(), _rosenbrock, "least-squares", 200, False,
                   residual_many=lambda xs: [None for _ in xs])
    assert FAILED_COST in res.history                       # the Jacobian's columns
    assert res.history[0] < FAILED_COST                     # the first point ran alone


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    i4 = fpem.load_engine(default_engine_path())
    true = engine_with(i4, {"friction.a0": 6.0e4})
    params = EngineParams.from_engine(true)
    inputs = EngineInputs(throttle=ThrottleProfile.square_wave(8.0, 10.5, 1.0, 3.0, ramp=0.4),
                          load_torque=0.0, spark_advance_deg=25.0)
    r = simulate_engine(params, inputs, 3.0, step_deg=2.0)
    path = tmp_path_factory.mktemp("log") / "log.csv"
    write_log_csv(path, obd_samples(r, params, inputs, noise=False,
                                    rng=np.random.default_rng(0)))
    return i4, read_log(path)


def test_whole_engine_step_runs_its_batches_in_simulate_batch(short_log, monkeypatch):
    i4, log = short_log
    sizes = []
    batch = ident.simulate_batch

    def spy(members, t_end, **kw):
        sizes.append(len(members))
        return batch(members, t_end, **kw)

    monkeypatch.setattr(ident, "simulate_batch", spy)
    got = identify(i4, log, parameters=["friction.a0", "friction.a1"],
                   method="least-squares", max_evaluations=12)
    # the Jacobian's columns two at a time; last, the 64 copies of the log of the inputs'
    # noise (fpem.measurements.input_noise), in one batch too
    assert sizes[:-1] and all(s == 2 for s in sizes[:-1]) and sizes[-1] == DRAWS

    def alone(members, t_end, **kw):                        # each member on its own
        kw.pop("errors")
        return [simulate_engine(m.engine, m.inputs, t_end, x0=m.x0, **kw) for m in members]

    monkeypatch.setattr(ident, "simulate_batch", alone)
    ref = identify(i4, log, parameters=["friction.a0", "friction.a1"],
                   method="least-squares", max_evaluations=12)
    assert got.steps[0].history == ref.steps[0].history
    np.testing.assert_array_equal(got.steps[0].identified, ref.steps[0].identified)
    assert got.steps[0].cost < got.steps[0].initial_cost
