"""Wheel definitions, capture readers and the issue-26 checks of fpem misfire and the logs."""

import json

import numpy as np
import pytest

from fpem.cli import main
from fpem.errors import UsageError
from fpem.measurements.logs import read_log
from fpem.measurements.sensor import Wheel as NMWheel, read_edges, synchronise, tooth_edges
from fpem.measurements.sensor import write_edges
from fpem.measurements.wheel.pattern import PRESETS, Wheel, resolve_wheel
from fpem.measurements.wheel.readers import read_capture


def test_sync_windows_derived_from_the_pattern():
    # rusEFI's hand-set windows for these wheels: 8-1 1.5-2.5; 36-2-1 and 36-2-1-1 3 x
    # (0.75-1.25) then 0.75-1.25 (bounds are products of exact binary fractions: 1e-12)
    assert PRESETS["8-1"].sync_rule().low == pytest.approx((1.5, 0.75), abs=1e-12)
    assert PRESETS["36-2-1"].sync_rule().high == pytest.approx((3.75, 1.25), abs=1e-12)
    rule = PRESETS["honda-k-12+1"].sync_rule()
    assert rule.tooth == 1 and rule.nominal == pytest.approx((2.0, 1 / 3), abs=1e-12)
    # the Nissan HR's two 30 deg gaps are told apart only 10 intervals back
    assert len(PRESETS["nissan-hr"].sync_rule().low) == 10
    with pytest.raises(ValueError, match="cam"):
        Wheel("even", tuple(range(0, 360, 30))).sync_rule()


def test_wheel_specs(tmp_path):
    assert resolve_wheel("60-2").n_teeth == 58
    f = tmp_path / "w.toml"
    f.write_text("teeth_deg = [5, 50, 95, 140, 185, 230, 275]\ntdc_deg = 10\n")
    w = resolve_wheel(str(f))
    assert w.teeth_deg[0] == 0.0 and w.tdc_deg == 10.0 and w.n_teeth == 7
    f.write_text("teeth = [1, 2]\n")
    with pytest.raises(UsageError, match=r"w.toml: unknown key 'teeth'"):
        resolve_wheel(str(f))
    with pytest.raises(UsageError, match="did you mean 'nissan-hr'"):
        resolve_wheel("nisan-hr")


def test_reader_rejects_glitches_and_names_rows(tmp_path):
    rows = ["Time[s], Channel 0"]
    t = 0.0
    for k in range(40):
        rows += [f"{t:.6f}, 1", f"{t + 0.002:.6f}, 0"]
        if k == 10:
            rows += [f"{t + 0.003:.6f}, 1", f"{t + 0.003002:.6f}, 0"]   # a 2 us glitch
        t += 0.005
    f = tmp_path / "c.csv"
    f.write_text("\n".join(rows) + "\n")
    cap = read_capture(f)
    assert cap.time.size == 40 and cap.rejected_pulses == 1
    assert read_capture(f, min_pulse=1e-6).time.size == 41
    rows[4] = rows[4].split(",")[0] + ", 2"
    f.write_text("\n".join(rows) + "\n")
    with pytest.raises(UsageError, match=r"c.csv: row 4, column 'Channel 0': a level must"):
        read_capture(f)
    with pytest.raises(UsageError, match="did you mean 'Channel 0'"):
        read_capture(f, channel="Chanel 0")


def _edges(tmp_path, engine_name="thesis-i4"):
    theta = np.linspace(0.3, 0.3 + 12 * np.pi, 20001)     # 6 revolutions, 4 % ripple
    dtd = 1.0 / (80.0 * (1.0 + 0.04 * np.sin(2.0 * theta)))
    t = np.concatenate([[0.0], np.cumsum(0.5 * (dtd[1:] + dtd[:-1]) * np.diff(theta))])
    wheel = NMWheel.parse("12-1", 90.0)
    path = tmp_path / "edges.csv"
    write_edges(path, tooth_edges(wheel, t, theta))
    (tmp_path / "edges.json").write_text(json.dumps({"engine": engine_name}))
    return path


def test_wrong_gap_deg_is_a_gap_error(tmp_path):
    edges = read_edges(_edges(tmp_path))
    with pytest.raises(UsageError, match=r"--gap-deg 150 does not fit .* tooth 1 between "
                                         r"90 and 120 deg"):
        synchronise(edges, NMWheel.parse("12-1", 150.0))
    assert synchronise(edges, NMWheel.parse("12-1", 90.0)).tooth[0] == 1


def test_misfire_warns_about_another_engine(tmp_path, capsys):
    path = _edges(tmp_path, engine_name="thesis-i4")
    main(["misfire", "--engine", "v6_60", "--edges", str(path), "--wheel", "12-1",
          "--gap-deg", "90", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert "records the engine 'thesis-i4'" in err and "v6" in err
    main(["misfire", "--engine", "thesis_i4", "--edges", str(path), "--wheel", "12-1",
          "--gap-deg", "90", "--out", str(tmp_path / "o2")])
    assert "warning" not in capsys.readouterr().err


def test_log_rpm_column_and_renamed_channel(tmp_path):
    f = tmp_path / "log.csv"
    t = np.arange(0, 3, 0.1)
    body = "\n".join(f"{x:.2f},10,30000,{750 + x:.1f},0,10" for x in t)
    f.write_text("t,throttle_deg,manifold_pressure,crank_speed,load_torque,spark_advance_deg\n"
                 + body + "\n")
    assert read_log(f).duration > 2                     # below the generic 1200 rad/s bound
    with pytest.raises(UsageError, match=r"row 2, channel crank_speed: 750 rad/s is above "
                                         r"the engine's highest speed 650 rad/s: is it an rpm"):
        read_log(f, max_speed=650.0)
    f.write_text("t,throttle_deg,manifold_pressure,crank_sped,load_torque,spark_advance_deg\n"
                 + body + "\n")
    with pytest.raises(UsageError, match="did you mean 'crank_sped' for crank_speed"):
        read_log(f)
