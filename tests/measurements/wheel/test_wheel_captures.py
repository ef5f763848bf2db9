"""The six real captures (tests/data/crank-captures, from rusEFI's test suite, GPL-3.0): the
controller-style decoder reproduces what rusEFI's own tests assert; the robust decoder
decodes every capture, the Kawasaki with its plug in included."""

import json

import numpy as np
import pytest

from fpem.cli import main
from fpem.measurements.wheel.analysis import learn_tooth_errors, ripple
from fpem.measurements.wheel.command import decode_capture, disagreement

from shipped_paths import CAPTURE_CAM, CAPTURE_DIR, CAPTURE_WHEELS

DATA = CAPTURE_DIR
WHEELS = CAPTURE_WHEELS


@pytest.fixture(scope="module")
def decoded():
    return {f: decode_capture(DATA / f, w, cam_channel=CAPTURE_CAM.get(f))
            for f, w in WHEELS.items()}


def test_4b11_first_rpm_at_row_30(decoded):
    ctrl, robust = decoded["4b11-running.csv"]
    # rusEFI: the first rpm at data row 30 (first tooth after the 30 deg gap), 1436.23 +- 0.1
    # (its own tolerance: the test replays whole microseconds, we keep the file's times)
    assert ctrl.first_rpm()[0] == 30
    assert ctrl.first_rpm()[1] == pytest.approx(1436.23, abs=0.1)
    assert ctrl.errors == [] and ctrl.capture.rejected_pulses == 0      # "no warnings"
    # rusEFI: every tooth within 3 deg of where the speed before it puts it (measured 2.23)
    assert ctrl.info["max_tooth_angle_error_deg"] < 3.0
    assert disagreement(ctrl, robust)["different_tooth"] == 0


def test_4b11_group_order():
    """The 4B11's wheel: 17 teeth after the 30 deg gap, then 16 after the 20 deg gap.  With
    the groups the other way round the sync point and the rpm are the same, but a tooth
    lands 10 deg from where the speed puts it."""
    from fpem.measurements.wheel.pattern import Wheel
    from fpem.measurements.wheel.controller import decode_controller
    from fpem.measurements.wheel.readers import read_capture
    swapped = Wheel("swapped", tuple(10.0 * k for k in list(range(16)) + list(range(17, 34))))
    ctrl = decode_controller(read_capture(DATA / "4b11-running.csv"), swapped)
    assert ctrl.first_rpm()[0] == 30
    assert ctrl.info["max_tooth_angle_error_deg"] > 8.0


def test_k24a2_final_rpm_rounds_to_188(decoded):
    ctrl, robust = decoded["cranking_honda_k24a2_no_plugs.csv"]
    assert round(ctrl.final_rpm()) == 188 and ctrl.errors == []
    assert disagreement(ctrl, robust)["different_tooth"] == 0


def test_6g75_final_rpm(decoded):
    ctrl, _ = decoded["6g75-withsparkplugs-cranking.csv"]
    # rusEFI: 143.40 +- 0.1 (its tolerance)
    assert ctrl.final_rpm() == pytest.approx(143.40, abs=0.1)


def test_kawasaki_without_plug_first_sync_row_12(decoded):
    ctrl, robust = decoded["kawasaki-8-1-without-spark-plug-re_18.teeth"]
    assert ctrl.syncs[0]["row"] == 12
    # rusEFI: 285.71 +- 1 rpm there, its largest rpm between 250 and 400
    assert ctrl.first_rpm() == (12, pytest.approx(285.71, abs=1.0))
    assert 250 < np.nanmax(ctrl.rpm_90) < 400
    assert disagreement(ctrl, robust)["different_tooth"] == 0


