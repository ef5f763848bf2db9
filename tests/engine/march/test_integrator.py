"""The crank-angle integrator (fpem.engine.march.integrator): bad inputs, against a tight solve_ivp
run, force tables, realizations a / b / MVEM, steady speeds, misfire, stall."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import fpem
from fpem.engine.march.equations import rhs
from fpem.engine.commands.inputs import (EngineInputs, EngineStallError, ManifoldPressureError,
                                         MisfirePattern, ThrottleProfile)
from fpem.engine.march import grid_error
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.params import EngineParams, REALIZATIONS
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.mechanism.phasing import firing_angles

from shipped_paths import ROOT


def test_bad_inputs(params):
    with pytest.raises(ValueError, match="realization"):
        EngineParams.from_engine(params.engine, "c")
    with pytest.raises(ValueError, match="throttle"):
        simulate_engine(params, EngineInputs(throttle=ThrottleProfile.constant(95.0)),
                           0.1)
    with pytest.raises(ValueError, match="misfire"):
        simulate_engine(params, EngineInputs(throttle=10.0,
                                                   misfire=MisfirePattern.single(7, 1)), 0.1)
    with pytest.raises(ValueError, match="step_deg"):
        simulate_engine(params, EngineInputs(throttle=10.0), 0.1, step_deg=7.0)


@pytest.mark.parametrize("step_deg", [0.0, -2.0, float("nan"), 1e-9, 720.0, "2", True])
def test_a_grid_step_that_is_no_grid_is_named(params, step_deg):
    """A step of 0, NaN or 1e-9 deg raised ZeroDivisionError, a NaN conversion error and a
    5 TiB MemoryError (found by trying a user's mistakes); each is now a ValueError naming
    ``step_deg``, before any work, in the batch too."""
    from fpem.engine.march.batch import simulate_batch
    with pytest.raises(ValueError, match=r"^step_deg: "):
        simulate_engine(params, EngineInputs(throttle=10.0), 0.1, step_deg=step_deg)
    with pytest.raises(ValueError, match=r"^step_deg: "):
        simulate_batch([(params, EngineInputs(throttle=10.0))], 0.1, step_deg=step_deg)


@pytest.mark.parametrize("setting, value", [("rtol", 0.0), ("rtol", -1e-7), ("rtol", 2.0),
                                            ("rtol", "1e-7"), ("max_sweeps", 0),
                                            ("max_sweeps", 2.5), ("max_sweeps", True),
                                            ("min_speed", -5.0), ("min_speed", 0.0),
                                            ("min_speed", float("nan"))])
def test_a_march_setting_out_of_its_range_is_named(params, setting, value):
    """rtol 0 ran every node to max_sweeps corrections and failed with "did not converge";
    a negative min_speed never saw a stall (found by trying a user's mistakes): each is a
    ValueError naming the setting, before any work, in the batch too."""
    from fpem.engine.march.batch import simulate_batch
    with pytest.raises(ValueError, match=rf"^{setting}: "):
        simulate_engine(params, EngineInputs(throttle=10.0), 0.1, **{setting: value})
    with pytest.raises(ValueError, match=rf"^{setting}: "):
        simulate_batch([(params, EngineInputs(throttle=10.0))], 0.1, **{setting: value})


def test_a_run_shorter_than_one_step_is_named(params):
    """A run shorter than the grid's first step returned the start's node alone."""
    with pytest.raises(ValueError, match=r"^t_end: 0\.0001 s is shorter than the grid's first "
                       r"step \(2 deg at [0-9.]+ rad/s: 0\.000[0-9]+ s\)"):
        simulate_engine(params, EngineInputs(throttle=15.0), 1e-4)
    assert simulate_engine(params, EngineInputs(throttle=15.0), 1e-3).time.size >= 3


@pytest.mark.parametrize("throttle, said", [(-5.0, "-5 deg at t = 0 s"),
                                            (float("nan"), "not a number at t = 0 s"),
                                            (lambda t: 10.0 + 400.0 * t, "90.2 deg at t = 0.2005 s")])
def test_a_throttle_outside_its_range_is_named_once(params, throttle, said):
    """The angle and the time where the throttle input leaves the intake's range, not the
    thousand angles it was sampled at (every t_end / 1000: 0.2005 s is the first sample
    past 90 deg of a throttle that crosses it at 0.2 s)."""
    with pytest.raises(ValueError, match=r"^throttle: ") as info:
        simulate_engine(params, EngineInputs(throttle=throttle), 0.5)
    assert said in str(info.value) and "[0, 90] deg" in str(info.value)
    assert "array(" not in str(info.value)


def test_integrator_matches_tight_solve_ivp(params, throttles):
    """Speed, angle and manifold pressure against DOP853 at rtol 1e-10 through a throttle
    step: the crank-angle scheme at its default 2 deg CA grid is within 1e-6 of the speed
    (with the charge of the rhs, the quasi-steady one; on the step march by default, the
    sweeps measured 4.3e-5 rad/s, 1.8e-6 rad and 0.0035 Pa)."""
    thr150 = throttles[150.0]
    thr = ThrottleProfile.steps([0.02], [thr150, thr150 - 2.17], ramp=0.02)
    inp = EngineInputs(throttle=thr)
    x0 = steady_state(params, inp).state()
    t_end = 0.12
    sol = solve_ivp(lambda t, x: rhs(t, x, inp, params), (0, t_end), x0, method="DOP853",
                    rtol=1e-10, atol=[1e-6, 1e-10, 1e-8, 1e-14], dense_output=True)
    assert sol.success
    r = simulate_engine(params, inp, t_end, x0=x0, charge="quasi-steady")
    assert r.info["march"] == "step"
    y = sol.sol(r.time)
    assert np.max(np.abs(y[2] - r.speed)) < 1e-6 * 150.0          # measured 4.7e-5 rad/s
    assert np.max(np.abs(y[1] - r.crank_angle)) < 1e-5              # measured 2.4e-6 rad
    assert np.max(np.abs(y[0] - r.manifold_pressure)) < 0.1         # Pa; measured 0.0047
    # and it did change the operating point
    assert r.speed[-1] < r.speed[0] - 1.0


def test_force_tables_equal_direct_pressure_model(params, throttles):
    """The per-run shape tables of a constant spark equal the per-sweep evaluation that a
    varying spark uses (the burnt fraction at every node)."""
    inp = EngineInputs(throttle=throttles[150.0], misfire=MisfirePattern.single(2, 1),
                       spark_advance_deg=20.0)
    a = simulate_engine(params, inp, 0.1, forces="table")
    b = simulate_engine(params, inp, 0.1, forces="direct")
    assert a.info["forces"] == "table" and b.info["forces"] == "direct"
    np.testing.assert_allclose(a.speed, b.speed, rtol=1e-9)
    np.testing.assert_allclose(a.cylinder_pressure, b.cylinder_pressure, rtol=1e-9)


@pytest.mark.parametrize("target", [75.0, 150.0])
def test_realizations_agree_on_mean_speed(params, throttles, target):
    """a, b and the MVEM share the cycle work, so their steady mean speeds agree; they
    differ only by the friction's nonlinearity over the speed fluctuation (< 0.5 %;
    measured 0.1 % at 150 rad/s)."""
    inp = EngineInputs(throttle=throttles[target])
    means = {real: simulate_engine(params, inp, 3.0, realization=real).mean_speed(1.5)
             for real in REALIZATIONS}
    assert means["mvem"] == pytest.approx(target, rel=1e-6)
    assert means["a"] == pytest.approx(means["mvem"], rel=5e-3)
    assert means["b"] == pytest.approx(means["mvem"], rel=5e-3)


def test_fluctuation_only_with_mechanism(params, throttles):
    inp = EngineInputs(throttle=throttles[150.0])
    span = {}
    for real in REALIZATIONS:
        r = simulate_engine(params, inp, 1.0, realization=real)
        w = r.speed[r.time > 0.5]
        span[real] = w.max() - w.min()
    assert span["mvem"] < 1e-6
    assert span["a"] > 1.0 and span["b"] > 1.0


@pytest.mark.parametrize("target", [75.0, 150.0])
def test_steady_speed_in_thesis_range(params, throttles, target):
    """With the throttles of the square wave the FPEM settles inside Appendix A's
    75-150 rad/s range (to the 0.5 % the realizations differ by)."""
    r = simulate_engine(params, EngineInputs(throttle=throttles[target]), 2.0)
    mean = r.mean_speed(1.0)
    assert 75.0 * 0.995 <= mean <= 150.0 * 1.005
    assert mean == pytest.approx(target, rel=5e-3)


@pytest.mark.parametrize("target", [75.0, 150.0])
def test_single_misfire_slows_one_firing(params, throttles, target):
    """One missing burn: the speed change over the firing interval after that cylinder's
    TDC is a clear drop, much larger than every other interval's change."""
    inp = EngineInputs(throttle=throttles[target], misfire=MisfirePattern.single(1, 6))
    r = simulate_engine(params, inp, 1.6 if target == 75.0 else 0.9)
    t, cyl, burnt = r.firing_events()
    assert np.count_nonzero(~burnt) == 1
    k = int(np.nonzero(~burnt)[0][0])
    assert cyl[k] == 1
    w = np.interp(t, r.time, r.speed)
    dw = np.diff(w)
    others = np.delete(dw, k)
    assert dw[k] < 0
    assert -dw[k] > 5.0 * np.max(np.abs(others))        # measured factor 15 (75), 37 (150)


def test_two_consecutive_misfires(params, throttles):
    inp = EngineInputs(throttle=throttles[150.0],
                          misfire=MisfirePattern.consecutive(3, 4, 2))
    r = simulate_engine(params, inp, 1.0)
    t, cyl, burnt = r.firing_events()
    idx = np.nonzero(~burnt)[0]
    assert list(cyl[idx]) == [3, 3] and idx[1] - idx[0] == 4
    dw = np.diff(np.interp(t, r.time, r.speed))
    others = np.delete(dw, idx)
    assert np.all(-dw[idx] > 5.0 * np.max(np.abs(others)))
    # the misfired cycles have a negative (motored) IMEP in the cycle table
    assert np.count_nonzero(r.cycle_imep[:, 2] < 0) == 2


def test_stall_is_reported():
    """A single cylinder with a light flywheel (0.012 kg m^2, the shipped file's value before
    it got 0.045) stalls after one missed burn at idle (a tight solve_ivp run of the same rhs
    goes through zero speed as well)."""
    eng = fpem.load_engine(ROOT / "models" / "engines" / "single_offset.toml").with_changes(
        crankshaft={"inertia": 0.012})
    p = EngineParams.from_engine(eng)
    thr = throttle_for_speed(p, EngineInputs(throttle=0.0), 75.0)
    inp = EngineInputs(throttle=thr, misfire=MisfirePattern.single(1, 3))
    with pytest.raises(EngineStallError) as info:
        simulate_engine(p, inp, 1.0)
    assert 0.3 < info.value.time < 1.0
    # the healthy engine runs
    assert simulate_engine(p, EngineInputs(throttle=thr), 0.5).speed.min() > 20.0


def test_cycle_imep_starts_with_each_cylinders_first_complete_cycle(params, throttles):
    """Regression: a cycle that began exactly at the run's first node was not counted
    (cylinder 4 of the inline four from theta = 0, whose cycle 0 spans 0..720 deg CA)."""
    r = simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 0.3)
    phi = firing_angles(params.engine)
    # the first cycle k beginning at or after the first node: phi - 2 pi + 4 pi k >= theta_0
    k_first = np.ceil((r.crank_angle[0] - phi + 2 * np.pi) / (4 * np.pi) - 1e-12)
    expect = np.interp(phi + 4 * np.pi * k_first, r.crank_angle, r.time)
    np.testing.assert_allclose(r.cycle_firing_time[0], expect, rtol=0, atol=1e-12)
    assert k_first[3] == 0


