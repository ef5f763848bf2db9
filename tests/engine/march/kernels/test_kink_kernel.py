"""fpem.engine.march.kernels.kink_kernel: the quadrature's correction at a throttle profile's
breakpoints, against adaptive quadrature split at the breakpoints (scipy.integrate.quad)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from fpem.engine.air import airpath
from fpem.engine.commands.inputs import ThrottleProfile
from fpem.engine.march import segment_sweep
from fpem.engine.march.crank_grid import cumint
from fpem.engine.march.kernels.kink_kernel import throttle_kinks

OMEGA = 80.0          # rad/s, constant on the test segment
P_MAN = 60e3          # Pa: unchoked, so the flow factor is the subsonic one
# a ramp (two kinks) and a step (two breakpoints at one time) inside the segment
PROFILE = ThrottleProfile((0.0, 0.0052, 0.0097, 0.0151, 0.0151, 0.05),
                          (10.0, 10.0, 30.0, 30.0, 18.0, 18.0))
SPAN = 1.6            # rad: the segment (0.02 s at OMEGA)


def _errors(params, n_steps, corrected):
    """Largest error of the cumulative integral of ``g = P_dot / omega`` along the segment
    (``phi = 1``, ``b = 0``: the integrand of linear_solve)."""
    h = SPAN / n_steps
    theta = h * np.arange(n_steps + 1)
    t = theta / OMEGA
    p = np.full(t.size, P_MAN)
    w = np.full(t.size, OMEGA)

    def g(th):
        return airpath.manifold_pressure_rate(PROFILE(np.asarray(th) / OMEGA), P_MAN, OMEGA,
                                              params.intake, params.displacement) / OMEGA

    cum = cumint(g(theta), h)
    if corrected:
        pos_s, pos_a = segment_sweep.positioner_table(params)
        air = segment_sweep.air_scalars(params, 1e-6, 1e-3)
        throttle_kinks.py_func(t, p, w, np.ones(t.size), h, np.asarray(PROFILE.times),
                               np.asarray(PROFILE.angles_deg), pos_s, pos_a, air, cum)
    # the exact integral: 8-point Gauss-Legendre on intervals where g is smooth (exact to
    # degree 15: rounding only), adaptive quadrature split at the breakpoints elsewhere
    x_gl, w_gl = np.polynomial.legendre.leggauss(8)
    mid, half = 0.5 * (theta[1:] + theta[:-1]), 0.5 * h
    inc = half * (g(mid[:, None] + half * x_gl[None, :]) @ w_gl)
    for b in (b * OMEGA for b in PROFILE.times if 0.0 < b * OMEGA < SPAN):
        i = int(np.searchsorted(theta, b))          # the interval (theta[i-1], theta[i]]
        # quad to 1e-12 relative: far below the rule's errors measured here (>= 1e-6)
        inc[i - 1] = quad(lambda x: float(g(x)), theta[i - 1], theta[i], points=[b],
                          epsabs=0.0, epsrel=1e-12, limit=200)[0]
    exact = np.concatenate([[0.0], np.cumsum(inc)])
    return float(np.max(np.abs(cum - exact)))


def test_correction_restores_the_order(params):
    """The rule alone: first order (the step) with O(h^2) kinks; corrected: the error of
    the smooth rest, third order or better (its second derivative jumps at the
    breakpoints), and far smaller."""
    steps = (200, 400, 800)
    raw = [_errors(params, n, False) for n in steps]
    fixed = [_errors(params, n, True) for n in steps]
    raw_order = math.log2(raw[1] / raw[2])
    fixed_order = math.log2(fixed[1] / fixed[2])
    # the step's O(h) error: the order of the raw rule is about 1 (0.7..1.5 covers where
    # the breakpoints fall between nodes as the step halves)
    assert 0.7 < raw_order < 1.5, raw
    # corrected: at least third order (measured 3.0); 2.8 leaves the margin of the
    # breakpoints' positions between nodes
    assert fixed_order > 2.8, fixed
    # and far below the rule's own error at every step (measured 3e-5..2e-6 of it)
    assert all(f < 1e-3 * r for f, r in zip(fixed, raw)), (raw, fixed)


def test_held_plate_is_left_alone(params):
    """Where the throttle positioner holds the plate above both sides of a breakpoint the
    flow does not see it: no correction."""
    pos_s, pos_a = segment_sweep.positioner_table(params)
    assert pos_s.size, "the test needs the inline four's positioner table"
    w_held = float(pos_s[-1]) + 10.0            # the positioner's largest angle
    angle = float(pos_a[-1]) - 5.0              # below it on both sides
    t = np.linspace(0.0, 0.01, 41)
    cum = np.zeros(t.size)
    air = segment_sweep.air_scalars(params, 1e-6, 1e-3)
    hit = throttle_kinks.py_func(t, np.full(t.size, P_MAN), np.full(t.size, w_held),
                                 np.ones(t.size), 0.01, np.array([0.0, 0.005, 0.01]),
                                 np.array([angle, angle, angle - 2.0]), pos_s, pos_a, air,
                                 cum)
    assert not hit and np.all(cum == 0.0)


@pytest.fixture(scope="module")
def compiled_result(params):
    """The compiled function on the segment of the first test, for the comparison below."""
    n = 200
    h = SPAN / n
    t = h * np.arange(n + 1) / OMEGA
    args = (t, np.full(t.size, P_MAN), np.full(t.size, OMEGA), np.ones(t.size), h,
            np.asarray(PROFILE.times), np.asarray(PROFILE.angles_deg),
            *segment_sweep.positioner_table(params),
            segment_sweep.air_scalars(params, 1e-6, 1e-3))
    return args


def test_compiled_is_the_python_original(compiled_result):
    """Both paths call the same function: compiled and as Python, the same numbers (to an
    ulp an operation: libm's cos/sin/pow in both)."""
    args = compiled_result
    a, b = np.zeros(args[0].size), np.zeros(args[0].size)
    throttle_kinks(*args, a)
    throttle_kinks.py_func(*args, b)
    assert np.max(np.abs(a)) > 0.0
    # 1e-12 of the largest correction: a few ulps of its ~20 operations
    np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-12 * float(np.max(np.abs(b))))
