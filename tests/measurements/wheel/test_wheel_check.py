"""fpem.measurements.wheel.check: the eight real captures (tests/data/crank-captures, rusEFI's,
GPL-3.0) against every preset wheel: the capture's own tooth count fits, every other does
not, and ``fpem wheel decode`` says so."""

import json

import numpy as np
import pytest

from fpem.cli import main
from fpem.measurements.wheel.check import check_wheel, interval_correlation
from fpem.measurements.wheel.pattern import PRESETS, Wheel, nm_teeth, resolve_wheel
from fpem.measurements.wheel.readers import read_capture

from shipped_paths import CAPTURE_DIR, CAPTURE_WHEELS

DATA = CAPTURE_DIR
WHEELS = CAPTURE_WHEELS


@pytest.fixture(scope="module")
def times():
    return {f: read_capture(DATA / f, channel="crank" if f.startswith("nb2") else None).time
            for f in WHEELS}


@pytest.mark.parametrize("capture", sorted(WHEELS))
def test_only_the_captures_own_tooth_count_fits(times, capture):
    """Every preset is tried on every capture (the NB2's crank channel, without its cam): it
    fits exactly when its tooth count is the capture's wheel's (a preset of the same count,
    the 6G75's 36-2-1-1 read as a 36-2-2, is not claimed: module docstring).  The capture's
    period is its own wheel's turn or cycle (the Miata's pattern repeats every 2 of its 4
    teeth), at a correlation of 0.86 or more."""
    own = resolve_wheel(WHEELS[capture])
    for name, wheel in PRESETS.items():
        verdict = check_wheel(times[capture], wheel)
        assert verdict["fits"] is (wheel.n_teeth == own.n_teeth), (name, verdict["why"])
    mine = check_wheel(times[capture], own)
    assert mine["correlation"] >= 0.85 and mine["own_correlation"] >= 0.75
    assert mine["period"] in (own.crank_period, own.n_teeth, 2 * own.n_teeth)
    assert own.name in mine["presets"]


def test_a_wrong_wheel_is_told_the_captures_period(times):
    """The 6G75's capture read as a 60-2 (the mistake that decoded with one error) and the
    Kawasaki's 8-1 read as a 36-1 (35 teeth: a multiple of its 7, so the 36-1's own lag
    correlates too): each says what the capture repeats at, and which presets have that
    period."""
    wrong = check_wheel(times["6g75-withsparkplugs-cranking.csv"], resolve_wheel("60-2"))
    assert wrong["fits"] is False and wrong["period"] == 32
    assert "repeat every 32 teeth" in wrong["why"] and "not every 58" in wrong["why"]
    assert {"36-2-1-1", "nissan-hr"} <= set(wrong["presets"])
    multiple = check_wheel(times["kawasaki-8-1-with-spark-plug-re_11.teeth"],
                           resolve_wheel("36-1"))
    assert multiple["fits"] is False and multiple["own_correlation"] > 0.9
    assert multiple["period"] == 7 and "not every 35" in multiple["why"]
    assert multiple["presets"] == ["8-1"]


def test_synthetic_captures_fit_their_own_wheel_only():
    """Every preset's synthetic capture (scripts/synthetic_capture.py: a speed ripple of 30 %
    twice a turn, 20 us of jitter at 300 rad/s, some 300 teeth) fits its own wheel and no
    wheel of another tooth count; a wheel of half the teeth, whose doubled turn is the
    capture's period, is turned away by its own lag (a 30-1 on a 60-2: correlation 0 at 29
    teeth); uniform random intervals show no pattern (None)."""
    import importlib.util
    from shipped_paths import ROOT
    spec = importlib.util.spec_from_file_location("synthetic_capture",
                                                  ROOT / "scripts" / "synthetic_capture.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    edge_times = script.edge_times
    rng = np.random.default_rng(11)
    for name, wheel in PRESETS.items():
        cycles = max(6, 300 // (2 * wheel.n_teeth))      # some 300 teeth: every lag judged
        crank, _ = edge_times(wheel, 300.0, 0.3, 13.0, cycles)
        t = np.sort(crank + 2e-5 * rng.standard_normal(crank.size))
        for other in PRESETS.values():
            assert check_wheel(t, other)["fits"] is (other.n_teeth == wheel.n_teeth), \
                (name, other.name)
    crank, _ = edge_times(PRESETS["60-2"], 80.0, 0.05, 13.0, 6)
    half = check_wheel(crank, Wheel(name="30-1", teeth_deg=tuple(nm_teeth(30, 1))))
    assert half["fits"] is False and half["period"] == 58 and "not every 29" in half["why"]
    assert check_wheel(rng.random(500).cumsum(), PRESETS["60-2"])["fits"] is None


def test_the_correlation_of_a_known_pattern():
    """A synthetic 36-1 wheel, accelerating, with jitter: the pattern's own lag correlates
    at 1 (to the jitter), one tooth beside it at -1/2 (the gap's rise and fall, ``+ln 2,
    -ln 2``, met by the other one; a little short of it at the run's ends), every other lag
    at 0; a capture shorter than the pairs a lag needs gives ``fits`` None."""
    rng = np.random.default_rng(3)
    wheel = resolve_wheel("36-1")
    steps = np.tile(wheel.intervals_deg(), 12)
    rate = 3000.0 * (1.0 + 0.3 * np.linspace(0.0, 1.0, steps.size))     # deg/s, accelerating
    t = np.concatenate([[0.0], np.cumsum(steps / rate * (1.0 + 1e-4 * rng.standard_normal(
        steps.size)))])
    r = interval_correlation(t, 80)
    assert r[35] == pytest.approx(1.0, abs=1e-3) and r[70] == pytest.approx(1.0, abs=1e-3)
    beside = [34, 36, 69, 71]
    np.testing.assert_allclose(r[beside], -0.5, atol=0.02)     # -0.488 to -0.500: ends
    assert np.nanmax(np.abs(np.delete(r, [0, 1, 35, 70] + beside))) < 1e-3
    assert check_wheel(t, wheel)["fits"] is True
    assert check_wheel(t[:30], wheel)["fits"] is None


def test_fpem_wheel_decode_says_when_the_wheel_is_not_the_captures(tmp_path, capsys):
    """A wrong --wheel: the decode is written (exit 0, as before) with ``wheel_check`` in
    decode.json and a line on stderr naming the capture's period; the right one: silent."""
    cap = DATA / "6g75-withsparkplugs-cranking.csv"
    assert main(["wheel", "decode", str(cap), "--wheel", "60-2", "--out",
                 str(tmp_path / "w")]) == 0
    err = capsys.readouterr().err
    assert "does not look like a 60-2 wheel" in err and "every 32 teeth" in err
    check = json.loads((tmp_path / "w" / "decode.json").read_text())["wheel_check"]
    assert check["fits"] is False and check["period"] == 32
    assert main(["wheel", "decode", str(cap), "--wheel", "36-2-1-1", "--out",
                 str(tmp_path / "r")]) == 0
    assert "does not look like" not in capsys.readouterr().err
    assert json.loads((tmp_path / "r" / "decode.json").read_text())["wheel_check"]["fits"]