@pytest.mark.parametrize("march", ["step", "sweeps"])
def test_kept_segment_structure_gives_the_same_run(params, throttles, monkeypatch, march):
    """GasForcing keeps each segment's event structure per (grid row, length) and fills in
    only the angles and latched values: bit for bit the run that derives it every time
    (overrun with the fuel cut-off and a misfire, so events, latched and cut cycles all
    occur)."""
    from fpem.engine.march import cycle_forcing
    high = throttle_for_speed(params, EngineInputs(throttle=0.0), 250.0)
    thr = ThrottleProfile((0.0, 0.2, 0.21), (high, high, throttles[75.0]))
    inputs = EngineInputs(throttle=thr, misfire=MisfirePattern.single(2, 4))
    x0 = steady_state(params, EngineInputs(throttle=high)).state(0.0)
    used = []
    fill = cycle_forcing.GasForcing._fill_events
    monkeypatch.setattr(cycle_forcing.GasForcing, "_fill_events",
                        lambda self, *a: used.append(fill(self, *a)) or used[-1])
    kept = simulate_engine(params, inputs, 1.2, x0=x0, march=march, segment_deg=1440.0)
    assert sum(used) >= 3 and kept.cycles["fuel_cut"].any()
    monkeypatch.setattr(cycle_forcing.GasForcing, "_fill_events", lambda self, *a: False)
    direct = simulate_engine(params, inputs, 1.2, x0=x0, march=march, segment_deg=1440.0)
    for f in ("time", "speed", "manifold_pressure", "cylinder_pressure", "fuel_film", "fired"):
        np.testing.assert_array_equal(getattr(kept, f), getattr(direct, f), err_msg=f)
    for k, v in direct.cycles.items():
        np.testing.assert_array_equal(kept.cycles[k], v, err_msg=k)


