"""fpem.engine.march.kernels.step_kernel: the step-by-step march against the fine-grid reference.

The step march and the fixed-point sweeps integrate the same right-hand sides on the same
grid with two fourth-order rules (Adams-Moulton, error constant 19/720; the centred
four-point rule, 11/720).  The reference is the sweeps on a 0.5 deg grid, whose error is
about 4^4 = 256 times below either's at 2 deg, so each run's difference to it is that run's
grid error.  The step march must not be worse than four times the sweeps' on any case:
1.7 from the error constants, and it integrates the kinks of load and spark profiles
without the sweeps' centred stencil (measured up to 3.5 times, on a single misfire with a
load step, at errors of 2e-4 rad/s); a wrong charge, event or breakpoint is tens to
hundreds of times worse (an event solved one node late: 300 times).
"""

import numpy as np
import pytest

from fpem.engine.commands.inputs import EngineInputs, ThrottleProfile
from fpem.engine.march.integrator import simulate_engine
from fpem.engine.operating.steady import steady_state, throttle_for_speed
from fpem.mechanism.tables import numpy_path
from test_sweep_kernel import CASES as SWEEP_CASES

#: the step march's grid error against the sweeps' on the same grid (module docstring)
WORSE = 4.0

#: the compiled sweeps' cases (tests/engine/march/kernels/test_sweep_kernel.py), and three of
#: throttle profiles, the positioner and the fuel cut-off
CASES = {
    **SWEEP_CASES,
    "throttle step from idle": dict(start=75.0, throttle="step"),
    "overrun: positioner and fuel cut-off": dict(start=250.0, throttle=75.0),
    "tip-out under the positioner": dict(start=250.0, throttle="tip-out"),
}


def _inputs(params, throttles, case):
    kw = dict(CASES[case])
    start = kw.pop("start", 150.0)
    thr = kw.pop("throttle", 150.0)
    high = throttle_for_speed(params, EngineInputs(throttle=0.0), 250.0)
    if thr == "step":
        thr = ThrottleProfile.steps([0.25], [throttles[75.0], 25.0], 0.01)
    elif thr == "tip-out":
        thr = ThrottleProfile((0.0, 0.1, 0.12, 0.6), (high, high, throttles[75.0],
                                                      throttles[75.0]))
    else:
        thr = throttles[thr]
    w0 = high if start == 250.0 else throttles[start]
    x0 = steady_state(params, EngineInputs(throttle=w0)).state(0.1)
    return EngineInputs(throttle=thr, **kw), x0


def _errors(run, ref):
    keep = run.time <= ref.time[-1]
    t = run.time[keep]
    return (float(np.max(np.abs(run.speed[keep] - np.interp(t, ref.time, ref.speed)))),
            float(np.max(np.abs(run.manifold_pressure[keep]
                                - np.interp(t, ref.time, ref.manifold_pressure)))))


@pytest.mark.parametrize("case", list(CASES))
def test_step_march_against_the_fine_grid(params, throttles, case):
    inputs, x0 = _inputs(params, throttles, case)
    ref = simulate_engine(params, inputs, 0.6, x0=x0, step_deg=0.5, march="sweeps")
    # the sweeps' segments (a cycle's intake-stroke nodes in the segment before its IVC
    # count as fired, in both marches: `fired` alone depends on the cut)
    step = simulate_engine(params, inputs, 0.6, x0=x0, segment_deg=2880.0)
    sweeps = simulate_engine(params, inputs, 0.6, x0=x0, march="sweeps")
    assert step.info["march"] == "step" and sweeps.info["march"] == "sweeps"
    (ew, ep), (sw, sp) = _errors(step, ref), _errors(sweeps, ref)
    assert ew <= WORSE * sw and ep <= WORSE * sp, (ew, sw, ep, sp)
    # the same nodes (the grid's), up to the last at or past t_end
    np.testing.assert_array_equal(step.crank_angle, sweeps.crank_angle)
    # the cycles both latched: the same discrete decisions (cut-off, misfires), the same
    # charges to the grid error (measured <= 3e-6 relative)
    n = step.cycles["cylinder"].size
    assert n >= 0.6 * sweeps.cycles["cylinder"].size
    np.testing.assert_array_equal(step.cycles["cylinder"], sweeps.cycles["cylinder"][:n])
    np.testing.assert_array_equal(step.cycles["fuel_cut"], sweeps.cycles["fuel_cut"][:n])
    np.testing.assert_array_equal(step.fired, sweeps.fired)
    np.testing.assert_allclose(step.cycles["trapped_air"], sweeps.cycles["trapped_air"][:n],
                               rtol=1e-4)


