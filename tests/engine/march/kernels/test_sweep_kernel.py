"""fpem.engine.march.kernels.sweep_kernel: the compiled segment sweeps give the numpy
sweeps' trajectories.

Both paths evaluate the same expressions in the same order; they differ where libm's
``pow``/``exp``/``log``/``cos``/``tanh`` round differently from numpy's loops (an ulp an
operation), and the fixed-point sweeps carry such differences along a run without growing
them (the iteration contracts).  The tolerance 1e-11 relative to each field's largest value
is four decades above the differences measured on these runs (<= 2e-13 on cycle IMEP, the
smallest quantity: a difference of large pressure integrals) and six below the sweeps'
convergence tolerance (rtol 1e-7), so a formula that differs by more than rounding fails.
"""

import math

import numpy as np
import pytest

from fpem.engine.commands.inputs import EngineInputs, LoadProfile, MisfirePattern, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.commands.spark import SparkProfile
from fpem.engine.operating.steady import steady_state
from fpem.mechanism.tables import numpy_path

FIELDS = ("time", "speed", "manifold_pressure", "fuel_film", "cylinder_pressure",
          "crank_torque", "cycle_imep", "delivered_air_fuel_ratio")
RTOL = 1e-11


def _close(got, ref):
    for name in FIELDS:
        a, b = getattr(got, name), getattr(ref, name)
        assert a.shape == b.shape, name
        scale = max(float(np.max(np.abs(b))), 1e-300)
        assert float(np.max(np.abs(a - b))) <= RTOL * scale, name
    for key in ("trapped_air", "pressure_rise", "spark_advance_deg",
                "heat_release_efficiency"):
        a, b = got.cycles[key], ref.cycles[key]
        assert float(np.max(np.abs(a - b))) <= RTOL * float(np.max(np.abs(b))), key
    np.testing.assert_array_equal(got.cycles["fuel_cut"], ref.cycles["fuel_cut"])
    np.testing.assert_array_equal(got.fired, ref.fired)
    assert got.info["sweeps"] == ref.info["sweeps"]


CASES = {
    "spark map": dict(),
    "constant spark": dict(spark_advance_deg=18.0),
    "spark profile": dict(spark_advance_deg=SparkProfile((0.0, 0.3, 0.31), (10.0, 10.0, 25.0))),
    "misfire": dict(misfire=MisfirePattern.persistent_in(3)),
    "single misfire, constant load": dict(misfire=MisfirePattern.single(2, 3),
                                          load_torque=6.0),
    "load profile": dict(load_torque=LoadProfile((0.0, 0.2, 0.25), (2.0, 2.0, 12.0))),
}


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_sweeps_equal_numpy_sweeps(params, throttles, case):
    kw = CASES[case]
    inputs = EngineInputs(throttle=throttles[150.0], **kw)
    x0 = steady_state(params, inputs).state(0.1)
    got = simulate_engine(params, inputs, 0.6, x0=x0, march="sweeps")
    assert got.info["sweeps_compiled"]
    with numpy_path():
        ref = simulate_engine(params, inputs, 0.6, x0=x0)
    assert not ref.info["sweeps_compiled"]
    _close(got, ref)


def test_throttle_step_and_idle(params, throttles):
    """A throttle profile through a step, from idle: unchoked and choked nodes both."""
    thr = ThrottleProfile.steps([0.25], [throttles[75.0], 25.0], 0.01)
    inputs = EngineInputs(throttle=thr)
    x0 = steady_state(params, EngineInputs(throttle=throttles[75.0])).state(0.0)
    got = simulate_engine(params, inputs, 0.7, x0=x0, march="sweeps")
    assert got.info["sweeps_compiled"]
    with numpy_path():
        ref = simulate_engine(params, inputs, 0.7, x0=x0)
    _close(got, ref)
    # the run crossed the critical pressure ratio (both branches of the throttle flow ran)
    crit = (2.0 / 2.4) ** (1.4 / 0.4)
    pr = got.manifold_pressure / params.intake.ambient_pressure
    assert pr.min() < crit < pr.max()


