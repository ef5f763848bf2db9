"""Misfire detection from tooth edges: FPEM runs and the MuJoCo reference, both wheels,
idle and 150 rad/s, with edge jitter; OBD counts; the ``fpem misfire`` command."""

import json
import math

import numpy as np
import pytest

import reference_sims
from fpem.cli import main
from fpem.engine import (EngineInputs, EngineParams, MisfirePattern, PressureForceLaw,
                         simulate_engine, steady_state, throttle_for_speed)
from fpem.mechanism.phasing import FOUR_PI, firing_angles
from fpem.measurements.misfire import detect_misfires
from fpem.measurements.sensor import Wheel, synchronise, tooth_edges, write_edges

#: Edge jitter, s: a 1 MHz capture timer and sensor noise.  At 150 rad/s it scatters the
#: index of a healthy firing by ~0.05 (1 sigma) against a misfire's ~2.2 and the threshold
#: 1.0 (docs/measurements.md has the rates at 10 us as well).
JITTER = 2e-6
WHEELS = {"12-1": 90.0, "60-2": 84.0}
PATTERNS = {"healthy": MisfirePattern(), "single": MisfirePattern.single(1, 8),
            "consecutive": MisfirePattern.consecutive(2, 8, 2),
            "persistent": MisfirePattern.persistent_in(3)}


@pytest.fixture(scope="module")
def params(i4_module):
    return EngineParams.from_engine(i4_module)


@pytest.fixture(scope="module")
def i4_module():
    import fpem
    from shipped_paths import ENGINES_DIR
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


def _truth_times(engine, time, theta, pattern):
    """Firing TDC times of the misfired cycles inside the record."""
    phi = firing_angles(engine)
    out = []
    for b, p in enumerate(phi):
        k = np.arange(math.ceil((theta[0] - p) / FOUR_PI), math.floor((theta[-1] - p) / FOUR_PI)
                      + 1)
        ang = p + FOUR_PI * k
        fired = pattern.fired(engine, ang)[:, b]
        out += [(b + 1, t) for t in np.interp(ang[~fired], theta, time)]
    return out


def score(engine, result, time, theta, pattern):
    """(hits, misses, false alarms) against the true misfires of the firings judged."""
    t_lo, t_hi = result.time[0] - 1e-3, result.time[-1] + 1e-3      # edge vs grid times
    truth = [(c, t) for c, t in _truth_times(engine, time, theta, pattern) if t_lo <= t <= t_hi]
    det = [(int(c), float(t)) for c, t in zip(result.cylinder[result.misfire],
                                               result.time[result.misfire])]
    hits = sum(any(c == cd and abs(t - td) < 1e-3 for cd, td in det) for c, t in truth)
    false = sum(not any(c == ct and abs(t - tt) < 1e-3 for ct, tt in truth) for c, t in det)
    return hits, len(truth) - hits, false


@pytest.mark.parametrize("speed", [75.0, 150.0], ids=["idle", "150"])
@pytest.mark.parametrize("kind", list(PATTERNS))
def test_detection_on_fpem_runs(params, i4_module, speed, kind):
    pattern = PATTERNS[kind]
    # a dead cylinder at idle stalls the engine carrying its accessory load at the healthy
    # idle throttle (no idle controller here): it gets the throttle of 95 rad/s instead
    target = 95.0 if (kind == "persistent" and speed == 75.0) else speed
    thr = throttle_for_speed(params, EngineInputs(throttle=0.0), target)
    r = simulate_engine(params, EngineInputs(throttle=thr, misfire=pattern), 2.4, step_deg=1.0)
    for name, gap in WHEELS.items():
        wheel = Wheel.parse(name, gap)
        edges = tooth_edges(wheel, r.time, r.crank_angle, jitter=JITTER,
                            rng=np.random.default_rng(7))
        res = detect_misfires(i4_module, synchronise(edges, wheel))
        hits, misses, false = score(i4_module, res, r.time, r.crank_angle, pattern)
        assert (misses, false) == (0, 0), (name, hits, misses, false)
        assert hits == {"healthy": 0, "single": 1, "consecutive": 2}.get(kind, hits)
        if kind == "persistent":
            assert hits >= 10 and set(res.cylinder[res.misfire]) == {3}
            assert res.per_cylinder["3"]["misfires"] == hits
            assert res.per_cylinder["1"]["misfires"] == 0


@pytest.mark.parametrize("speed,pattern", [
    (75.0, MisfirePattern.single(1, 3)), (150.0, MisfirePattern.consecutive(3, 3, 2))],
    ids=["idle-single", "150-consecutive"])
def test_detection_on_mujoco_edges(params, i4_module, speed, pattern):
    """Edges of the MuJoCo reference driven by the pressure-force law (held manifold
    pressure): the detector does not depend on the FPEM's integrator."""
    thr = throttle_for_speed(params, EngineInputs(throttle=0.0), speed)
    ss = steady_state(params, EngineInputs(throttle=0.0), thr)
    law = PressureForceLaw(params, EngineInputs(throttle=thr, misfire=pattern),
                           ss.manifold_pressure)
    t_end = math.ceil(7 * FOUR_PI / ss.speed / 1e-4) * 1e-4     # whole steps over 7 cycles
    tr = reference_sims.MujocoEngine(i4_module).simulate(law, 0.0, ss.speed, t_end, dt=1e-4)
    for name, gap in WHEELS.items():
        wheel = Wheel.parse(name, gap)
        edges = tooth_edges(wheel, tr.time, tr.theta, jitter=JITTER,
                            rng=np.random.default_rng(11))
        res = detect_misfires(i4_module, synchronise(edges, wheel))
        hits, misses, false = score(i4_module, res, tr.time, tr.theta, pattern)
        assert (hits, misses, false) == (len(pattern.events), 0, 0), name