def test_step_march_does_not_depend_on_the_segments(params, throttles):
    """Each segment starts from the last four nodes' derivatives of the one before: one
    march however the run is cut, to rounding: the events' positions are measured from
    each segment's first node (1e-16 relative), which moves the spark of the map by as
    much, and the burnt fraction near its start is sensitive to the spark
    (``(m + 1) / (theta - theta_s)``): measured 6.1e-10 of the largest cylinder pressure,
    1.6e-12 of the speed by 0.8 s on this tip-in; 1e-8 allows 16 times that, and a segment
    started without its history is 1e-6 off.  The fuel
    film is not held to it: it does not feed back and is solved on each segment by its
    integrating factor on the segment's four-point rule (4e-10 relative between these
    cuts)."""
    idle = throttles[75.0]
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, 0.3, 0.31, 1.0),
                                                   (idle, idle, idle + 10.0, idle + 10.0)))
    x0 = steady_state(params, EngineInputs(throttle=idle)).state(0.0)
    runs = [simulate_engine(params, inputs, 0.8, x0=x0, segment_deg=sd)
            for sd in (720.0, 2880.0, None)]
    assert [r.info["segments"] for r in runs][:2] == [6, 2] or runs[0].info["segments"] > 3
    for r in runs[1:]:
        for name in ("time", "speed", "manifold_pressure", "cylinder_pressure",
                     "crank_torque", "cycle_imep"):
            a, b = getattr(r, name), getattr(runs[0], name)
            assert a.shape == b.shape, name
            assert float(np.max(np.abs(a - b))) <= 1e-8 * float(np.max(np.abs(b))), name


def test_step_segments_are_cut_to_what_the_run_needs(params, throttles, monkeypatch):
    """A segment's tables are built for all its nodes, so the default segment (64 cycles)
    is cut to the whole cycles the run still needs at its first node's speed, and a tenth
    more (integrator._step_nodes): a 0.1 s run at 150 rad/s needs 430 steps (473 with the
    tenth), two cycles.  An engine that speeds up past that estimate gets another
    segment and still reaches t_end, with the run of one-cycle segments' numbers (to the
    bound of the test above).  On a fine grid the default keeps to 23040 steps."""
    from fpem.engine.march import integrator
    sizes = []
    step_segment = integrator._step_segment

    def spy(run, i0, n, start, hist):
        sizes.append(n)
        return step_segment(run, i0, n, start, hist)
    monkeypatch.setattr(integrator, "_step_segment", spy)
    x0 = steady_state(params, EngineInputs(throttle=throttles[150.0])).state(0.0)
    simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 0.1, x0=x0)
    assert sizes == [720]
    idle = throttles[75.0]
    tip_in = EngineInputs(throttle=ThrottleProfile((0.0, 0.05, 0.06, 1.5),
                                                   (idle, idle, throttles[150.0],
                                                    throttles[150.0])))
    x0 = steady_state(params, EngineInputs(throttle=idle)).state(0.0)
    sizes.clear()
    cut = simulate_engine(params, tip_in, 1.5, x0=x0)
    # 1.5 s at 75 rad/s, and a tenth: 3545 steps, ten cycles; the tip-in needs more
    assert sizes[0] == 3600 and len(sizes) >= 2 and max(sizes) <= 64 * 360
    # the result says so: the steps of each segment, beside the setting
    assert cut.info["segment_steps"] == sizes and cut.info["segment_deg"] == 46080.0
    assert cut.info["segments"] == len(sizes)
    assert cut.time[-1] >= 1.5 - 2.0 * float(np.diff(cut.time).max())
    # a fine grid's default segment keeps to 23040 steps (16 cycles at 0.5 deg), the
    # segment of 16 cycles before: its tables grow with the steps
    x0 = steady_state(params, EngineInputs(throttle=throttles[150.0])).state(0.0)
    sizes.clear()
    simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 2.0, x0=x0,
                    step_deg=0.5)
    assert sizes[0] == integrator.STEP_SEGMENT_STEPS == 16 * 1440
    monkeypatch.setattr(integrator, "_step_segment", step_segment)
    x0 = steady_state(params, EngineInputs(throttle=idle)).state(0.0)
    cycles = simulate_engine(params, tip_in, 1.5, x0=x0, segment_deg=720.0)
    for name in ("time", "speed", "manifold_pressure", "cylinder_pressure"):
        a, b = getattr(cut, name), getattr(cycles, name)
        assert a.shape == b.shape, name
        assert float(np.max(np.abs(a - b))) <= 1e-8 * float(np.max(np.abs(b))), name


