"""The ``fpem simulate`` scenarios: registry, command line end to end, bad input."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from fpem import cli
from fpem.engine import scenarios

ROOT = Path(__file__).resolve().parents[2]
I4 = ROOT / "models" / "engines" / "thesis_i4.toml"


def test_registry():
    names = list(scenarios.SCENARIOS)
    for expected in ("square-wave", "staircase", "large-steps", "fluctuation",
                     "design-variation", "misfire-persistent", "misfire-single",
                     "misfire-consecutive", "fpem-vs-mvem"):
        assert expected in names
    for s in scenarios.SCENARIOS.values():
        assert s.title and s.description and callable(s.run)
        # a scenario beyond the thesis (idle-speed-control) names no figure, only then
        assert s.figures or s.name == "idle-speed-control"


def test_list_prints_each_scenario_with_a_one_line_description(capsys):
    assert cli.main(["simulate", "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == list(scenarios.SCENARIOS)
    for line, s in zip(out, scenarios.SCENARIOS.values()):
        assert s.title in line and s.figures in line and "thesis" in line
        assert "none" not in line and "(thesis )" not in line


@pytest.mark.parametrize("typo, meant", [("misfire_single", "misfire-single"),
                                         ("fluctuatoin", "fluctuation"),
                                         ("Square-Wave", "square-wave")])
def test_a_mistyped_scenario_gets_a_did_you_mean(capsys, typo, meant):
    assert cli.main(["simulate", "--scenario", typo]) == 2
    err = capsys.readouterr().err
    assert f"did you mean '{meant}'?" in err and err.count("\n") == 1


def test_unknown_scenario_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["simulate", "--scenario", "no-such", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no-such" in err and "misfire-single" in err        # lists the valid names
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_the_scenario_may_be_given_without_its_option(tmp_path, capsys):
    """``fpem simulate square-wave`` failed with argparse's "unrecognized arguments:
    square-wave" (found by trying a user's mistake); the name is now taken as
    ``--scenario``'s, with the same checks, and two different names are refused."""
    out = tmp_path / "fluct"
    assert cli.main(["simulate", "fluctuation", "--out", str(out)]) == 0
    assert (out / "summary.json").is_file()
    capsys.readouterr()
    assert cli.main(["simulate", "fluctuatoin"]) == 2
    assert "did you mean 'fluctuation'?" in capsys.readouterr().err
    assert cli.main(["simulate", "fluctuation", "--scenario", "staircase"]) == 2
    err = capsys.readouterr().err
    assert "two scenarios given" in err and "staircase" in err
    assert cli.main(["simulate", "fluctuation", "--scenario", "fluctuation", "--out",
                     str(out)]) == 0