def test_compiled_cycle_imep_is_the_numpy_one(params, throttles):
    """The cycle IMEP of a result (work integral and cycle starts compiled) is the numpy
    formula's, bit for bit: a run from a start mid-cycle, with a misfiring cylinder."""
    from fpem.engine.march import cycle_work
    from fpem.engine.march.crank_grid import CrankGrid
    from fpem.mechanism.tables import numpy_path
    inputs = EngineInputs(throttle=throttles[150.0], misfire=MisfirePattern.persistent_in(2))
    x0 = steady_state(params, inputs).state(1.3)
    res = simulate_engine(params, inputs, 0.7, x0=x0)
    grid = CrankGrid(params.engine, x0[1], 2.0)
    idx = np.arange(res.time.size)
    args = (params.engine, params, grid, idx, res.time, res.cylinder_pressure)
    imep, times = cycle_work.cycle_imep(*args)
    with numpy_path():
        imep_np, times_np = cycle_work.cycle_imep(*args)
    assert imep.shape == imep_np.shape and imep.shape[0] >= 5
    np.testing.assert_array_equal(imep, imep_np)
    np.testing.assert_array_equal(times, times_np)
    np.testing.assert_array_equal(imep, res.cycle_imep)


def test_tip_in_error_falls_with_the_square_of_the_step(params, throttles):
    """A sharp tip-in (idle, +25 deg in 10 ms at 0.5 s, 1 s; issue 23): the manifold
    pressure on the 1, 2 and 4 deg grids against the 0.5 deg run, at the coarse runs' node
    times.  Before the fix the error did not fall with the step (427, 2327, 549 Pa: a
    slope of the manifold equation kept from an early sweep, singular where that sweep
    overshot the ambient pressure; then 0.6, 3.2, 9.4 Pa, order 1.6 from 2 to 4 deg: the
    throttle's breakpoints); then 0.0125, 0.061, 2.3 Pa, the jump from 2 to 4 deg (order
    5.2) the IVC's landing between the 4 deg nodes (the next test); now 0.0125, 0.061,
    0.46 Pa, order 2.9."""
    idle = throttles[75.0]
    prof = ThrottleProfile((0.0, 0.5, 0.51, 1.0), (idle, idle, idle + 25.0, idle + 25.0))
    inputs = EngineInputs(throttle=prof)
    x0 = steady_state(params, inputs).state(0.0)
    ref = simulate_engine(params, inputs, 1.0, x0=x0, step_deg=0.5)
    err, runs = {}, {}
    for step in (1.0, 2.0, 4.0):
        r = runs[step] = simulate_engine(params, inputs, 1.0, x0=x0, step_deg=step)
        keep = r.time <= ref.time[-1]
        # the reference's linear interpolation: its nodes lie within 1e-6 s of the coarse
        # run's (the same crank angles), so it adds < 0.01 Pa
        err[step] = float(np.max(np.abs(r.manifold_pressure[keep] - np.interp(
            r.time[keep], ref.time, ref.manifold_pressure))))
    # the target at 4 deg (measured 0.46 Pa)
    assert err[4.0] <= 10.0, err
    # second order at least from 2 to 4 deg (measured 2.9) and from 1 to 4 deg overall
    # (measured 2.6); 1 to 2 deg (2.3) is near the reference's own error, not tested
    assert math.log2(err[4.0] / err[2.0]) >= 2.0, err
    assert math.log(err[4.0] / err[1.0]) / math.log(4.0) >= 2.0, err
    # the grid-error estimate of the 4 deg run (from the 2 deg run, order 2 assumed) is
    # honest: not below the error against the 0.5 deg run, not above twice it (1.4x)
    est = grid_error.compare(runs[4.0], runs[2.0])["manifold_pressure_error"]
    assert err[4.0] <= est <= 2.0 * err[4.0], (est, err)