def test_step_march_stops_at_t_end(params, throttles):
    """No node past the first at or beyond t_end is solved; the result ends where the
    sweeps' does, and no cycle after it is latched."""
    inputs = EngineInputs(throttle=throttles[150.0])
    x0 = steady_state(params, inputs).state(0.0)
    r = simulate_engine(params, inputs, 0.25, x0=x0)
    s = simulate_engine(params, inputs, 0.25, x0=x0, march="sweeps")
    assert r.time[-1] <= 0.25 and r.time.size == s.time.size
    assert r.cycles["ivc_time"].max() <= 0.25 + 2.0 * np.diff(r.time).max()
    # the node kept after one evaluation where the next correction would change less than
    # half of rtol (step_kernel._next_change): measured 1.02; corrections to convergence
    # take 2.2
    assert r.info["evaluations_per_node"] < 1.2


def test_a_node_that_does_not_converge_says_when_and_what_to_change(params, throttles):
    """One correction a node (``max_sweeps=1``) leaves the first node that needs a second
    unconverged: the error names the time, the angle and the two remedies (it named only
    the node's index in its segment)."""
    with pytest.raises(RuntimeError, match=r"the step march did not converge after t = "
                       r"0\.0[0-9]+ s \(node [0-9]+ of the segment from t = 0\.0000 s, theta = "
                       r"[0-9.]+ rad\) in 1 corrections .*rtol 1e-07\): raise max_sweeps "
                       r"\(now 1: .*a finer step_deg \(now 2\)"):
        simulate_engine(params, EngineInputs(throttle=throttles[150.0]), 0.3, max_sweeps=1)


def test_step_march_only_where_compiled(params, throttles):
    thr = throttles[150.0]
    inputs = EngineInputs(throttle=lambda t: thr + 0.0 * np.asarray(t))
    assert simulate_engine(params, inputs, 0.05).info["march"] == "step"   # callables too
    with numpy_path():
        r = simulate_engine(params, inputs, 0.05)
        assert r.info["march"] == "sweeps"              # the default falls back
        with pytest.raises(ValueError, match="march='step' needs the compiled kernels"):
            simulate_engine(params, inputs, 0.05, march="step")
    with pytest.raises(ValueError, match="march: one of"):
        simulate_engine(params, EngineInputs(throttle=thr), 0.05, march="euler")


def test_one_evaluation_a_node_is_the_converged_march(params, throttles):
    """Most nodes are kept after one evaluation, with the next correction's predicted
    change made and the derivatives carried to the kept state on their tangents
    (step_kernel._next_change).  That march is the converged one to far below rtol:
    against the same run converged to rtol 1e-12 (2.75 evaluations a node), measured
    8.2e-10 of the largest speed and 1.1e-9 of the largest manifold pressure on this
    tip-in (1.01 evaluations a node); 1e-8 allows nine times that.  Without the manifold
    slope in the carried derivative the pressure was 4.6e-7 off (over 2 s)."""
    idle = throttles[75.0]
    inputs = EngineInputs(throttle=ThrottleProfile((0.0, 0.3, 0.31, 1.0),
                                                   (idle, idle, idle + 25.0, idle + 25.0)))
    x0 = steady_state(params, EngineInputs(throttle=idle)).state(0.0)
    a = simulate_engine(params, inputs, 1.0, x0=x0)
    b = simulate_engine(params, inputs, 1.0, x0=x0, rtol=1e-12)
    assert a.info["evaluations_per_node"] < 1.2 < 2.0 < b.info["evaluations_per_node"]
    n = min(a.time.size, b.time.size)
    for name in ("time", "speed", "manifold_pressure"):
        x, y = getattr(a, name)[:n], getattr(b, name)[:n]
        assert float(np.max(np.abs(x - y))) <= 1e-8 * float(np.max(np.abs(y))), name


def test_the_march_runs_without_numba_runtime():
    """The node loop counts no references (its inlined helpers' arrays were counted in
    and out at every call: a fifth of the march, docs/performance.md): it is compiled
    without numba's runtime where numba has the option, and allocates nothing."""
    from fpem.engine.march.kernels import step_kernel
    from fpem.mechanism import kernels
    assert kernels.NO_REFCOUNTS, "numba without the _nrt option: the march counts references"
    assert step_kernel.march.targetoptions.get("_nrt") is False
    assert step_kernel._due.targetoptions.get("_nrt", True) is not False   # allocates


@pytest.mark.slow
def test_the_kernel_ab_script_replays_this_march_bit_for_bit():
    """``scripts/bench_step_kernel_ab.py`` against this checkout's own kernel file: the
    same evaluations and bits (its B is the same source, compiled afresh as a module of its
    own), so a ratio it prints compares the kernels and nothing else.  Slow: B compiles."""
    import subprocess
    import sys
    from shipped_paths import ROOT
    kernel = ROOT / "fpem" / "engine" / "march" / "kernels" / "step_kernel.py"
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_step_kernel_ab.py"),
                           str(kernel), "--repeat", "1"], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    evals = done.stdout.split("evaluations A ")[1].split(";")[0]
    a, b = evals.split(", B ")
    assert a == b and "B the same bits: True" in done.stdout, done.stdout
