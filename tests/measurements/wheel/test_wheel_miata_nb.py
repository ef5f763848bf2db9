"""The Miata NB 4+1 wheel: a crank pattern that repeats every 180 deg, numbered by the cam.

The pattern is rusEFI's (firmware/controllers/trigger/decoders/trigger_mazda.cpp:
initializeMazdaMiataNb2Crank and initializeMazdaMiataVVtCamShape); the synthetic captures
are generated from it on a crank whose speed varies twice a revolution, as compression does.
"""

import csv
import json
import math

import numpy as np
import pytest

from fpem.cli import main
from fpem.errors import UsageError
from fpem.measurements.wheel.command import decode_capture
from fpem.measurements.wheel.controller import decode_controller
from fpem.measurements.wheel.pattern import PRESETS, Wheel, resolve_wheel
from fpem.measurements.wheel.readers import Capture
from fpem.measurements.wheel.robust import decode_robust

WHEEL = PRESETS["miata-nb"]
OMEGA = 30.0            # rad/s, mean of the synthetic traces


def _trace(amp, start_deg, cycles=6):
    """Wheel-cycle angle x(t) (deg) with dx/dt = OMEGA (1 + amp sin(2x + 1)), from
    x = start_deg."""
    x = np.linspace(math.radians(start_deg), math.radians(start_deg + 720.0 * cycles), 60001)
    dtd = 1.0 / (OMEGA * (1.0 + amp * np.sin(2.0 * x + 1.0)))
    t = np.concatenate([[0.0], np.cumsum(0.5 * (dtd[1:] + dtd[:-1]) * np.diff(x))])
    return t, np.degrees(x)


