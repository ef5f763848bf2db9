"""The command line a new user meets: help for every option, bad --out and engine paths are
bad input (exit 2, one line), and files are written with the user's umask."""

import argparse
import os
import stat
from pathlib import Path

import pytest

from fpem.cli import build_parser, main
from fpem.outputs import check_writable, make_temp_dir, replace_folder, user_mode, \
    write_atomic
from fpem.errors import UsageError

from shipped_paths import ENGINES_DIR

I4 = str(ENGINES_DIR / "thesis_i4.toml")


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def test_every_option_of_every_command_has_a_help_line():
    commands = dict(_subparsers(build_parser()))
    assert {"validate", "generate", "simulate", "derive"} <= set(commands)
    for name, sub in commands.items():
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            label = action.option_strings or [action.dest]
            assert action.help and action.help.strip(), f"fpem {name} {label[0]} has no help"


def _run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize("out", ["/proc/fpem-out", "/dev/null/x", "/dev/null"])
@pytest.mark.parametrize("command", [
    ["validate", "--engine", I4], ["generate", I4], ["simulate", "--scenario", "square-wave"],
])
def test_an_impossible_out_folder_is_bad_input(capsys, command, out):
    code, err = _run(capsys, *command, "--out", out)
    assert code == 2
    assert err.startswith("fpem: error: --out ") and err.count("\n") == 1, err
    assert "Traceback" not in err


def test_derive_out_file(capsys, tmp_path):
    code, err = _run(capsys, "derive", I4, "--out", "/proc/fpem.tex")
    assert code == 2 and err.count("\n") == 1 and "--out /proc/fpem.tex" in err
    code, err = _run(capsys, "derive", I4, "--out", str(tmp_path))
    assert code == 2 and "is a folder" in err
    target = tmp_path / "new" / "folder" / "f.txt"       # missing folders are created
    assert main(["derive", I4, "--out", str(target)]) == 0
    assert "theta" in target.read_text()


def test_a_folder_given_as_engine_file_says_so(capsys):
    for argv in (["generate", str(ENGINES_DIR)], ["derive", str(ENGINES_DIR)],
                 ["simulate", "--scenario", "square-wave", "--engine", str(ENGINES_DIR)]):
        code, err = _run(capsys, *argv)
        assert code == 2 and "is a folder, not an engine file" in err, (argv, err)


def test_check_writable_leaves_nothing_behind(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_writable(target) == target
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageError, match="is not a folder"):
        check_writable(tmp_path / "file" / "sub")


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_outputs_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        assert user_mode() == 0o666 & ~umask and user_mode(True) == 0o777 & ~umask
        path = write_atomic(tmp_path / "sub" / "x.txt", "hello\n")
        folder = make_temp_dir(tmp_path, ".t-")
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
        assert stat.S_IMODE(folder.stat().st_mode) == 0o777 & ~umask
        assert main(["generate", I4, "--out", str(tmp_path / "models")]) == 0
        for written in (tmp_path / "models").iterdir():
            assert stat.S_IMODE(written.stat().st_mode) == 0o666 & ~umask, written
    finally:
        os.umask(old)


def test_replace_folder_swaps_whole_folders(tmp_path, monkeypatch):
    """A new folder replaces the old one whole; when the move fails the old one is back."""
    out = tmp_path / "out"
    first = make_temp_dir(tmp_path, ".out.")
    (first / "a.txt").write_text("1")
    replace_folder(first, out)
    assert [p.name for p in out.iterdir()] == ["a.txt"] and not first.exists()
    second = make_temp_dir(tmp_path, ".out.")
    (second / "b.txt").write_text("2")
    replace_folder(second, out)
    assert [p.name for p in out.iterdir()] == ["b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]       # nothing left aside
    third = make_temp_dir(tmp_path, ".out.")
    real = Path.rename

    def refuse(self, target):
        if self == third:
            raise OSError("disk says no")
        return real(self, target)
    monkeypatch.setattr(Path, "rename", refuse)
    with pytest.raises(OSError, match="disk says no"):
        replace_folder(third, out)
    assert [p.name for p in out.iterdir()] == ["b.txt"]


def test_help_reads_as_plain_text(capsys):
    import pytest as _pytest
    with _pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "validate" in out
