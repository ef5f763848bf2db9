"""The command line as a whole: --version, ``fpem engines``, engine names, any cwd.

The sub-commands' own behaviour is tested beside their modules (tests/validation, ...).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

import fpem
from fpem.cli import main
from shipped_paths import ENGINE_FILES, ENGINES_DIR, ROOT


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"fpem {fpem.__version__}\n"


def test_engines_lists_names_and_titles(capsys):
    assert main(["engines"]) == 0
    listed = [line.split(None, 1) for line in capsys.readouterr().out.splitlines()]
    expected = [[p.stem, tomllib.loads(p.read_text(encoding="utf-8"))["title"]]
                for p in ENGINE_FILES]
    assert listed == expected


def test_engines_paths(capsys):
    assert main(["engines", "--paths"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()]
    assert rows == [[p.stem, str(p)] for p in ENGINE_FILES]


def test_named_engine_from_another_cwd(tmp_path, monkeypatch, capsys):
    """``fpem generate NAME`` from a folder outside the checkout writes ./models/urdf and
    ./models/mjcf there: the committed files, byte for byte."""
    monkeypatch.chdir(tmp_path)
    assert main(["generate", "single_offset"]) == 0
    printed = capsys.readouterr().out.splitlines()
    for sub, name in (("urdf", "single_offset.urdf"), ("mjcf", "single_offset.xml")):
        assert f"wrote {Path('models') / sub / name}" in printed
        written = tmp_path / "models" / sub / name
        assert written.read_bytes() == (ROOT / "models" / sub / name).read_bytes()
    assert main(["derive", "single_offset", "--out", "derived.txt"]) == 0
    assert "single-offset" in (tmp_path / "derived.txt").read_text(encoding="utf-8")


def test_a_file_named_like_an_engine_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("thesis_i4").write_bytes((ENGINES_DIR / "single_offset.toml").read_bytes())
    assert main(["generate", "thesis_i4", "--out", "out"]) == 0
    assert "engine 'single-offset'" in (tmp_path / "out" / "thesis_i4.urdf").read_text()


@pytest.mark.parametrize("argv", [
    ["validate", "--engine", "thesis_i5"],
    ["simulate", "--scenario", "misfire-single", "--engine", "thesis_i5"],
    ["generate", "thesis_i5"],
    ["derive", "thesis_i5"],
    ["fmu", "--engine", "thesis_i5"],
    ["misfire", "--engine", "thesis_i5", "--edges", "e.csv", "--wheel", "12-1", "--gap-deg", "0"],
    ["identify", "--engine", "thesis_i5", "--log", "tuning.csv"],
    ["sweep", "--engine", "thesis_i5", "--param", "rod.length=0.14:0.15:2", "--steady", "150"],
    ["steady", "--engine", "thesis_i5", "--speed", "150"],
])
def test_unknown_engine_name_exits_2_with_a_suggestion(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("fpem: error: thesis_i5: no such engine file")
    assert "did you mean 'thesis_i4'?" in err and "v6_60" in err
    assert not any(tmp_path.iterdir())          # nothing written


def test_steady_takes_a_shipped_name(tmp_path, monkeypatch, capsys):
    """``fpem steady`` resolves engine names as every other command does (it used to read
    the name as a file name)."""
    import json
    monkeypatch.chdir(tmp_path)
    assert main(["steady", "--engine", "thesis_i4", "--speed", "150"]) == 0
    by_name = json.loads(capsys.readouterr().out)
    assert main(["steady", "--engine", str(ENGINES_DIR / "thesis_i4.toml"), "--speed", "150"]) == 0
    assert json.loads(capsys.readouterr().out) == by_name


def test_generate_into_a_file_is_bad_input(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("", encoding="utf-8")
    assert main(["generate", "thesis_i4", "--out", str(blocker)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fpem: error: ") and str(blocker) in err and err.count("\n") == 1


def test_engines_name_prints_the_firing_table(capsys):
    """``fpem engines NAME``: each cylinder's throw, bank, TDCs, firing angle and interval."""
    assert main(["engines", "v6_60"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("v6_60: ")
    assert "firing order 1-2-3-4-5-6; intervals 120 / 120 / 120 / 120 / 120 / 120 deg CA " \
           "(even)" in out
    lines = [line.split() for line in out.splitlines()[2:8]]
    assert [row[0] for row in lines] == ["1", "2", "3", "4", "5", "6"]
    assert [float(row[-2]) for row in lines] == [0, 120, 240, 360, 480, 600]   # fires at


def test_engines_details_covers_every_shipped_engine(capsys):
    assert main(["engines", "--details"]) == 0
    out = capsys.readouterr().out
    assert out.count("firing order ") == len(ENGINE_FILES)
