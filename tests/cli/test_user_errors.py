"""What a new user trips on, checked the way the user met it: a stalled engine, a speed out
of reach, an --out that cannot be written, Ctrl-C at any moment, a full disk on standard
output, a key that cannot be identified, a sweep too large to run: one line, the right exit
status, no traceback, the previous outputs intact."""

import os
import re
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

from fpem.cli import main
from fpem.errors import UsageError
from fpem.sweep import runner as sweep_runner

from shipped_paths import ENGINES_DIR, ROOT

I4 = str(ENGINES_DIR / "thesis_i4.toml")
#: The console script as pip writes it (``[project.scripts] fpem = "fpem_entry:main"``).
CONSOLE_SCRIPT = "import sys; from fpem_entry import main; sys.exit(main())"


def _fpem(*argv, **kw):
    """``fpem ARGV`` as a user runs it: a new process through the console script."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", CONSOLE_SCRIPT, *argv], env=env,
                            stderr=subprocess.PIPE, text=True, **kw)


def _importing(proc, timeout: float = 60.0) -> None:
    """Wait until ``proc`` maps numpy: fpem's imports are under way, the console script's
    handler installed.  (An interrupt in the interpreter's own start, before any code of
    fpem runs, is Python's: ``Fatal Python error: init_import_site``.)"""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if "numpy" in Path(f"/proc/{proc.pid}/maps").read_text():
                return
        except OSError:
            pass
        time.sleep(0.005)
    raise AssertionError("the command did not start importing")


def _one_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("fpem: error:")]
    assert len(lines) == 1, err
    return lines[0]


# --------------------------------------------------------------------------- Ctrl-C

def test_ctrl_c_at_any_moment_stops_with_130_and_keeps_the_report(tmp_path):
    """SIGINT 0-4 s after ``fpem validate --quick`` began importing numpy (fpem's imports,
    numba's, the checks): before, 0.2 s gave a KeyboardInterrupt traceback and 0.5 s was
    swallowed, the run went on and replaced the report."""
    out = tmp_path / "report"
    out.mkdir()
    (out / "report.md").write_text("the previous report\n")
    for delay in (0.0, 0.3, 1.0, 2.0, 4.0):
        proc = _fpem("validate", "--quick", "--out", str(out), stdout=subprocess.DEVNULL)
        _importing(proc)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, (delay, err)
        assert err.splitlines()[-1] == "fpem: interrupted", (delay, err)
        assert "Traceback" not in err and "Error" not in err, (delay, err)
        assert (out / "report.md").read_text() == "the previous report\n", delay
        assert sorted(p.name for p in out.iterdir()) == ["report.md"], delay
        # no temporary folder left beside it
        assert sorted(p.name for p in tmp_path.iterdir()) == ["report"], delay


def test_an_interrupt_swallowed_on_the_way_still_stops_the_run(tmp_path, capsys, monkeypatch):
    """A library that catches the KeyboardInterrupt (what happened at 0.5 s): the report is
    not replaced and the command exits 130 all the same."""
    from fpem.engine.scenarios import registry

    def swallowing(engine, folder, progress):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)          # the handler runs here and raises
        except KeyboardInterrupt:
            pass                      # ... and the library swallows it
        (folder / "new.txt").write_text("x")
        return {}
    monkeypatch.setitem(registry.SCENARIOS, "swallow", registry.Scenario(
        "swallow", "t", "1", "d", swallowing))
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    assert main(["simulate", "--scenario", "swallow", "--out", str(out)]) == 130
    assert capsys.readouterr().err.splitlines()[-1] == "fpem: interrupted"
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# --------------------------------------------------------------------------- runs

def test_a_stalling_engine_says_when_and_what_to_change(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "kept.txt").write_text("x")
    code = main(["simulate", "--scenario", "misfire-persistent", "--engine", "flat_twin",
                 "--out", str(out)])
    line = _one_line(capsys.readouterr().err)
    assert code == 1                       # the input was fine; the run could not finish
    assert re.search(r"misfire-persistent: flat-twin stalled at t = \d\.\d{3} s \(the crank "
                     r"speed fell below 2 rad/s\)", line), line
    assert "[crankshaft] inertia" in line and "crank inertia 0.05 kg m^2" in line, line
    assert f"{out} is unchanged" in line
    assert sorted(p.name for p in out.iterdir()) == ["kept.txt"]


def test_a_speed_out_of_reach_says_what_can_be_reached(tmp_path, capsys):
    assert main(["steady", "--speed", "1e6"]) == 1
    err = capsys.readouterr().err
    assert "f(a) and f(b)" not in err and "Traceback" not in err
    assert "above intake.max_speed = 650 rad/s" in err and "wide-open throttle" in err, err
    # a 2 m bore: the throttle cannot feed it; the speed it reaches is stated
    text = Path(I4).read_text().replace("bore = 0.0635466 ", "bore = 2.0 ")
    assert text != Path(I4).read_text()
    big = tmp_path / "big_bore.toml"
    big.write_text(text)
    assert main(["steady", "--engine", str(big), "--speed", "100"]) == 1
    err = capsys.readouterr().err
    assert "f(a) and f(b)" not in err
    assert "it reaches at most" in err and "at wide-open throttle (90 deg)" in err, err


def test_standard_output_on_a_full_disk_is_one_line(tmp_path):
    for argv in (["engines"], ["steady", "--speed", "100", "150", "--table"]):
        with open("/dev/full", "w") as full:
            proc = _fpem(*argv, stdout=full)
            _, err = proc.communicate(timeout=300)
        line = _one_line(err)
        assert proc.returncode == 1, err
        assert line == "fpem: error: cannot write to standard output: No space left on device"


