"""Every command looks alike: listed in ``fpem --help`` with one line, described, with
examples that parse, taking its engine as ``--engine NAME|FILE`` (thesis_i4 by default); a
smoke run of the validation writes its own folder; no internal identifiers reach users."""

import argparse
import ast
import re
import shlex

import pytest

from fpem import cli_parser
from fpem.cli import build_parser, main

from shipped_paths import ENGINES_DIR, ROOT

COMMANDS = dict(next(a for a in build_parser()._actions
                     if isinstance(a, argparse._SubParsersAction)).choices)


def test_help_lists_every_command_with_one_line(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    listed = re.findall(r"^    (\w+) +(\S.*)$", out, flags=re.M)
    assert [name for name, _ in listed] == list(cli_parser.COMMANDS) == list(COMMANDS)
    assert {"fmu", "derive", "engines"} <= set(COMMANDS)
    for name, line in listed:
        assert not line.rstrip().endswith(","), (name, line)
    # the description is a sentence, not a truncated list
    assert "fpem: the First-Principle based Engine Model" in out
    assert not re.search(r",\s*\n\s*\n", out)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_a_description_and_examples_that_parse(name):
    sub = COMMANDS[name]
    assert sub.description and len(sub.description) > 40, name
    assert sub.epilog.startswith("examples:\n"), name
    examples = [line.strip() for line in sub.epilog.splitlines()[1:] if line.strip()]
    assert examples, name
    for example in examples:
        argv = shlex.split(example)
        assert argv[:2] == ["fpem", name], example
        args = build_parser().parse_args(argv[1:])          # SystemExit if it does not parse
        assert args.func is not None


#: Commands that take no engine, and why: the others all take ``--engine`` alike.
NO_ENGINE = {"engines": "it lists the engines",
             "wheel": "a capture is decoded by its wheel alone (fpem misfire adds the engine)"}


def _engine_options(parser):
    """``--engine`` of a command, or of each of its subcommands (``fpem cranking fit``)."""
    found = [a for a in parser._actions if "--engine" in a.option_strings]
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                found += _engine_options(sub)
    return found


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_takes_the_engine_the_same_way(name):
    options = _engine_options(COMMANDS[name])
    if name in NO_ENGINE:
        assert not options, f"{name} takes no engine: {NO_ENGINE[name]}"
        return
    assert options, name
    for engine in options:
        assert engine.metavar == "NAME|FILE" and engine.default is None
        assert "default: thesis_i4" in engine.help and "fpem engines" in engine.help
        assert not engine.required, name


def test_steady_and_fmu_default_to_thesis_i4(monkeypatch, capsys):
    seen = {}
    from fpem.control import fmu
    from fpem.engine import operating_point
    monkeypatch.setattr(operating_point, "run_steady",
                        lambda engine, *a, **k: seen.setdefault("steady", engine) and 0)
    monkeypatch.setattr(fmu, "run_cli", lambda args: seen.setdefault("fmu", args.engine) and 0)
    assert main(["steady", "--speed", "100"]) == 0
    assert main(["fmu"]) == 0
    assert seen == {"steady": str(ENGINES_DIR / "thesis_i4.toml"),
                    "fmu": str(ENGINES_DIR / "thesis_i4.toml")}


def test_generate_and_derive_take_the_engine_either_way(tmp_path, capsys):
    for argv in (["derive", "thesis_lumped"], ["derive", "--engine", "thesis_lumped"]):
        assert main(argv) == 0
        assert "thesis-lumped" in capsys.readouterr().out
    assert main(["generate", "--engine", "thesis_lumped", "--out", str(tmp_path / "m")]) == 0
    assert main(["generate", "thesis_lumped", "--out", str(tmp_path / "p")]) == 0
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == \
        sorted(p.name for p in (tmp_path / "p").iterdir())
    capsys.readouterr()
    assert main(["derive", "thesis_i4", "--engine", "inline3"]) == 2
    assert "the engine is given twice" in capsys.readouterr().err


def test_validate_quick_never_replaces_the_full_report(monkeypatch, tmp_path):
    from fpem.validation import runner
    seen = []
    monkeypatch.setattr(runner, "run_cli", lambda paths, out, **kw: seen.append(str(out)) or 0)
    monkeypatch.chdir(tmp_path)
    assert main(["validate", "--quick"]) == 0
    assert main(["validate"]) == 0
    assert main(["validate", "--quick", "--out", "mine"]) == 0
    assert seen == ["reports/validation-quick", "reports/validation", "mine"]


#: What an internal identifier looks like in a message: an issue number, a field of the
#: validation's run sizes, the empty figure list of a scenario beyond the thesis.
INTERNAL = re.compile(r"\bissue \d|\bSizes\.\w|thesis none")


def _user_strings(path):
    """The string constants of a module that are not docstrings (what it prints or writes)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docs.add(id(body[0].value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and id(node) not in docs:
            yield node.lineno, node.value


def test_no_internal_identifiers_in_what_users_read():
    found = [f"{path.relative_to(ROOT)}:{line}: {text!r}"
             for path in sorted((ROOT / "fpem").rglob("*.py"))
             for line, text in _user_strings(path) if INTERNAL.search(text)]
    assert not found, "\n".join(found)


def test_simulate_list_names_no_empty_figure(capsys):
    assert main(["simulate", "--list"]) == 0
    out = capsys.readouterr().out
    assert "idle-speed-control" in out and "(beyond the thesis)" in out
    assert not INTERNAL.search(out) and "(thesis )" not in out