def _at(angles_deg, period, t, x):
    """Angles (unwrapped, deg) and times of the edges at ``angles_deg`` mod ``period``."""
    k = np.arange(-1, int(x[-1] // period) + 2)
    a = (period * k[:, None] + np.asarray(angles_deg, float)[None, :]).ravel()
    a = np.sort(a[(a > x[0]) & (a < x[-1])])
    return a, np.interp(a, x, t)


def _capture(amp, start_deg, cam_shift_deg=0.0, wheel=WHEEL, drop_cam=None):
    t, x = _trace(amp, start_deg)
    a, te = _at(wheel.teeth_deg, 360.0, t, x)
    _, tc = _at(np.asarray(wheel.cam_deg)[0::2] + cam_shift_deg, 720.0, t, x)
    if drop_cam is not None:
        tc = np.delete(tc, drop_cam)
    cap = Capture(time=te, row=np.arange(1, te.size + 1), cam=None, rejected_pulses=0,
                  source="<synthetic>", channel="crank", cam_rises=tc)
    return cap, a - wheel.tdc_deg          # the true theta of every crank edge


def test_the_preset_is_rusefis_pattern():
    """Crank: rusEFI's rising edges at 110 and 180 of each 180 deg (70 and 110 deg apart);
    its nominal gaps 70/110 = 0.636 and 110/70 = 1.571 are our sync tooth's ratios (ours on
    the other tooth of the pair, so in the other order).  Cam: rusEFI's rising edges at 360,
    679 and 720 of its 720 deg.  Placed in theta, the crank teeth are Speeduino's
    (triggerSetup_Miata9905: 710, 100, 170, 280, 350, 460, 530, 640 deg) and the cam's single
    edge and its pair fall before its teeth 2 (100 deg) and 6 (460 deg), as it says."""
    assert WHEEL.crank_period == 2 and WHEEL.needs_cam
    assert list(WHEEL.intervals_deg()) == [110.0, 70.0, 110.0, 70.0]   # exact: data
    rule = WHEEL.sync_rule()
    # rusEFI writes its nominal gaps to 3 digits
    assert sorted(rule.nominal) == pytest.approx([0.636, 1.571], abs=5e-4)
    rises = np.asarray(WHEEL.cam_deg)[0::2]
    assert list(np.diff(np.concatenate([rises, [rises[0] + 720.0]]))) == [319.0, 41.0, 360.0]
    theta = np.mod(np.concatenate([WHEEL.teeth_deg, np.add(WHEEL.teeth_deg, 360.0)])
                   - WHEEL.tdc_deg, 720.0)
    assert sorted(theta) == [100.0, 170.0, 280.0, 350.0, 460.0, 530.0, 640.0, 710.0]
    counts = WHEEL.cam_counts()
    assert {float(theta[k]): int(c) for k, c in enumerate(counts) if c} == {100.0: 1,
                                                                             460.0: 2}


def test_a_repeating_crank_needs_a_cam_that_tells_its_repeats_apart(tmp_path):
    with pytest.raises(ValueError, match="cam_deg"):
        Wheel(name="nb-crank-only", teeth_deg=WHEEL.teeth_deg).sync_rule()
    # a cam edge every 180 deg falls alike in every repeat
    even = Wheel(name="even-cam", teeth_deg=WHEEL.teeth_deg,
                 cam_deg=(100.0, 110.0, 280.0, 290.0, 460.0, 470.0, 640.0, 650.0))
    with pytest.raises(ValueError, match="cannot tell them apart"):
        even.sync_rule()
    f = tmp_path / "bad.toml"
    f.write_text('teeth_deg = [0, 70, 180, 250]\n')
    with pytest.raises(UsageError, match="cam_deg"):
        resolve_wheel(str(f))


@pytest.mark.parametrize("start_deg", [5.0, 190.0, 370.0, 550.0])
@pytest.mark.parametrize("decode", [decode_controller, decode_robust])
def test_the_cam_numbers_every_tooth(decode, start_deg):
    """From each of the four places where the crank alone cannot tell where it is, both
    decoders give every tooth its true crank angle once the cam has been seen."""
    cap, theta = _capture(0.05, start_deg)
    d = decode(cap, WHEEL)
    ok = d.accepted
    assert d.phase == "cam" and d.errors == []
    if d.decoder == "robust":
        assert ok.all()
    else:
        first = np.nonzero(ok)[0][0]
        # the controller numbers the teeth from the first tooth after a cam edge on: within
        # the first cycle (8 teeth)
        assert first < 2 * WHEEL.n_teeth and ok[first:].all()
    # the decoded angle is the true theta: edges interpolated in theta(t) (1e-6 deg) and
    # cycles counted from the first tooth (a multiple of 720 deg apart)
    err = d.angle_deg[ok] - theta[ok]
    assert np.max(np.abs(err - err[0])) < 1e-6 and abs(err[0] % 720.0) < 1e-6
    # 720 deg in sqrt(1 - a^2) ... : T = 4 pi / (OMEGA sqrt(1 - amp^2)); the trapezoid
    # integration of dt/dx on 60001 points is good to 1e-9 relative
    expected = 60.0 * OMEGA * math.sqrt(1 - 0.05 ** 2) / (2 * math.pi)
    assert d.cycle_rpm and all(abs(c["rpm"] / expected - 1) < 1e-9 for c in d.cycle_rpm)


def test_strong_compression_the_robust_decoder_still_numbers_every_tooth():
    """Speed ratio 3 within each half turn: the controller's windows lose the crank, the
    robust decoder with the cam gives every tooth its theta."""
    cap, theta = _capture(0.5, 190.0)
    assert not decode_controller(cap, WHEEL).accepted.any()
    d = decode_robust(cap, WHEEL)
    err = d.angle_deg - theta
    assert d.accepted.all() and np.max(np.abs(err - err[0])) < 1e-6   # as above
    assert abs(err[0] % 720.0) < 1e-6


@pytest.mark.parametrize("decode", [decode_controller, decode_robust])
def test_the_cam_decides_the_phase(decode):
    """The same crank with the cam a revolution later: every tooth 360 deg on; with the
    cam 30 deg earlier (VVT advance) the same angles."""
    cap, theta = _capture(0.05, 190.0)
    base = decode(cap, WHEEL)
    moved, _ = _capture(0.05, 190.0, cam_shift_deg=360.0)
    moved = decode(moved, WHEEL)
    both = base.accepted & moved.accepted
    d = np.mod(moved.angle_deg[both] - base.angle_deg[both], 720.0)
    assert both.sum() > 40 and np.allclose(d, 360.0, atol=1e-9)   # same edges, one shift
    advanced, _ = _capture(0.05, 190.0, cam_shift_deg=-30.0)
    advanced = decode(advanced, WHEEL)
    assert np.array_equal(advanced.tooth, base.tooth)


def test_without_the_cam_no_tooth_is_numbered_but_the_speed_is_known():
    """rusEFI's testSymmetricalCrank (unit_tests/tests/trigger/test_symmetrical_crank.cpp)
    turns the wheel 180 deg in 14.4 ms and asserts 2083 rpm: the instant rpm here at every
    crank-synchronised tooth, without a cam.  rusEFI synchronises on the 4th rising edge,
    on the tooth after the 70 deg interval; the derived rule syncs on the tooth after the
    110 deg interval, first possible at the 5th edge (two ratios need three intervals)."""
    period = 14.4e-3                                  # s per 180 deg
    teeth = np.arange(24)
    # edge 1 is the first tooth of a pair (as rusEFI's test starts), wheel angle 0
    ang = 180.0 * (teeth // 2) + 70.0 * (teeth % 2)
    cap = Capture(time=0.4 + ang / 180.0 * period, row=teeth + 1, cam=None,
                  rejected_pulses=0, source="<synthetic>", channel="crank")
    ctrl = decode_controller(cap, WHEEL)
    assert not ctrl.accepted.any() and ctrl.phase == "unknown"
    assert ctrl.info["sync_points"][0] == 5 and ctrl.errors == []
    rpm = ctrl.rpm_90[np.isfinite(ctrl.rpm_90)]
    assert rpm.size >= 19 and np.all(np.round(rpm) == 2083)
    assert np.allclose(rpm, 60.0 / (2 * period), rtol=1e-12)   # 2083.33; float sums
    assert not decode_robust(cap, WHEEL).accepted.any()


@pytest.mark.parametrize("decode", [decode_controller, decode_robust])
def test_a_lost_cam_edge_is_reported(decode):
    cap, theta = _capture(0.05, 190.0, drop_cam=7)        # one edge of a pair, mid-record
    d = decode(cap, WHEEL)
    if d.decoder == "controller":
        assert [e["kind"] for e in d.errors] == ["cam mismatch"]
        assert len(d.info["cam_sync_rows"]) == 2          # found again after the mismatch
    else:
        assert d.info["cam_mismatched_teeth"] == 1 and d.accepted.all()
    ok = d.accepted
    err = d.angle_deg[ok] - theta[ok]
    assert np.allclose(np.mod(err + 1.0, 720.0), 1.0, atol=1e-6)   # as above


def _write_logic_csv(path, cap_time, cam_time, width_s=2e-4):
    """Logic-analyzer export: crank pulses of 0.2 ms from each rising edge, cam pulses as
    the preset's rise/fall angles."""
    events = [(t, 0, 1) for t in cap_time] + [(t + width_s, 0, 0) for t in cap_time]
    events += [(t, 1, level) for t, level in cam_time]
    events.sort()
    levels = [0, 0]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["Time[s]", "crank", "cam"])
        for t, ch, level in events:
            levels[ch] = level
            w.writerow([f"{t:.9f}", *levels])


def test_fpem_wheel_decode_reads_the_cam_edges(tmp_path, capsys):
    t, x = _trace(0.05, 190.0)
    _, te = _at(WHEEL.teeth_deg, 360.0, t, x)
    cam = np.asarray(WHEEL.cam_deg)
    a, tc = _at(cam, 720.0, t, x)
    rise = np.isin(np.round(np.mod(a, 720.0), 6), np.mod(cam[0::2], 720.0))
    f = tmp_path / "nb.csv"
    _write_logic_csv(f, te, list(zip(tc, rise.astype(int))))
    with pytest.raises(UsageError, match="--cam-channel"):
        decode_capture(f, "miata-nb")
    assert main(["wheel", "decode", str(f), "--wheel", "miata-nb", "--cam-channel", "cam",
                 "--out", str(tmp_path / "out")]) == 0
    out = json.loads((tmp_path / "out" / "decode.json").read_text())
    assert out["phase"] == "cam" and out["errors"] == []
    assert out["decoders"]["robust"]["teeth_decoded"] == te.size
    assert main(["wheel", "decode", str(f), "--wheel", "miata-nb", "--out",
                 str(tmp_path / "no")]) == 2
    assert "--cam-channel" in capsys.readouterr().err