def test_obd_counts_and_index_normalisation(params, i4_module):
    pattern = MisfirePattern.persistent_in(2)
    thr = throttle_for_speed(params, EngineInputs(throttle=0.0), 100.0)
    r = simulate_engine(params, EngineInputs(throttle=thr, misfire=pattern), 3.0, step_deg=2.0)
    wheel = Wheel.parse("36-2", 5.0)
    res = detect_misfires(i4_module, synchronise(tooth_edges(wheel, r.time, r.crank_angle),
                                                 wheel))
    c2 = res.per_cylinder["2"]
    revs = res.revolutions
    assert c2["misfires"] == c2["firings"]                  # every cycle of cylinder 2
    assert c2["max_in_200_revolutions"] == c2["misfires"]   # record shorter than 200 revs
    assert c2["per_200_revolutions"] == pytest.approx(c2["misfires"] * 200 / revs)
    assert c2["per_1000_revolutions"] == pytest.approx(c2["misfires"] * 1000 / revs)
    # a misfire loses about one cylinder's gross work: above the net firing work (index > 1)
    assert np.all(res.index[res.misfire] > 1.0)
    assert np.all(np.abs(res.index[~res.misfire]) < 0.5)


def test_fpem_misfire_command(tmp_path, params, i4_module, capsys):
    pattern = MisfirePattern.single(4, 5)
    thr = throttle_for_speed(params, EngineInputs(throttle=0.0), 75.0)
    r = simulate_engine(params, EngineInputs(throttle=thr, misfire=pattern), 1.8, step_deg=2.0)
    wheel = Wheel.parse("60-2", 84.0)
    path = tmp_path / "edges.csv"
    write_edges(path, tooth_edges(wheel, r.time, r.crank_angle, jitter=JITTER))
    out = tmp_path / "out"
    engine_file = str(i4_module.source)
    assert main(["misfire", "--engine", engine_file, "--edges", str(path), "--wheel", "60-2",
                 "--gap-deg", "84", "--out", str(out)]) == 0
    data = json.loads((out / "misfires.json").read_text())
    assert [e["cylinder"] for e in data["events"]] == [4]
    (truth,) = _truth_times(i4_module, r.time, r.crank_angle, pattern)
    assert data["events"][0]["time"] == pytest.approx(truth[1], abs=1e-4)
    assert set(data["per_cylinder"]) == {"1", "2", "3", "4"}
    assert len(data["index"]) > 20 and {"cylinder", "time", "index"} <= set(data["index"][0])
    assert (out / "misfire_index.png").stat().st_size > 10000
    # bad input: exit 2, one line, nothing written
    bad = tmp_path / "bad"
    for args in (["--wheel", "60"], ["--wheel", "36-2"], ["--edges", str(tmp_path / "no.csv")]):
        argv = ["misfire", "--engine", engine_file, "--edges", str(path), "--wheel", "60-2",
                "--gap-deg", "84", "--out", str(bad)]
        for k in range(0, len(args), 2):
            argv[argv.index(args[k]) + 1] = args[k + 1]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("fpem: error: ") and err.count("\n") == 1
        assert not bad.exists()


@pytest.mark.parametrize("speed", [75.0, 150.0], ids=["idle", "150"])
def test_detection_at_zero_load(params, i4_module, speed):
    """The engine carries no load (the detector is not told): a single and two consecutive
    misfires are found on both wheels, no false alarm, and the index of a complete misfire
    stays above 1 (it loses at least the friction and pumping work; measured 2.1-2.4)."""
    for pattern in (MisfirePattern.single(1, 6), MisfirePattern.consecutive(3, 6, 2)):
        base = EngineInputs(throttle=0.0, load_torque=0.0)
        thr = throttle_for_speed(params, base, speed)
        r = simulate_engine(params, EngineInputs(throttle=thr, load_torque=0.0, misfire=pattern),
                            2.4, step_deg=1.0)
        for name, gap in WHEELS.items():
            wheel = Wheel.parse(name, gap)
            edges = tooth_edges(wheel, r.time, r.crank_angle, jitter=JITTER,
                                rng=np.random.default_rng(7))
            res = detect_misfires(i4_module, synchronise(edges, wheel))
            assert score(i4_module, res, r.time, r.crank_angle, pattern) == \
                (len(pattern.events), 0, 0), name
            assert np.all(res.index[res.misfire] > 1.5)
            # told the (zero) load, the result is the same
            told = detect_misfires(i4_module, synchronise(edges, wheel), load_torque_nm=0.0)
            np.testing.assert_array_equal(told.index, res.index)


def test_a_capture_of_another_wheel_is_said(tmp_path, capsys):
    """A real capture given the wrong --wheel: the misfires are still counted (exit 0), with
    a warning that the capture's tooth count is not the wheel's (the 4B11's 36-2-1 read as a
    60-2 gives 8 false misfires in 18 firings); with its own wheel, no such warning."""
    from shipped_paths import CAPTURE_DIR
    cap = str(CAPTURE_DIR / "4b11-running.csv")
    assert main(["misfire", "--engine", "thesis_i4", "--edges", cap, "--wheel", "60-2",
                 "--tdc-deg", "10", "--out", str(tmp_path / "wrong")]) == 0
    err = capsys.readouterr().err
    assert "does not look like a 60-2 wheel" in err and "every 33 teeth" in err
    assert main(["misfire", "--engine", "thesis_i4", "--edges", cap, "--wheel", "36-2-1",
                 "--tdc-deg", "10", "--out", str(tmp_path / "right")]) == 0
    assert "does not look like" not in capsys.readouterr().err