def test_step_deg_sets_every_grid_run_of_the_scenario(tmp_path, capsys):
    """``--step-deg`` (issue 23: a user who picks a coarser grid, with ``--grid-error``
    saying what it costs) replaces each run's own step (fluctuation's 0.5 deg here); the
    summary says which was asked; a step that does not divide 720 exits 2 and writes
    nothing."""
    out = tmp_path / "fl"
    assert cli.main(["simulate", "fluctuation", "--step-deg", "6", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["step_deg"] == 6.0 and summary["run"]["step_deg"] == 6.0
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert cli.main(["simulate", "fluctuation", "--step-deg", "7", "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fpem: error: --step-deg: 7.0 must divide 720")
    assert not bad.exists()
    with pytest.raises(ValueError, match="step_deg"):
        scenarios.run_scenario("fluctuation", out_dir=bad, step_deg=7.0)
    assert not bad.exists()
    # without it, each run keeps its own step, and the summary says none was asked
    default = tmp_path / "default"
    assert cli.main(["simulate", "fluctuation", "--out", str(default)]) == 0
    summary = json.loads((default / "summary.json").read_text(encoding="utf-8"))
    assert summary["step_deg"] is None and summary["run"]["step_deg"] == 0.5


def test_missing_scenario_argument(capsys):
    assert cli.main(["simulate"]) == 2
    assert "--scenario" in capsys.readouterr().err


def test_engine_that_cannot_reach_the_speeds_writes_nothing(tmp_path, capsys):
    """A throttle range too small for idle speed: clear error, exit 2, no folder."""
    text = I4.read_text(encoding="utf-8")
    assert "throttle_max_deg = 90.0" in text
    bad = tmp_path / "small_throttle.toml"
    # without the overrun positioner, whose angles would not fit the 3 deg range (an error
    # of its own, tested in test_positioner.py)
    text = "\n".join(line for line in text.splitlines()
                     if "positioner_" not in line)
    bad.write_text(text.replace("throttle_max_deg = 90.0", "throttle_max_deg = 3.0"),
                   encoding="utf-8")
    out = tmp_path / "reports" / "simulate" / "out"
    assert cli.main(["simulate", "--scenario", "misfire-single", "--engine", str(bad),
                     "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "throttle" in err and "75" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small_throttle.toml"]


def test_bad_engine_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = 1\nname = 'x'\n", encoding="utf-8")
    assert cli.main(["simulate", "--scenario", "misfire-single", "--engine", str(bad),
                     "--out", str(tmp_path / "o")]) == 2
    assert "bad.toml" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_scenario_end_to_end(tmp_path, capsys):
    out = tmp_path / "misfire"
    assert cli.main(["simulate", "--scenario", "misfire-single", "--engine", str(I4),
                     "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    files = sorted(p.name for p in out.iterdir())
    # log.csv (OBD-like log) and edges.csv/edges.json (12-1 wheel): fpem.measurements
    assert files == ["edges.csv", "edges.json", "log.csv", "misfire_single.png",
                     "summary.json", "traces.csv"]
    assert all(f"wrote {out / f}" in printed for f in files)
    assert (out / "misfire_single.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing left beside the folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["misfire"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "misfire-single" and summary["misfire_events"] == 1
    drop = summary["speed_drop_per_misfire"][0]
    assert drop > 5.0 * summary["largest_other_change"]
    with open(out / "traces.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    for col in ("time_s", "crank_angle_rad", "speed_rad_s", "manifold_pressure_pa",
                "throttle_deg", "cylinder_pressure_1_pa", "piston_force_4_n",
                "rod_tension_1_n", "piston_position_2_m", "fired_1"):
        assert col in head
    data = np.array(rows[1:], dtype=float)
    t = data[:, head.index("time_s")]
    assert np.all(np.diff(t) > 0) and t[-1] == pytest.approx(5.0, abs=0.01)
    assert np.count_nonzero(np.diff(data[:, head.index("fired_1")]) != 0) == 2
    # the run goes on until the engine has recovered: the summary says when, and the traces
    # agree: the speed averaged over the last 720 deg of the run is back at its level before
    # the misfire (within the band, 0.5 rad/s), and the run goes on past the recovery
    back, before = summary["recovered_at"], summary["speed_before"]
    assert back is not None and summary["misfire_time"] < back < t[-1] - 0.3
    theta = data[:, head.index("crank_angle_rad")]
    t_cycle = np.interp(theta[-1] - 4 * np.pi, theta, t)
    last_mean = 4 * np.pi / (t[-1] - t_cycle)
    # the band of the recovery, plus the CSV's 9 significant digits (far below it)
    assert abs(last_mean - before) < summary["recovery_band"]
    assert summary["cycle_mean_dip"] > 3.0 * summary["recovery_band"]   # a real dip first
    # a second run replaces the folder whole
    (out / "stale.txt").write_text("x")
    assert cli.main(["simulate", "--scenario", "misfire-single", "--out", str(out)]) == 0
    assert not (out / "stale.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["misfire"]


def test_run_scenario_unknown_name():
    with pytest.raises(KeyError, match="valid"):
        scenarios.run_scenario("nope")


def test_failed_replace_puts_the_old_folder_back(tmp_path, monkeypatch):
    """Regression: when the new folder could not take the old one's place, the old one was
    left renamed to a hidden name and ``DIR`` was gone; now it is put back whole."""
    fake = scenarios.Scenario("fake", "t", "-", "d", lambda engine, folder, progress: {})
    monkeypatch.setitem(scenarios.SCENARIOS, "fake", fake)
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("x")
    real_rename = Path.rename

    def rename(self, target):
        if self.name.endswith(".tmp") and ".old-" not in self.name:   # the new folder
            raise OSError("simulated failure")
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", rename)
    with pytest.raises(OSError, match="simulated"):
        scenarios.run_scenario("fake", I4, out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_fluctuation_on_a_single_cylinder(tmp_path):
    """Regression: the per-piston panel indexed pistons 1-4 and failed with an IndexError on
    thesis_lumped; the run also ended before its two cycles."""
    out = tmp_path / "fl"
    summary = scenarios.run_scenario("fluctuation", ROOT / "models" / "engines" /
                                     "thesis_lumped.toml", out, progress=False)
    assert (out / "fluctuation.png").is_file() and (out / "cylinder_pressure.png").is_file()
    assert summary["speed_fluctuation_peak_to_peak"] > 0.0


def test_coincident_traces_are_grouped_and_labelled():
    """Pistons 1/4 and 2/3 of the inline four move together: one line each, labelled so."""
    import fpem
    from fpem.engine.scenarios.plots import coincident_groups, group_label
    engine = fpem.load_engine(I4)
    theta = np.linspace(0.0, 4 * np.pi, 400)
    pos = np.asarray(fpem.kinematics(engine, theta).piston_position)
    groups = coincident_groups(pos, 1e-9 * np.abs(pos).max())
    assert groups == [[0, 3], [1, 2]]
    assert group_label("piston", groups[0]) == "pistons 1 and 4 (lines coincide)"
    assert group_label("cylinder", [2]) == "cylinder 3"
    assert coincident_groups(pos[:, [0, 1]], 1e-9) == [[0], [1]]


def test_firing_labels_sit_above_the_traces_and_apart():
    """The cylinder numbers of the firing marks are drawn in a row above the axes (never on
    a trace) and do not overlap one another, a misfire label included."""
    from types import SimpleNamespace
    from fpem.engine.scenarios.plots import _mark_firings, _plt
    plt = _plt()
    interval = np.pi                                     # an I4: a firing every 180 deg
    t = np.arange(24) * 0.01
    cyl = np.tile([1, 3, 4, 2], 6)
    burnt = np.ones(24, bool)
    burnt[8] = False
    r = SimpleNamespace(time=t, crank_angle=t / 0.01 * interval,
                        firing_events=lambda: (t, cyl, burnt))
    fig, ax = plt.subplots(figsize=(9, 3))
    x = np.linspace(0, 23 * 180, 500)
    ax.plot(x, np.cos(np.radians(x)))
    ax.set_xlim(0, 23 * 180)
    ax.set_title("speed")
    _mark_firings(ax, r, 0.0, r.crank_angle[-1])
    fig.tight_layout()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    top = ax.get_window_extent(renderer).y1
    boxes = [text.get_window_extent(renderer) for text in ax.texts]
    assert len(boxes) == 24
    assert all(b.y0 >= top - 0.5 for b in boxes)          # above the data area
    boxes.sort(key=lambda b: b.x0)
    assert all(a.x1 <= b.x0 for a, b in zip(boxes, boxes[1:]))    # apart
    title = ax.title.get_window_extent(renderer)
    assert all(b.y1 <= title.y0 + 0.5 for b in boxes)       # below the title
    plt.close(fig)