def test_overrun_under_the_throttle_positioner(params, throttles):
    """Overrun from 250 rad/s at the idle throttle: the positioner holds the plate open
    (fpem.engine.air.positioner), the fuel is cut (fpem.engine.air.fuel_cutoff), and the compiled
    sweeps carry both like the numpy ones."""
    from fpem.engine.air.positioner import plate_angle
    assert params.intake.positioner_speed_points        # the shipped engine has one
    inputs = EngineInputs(throttle=throttles[75.0])
    from fpem.engine.operating.steady import throttle_for_speed
    high = throttle_for_speed(params, EngineInputs(throttle=0.0), 250.0)
    x0 = steady_state(params, EngineInputs(throttle=high)).state(0.0)
    got = simulate_engine(params, inputs, 0.5, x0=x0, march="sweeps")
    assert got.info["sweeps_compiled"]
    plate = plate_angle(throttles[75.0], got.speed, params.intake)
    fast = got.speed > 160.0
    assert fast.sum() > 100 and np.all(plate[fast] > throttles[75.0])   # the positioner held it
    cut = got.cycles["fuel_cut"]
    assert cut.sum() >= 8 and not cut[-1]        # the controller cut the fuel, and resumed it
    with numpy_path():
        ref = simulate_engine(params, inputs, 0.5, x0=x0)
    _close(got, ref)


def test_throttle_profile_under_the_positioner(params, throttles):
    """A tip-out by a throttle profile (from the 250 rad/s throttle to the idle one in 20
    ms at 0.1 s): the positioner holds the plate above the profile's angle while the engine
    runs down, and the compiled sweeps, which skip its table only below the profile's
    smallest angle, carry it like the numpy ones (a profile that skipped it up to its
    largest angle's speed fails here)."""
    from fpem.engine.air.positioner import plate_angle
    from fpem.engine.commands.inputs import ThrottleProfile
    from fpem.engine.operating.steady import throttle_for_speed
    high = throttle_for_speed(params, EngineInputs(throttle=0.0), 250.0)
    idle = throttles[75.0]
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, 0.1, 0.12, 0.6),
                                                   (high, high, idle, idle)))
    x0 = steady_state(params, EngineInputs(throttle=high)).state(0.0)
    got = simulate_engine(params, inputs, 0.6, x0=x0, march="sweeps")
    assert got.info["sweeps_compiled"]
    plate = plate_angle(inputs.throttle_deg(got.time), got.speed, params.intake)
    held = plate > inputs.throttle_deg(got.time)
    assert held.sum() > 100                      # the positioner held the plate open
    with numpy_path():
        ref = simulate_engine(params, inputs, 0.6, x0=x0)
    _close(got, ref)


def test_callables_run_the_numpy_sweeps(params, throttles):
    """The compiled sweeps call no Python callable (the step march does,
    tests/engine/march/kernels/test_input_calls.py): ``march="sweeps"`` runs the numpy sweeps."""
    thr = throttles[150.0]
    inputs = EngineInputs(throttle=lambda t: thr + 0.0 * np.asarray(t))
    got = simulate_engine(params, inputs, 0.2, march="sweeps")
    assert not got.info["sweeps_compiled"]
    same = simulate_engine(params, EngineInputs(throttle=thr), 0.2, march="sweeps")
    assert same.info["sweeps_compiled"]
    np.testing.assert_allclose(got.speed, same.speed, rtol=RTOL)