def test_a_coarse_grid_is_as_accurate_with_the_ivc_between_its_nodes(params, throttles):
    """thesis_i4's IVCs lie 50 deg after multiples of 180: on the nodes of the 1 and 2 deg
    grids, between those of the 4 deg grid from theta = 0 (on them from 2 deg).  The
    event's speed was the straight line between its nodes, and the firing ripple curves
    it: 0.45 s at idle on 4 deg, the largest speed error against the 0.5 deg run was
    4.8e-3 rad/s from 0 against 1.0e-3 from 2 deg (the time drifted 13.7 us against
    0.4).  On the quadratic through three nodes (``sweep_kernel._event_speed``) it is
    1.14e-3 against 1.04e-3; the straight line fails the 1.5x allowed here with 4.6x."""
    inputs = EngineInputs(throttle=throttles[75.0])
    errors = {}
    for theta0_deg in (0.0, 2.0):
        x0 = steady_state(params, inputs).state(math.radians(theta0_deg))
        ref = simulate_engine(params, inputs, 0.45, x0=x0, step_deg=0.5)
        r = simulate_engine(params, inputs, 0.45, x0=x0, step_deg=4.0)
        n = min(r.time.size, ref.time[::8].size)
        # the same crank angles (every 8th node of the reference)
        np.testing.assert_allclose(r.crank_angle[:n], ref.crank_angle[::8][:n], rtol=1e-12)
        errors[theta0_deg] = float(np.max(np.abs(r.speed[:n] - ref.speed[::8][:n])))
    assert errors[0.0] <= 1.5 * errors[2.0], errors
    assert errors[2.0] <= 2e-3, errors          # the on-node error itself (1.04e-3)