def test_kawasaki_with_plug_controller_never_syncs_robust_decodes(decoded):
    ctrl, robust = decoded["kawasaki-8-1-with-spark-plug-re_11.teeth"]
    assert ctrl.syncs == [] and not ctrl.accepted.any()          # rusEFI's documented limit
    assert robust.accepted.all() and robust.errors == []
    # the phase is clear in every block (the next best phase is rougher by a factor > 1.5),
    # and the gap ratio it found is the one that leaves the controller's window 1.5-2.5
    assert robust.info["least_phase_margin"] > 1.5
    t = robust.capture.time
    gap = np.nonzero(robust.tooth[1:] == 0)[0]               # interval ending at tooth 1
    ratio = np.diff(t)[gap[1:]] / np.diff(t)[gap[1:] - 1]
    assert np.median(ratio) > 2.5


def test_every_capture_decoded_by_the_robust_decoder(decoded):
    for f, (ctrl, robust) in decoded.items():
        assert robust.accepted.mean() > 0.99, f
        assert disagreement(ctrl, robust)["different_tooth"] == 0, f


def test_nissan_hr12ddr_hard_case(decoded):
    ctrl, robust = decoded["nissan-HR12DDR-with-spark-plugs.csv"]
    assert robust.capture.rejected_pulses == 2               # a 1.5 us glitch, one other
    # rusEFI's final rpm rounds to 179 with its own wider hand-set windows; the windows
    # derived from the pattern never sync on this start: the robust decoder gets 179
    assert ctrl.syncs == []
    assert round(robust.final_rpm()) == 179


def test_tooth_errors_learned_on_the_4b11(decoded):
    _, robust = decoded["4b11-running.csv"]
    learned = learn_tooth_errors(robust)
    # learned on the first half, checked on the second: the spread falls from 4.0 % to
    # 0.55 % (measured); the errors sit at the teeth beside the gaps
    assert learned["spread_before_percent"] > 3.0
    assert learned["spread_after_percent"] < 0.25 * learned["spread_before_percent"]
    err = np.abs(learned["error_deg"])
    assert set(np.argsort(err)[-4:]) == {0, 1, 17, 18}       # the teeth around both gaps


def test_ripple_with_and_without_plugs(decoded):
    without = ripple(decoded["kawasaki-8-1-without-spark-plug-re_18.teeth"][1])
    with_plug = ripple(decoded["kawasaki-8-1-with-spark-plug-re_11.teeth"][1])
    # no compression: max/min 1.05 over 720 deg; with it: 2.2 (measured)
    assert without["max_over_min"] < 1.1 and with_plug["max_over_min"] > 2.0