def test_kernel_shortcuts_are_exact(params):
    """The kernel's shortcuts give the bits of the formulas they replace: tanh is 1.0 from
    20 rad/s (the friction sign), and the heat-release lookup of an event is numpy's
    (its sum of 16 terms in the order of numpy's pairwise summation), bit for bit when
    libm's and numpy's logarithms agree on the sample, else to an ulp of the logarithm."""
    from fpem.engine.march.kernels import sweep_kernel
    # tanh(20) = 1 - 8.5e-18, under half an ulp of 1 (5.6e-17): a correctly rounded tanh
    # gives 1.0; any libm within one ulp (numpy's SIMD loops differ by machine) gives 1.0
    # or the double just below it, which is what the kernel's shortcut may differ by
    for tanh20 in (math.tanh(20.0), float(np.tanh(20.0))):
        assert 1.0 - np.spacing(0.5) <= tanh20 <= 1.0
    ch = params.charge
    axes, sizes, flat, offsets = ch._heat_arrays
    rng = np.random.default_rng(1)
    x = rng.uniform(1e4, 1e5, 200)
    w = rng.uniform(50.0, 600.0, 200)
    soc = np.radians(rng.uniform(-50.0, 30.0, 200))
    cyl = rng.integers(0, params.engine.n_cylinders, 200)
    ref = ch.heat_release_efficiency(x, w, soc, cylinder=cyl)      # the numpy lookup
    got = np.array([sweep_kernel.heat_release(x[i], w[i], soc[i], cyl[i], axes, sizes,
                                              flat, offsets) for i in range(200)])
    logs_agree = all(np.log(v) == math.log(v) for v in np.concatenate([x, w]))
    if logs_agree:
        np.testing.assert_array_equal(got, ref)
    else:
        np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0)


def test_interp_is_numpys():
    """The kernel's one-value interpolation is ``np.interp``: inside, on the points, past
    both ends, NaN, tables of one and two points, with and without the previous interval."""
    from fpem.engine.march.kernels import sweep_kernel
    rng = np.random.default_rng(4)
    for xp in (np.array([3.0]), np.array([0.0, 2.0]), np.sort(rng.uniform(0, 10, 9))):
        fp = rng.uniform(-5, 5, xp.size)
        xs = np.concatenate([rng.uniform(-2, 12, 200), xp, [np.nan, -np.inf, np.inf]])
        hint, slope = -1, 0.0
        for x in xs:
            ref = np.interp(x, xp, fp)
            got, hint, slope = sweep_kernel._interp_from(x, xp, fp, hint, slope)
            assert got == ref or (math.isnan(got) and math.isnan(ref)), (x, xp.size)
            if 0 <= hint < xp.size - 1:
                # the slope handed on is the one of the interval handed on, bit for bit
                assert slope == (fp[hint + 1] - fp[hint]) / (xp[hint + 1] - xp[hint])
            alone = sweep_kernel._interp(x, xp, fp)
            assert alone == ref or (math.isnan(alone) and math.isnan(ref)), (x, xp.size)


def test_burnt_fraction_shortcuts_are_exact(params):
    """The kernel's burnt fraction skips pow and expm1 where the formula gives exactly 0
    (before the spark) or exactly 1 (a z^(m+1) >= 50): there the numpy formula of
    ChargeModel.burn_fraction gives the same 0.0 and 1.0 on any machine (expm1(-0.0) is
    -0.0 and expm1 of an argument below -38.9 is -1 in every libm).  Between them the two
    sides call two different libraries' pow and expm1 (LLVM's libm calls against numpy's
    SIMD loops, which differ by machine: AVX-512 takes other kernels than AVX2), so they
    agree to rounding, not to the bit."""
    from fpem.engine.march.kernels import sweep_kernel
    pm = params.charge.model
    a, total, q = pm._wiebe_a, pm._wiebe_total, pm._wiebe_m + 1.0
    z_full = (50.0 / a) ** (1.0 / q)
    assert a * z_full ** q >= 50.0 * (1.0 - 1e-15) > 56.0 * math.log(2.0)
    u = np.linspace(-1.0, 6.0, 20001)
    soc = -0.3
    ref = params.charge.burn_fraction(u, soc)
    wiebe = np.array([a, total, q])
    got = np.array([sweep_kernel._burnt_fraction(ui, soc, wiebe, z_full) for ui in u])
    z = np.maximum(u - soc, 0.0) / total
    before, after = z == 0.0, z >= z_full
    between = ~before & ~after
    assert before.sum() > 100 and after.sum() > 100 and between.sum() > 100
    # the shortcuts: the same exact values on both sides, whatever the libm
    assert np.all(got[before] == 0.0) and np.all(ref[before] == 0.0)
    assert np.all(got[after] == 1.0) and np.all(ref[after] == 1.0)
    # the formula itself: with y = a z^q, x_b = -expm1(-y) carries y's relative error times
    # y e^-y / (1 - e^-y) <= 1, plus expm1's own: a few ulp (pow, the product, expm1) in
    # any libm within an ulp or two, i.e. <= 1e-15 relative; 1e-14 leaves a factor 10 for
    # SIMD loops that are a few ulp off, while a wrong exponent, or a shortcut to 1 taken
    # at y < 30 (where 1 - x_b > 1e-13), fails
    np.testing.assert_allclose(got[between], ref[between], rtol=1e-14, atol=0)