def test_the_sweeps_event_speed_in_a_segments_first_step_uses_the_segment_before(params,
                                                                                throttles):
    """The sweeps' event in a segment's first step takes the quadratic through the segment
    before's last but one node (GasForcing.w_before), as the step march does: from theta = 48 deg
    on 4 deg and segments of 720 deg, every segment's first step holds an IVC (50 deg after
    a multiple of 180).  Against the step march, the event speeds there differ no more than
    at the other events (measured 1.0x, compiled and numpy sweeps); on the straight line
    they differed 4.9x more (1.1e-2 rad/s against 2.3e-3)."""
    from fpem.mechanism.tables import numpy_path
    inputs = EngineInputs(throttle=throttles[75.0])
    theta0 = math.radians(48.0)
    x0 = steady_state(params, inputs).state(theta0)
    step = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=4.0, march="step").cycles
    sweeps = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=4.0, march="sweeps",
                             segment_deg=720.0)
    assert sweeps.info["sweeps_compiled"] and sweeps.info["segments"] >= 3
    with numpy_path():
        numpy = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=4.0, march="sweeps",
                                segment_deg=720.0)
    assert not numpy.info["sweeps_compiled"]
    for got in (sweeps.cycles, numpy.cycles):
        n = min(step["ivc_speed"].size, got["ivc_speed"].size)
        np.testing.assert_array_equal(got["ivc_angle"][:n], step["ivc_angle"][:n])
        diff = np.abs(got["ivc_speed"][:n] - step["ivc_speed"][:n])
        first = np.mod(got["ivc_angle"][:n] - theta0, 4.0 * math.pi) < math.radians(4.0)
        assert first.sum() >= 3
        # the two marches' own difference at 4 deg (1.1e-3 rad/s) bounds the first steps'
        assert diff[first].max() <= 1.5 * diff[~first].max(), (diff[first], diff[~first])