def test_wheel_decode_command(tmp_path, capsys):
    out = tmp_path / "k"
    assert main(["wheel", "decode", str(DATA / "kawasaki-8-1-with-spark-plug-re_11.teeth"),
                 "--wheel", "8-1", "--out", str(out)]) == 0
    data = json.loads((out / "decode.json").read_text())
    assert data["decoder"] == "robust" and data["rejected_pulses"] == 0
    assert data["decoders"]["controller"]["sync_count"] == 0
    assert {"row", "time"} <= set(data["syncs"][0]) and data["cycle_rpm"]
    head = (out / "teeth.csv").read_text().splitlines()
    assert head[0] == "row,time,tooth,angle_deg,speed,rpm_90" and len(head) == 157
    assert (out / "speed.png").stat().st_size > 20000
    # a wheel given only as a TOML file of tooth angles, on the 4B11
    toml = tmp_path / "w.toml"
    toml.write_text("teeth_deg = [" + ", ".join(str(10 * k) for k in list(range(17)) +
                                                list(range(18, 34))) + "]\n")
    assert main(["wheel", "decode", str(DATA / "4b11-running.csv"), "--wheel", str(toml),
                 "--decoder", "controller", "--out", str(tmp_path / "b")]) == 0
    data = json.loads((tmp_path / "b" / "decode.json").read_text())
    assert data["syncs"][0]["row"] == 30
    capsys.readouterr()
    # bad input: one line, exit 2, nothing written
    for argv in (["--wheel", "9-9"], ["--wheel", "nisan-hr"], ["--channel", "Channel 7"]):
        bad = tmp_path / "bad"
        assert main(["wheel", "decode", str(DATA / "4b11-running.csv"), "--wheel", "36-2-1",
                     "--out", str(bad)] + argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("fpem: error: ") and err.count("\n") == 1 and not bad.exists()


def test_wheel_list(capsys):
    assert main(["wheel", "list"]) == 0
    out = capsys.readouterr().out
    for name in ("12-1", "36-1", "36-2", "60-2", "8-1", "36-2-1", "36-2-1-1", "36-2-2-2",
                 "nissan-hr", "honda-k-12+1"):
        assert f"\n{name} " in "\n" + out


def test_misfire_on_a_real_capture(tmp_path, capsys):
    """Item 6: the misfire monitor takes a real capture with any wheel and an engine."""
    capture = str(DATA / "nissan-HR12DDR-with-spark-plugs.csv")
    out = tmp_path / "m"
    assert main(["misfire", "--engine", "inline3", "--edges", capture, "--wheel", "nissan-hr",
                 "--tdc-deg", "0", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "no cam signal" in captured.err            # the 720 deg phase is assumed
    data = json.loads((out / "misfires.json").read_text())
    assert set(data["per_cylinder"]) == {"1", "2", "3"} and data["info"]["tdc_deg"] == 0.0
    assert sum(v["firings"] for v in data["per_cylinder"].values()) == len(data["index"])
    # a preset wheel without the TDC angle: bad input
    assert main(["misfire", "--engine", "inline3", "--edges", capture, "--wheel", "nissan-hr",
                 "--out", str(tmp_path / "n")]) == 2
    assert "--tdc-deg" in capsys.readouterr().err


def test_4b11_cam_gives_the_cycle_phase(tmp_path):
    """The 4B11's Channel 1 is a half-moon cam: high for 360 deg of the 720 deg cycle.  With
    it in the wheel file the revolution of every tooth is fixed: a capture cut one
    revolution later decodes to the same cycle angles (without the cam, 360 deg off)."""
    from fpem.measurements.wheel.command import cam_changes
    from fpem.measurements.wheel.pattern import PRESETS
    from fpem.measurements.wheel.readers import Capture, read_capture
    from fpem.measurements.wheel.robust import decode_robust
    cap = read_capture(DATA / "4b11-running.csv", cam_channel="Channel 1")
    plain = decode_robust(cap, PRESETS["36-2-1"])
    # observed: the cam falls at cycle angle 250 and rises at 610 (of the decoded phase)
    assert cam_changes(plain.angle_deg, cap, plain.accepted) == [[250.0, 0], [610.0, 1]]
    f = tmp_path / "4b11.toml"
    f.write_text(PRESETS["36-2-1"].to_toml() + "cam_deg = [610, 970]\n")
    from fpem.measurements.wheel.pattern import resolve_wheel
    wheel = resolve_wheel(str(f))
    full = decode_robust(cap, wheel)
    assert full.phase == "cam" and full.info["cam_mismatch_rows"] == []
    k = 40                                        # more than one revolution (33 teeth) later
    cut = Capture(time=cap.time[k:], row=cap.row[k:], cam=cap.cam[k:], rejected_pulses=0,
                  source="cut", channel=cap.channel, cam_channel=cap.cam_channel)
    later = decode_robust(cut, wheel)
    # angles are sums of whole multiples of 10 deg: any difference would be 360 deg
    np.testing.assert_allclose(np.mod(later.angle_deg, 720.0), np.mod(full.angle_deg[k:], 720.0),
                               atol=1e-9)
    blind = decode_robust(Capture(time=cut.time, row=cut.row, cam=None, rejected_pulses=0,
                                  source="cut", channel=cap.channel), wheel)
    d = np.mod(blind.angle_deg - full.angle_deg[k:], 720.0)
    np.testing.assert_allclose(d, 360.0, atol=1e-9)   # same wheel angle, other revolution


def _whole_microseconds(cap):
    """The capture as rusEFI's replay sees it: every time truncated to a whole microsecond
    (``unit_tests/logicdata_csv_reader.cpp``: ``setTimeAndInvokeEventsUs(1'000'000 * t)``)."""
    import dataclasses
    cut = lambda t: np.floor(np.asarray(t) * 1e6) / 1e6
    return dataclasses.replace(cap, time=cut(cap.time), cam_rises=cut(cap.cam_rises))


def test_nb2_final_rpm_876_and_vvt_4_2627():
    """rusEFI's realCrankingNB2.normalCranking on the same capture (the Miata NB 4+1 crank,
    numbered by its cam; ``alwaysInstantRpm``): the final rpm rounds to 876 and the VVT
    position is 4.2627 +- 1e-4 deg (its own tolerance).  Both decoders give both on whole
    microseconds, as rusEFI replays the file; on the file's own times the VVT position is
    4.2664, 0.0037 deg off: the truncation at 876 rpm (1 us = 0.0053 deg)."""
    from fpem.measurements.wheel.analysis import cam_phase
    from fpem.measurements.wheel.controller import decode_controller
    from fpem.measurements.wheel.pattern import PRESETS
    from fpem.measurements.wheel.readers import read_capture
    from fpem.measurements.wheel.robust import decode_robust
    wheel = PRESETS["miata-nb"]
    cap = read_capture(DATA / "nb2-cranking-good.csv", cam_channel="cam")
    for c, vvt in ((_whole_microseconds(cap), 4.2627), (cap, 4.2664)):
        for decode in (decode_controller, decode_robust):
            d = decode(c, wheel)
            assert d.phase == "cam" and round(d.final_rpm()) == 876
            sync = [p for p in cam_phase(d) if p["edge_deg"] == wheel.cam_deg[0]]
            assert sync[-1]["time"] == pytest.approx(c.cam_rises[-1], abs=0.0)
            assert sync[-1]["deg"] == pytest.approx(vvt, abs=1e-4), decode.__name__
    assert d.errors == [] and d.info["cam_mismatched_teeth"] == 0     # the robust decoder


def test_fpem_wheel_decode_reports_the_cam_phase(tmp_path):
    """decode.json's ``cam_phase``: every rising cam edge the teeth place, with the wheel's
    nominal edge and the phase against it.  The NB2's single edge, 44 times: within 25 deg
    of nominal throughout (while cranking the instant rpm extrapolates across the
    compressions' speed swings: -23 to +18 deg), 4-8 deg in the last of it (the 876 rpm of
    the end), the last 4.2664 (the file's times; 4.2627 on whole microseconds, above)."""
    assert main(["wheel", "decode", str(DATA / "nb2-cranking-good.csv"), "--wheel",
                 "miata-nb", "--cam-channel", "cam", "--out", str(tmp_path / "nb2")]) == 0
    out = json.loads((tmp_path / "nb2" / "decode.json").read_text())
    assert out["wheel_check"]["fits"] is True
    phase = out["cam_phase"]
    assert {p["edge_deg"] for p in phase} == {163.0, 482.0, 523.0}
    single = [p["deg"] for p in phase if p["edge_deg"] == 163.0]
    assert len(single) == 44 and single[-1] == pytest.approx(4.2664, abs=1e-4)
    assert max(map(abs, single)) < 25.0 and all(4.0 < x < 8.0 for x in single[-9:])


def test_6g75_without_plugs_final_rpm_144_73(decoded):
    """rusEFI's real6g75without.real: the rpm at the end is 144.73 +- 0.1, the 720 deg before
    the last synchronisation (its test engine's rpm, computed at every sync over the cycle
    before it: 120 / (t_last - t_two_syncs_before)).  Both decoders synchronise on the same
    teeth and give 144.73; the controller's last cycle rpm is that cycle.  The instant rpm
    at the last tooth, 59.7, is the engine coming to rest."""
    ctrl, robust = decoded["6g75-without-spark-crank.csv"]
    for d in (ctrl, robust):
        t = [s["time"] for s in d.syncs]
        assert 120.0 / (t[-1] - t[-3]) == pytest.approx(144.73, abs=0.1)
        assert d.errors == [] and d.capture.rejected_pulses == 0
    assert ctrl.cycle_rpm[-1]["rpm"] == pytest.approx(144.73, abs=0.1)
    assert ctrl.final_rpm() == pytest.approx(59.7, abs=0.1)
    assert disagreement(ctrl, robust)["different_tooth"] == 0