@pytest.mark.parametrize("command", [
    ["sweep", "--param", "rod.length=0.13:0.16:2", "--steady", "150", "--workers", "1"],
    ["fmu", "--engine", "thesis_i4"],
])
def test_sweep_and_fmu_check_out_before_the_work(tmp_path, capsys, command):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    target = blocker / ("x.fmu" if command[0] == "fmu" else "sweep")
    wall = time.perf_counter()
    code = main([*command, "--out", str(target)])
    err = capsys.readouterr().err
    line = _one_line(err)
    assert code == 2
    assert line == f"fpem: error: --out {target}: {blocker} is not a folder", line
    assert "variants done" not in err and "building" not in err      # nothing ran
    assert time.perf_counter() - wall < 5.0     # a variant alone takes 3-4 s here


def test_identify_lists_what_can_be_identified(capsys):
    code = main(["identify", "--log", "no-such-log.csv", "--parameters", "rod.length"])
    line = _one_line(capsys.readouterr().err)
    assert code == 2
    assert "is not a key" not in line
    assert "'rod.length' cannot be identified" in line and "measured, not fitted" in line
    for name in ("intake.{", "discharge_coefficient", "friction.{a0, a1, a2, a3, a4",
                 "combustion.{"):
        assert name in line, line
    main(["identify", "--log", "no-such-log.csv", "--parameters", "friction.a9"])
    assert "did you mean friction.a4?" in capsys.readouterr().err


def test_a_sweep_too_large_is_refused_before_anything_is_made(tmp_path, capsys):
    """``--param rod.length=0.13:0.16:100000000`` reached 10 GB in 32 s, saying nothing."""
    tracemalloc.start()
    wall = time.perf_counter()
    code = main(["sweep", "--param", "rod.length=0.13:0.16:100000000", "--steady", "150",
                 "--out", str(tmp_path / "sweep")])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    line = _one_line(capsys.readouterr().err)
    assert code == 2
    assert line.startswith("fpem: error: sweep: 100000000 variants, about 410 GB of memory "
                           "and "), line
    assert "--force" in line
    assert peak < 50e6 and time.perf_counter() - wall < 10.0     # nothing was allocated
    assert not (tmp_path / "sweep").exists()


def test_the_sweep_size_is_stated_and_force_lets_it_start():
    line = sweep_runner.check_size(12, "steady", 2)
    assert line == "12 variants, about 49.2 kB of memory and 18 s on 2 processes"
    with pytest.raises(UsageError, match="longer than 24 h"):
        sweep_runner.check_size(100_000, "steady", 2)         # 42 h, 410 MB
    assert "1.74 days" in sweep_runner.check_size(100_000, "steady", 2, force=True)


def test_json_numbers_carry_no_float_noise(capsys):
    """``"load_torque": 15.000000000000194`` became 15.0; every float keeps 12 digits."""
    import json
    import re

    from fpem.outputs import json_text
    assert json_text({"a": 15.000000000000194, "b": [0.1 + 0.2], "c": float("nan")},
                     allow_nan=True) == '{"a": 15.0, "b": [0.3], "c": NaN}'
    import numpy as np
    assert json.loads(json_text({"x": np.float64(1 / 3), "y": np.arange(2)})) == \
        {"x": 0.333333333333, "y": [0, 1]}
    assert main(["steady", "--speed", "100"]) == 0
    text = capsys.readouterr().out
    assert json.loads(text)["load_torque"] == 16.0
    digits = [len(re.sub(r"[-.]|e.*", "", m).lstrip("0")) for m in
              re.findall(r"-?\d+\.\d+(?:e[-+]?\d+)?", text)]
    assert digits and max(digits) <= 12, text


def test_the_console_script_is_the_one_these_tests_run():
    import tomllib
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert config["project"]["scripts"]["fpem"] == "fpem_entry:main"


@pytest.mark.parametrize("period", ["0", "-0.1", "nan", "20"])
def test_a_log_period_out_of_range_is_refused(period, tmp_path, capsys):
    """``fpem simulate --log-period``: seconds per polling round, above 0 and at most 10;
    refused before the scenario runs (exit 2, one line naming the option)."""
    code = main(["simulate", "--scenario", "square-wave", "--log-period", period,
                 "--out", str(tmp_path / "sw")])
    err = capsys.readouterr().err
    assert code == 2 and "--log-period" in err and "Traceback" not in err
    assert not (tmp_path / "sw").exists()


@pytest.mark.parametrize("argv, said", [
    (["steady", "--sped", "75"], "fpem steady: unknown option --sped (did you mean --speed?)"),
    (["steady", "--speed", "75", "--tabel"], "unknown option --tabel (did you mean --table?)"),
    (["cranking", "fit", "x.csv", "--wheeel", "36-1"],
     "fpem cranking fit: unknown option --wheeel (did you mean --wheel?)"),
    (["validate", "--quik"], "unknown option --quik (did you mean --quick?)"),
])
def test_a_misspelt_option_is_named(argv, said, capsys):
    """argparse names a missing required option first, so ``fpem steady --sped 75`` said
    only that --speed is required; the misspelt option is named now, with the nearest one,
    before any work (exit 2)."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1


def test_an_abbreviated_option_still_works(capsys):
    assert main(["steady", "--spe", "75"]) == 0           # argparse's abbreviation
    assert "unknown option" not in capsys.readouterr().err