def test_table_lookup_shortcuts_are_exact(params):
    """The kernel's lookups start from the interval of the node before (any hint gives
    the bisection's bits, np.interp's, also off the table and on its knots), and a constant
    throttle skips the positioner's table up to the speed where it stays below the plate
    angle (there max(angle, table) is the angle itself, at every speed up to that one)."""
    from fpem.engine.march.kernels import sweep_kernel
    xp = np.asarray(params.intake.positioner_speed_points, float)
    fp = np.asarray(params.intake.positioner_throttle_deg, float)
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(50.0, 450.0, 300), xp, [1e300, -1e300]])
    ref = np.interp(x, xp, fp)
    for hint in range(-1, xp.size + 1):
        # a hint comes with its interval's slope (what the call before returned)
        slope = (fp[hint + 1] - fp[hint]) / (xp[hint + 1] - xp[hint]) \
            if 0 <= hint < xp.size - 1 else 0.0
        got = np.array([sweep_kernel._interp_from(v, xp, fp, hint, slope)[0] for v in x])
        np.testing.assert_array_equal(got, ref)
        assert math.isnan(sweep_kernel._interp_from(np.nan, xp, fp, hint, slope)[0])
    for ang in (0.0, 5.0, fp[2], fp[2] + 1e-12, 18.3434, fp[-1], 40.0):
        free = sweep_kernel._positioner_free(ang, xp, fp)
        if free == -np.inf:
            assert not fp[0] < ang - 1e-9 * abs(ang)
            continue
        w = np.concatenate([np.linspace(0.0, free, 20001), xp[xp <= free]])
        assert np.all(np.maximum(ang, np.interp(w, xp, fp)) == ang)
        nxt = xp[xp > free]                  # the next knot is at or above the angle's margin
        assert nxt.size == 0 or fp[xp.size - nxt.size] >= ang - 1e-9 * abs(ang)


def test_throttle_profile_skips_the_positioner_below_its_smallest_angle(params):
    """Under a throttle profile the kernel skips the positioner's table up to the speed
    where the table stays below the profile's smallest angle: no interpolation between the
    profile's angles falls below that angle by the margin, so ``max(angle, table)`` is the
    profile's angle there, bit for bit, at every time."""
    from fpem.engine.march.kernels import sweep_kernel
    xp = np.asarray(params.intake.positioner_speed_points, float)
    fp = np.asarray(params.intake.positioner_throttle_deg, float)
    rng = np.random.default_rng(5)
    for lo in (fp[1], fp[1] + 1e-13, fp[2], 15.0, 18.3434):
        times = np.cumsum(rng.uniform(1e-3, 0.5, 12))
        angles = lo + np.concatenate([[0.0], rng.uniform(0.0, 10.0, 11)])
        rng.shuffle(angles)                  # the smallest angle anywhere in the profile
        free = sweep_kernel._positioner_free(float(np.min(angles)), xp, fp)
        assert free > -np.inf                # each case exercises the shortcut
        t = np.concatenate([np.linspace(times[0] - 1, times[-1] + 1, 40001), times])
        ang = np.array([sweep_kernel._interp(v, times, angles) for v in t])
        w = rng.uniform(0.0, free, t.size)
        assert np.all(np.maximum(ang, np.interp(w, xp, fp)) == ang)