def test_the_step_march_does_not_depend_on_its_segments_with_events_in_their_first_step(
        params, throttles):
    """The step march's event in a segment's first step takes the speed of the segment
    before's last node but one (``GasForcing.w_before``), so from theta = 48 deg on 4 deg,
    where every 720 deg segment's first step holds an IVC, four segments give the one
    segment's run to rounding (measured 2.8e-14 rad/s; 1.2e-3 with the straight line
    there)."""
    inputs = EngineInputs(throttle=throttles[75.0])
    x0 = steady_state(params, inputs).state(math.radians(48.0))
    whole = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=4.0, march="step")
    parts = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=4.0, march="step",
                            segment_deg=720.0)
    assert whole.info["segments"] == 1 and parts.info["segments"] >= 3
    np.testing.assert_allclose(parts.speed, whole.speed, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(parts.cycles["ivc_speed"], whole.cycles["ivc_speed"],
                               rtol=0.0, atol=1e-9)


def _kernel_failing(monkeypatch, calls: int, value: float):
    """The compiled sweeps report a non-positive manifold pressure (status 3, ``value`` at
    node 5) on their first ``calls`` calls, then run as they are."""
    from fpem.engine.march.kernels import sweep_kernel
    real = sweep_kernel.converge
    seen = []

    def converge(*args):
        seen.append(1)
        if len(seen) <= calls:
            info = args[-1]
            info[0], info[1] = value, 5
            return 3, 1
        return real(*args)

    monkeypatch.setattr(sweep_kernel, "converge", converge)
    return seen


def test_non_positive_manifold_pressure_is_retried_like_a_stall(params, throttles,
                                                                monkeypatch):
    inputs = EngineInputs(throttle=throttles[150.0])
    x0 = steady_state(params, inputs).state(0.0)
    plain = simulate_engine(params, inputs, 0.3, x0=x0, march="sweeps")
    seen = _kernel_failing(monkeypatch, 1, -1234.5)
    r = simulate_engine(params, inputs, 0.3, x0=x0, march="sweeps")
    assert r.info["sweeps_compiled"] and len(seen) > 1
    # the retry (the constant-speed guess) converges to the same fixed point: within the
    # sweeps' tolerance (rtol 1e-7), 10x margin
    np.testing.assert_allclose(r.manifold_pressure, plain.manifold_pressure, rtol=1e-6)


def test_non_positive_manifold_pressure_says_what_to_change(params, throttles, monkeypatch):
    inputs = EngineInputs(throttle=throttles[150.0])
    x0 = steady_state(params, inputs).state(0.0)
    _kernel_failing(monkeypatch, 10 ** 6, -1234.5)
    with pytest.raises(ManifoldPressureError) as info:
        simulate_engine(params, inputs, 0.3, x0=x0, march="sweeps")
    msg = str(info.value)
    assert "manifold pressure to -1234 Pa at t = 0.0" in msg       # the value, when
    assert "theta = " in msg and "node 5 of the segment from t = 0.0000 s" in msg   # where
    assert "try a finer step_deg (now 2)" in msg and "constant-speed guess" in msg  # remedy
    assert "\n" not in msg and info.value.pressure == -1234.5
    assert isinstance(info.value, RuntimeError)           # callers catching that still do


@pytest.fixture(scope="module")
def light_overrun():
    """thesis_i4 with a 0.04 kg m^2 flywheel, throttle back from 250 rad/s to the idle
    throttle at 0.3 s (scripts/overrun_stall.py, docs/plausibility.md)."""
    eng = fpem.load_engine(ROOT / "models" / "engines" / "thesis_i4.toml").with_changes(
        crankshaft={"inertia": 0.04})
    p = EngineParams.from_engine(eng)
    hi, idle = (throttle_for_speed(p, EngineInputs(throttle=0.0), w) for w in (250.0, 75.0))
    inp = EngineInputs(throttle=ThrottleProfile((0.0, 0.3, 0.31, 2.0), (hi, hi, idle, idle)))
    return p, inp, steady_state(p, inp).state(0.0)


def test_light_flywheel_stalls_on_overrun_at_one_angle_on_any_grid(light_overrun):
    """The stall is the model's, not the grid's: at the same crank angle on 2 and 1 deg
    (measured 128.63-128.67 rad on 0.5-4 deg; the time moves a few ms with it, the speed
    near zero there; on 2 deg the step march reports it while the speed falls through
    8.6 rad/s, :data:`fpem.engine.march.segment_sweep.CRAWL_SPEEDS`)."""
    p, inp, x0 = light_overrun
    angles = []
    for step in (2.0, 1.0):
        with pytest.raises(EngineStallError) as info:
            simulate_engine(p, inp, 2.0, x0=x0, step_deg=step)
        assert 0.79 < info.value.time < 0.83
        angles.append(float(info.value.args[0].split("theta = ")[1].split(" rad")[0]))
    # 0.05 rad: the printed angle's rounding (0.01) and the grids' last nodes (measured 0)
    assert abs(angles[0] - angles[1]) < 0.05, angles


def test_run_ending_just_before_a_stall_reaches_its_end(light_overrun):
    """Regression (issue 23): the last segment, whose nodes past t_end crawl through the
    stall, did not converge and the run failed with 'manifold_pressure: must be positive';
    halved below one cycle it reaches t_end (20 ms before the stall at 0.80 s)."""
    p, inp, x0 = light_overrun
    r = simulate_engine(p, inp, 0.78, x0=x0)
    assert r.time[-1] <= 0.78 < r.time[-1] + 0.01 and r.speed[-1] > 2.0
