"""fpem.engine.cylinder.charge_kernel: the compiled quasi-steady charge gives the numpy path's numbers.

The kernels evaluate numpy's expressions in numpy's order (the 16-term heat-release sum in
the order of numpy's pairwise summation, the sum over fewer than eight cylinders from 0.0
in order), so the only possible difference is libm's ``log`` against numpy's (an ulp, on
hosts where numpy has its own vectorized logarithm).  Each test therefore asserts the same
bits when the logarithms of its sample agree, and otherwise agreement to 1e-14 relative
(an ulp of ``ln X`` moves the table coordinate by 1e-16 of a cell; the interpolated value
moves less than 1e-15 relative).
"""

import math

import numpy as np
import pytest

import fpem
from fpem.engine import EngineInputs, EngineParams, MisfirePattern
from fpem.engine.cylinder import charge_kernel
from fpem.mechanism.tables import numpy_path
from fpem.shipped import default_engine_path


@pytest.fixture(scope="module")
def params():
    return EngineParams.from_engine(fpem.load_engine(default_engine_path()), "mvem")


def _logs_agree(*arrays) -> bool:
    return all(np.array_equal(np.log(a.ravel()), [math.log(v) for v in a.ravel()])
               for a in arrays)


def _same(got, ref, logs_agree):
    if logs_agree:
        np.testing.assert_array_equal(got, ref)
    else:
        np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0)


def _sample(n_cyl, m=2000, seed=3):
    rng = np.random.default_rng(seed)
    # beyond the table's ends too (5e3 < 8e3 Pa, 800 > 700 rad/s, sparks past both ends)
    x = rng.uniform(5e3, 2.5e5, (m, 1))
    w = rng.uniform(10.0, 800.0, (m, 1))
    soc = rng.uniform(-1.3, 0.9, (m, n_cyl))
    return x, w, soc


@pytest.fixture
def kernel_calls(monkeypatch):
    """Counts the calls of the kernels, so that a test sees the compiled path ran."""
    calls = {}
    for name in ("heat_release_rows", "work_rows", "mean_works"):
        fn = getattr(charge_kernel, name)

        def spy(*args, _fn=fn, _name=name):
            calls[_name] = calls.get(_name, 0) + 1
            return _fn(*args)
        monkeypatch.setattr(charge_kernel, name, spy)
    return calls


def test_heat_release_is_the_numpy_lookup(params, kernel_calls):
    ch = params.charge
    assert ch.settings.heat_transfer != "none"      # the table is used, not ones
    x, w, soc = _sample(ch.n_cylinders)
    agree = _logs_agree(x, w)
    for args in ((x, w, soc), (x[0, 0], w[0, 0], soc[0]), (x[:7], w[0, 0], soc[:7]),
                 (x[:5], w[:5], -0.3)):
        got = ch.heat_release_efficiency(*args)
        with numpy_path():
            ref = ch.heat_release_efficiency(*args)
        assert got.shape == ref.shape
        _same(got, ref, agree)
    assert kernel_calls == {"heat_release_rows": 4}
    assert np.ptp(got) > 0.01                     # the sample spans the table


def test_one_event_is_the_numpy_lookup(params):
    """The one-cycle function the per-event code uses: numpy's value for a cylinder."""
    ch = params.charge
    axes, sizes, flat, offsets = ch._heat_arrays
    x, w, soc = _sample(ch.n_cylinders, m=300, seed=5)
    agree = _logs_agree(x, w)
    got, ref = [], []
    for q in range(x.shape[0]):
        b = q % ch.n_cylinders
        got.append(charge_kernel.heat_release(float(x[q, 0]), float(w[q, 0]),
                                              float(soc[q, b]), b, axes, sizes, flat,
                                              offsets))
        with numpy_path():
            ref.append(float(ch.heat_release_efficiency(x[q, 0], w[q, 0], soc[q, b],
                                                        cylinder=b)))
    _same(np.array(got), np.array(ref), agree)


def test_work_coefficients_between_the_grid_sparks(params, kernel_calls):
    ch = params.charge
    _, _, soc = _sample(ch.n_cylinders)
    for s in (soc, soc[0], soc[:3]):
        got = ch.work_coefficients(s, True, exact=False)
        with numpy_path():
            ref = ch.work_coefficients(s, True, exact=False)
        assert got.shape == ref.shape == s.shape[:-1] + (2, 4, ch.n_cylinders)
        np.testing.assert_array_equal(got, ref)
    assert kernel_calls == {"work_rows": 3}


@pytest.mark.parametrize("spark", [None, 18.0])       # the engine's map; a constant
def test_indicated_torques(params, spark, kernel_calls):
    n = params.engine.n_cylinders
    rng = np.random.default_rng(11)
    m = 500
    p = rng.uniform(2.5e4, 9.5e4, m)
    w = rng.uniform(80.0, 500.0, m)
    t = np.linspace(0.0, 1.0, m)
    fired = rng.random((m, n)) > 0.2
    inputs = EngineInputs(throttle=10.0, spark_advance_deg=spark)
    for f in (fired, np.ones(n, bool), fired[0]):
        got = params.indicated_torques(inputs, p, f, w, t)
        with numpy_path():
            ref = params.indicated_torques(inputs, p, f, w, t)
        for a, b in zip(got, ref):
            assert a.shape == b.shape == (m,)
            _same(a, b, _logs_agree(p, w))
    ti, tp = got
    assert np.all(ti > 0) and np.all(np.isfinite(tp))
    assert kernel_calls["mean_works"] == 3


def test_mean_value_runs_are_the_numpy_runs(params):
    """A misfiring MVEM run on both paths' sweeps: the same trajectory (the integrator's
    cumulative quadrature is compiled on one path only, with the same order of operations).
    The default step march of the compiled path is another rule: test_mean_kernel.py."""
    from fpem.engine import simulate_engine, steady_state
    inputs = EngineInputs(throttle=12.0, misfire=MisfirePattern.persistent_in(2))
    x0 = steady_state(params, inputs).state(0.0)
    got = simulate_engine(params, inputs, 0.5, x0=x0, march="sweeps")
    with numpy_path():
        ref = simulate_engine(params, inputs, 0.5, x0=x0)
    for name in ("time", "speed", "manifold_pressure", "indicated_torque"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-13,
                                   atol=0, err_msg=name)
